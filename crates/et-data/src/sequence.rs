//! The sequence cutter of the reference implementation (Social-GAN's `TrajectoryDataset`).

use std::collections::{HashMap, HashSet};
use std::path::Path;

use ndarray::Array3;

use crate::error::{Error, Result};
use crate::reader::Row;

/// Window lengths and filters of the cutter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SequenceConfig {
    /// Observed steps (8 in every configuration of the paper).
    pub obs_len: usize,
    /// Predicted steps (12).
    pub pred_len: usize,
    /// A window is kept only with at least this many qualifying pedestrians. The reference writes
    /// `num_peds > min_ped` with `min_ped = 1`, i.e. at least 2.
    pub min_peds: usize,
    /// A pedestrian is non-linear when the summed squared residuals of a quadratic fit to its future
    /// x and y reach this value (units²).
    pub nonlinear_threshold: f64,
    /// Not the reference's (which keeps every pedestrian): a pedestrian is left out of its
    /// recording when two of its consecutive points lie farther apart than this (the data's units
    /// per time step, i.e. per consecutive unique frame of the recording). `None` keeps everyone.
    /// GCS's annotation jumps are what it is for (docs/pixels.md).
    pub max_step: Option<f64>,
}

impl Default for SequenceConfig {
    fn default() -> Self {
        Self { obs_len: 8, pred_len: 12, min_peds: 2, nonlinear_threshold: 0.02, max_step: None }
    }
}

impl SequenceConfig {
    /// Total window length, `obs_len + pred_len` (saturating: a sum past `usize::MAX` is longer
    /// than any recording, so it cuts no window).
    pub fn seq_len(&self) -> usize {
        self.obs_len.saturating_add(self.pred_len)
    }
}

/// One window of consecutive frames ("scene") with every pedestrian present in all of its frames.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// Index of the source recording within its split (see `SplitData::files`).
    pub source: usize,
    /// Frame ids of the window's `obs_len + pred_len` steps (consecutive unique frames of the
    /// recording; gaps are not filled).
    pub frames: Vec<f64>,
    /// Pedestrian ids, ascending (the order of the reference loader).
    pub ped_ids: Vec<f64>,
    /// Observed absolute positions.
    ///
    /// # Shapes
    /// `(N, obs_len, 2)`
    pub obs: Array3<f64>,
    /// Future absolute positions.
    ///
    /// # Shapes
    /// `(N, pred_len, 2)`
    pub fut: Array3<f64>,
    /// Non-linear flag per pedestrian (the reference's quadratic-fit rule).
    pub nonlinear: Vec<bool>,
}

impl Scene {
    /// Number of pedestrians.
    pub fn num_peds(&self) -> usize {
        self.ped_ids.len()
    }
}

/// Rounds like `numpy.around(x, 4)`: scale, round half to even, unscale.
fn round4(x: f64) -> f64 {
    (x * 1e4).round_ties_even() / 1e4
}

/// Summed squared residuals of least-squares quadratic fits to `xs` and `ys` over t = 0..len-1.
pub fn quadratic_fit_sse(xs: &[f64], ys: &[f64]) -> f64 {
    // Orthonormal basis of span{1, t, t²} on the sample points (Gram–Schmidt in f64):
    // SSE = |v|² − Σ (q·v)².
    let len = xs.len();
    let mut basis: Vec<Vec<f64>> = Vec::with_capacity(3);
    for degree in 0..3 {
        let mut q: Vec<f64> = (0..len).map(|t| (t as f64).powi(degree)).collect();
        for b in &basis {
            let dot: f64 = q.iter().zip(b).map(|(a, c)| a * c).sum();
            q.iter_mut().zip(b).for_each(|(a, c)| *a -= dot * c);
        }
        let norm = q.iter().map(|a| a * a).sum::<f64>().sqrt();
        if norm > 1e-12 {
            q.iter_mut().for_each(|a| *a /= norm);
            basis.push(q);
        }
    }
    let sse = |v: &[f64]| {
        let total: f64 = v.iter().map(|a| a * a).sum();
        let explained: f64 = basis.iter().map(|q| q.iter().zip(v).map(|(a, b)| a * b).sum::<f64>().powi(2)).sum();
        (total - explained).max(0.0)
    };
    sse(xs) + sse(ys)
}

