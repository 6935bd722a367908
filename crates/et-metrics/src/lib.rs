//! Metrics of multi-modal trajectory forecasting, exactly as the EigenTrajectory reference computes
//! them (reference §5), plus clearly separate joint variants.
//!
//! All functions take one scene's `S` sampled futures `pred (S, N, T, 2)` and its ground truth
//! `gt (N, T, 2)` and return one value per pedestrian; the reported number is the mean over all
//! test pedestrians of all scenes.
//!
//! ```
//! use et_metrics::{ade, fde};
//! use ndarray::{Array3, Array4};
//!
//! let gt = Array3::<f64>::zeros((1, 12, 2));
//! let mut pred = Array4::<f64>::zeros((2, 1, 12, 2));
//! pred.fill(1.0); // sample 0: off by √2 everywhere
//! pred.slice_mut(ndarray::s![1, .., .., 0]).fill(0.5); // sample 1: off by √1.25
//! assert!((ade(pred.view(), gt.view())?[0] - 1.25f64.sqrt()).abs() < 1e-12);
//! assert!((fde(pred.view(), gt.view())?[0] - 1.25f64.sqrt()).abs() < 1e-12);
//! # Ok::<(), et_metrics::Error>(())
//! ```

/// The `ndarray` this crate's API uses (0.16): depend on it through this re-export, so that your
/// arrays are the same type as ours (`cargo add ndarray` may pick an incompatible major version).
pub use ndarray;

use ndarray::{Array3, ArrayView3, ArrayView4, Axis};

/// Errors of the metrics.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// `pred` and `gt` do not fit together.
    #[error("shape mismatch: {0}")]
    Shape(String),
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// The reference's collision distance (metres).
pub const COLLISION_DISTANCE: f64 = 0.2;
/// Linear sub-steps per prediction interval when checking collisions.
pub const COLLISION_SUBSTEPS: usize = 4;
/// Dense points checked for collisions (the reference keeps only the first 14).
pub const COLLISION_POINTS: usize = 14;

fn check(pred: &ArrayView4<f64>, gt: &ArrayView3<f64>) -> Result<()> {
    let (s, n, t, d) = pred.dim();
    if d != 2 || gt.dim() != (n, t, 2) || s == 0 || t == 0 {
        return Err(Error::Shape(format!(
            "pred must be (S ≥ 1, N, T ≥ 1, 2) and gt (N, T, 2) with the same N and T; got pred {:?}, gt {:?}",
            pred.shape(),
            gt.shape()
        )));
    }
    Ok(())
}

/// Point-wise errors `e[s, n, t] = ‖pred − gt‖₂`.
///
/// # Shapes
/// `pred`: `(S, N, T, 2)`, `gt`: `(N, T, 2)` → `(S, N, T)`.
pub fn point_errors(pred: ArrayView4<f64>, gt: ArrayView3<f64>) -> Result<Array3<f64>> {
    check(&pred, &gt)?;
    let (s, n, t, _) = pred.dim();
    Ok(Array3::from_shape_fn((s, n, t), |(i, p, k)| {
        (pred[[i, p, k, 0]] - gt[[p, k, 0]]).hypot(pred[[i, p, k, 1]] - gt[[p, k, 1]])
    }))
}

fn argmin(values: impl Iterator<Item = f64>) -> (usize, f64) {
    values.enumerate().fold((0, f64::INFINITY), |(bi, bv), (i, v)| if v < bv { (i, v) } else { (bi, bv) })
}

/// Per-sample ADE `(S, N)`.
fn sample_ade(errors: &Array3<f64>) -> ndarray::Array2<f64> {
    errors.mean_axis(Axis(2)).expect("T ≥ 1")
}

/// Best-of-S average displacement error per pedestrian: `min_s mean_t e`.
///
/// # Shapes
/// `pred`: `(S, N, T, 2)`, `gt`: `(N, T, 2)` → `N`.
pub fn ade(pred: ArrayView4<f64>, gt: ArrayView3<f64>) -> Result<Vec<f64>> {
    Ok(ade_from(&sample_ade(&point_errors(pred, gt)?)))
}

fn ade_from(sample_ade: &ndarray::Array2<f64>) -> Vec<f64> {
    sample_ade.axis_iter(Axis(1)).map(|col| argmin(col.iter().copied()).1).collect()
}

