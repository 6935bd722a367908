//! The reference's collated batching (§1.4): whole scenes appended until a batch holds enough
//! pedestrians. (Concatenating a batch's prepared scenes is `et_model::EigenTrajectory::collate`.)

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
}