/// Cuts one recording into scenes, exactly as the reference loader does (reference §1.3).
///
/// Consecutive *unique* frame ids are consecutive time steps (gaps are not filled); every window of
/// `seq_len` of them is a candidate scene; a pedestrian qualifies when it has a row in each of the
/// window's frames; the scene is kept with at least `min_peds` qualifying pedestrians. Values are
/// rounded to 4 decimals. A pedestrian listed twice in one frame is an error. With
/// [`SequenceConfig::max_step`], the pedestrians that step farther are left out first.
pub fn cut_sequences(rows: &[Row], path: &Path, source: usize, config: &SequenceConfig) -> Result<Vec<Scene>> {
    // `-0` and `0` are one id: they compare equal but sort, hash and search as two (a frame `-0`
    // next to a frame `0` once indexed past the end of `by_frame`). Adding `0.0` maps `-0` to `0`.
    let canonical: Vec<Row> = rows.iter().map(|r| Row { frame: r.frame + 0.0, ped: r.ped + 0.0, ..*r }).collect();
    let rows = canonical.as_slice();
    let mut frames: Vec<f64> = rows.iter().map(|r| r.frame).collect();
    frames.sort_by(f64::total_cmp);
    frames.dedup_by(|a, b| a.total_cmp(b).is_eq());

    let mut by_frame: Vec<Vec<&Row>> = vec![Vec::new(); frames.len()];
    let mut seen: HashMap<(u64, u64), usize> = HashMap::with_capacity(rows.len());
    for row in rows {
        if let Some(&first_line) = seen.get(&(row.frame.to_bits(), row.ped.to_bits())) {
            return Err(Error::DuplicateRow {
                path: path.to_path_buf(),
                line: row.line,
                first_line,
                frame: row.frame,
                ped: row.ped,
            });
        }
        seen.insert((row.frame.to_bits(), row.ped.to_bits()), row.line);
        let index = frames.binary_search_by(|f| f.total_cmp(&row.frame)).unwrap_or_else(|i| i);
        by_frame[index].push(row);
    }
    if let Some(limit) = config.max_step {
        let jumping = pedestrians_stepping_over(&by_frame, limit);
        if !jumping.is_empty() {
            for frame_rows in &mut by_frame {
                frame_rows.retain(|r| !jumping.contains(&r.ped.to_bits()));
            }
        }
    }

    let seq_len = config.seq_len();
    let mut scenes = Vec::new();
    if frames.len() < seq_len {
        return Ok(scenes);
    }
    let mut window: Vec<(f64, usize, &Row)> = Vec::new();
    for start in 0..=frames.len() - seq_len {
        window.clear();
        for (offset, frame_rows) in by_frame[start..start + seq_len].iter().enumerate() {
            window.extend(frame_rows.iter().map(|r| (r.ped, offset, *r)));
        }
        window.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        // Qualifying pedestrians: exactly one row per frame of the window.
        let qualifying: Vec<&[(f64, usize, &Row)]> =
            window.chunk_by(|a, b| a.0.total_cmp(&b.0).is_eq()).filter(|group| group.len() == seq_len).collect();
        if qualifying.len() < config.min_peds {
            continue;
        }
        let n = qualifying.len();
        let mut obs = Array3::zeros((n, config.obs_len, 2));
        let mut fut = Array3::zeros((n, config.pred_len, 2));
        let mut nonlinear = Vec::with_capacity(n);
        for (p, group) in qualifying.iter().enumerate() {
            for &(_, t, row) in group.iter() {
                let mut target = if t < config.obs_len {
                    obs.slice_mut(ndarray::s![p, t, ..])
                } else {
                    fut.slice_mut(ndarray::s![p, t - config.obs_len, ..])
                };
                target[0] = round4(row.x);
                target[1] = round4(row.y);
            }
            let xs: Vec<f64> = fut.slice(ndarray::s![p, .., 0]).to_vec();
            let ys: Vec<f64> = fut.slice(ndarray::s![p, .., 1]).to_vec();
            nonlinear.push(quadratic_fit_sse(&xs, &ys) >= config.nonlinear_threshold);
        }
        scenes.push(Scene {
            source,
            frames: frames[start..start + seq_len].to_vec(),
            ped_ids: qualifying.iter().map(|g| g[0].0).collect(),
            obs,
            fut,
            nonlinear,
        });
    }
    Ok(scenes)
}

/// The pedestrians (ids as bits) with two consecutive points farther apart than `limit` per
/// step, a step being one unique frame of `by_frame` (a gap of g frames allows g × `limit`).
fn pedestrians_stepping_over(by_frame: &[Vec<&Row>], limit: f64) -> HashSet<u64> {
    let mut last: HashMap<u64, (usize, f64, f64)> = HashMap::new();
    let mut jumping = HashSet::new();
    for (index, frame_rows) in by_frame.iter().enumerate() {
        for row in frame_rows {
            let id = row.ped.to_bits();
            if let Some((before, x, y)) = last.insert(id, (index, row.x, row.y)) {
                let steps = (index - before) as f64;
                if (row.x - x).hypot(row.y - y) > limit * steps {
                    jumping.insert(id);
                }
            }
        }
    }
    jumping
}