/// Best-of-S final displacement error per pedestrian: `min_s e[s, n, T]`, chosen independently of
/// the ADE's sample.
///
/// # Shapes
/// `pred`: `(S, N, T, 2)`, `gt`: `(N, T, 2)` → `N`.
pub fn fde(pred: ArrayView4<f64>, gt: ArrayView3<f64>) -> Result<Vec<f64>> {
    Ok(best_fde_samples(&point_errors(pred, gt)?).into_iter().map(|(_, e)| e).collect())
}

/// For each pedestrian the sample with the lowest final error, and that error.
fn best_fde_samples(e: &Array3<f64>) -> Vec<(usize, f64)> {
    let last = e.shape()[2] - 1;
    (0..e.shape()[1]).map(|p| argmin((0..e.shape()[0]).map(|s| e[[s, p, last]]))).collect()
}

/// ADE of each pedestrian's best-FDE sample (one sample for both numbers).
///
/// # Shapes
/// `pred`: `(S, N, T, 2)`, `gt`: `(N, T, 2)` → `N`.
pub fn ade_of_best_fde(pred: ArrayView4<f64>, gt: ArrayView3<f64>) -> Result<Vec<f64>> {
    let e = point_errors(pred, gt)?;
    Ok(ade_of_best_fde_from(&sample_ade(&e), &best_fde_samples(&e)))
}

fn ade_of_best_fde_from(sample_ade: &ndarray::Array2<f64>, best: &[(usize, f64)]) -> Vec<f64> {
    best.iter().enumerate().map(|(p, &(s, _))| sample_ade[[s, p]]).collect()
}

/// Pearson correlation of two series; NaN (a constant series) becomes 0, the result is clamped
/// to [−1, 1].
pub fn pearson(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
    let r = cov / (va * vb).sqrt();
    if r.is_nan() { 0.0 } else { r.clamp(-1.0, 1.0) }
}

/// Temporal correlation coefficient per pedestrian: on the best-FDE sample, the Pearson
/// correlation over time between predicted and true positions, per axis, averaged over x and y.
///
/// # Shapes
/// `pred`: `(S, N, T, 2)`, `gt`: `(N, T, 2)` → `N`.
pub fn tcc(pred: ArrayView4<f64>, gt: ArrayView3<f64>) -> Result<Vec<f64>> {
    Ok(tcc_from(pred, gt, &best_fde_samples(&point_errors(pred, gt)?)))
}

fn tcc_from(pred: ArrayView4<f64>, gt: ArrayView3<f64>, best: &[(usize, f64)]) -> Vec<f64> {
    best.iter()
        .copied()
        .enumerate()
        .map(|(p, (s, _))| {
            (0..2)
                .map(|d| {
                    let ours: Vec<f64> = pred.slice(ndarray::s![s, p, .., d]).to_vec();
                    let truth: Vec<f64> = gt.slice(ndarray::s![p, .., d]).to_vec();
                    pearson(&ours, &truth)
                })
                .sum::<f64>()
                / 2.0
        })
        .collect()
}

/// Collision rate per pedestrian, in percent of samples: sample `s` of pedestrian `n` collides when
/// another pedestrian of the scene, in the same sample, comes closer than `distance` at one of the
/// first [`COLLISION_POINTS`] points of the paths densified with [`COLLISION_SUBSTEPS`] linear
/// sub-steps per interval.
///
/// # Shapes
/// `pred`: `(S, N, T, 2)` → `N`.
pub fn collision_rate(pred: ArrayView4<f64>, distance: f64) -> Vec<f64> {
    let (samples, n, t, _) = pred.dim();
    let dense = ((t.max(1) - 1) * COLLISION_SUBSTEPS + 1).min(COLLISION_POINTS);
    let point = |s: usize, p: usize, k: usize| -> [f64; 2] {
        let (i, frac) = (k / COLLISION_SUBSTEPS, (k % COLLISION_SUBSTEPS) as f64 / COLLISION_SUBSTEPS as f64);
        let j = (i + 1).min(t - 1);
        let at = |d| pred[[s, p, i, d]] + frac * (pred[[s, p, j, d]] - pred[[s, p, i, d]]);
        [at(0), at(1)]
    };
    let mut hits = vec![0usize; n];
    for s in 0..samples {
        let paths: Vec<Vec<[f64; 2]>> = (0..n).map(|p| (0..dense).map(|k| point(s, p, k)).collect()).collect();
        for a in 0..n {
            let collides = (0..n).any(|b| {
                b != a
                    && (0..dense)
                        .any(|k| (paths[a][k][0] - paths[b][k][0]).hypot(paths[a][k][1] - paths[b][k][1]) < distance)
            });
            hits[a] += usize::from(collides);
        }
    }
    hits.into_iter().map(|h| 100.0 * h as f64 / samples as f64).collect()
}

