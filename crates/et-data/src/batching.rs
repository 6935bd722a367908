//! The reference's collated batching (§1.4): whole scenes appended until a batch holds enough
//! pedestrians, and the concatenation of a batch's scenes.

use ndarray::{Array3, ArrayView3, Axis, concatenate};

use crate::sequence::Scene;

/// The reference's `TrajBatchSampler`: walks the scenes in `order` and closes a batch as soon as
/// its pedestrians add up to at least `min_peds`. Scenes are never split. The final batch, if it
/// holds fewer than `min_peds`, is kept only when `keep_partial` (the reference keeps it for
/// validation and drops it for training).
///
/// Returns scene indices (into `scene_sizes`) per batch, in the order walked.
///
/// ```
/// use et_data::collated_batches;
///
/// let sizes = [100, 20, 10, 130, 5];
/// let order = [0, 1, 2, 3, 4];
/// assert_eq!(collated_batches(&sizes, &order, 128, true), vec![vec![0, 1, 2], vec![3], vec![4]]);
/// assert_eq!(collated_batches(&sizes, &order, 128, false), vec![vec![0, 1, 2], vec![3]]);
/// ```
pub fn collated_batches(
    scene_sizes: &[usize],
    order: &[usize],
    min_peds: usize,
    keep_partial: bool,
) -> Vec<Vec<usize>> {
    let mut batches = Vec::new();
    let (mut batch, mut peds) = (Vec::new(), 0);
    for &scene in order {
        batch.push(scene);
        peds += scene_sizes[scene];
        if peds >= min_peds {
            batches.push(std::mem::take(&mut batch));
            peds = 0;
        }
    }
    if keep_partial && !batch.is_empty() {
        batches.push(batch);
    }
    batches
}

/// Several whole scenes concatenated along the pedestrian axis (the reference's collate).
#[derive(Debug, Clone, PartialEq)]
pub struct Collated {
    /// Observed positions of all pedestrians, scene after scene.
    ///
    /// # Shapes
    /// `(N, obs_len, 2)`
    pub obs: Array3<f64>,
    /// Their futures.
    ///
    /// # Shapes
    /// `(N, pred_len, 2)`
    pub fut: Array3<f64>,
    /// Pedestrians per scene, in order; sums to N.
    pub scene_sizes: Vec<usize>,
}

impl Collated {
    /// Concatenates `scenes` in the given order.
    ///
    /// # Panics
    /// If `scenes` is empty or their window lengths differ (scenes of one split never do).
    pub fn new(scenes: &[&Scene]) -> Self {
        let cat = |part: fn(&Scene) -> ArrayView3<'_, f64>| {
            let views: Vec<ArrayView3<f64>> = scenes.iter().map(|s| part(s)).collect();
            concatenate(Axis(0), &views).expect("scenes of one split share their window lengths")
        };
        Self {
            obs: cat(|s| s.obs.view()),
            fut: cat(|s| s.fut.view()),
            scene_sizes: scenes.iter().map(|s| s.num_peds()).collect(),
        }
    }

    /// The reference's `seq_start_end`: each scene's `[start, end)` pedestrian range.
    pub fn seq_start_end(&self) -> Vec<(usize, usize)> {
        self.scene_sizes
            .iter()
            .scan(0, |start, &n| {
                let range = (*start, *start + n);
                *start += n;
                Some(range)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_batch_closes_at_the_first_scene_that_reaches_the_threshold() {
        // Cumulative counts 60, 120, 129 | 200 | 10, 70, 130 | 1 (partial).
        let sizes = [60, 60, 9, 200, 10, 60, 60, 1];
        let order: Vec<usize> = (0..sizes.len()).collect();
        let batches = collated_batches(&sizes, &order, 128, true);
        assert_eq!(batches, vec![vec![0, 1, 2], vec![3], vec![4, 5, 6], vec![7]]);
        for batch in &batches[..3] {
            let peds: usize = batch.iter().map(|&s| sizes[s]).sum();
            let without_last: usize = batch[..batch.len() - 1].iter().map(|&s| sizes[s]).sum();
            assert!(peds >= 128 && without_last < 128);
        }
    }

    #[test]
    fn the_walk_follows_the_order_and_training_drops_the_partial_tail() {
        let sizes = [5, 3, 4, 2];
        let order = [3, 1, 0, 2];
        assert_eq!(collated_batches(&sizes, &order, 6, true), vec![vec![3, 1, 0], vec![2]]);
        assert_eq!(collated_batches(&sizes, &order, 6, false), vec![vec![3, 1, 0]]);
        // A tail that exactly reaches the threshold is a full batch, kept either way.
        assert_eq!(collated_batches(&sizes, &[0, 1, 2, 3], 6, false), vec![vec![0, 1], vec![2, 3]]);
        assert!(collated_batches(&sizes, &order, 100, false).is_empty());
    }

    fn scene(first: f64, n: usize) -> Scene {
        Scene {
            source: 0,
            start_frame: first,
            ped_ids: (0..n).map(|i| i as f64).collect(),
            obs: Array3::from_shape_fn((n, 8, 2), |(p, t, d)| first + (p * 100 + t * 2 + d) as f64),
            fut: Array3::from_shape_fn((n, 12, 2), |(p, t, d)| -first - (p * 100 + t * 2 + d) as f64),
            nonlinear: vec![false; n],
        }
    }

    #[test]
    fn collation_concatenates_scenes_in_order_and_records_their_ranges() {
        let (a, b) = (scene(1000.0, 2), scene(2000.0, 3));
        let batch = Collated::new(&[&b, &a]);
        assert_eq!(batch.obs.dim(), (5, 8, 2));
        assert_eq!(batch.fut.dim(), (5, 12, 2));
        assert_eq!(batch.scene_sizes, [3, 2]);
        assert_eq!(batch.seq_start_end(), [(0, 3), (3, 5)]);
        assert_eq!(batch.obs[[0, 0, 0]], 2000.0);
        assert_eq!(batch.obs[[3, 0, 0]], 1000.0);
        assert_eq!(batch.fut[[4, 11, 1]], a.fut[[1, 11, 1]]);
    }
}