/// Joint ADE and FDE per pedestrian: the *scene* picks one sample, the one with the lowest mean
/// ADE (respectively FDE) over its pedestrians, and every pedestrian is scored on it.
///
/// # Shapes
/// `pred`: `(S, N, T, 2)`, `gt`: `(N, T, 2)` → `(N, N)` as (JADE, JFDE) vectors.
pub fn joint(pred: ArrayView4<f64>, gt: ArrayView3<f64>) -> Result<(Vec<f64>, Vec<f64>)> {
    let e = point_errors(pred, gt)?;
    Ok(joint_from(&e, &sample_ade(&e)))
}

fn joint_from(e: &Array3<f64>, a: &ndarray::Array2<f64>) -> (Vec<f64>, Vec<f64>) {
    let f = e.index_axis(Axis(2), e.shape()[2] - 1).to_owned();
    let pick = |m: &ndarray::Array2<f64>| {
        let (s, _) = argmin(m.axis_iter(Axis(0)).map(|row| row.mean().unwrap_or(0.0)));
        m.row(s).to_vec()
    };
    (pick(a), pick(&f))
}

/// Every metric of one scene, per pedestrian.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PedMetrics {
    /// Best-of-S ADE.
    pub ade: Vec<f64>,
    /// Best-of-S FDE.
    pub fde: Vec<f64>,
    /// Temporal correlation coefficient of the best-FDE sample.
    pub tcc: Vec<f64>,
    /// Collision rate (%).
    pub col: Vec<f64>,
    /// Joint ADE (sample chosen per scene).
    pub jade: Vec<f64>,
    /// Joint FDE (sample chosen per scene).
    pub jfde: Vec<f64>,
    /// ADE of the best-FDE sample.
    pub ade_of_best_fde: Vec<f64>,
}

impl PedMetrics {
    /// Computes every metric of one scene.
    ///
    /// # Shapes
    /// `pred`: `(S, N, T, 2)`, `gt`: `(N, T, 2)`.
    pub fn of_scene(pred: ArrayView4<f64>, gt: ArrayView3<f64>, collision_distance: f64) -> Result<Self> {
        let e = point_errors(pred, gt)?;
        let a = sample_ade(&e);
        let best = best_fde_samples(&e);
        let (jade, jfde) = joint_from(&e, &a);
        Ok(Self {
            ade: ade_from(&a),
            fde: best.iter().map(|&(_, f)| f).collect(),
            tcc: tcc_from(pred, gt, &best),
            col: collision_rate(pred, collision_distance),
            jade,
            jfde,
            ade_of_best_fde: ade_of_best_fde_from(&a, &best),
        })
    }

    /// Appends another scene's pedestrians.
    pub fn extend(&mut self, other: PedMetrics) {
        self.ade.extend(other.ade);
        self.fde.extend(other.fde);
        self.tcc.extend(other.tcc);
        self.col.extend(other.col);
        self.jade.extend(other.jade);
        self.jfde.extend(other.jfde);
        self.ade_of_best_fde.extend(other.ade_of_best_fde);
    }

    /// Number of pedestrians.
    pub fn len(&self) -> usize {
        self.ade.len()
    }

    /// Whether there are no pedestrians.
    pub fn is_empty(&self) -> bool {
        self.ade.is_empty()
    }

    /// Means over pedestrians.
    pub fn mean(&self) -> MeanMetrics {
        let m = |v: &[f64]| if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 };
        MeanMetrics {
            ade: m(&self.ade),
            fde: m(&self.fde),
            tcc: m(&self.tcc),
            col: m(&self.col),
            jade: m(&self.jade),
            jfde: m(&self.jfde),
            ade_of_best_fde: m(&self.ade_of_best_fde),
        }
    }
}

/// Means over all pedestrians.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeanMetrics {
    /// Best-of-S ADE.
    pub ade: f64,
    /// Best-of-S FDE.
    pub fde: f64,
    /// TCC.
    pub tcc: f64,
    /// Collision rate (%).
    pub col: f64,
    /// Joint ADE.
    pub jade: f64,
    /// Joint FDE.
    pub jfde: f64,
    /// ADE of the best-FDE sample.
    pub ade_of_best_fde: f64,
}
