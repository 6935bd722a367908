//! Anchors of EigenTrajectory: the centres of a seeded k-means++ clustering of the training
//! futures' ET coefficients (reference §2.5), and the "Euclidean anchors" of the paper's Table 4
//! ablation (clustered in coordinate space, then projected into ET space), and anchors that stay in
//! a coordinate frame ([`FrameAnchors`]) for the study of that row.
//!
//! ```
//! use et_anchors::{AnchorParams, Anchors};
//! use ndarray::Array2;
//!
//! // 200 two-dimensional coefficient vectors around four corners.
//! let coeffs = Array2::from_shape_fn((2, 200), |(d, n)| ((n % 4) >> d & 1) as f64 * 10.0 + (n as f64 * 0.37).sin() * 0.1);
//! let params = AnchorParams::new(4).seed(7).check()?;
//! let a = Anchors::fit(coeffs.view(), &params)?;
//! let b = Anchors::fit(coeffs.view(), &params)?;
//! assert_eq!(a, b); // same seed, same anchors
//! assert_eq!(a.centers().dim(), (2, 4));
//! # Ok::<(), et_anchors::Error>(())
//! ```

/// The `ndarray` this crate's API uses (0.16): depend on it through this re-export, so that your
/// arrays are the same type as ours (`cargo add ndarray` may pick an incompatible major version).
pub use ndarray;

use et_descriptor::{EtDescriptor, EtSpace, flatten, normalize};
use linfa::DatasetBase;
use linfa::prelude::Fit;
use linfa_clustering::KMeans;
use linfa_clustering::KMeansInit;
use ndarray::{Array2, ArrayView2, ArrayView3, Axis};
use rand_xoshiro::Xoshiro256Plus;
use rand_xoshiro::rand_core::SeedableRng;

mod frame;
mod lloyd;

pub use frame::{Frame, FrameAnchors};

/// Errors of anchor fitting.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A hyper-parameter is out of range.
    #[error("invalid anchor parameter {name} = {value}: {reason}")]
    InvalidParameter {
        /// Parameter name.
        name: &'static str,
        /// Its value.
        value: String,
        /// Why.
        reason: &'static str,
    },
    /// Fewer points than clusters.
    #[error("cannot fit {anchors} anchors on {points} points")]
    TooFewPoints {
        /// Requested anchors.
        anchors: usize,
        /// Available points.
        points: usize,
    },
    /// The descriptor rejected the input.
    #[error(transparent)]
    Descriptor(#[from] et_descriptor::Error),
    /// linfa's k-means failed.
    #[error("k-means failed: {0}")]
    KMeans(#[from] linfa_clustering::KMeansError),
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Which k-means implementation clusters the anchors (`"linfa"` or `"sklearn"` in configs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum KMeansAlgorithm {
    /// linfa-clustering's `KMeans`: plain k-means++ seeding and its "m_k-means" update, which
    /// counts each old centre as one more member of its cluster. The default, because every
    /// committed cell's anchors were fitted with it.
    #[default]
    Linfa,
    /// scikit-learn's `KMeans(algorithm="lloyd")`, the reference's clustering: greedy k-means++
    /// (`2 + ⌊ln S⌋` candidates per centre), plain Lloyd updates, stop on unchanged labels or on the
    /// relative tolerance, empty clusters moved to the farthest points. Much faster than
    /// [`Linfa`](Self::Linfa) (`cargo bench -p et-anchors`).
    Sklearn,
}

impl KMeansAlgorithm {
    /// Every implementation, for error messages and option lists.
    pub const ALL: [Self; 2] = [Self::Linfa, Self::Sklearn];

    /// The name configs and the command line use (`linfa`, `sklearn`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Linfa => "linfa",
            Self::Sklearn => "sklearn",
        }
    }

    /// The implementation of that [`name`](Self::name), if any.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|a| a.name() == name)
    }
}

/// Unchecked k-means hyper-parameters; [`check`](Self::check) validates them.
#[derive(Debug, Clone, PartialEq)]
pub struct AnchorParams {
    algorithm: KMeansAlgorithm,
    n_anchors: usize,
    n_runs: usize,
    max_iterations: u64,
    tolerance: f64,
    seed: u64,
}

/// Validated hyper-parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedAnchorParams(AnchorParams);

impl AnchorParams {
    /// `n_anchors` clusters with the reference's scikit-learn settings: k-means++ initialisation,
    /// 10 runs, at most 300 iterations, relative tolerance 1e-4, seed 0.
    pub fn new(n_anchors: usize) -> Self {
        Self {
            algorithm: KMeansAlgorithm::default(),
            n_anchors,
            n_runs: 10,
            max_iterations: 300,
            tolerance: 1e-4,
            seed: 0,
        }
    }
    /// The k-means implementation ([`KMeansAlgorithm::Linfa`] unless set).
    pub fn algorithm(mut self, algorithm: KMeansAlgorithm) -> Self {
        self.algorithm = algorithm;
        self
    }
    /// Restarts; the run with the lowest inertia is kept.
    pub fn n_runs(mut self, n_runs: usize) -> Self {
        self.n_runs = n_runs;
        self
    }
    /// Maximum Lloyd iterations per run.
    pub fn max_iterations(mut self, max_iterations: u64) -> Self {
        self.max_iterations = max_iterations;
        self
    }
    /// scikit-learn's relative tolerance: convergence when the summed squared centre shift is below
    /// `tolerance` × the mean per-feature variance of the data.
    pub fn tolerance(mut self, tolerance: f64) -> Self {
        self.tolerance = tolerance;
        self
    }
    /// Seed of the Xoshiro256+ generator driving the k-means++ initialisation.
    pub fn seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }
    /// Validates the parameters.
    pub fn check(self) -> Result<CheckedAnchorParams> {
        let bad = |name, value: String, reason| Err(Error::InvalidParameter { name, value, reason });
        if self.n_anchors == 0 {
            return bad("n_anchors", "0".into(), "need at least one anchor");
        }
        if self.n_runs == 0 {
            return bad("n_runs", "0".into(), "need at least one run");
        }
        if self.max_iterations == 0 {
            return bad("max_iterations", "0".into(), "need at least one iteration");
        }
        if !(self.tolerance > 0.0 && self.tolerance.is_finite()) {
            return bad("tolerance", self.tolerance.to_string(), "must be a positive number");
        }
        Ok(CheckedAnchorParams(self))
    }
}

impl CheckedAnchorParams {
    /// Number of anchors (S).
    pub fn n_anchors(&self) -> usize {
        self.0.n_anchors
    }
}

/// Where the clustering happens.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum AnchorSpace {
    /// Cluster the k ET coefficients of the futures (the method of the paper).
    Et,
    /// Cluster the normalised future coordinates, then project the centres (Table 4's
    /// "Euclidean anchor").
    Euclidean,
}

/// The anchors of an ET space's two groups.
#[derive(Debug, Clone, PartialEq)]
pub struct SpaceAnchors {
    /// Anchors of the moving group.
    pub moving: Anchors,
    /// Anchors of the static group.
    pub stationary: Anchors,
}

/// Anchor coefficients `C_anchor`, one column per anchor.
#[derive(Debug, Clone, PartialEq)]
pub struct Anchors {
    centers: Array2<f64>,
}

impl Anchors {
    /// Clusters coefficient vectors (columns of `coeffs`) with seeded k-means++.
    ///
    /// # Shapes
    /// `coeffs`: `(k, N)` → anchors `(k, S)`.
    pub fn fit(coeffs: ArrayView2<f64>, params: &CheckedAnchorParams) -> Result<Self> {
        Ok(Self { centers: kmeans(coeffs.t(), params)?.reversed_axes() })
    }

    /// Anchors of one descriptor group from its training trajectories (futures normalised with
    /// their observation's parameters), by the given [`AnchorSpace`].
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)`, `fut`: `(N, T_pred, 2)` → `(k, S)`.
    pub fn fit_group(
        descriptor: &EtDescriptor,
        obs: ArrayView3<f64>,
        fut: ArrayView3<f64>,
        space: AnchorSpace,
        params: &CheckedAnchorParams,
    ) -> Result<Self> {
        let centers = kmeans(clustered_points(descriptor, obs, fut, space)?.view(), params)?.reversed_axes();
        Ok(Self {
            centers: match space {
                AnchorSpace::Et => centers,
                AnchorSpace::Euclidean => descriptor.pred.project(centers.view())?,
            },
        })
    }

    /// Anchors of both groups of an ET space, each from its own pedestrians.
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)`, `fut`: `(N, T_pred, 2)`.
    pub fn fit_space(
        et: &EtSpace,
        obs: ArrayView3<f64>,
        fut: ArrayView3<f64>,
        space: AnchorSpace,
        params: &CheckedAnchorParams,
    ) -> Result<SpaceAnchors> {
        let group = |moving| {
            let (obs, fut) = group_trajectories(et, obs, fut, moving);
            Self::fit_group(et.group_of(moving), obs.view(), fut.view(), space, params)
        };
        Ok(SpaceAnchors { moving: group(true)?, stationary: group(false)? })
    }

    /// The anchors.
    ///
    /// # Shapes
    /// `(k, S)`.
    pub fn centers(&self) -> ArrayView2<'_, f64> {
        self.centers.view()
    }

    /// Builds anchors from stored centres (e.g. a checkpoint).
    ///
    /// # Shapes
    /// `centers`: `(k, S)`.
    pub fn from_centers(centers: Array2<f64>) -> Self {
        Self { centers }
    }
}

/// The trajectories of one group (moving or stationary) of an ET space.
///
/// # Shapes
/// `obs`: `(N, T_obs, 2)`, `fut`: `(N, T_pred, 2)` → `(N_group, T_obs, 2)`, `(N_group, T_pred, 2)`.
fn group_trajectories(
    et: &EtSpace,
    obs: ArrayView3<f64>,
    fut: ArrayView3<f64>,
    moving: bool,
) -> (ndarray::Array3<f64>, ndarray::Array3<f64>) {
    let mask = et.moving_mask(obs);
    let rows: Vec<usize> = (0..mask.len()).filter(|&i| mask[i] == moving).collect();
    (obs.select(Axis(0), &rows), fut.select(Axis(0), &rows))
}

/// The points one group's k-means clusters, one row per trajectory: the futures' ET coefficients
/// ([`AnchorSpace::Et`]) or their flattened normalised coordinates ([`AnchorSpace::Euclidean`]).
///
/// # Shapes
/// `obs`: `(N, T_obs, 2)`, `fut`: `(N, T_pred, 2)` → `(N, k)` or `(N, 2·T_pred)`.
pub fn clustered_points(
    descriptor: &EtDescriptor,
    obs: ArrayView3<f64>,
    fut: ArrayView3<f64>,
    space: AnchorSpace,
) -> Result<Array2<f64>> {
    let (_, norm) = descriptor.project_obs(obs)?;
    Ok(match space {
        AnchorSpace::Et => descriptor.project_future(fut, &norm)?.reversed_axes(),
        AnchorSpace::Euclidean => flatten(normalize(fut, &norm)?.view()).reversed_axes(),
    })
}

/// [`clustered_points`] of both groups of an ET space: `(moving, stationary)`.
///
/// # Shapes
/// `obs`: `(N, T_obs, 2)`, `fut`: `(N, T_pred, 2)`.
pub fn space_points(
    et: &EtSpace,
    obs: ArrayView3<f64>,
    fut: ArrayView3<f64>,
    space: AnchorSpace,
) -> Result<(Array2<f64>, Array2<f64>)> {
    let group = |moving| {
        let (obs, fut) = group_trajectories(et, obs, fut, moving);
        clustered_points(et.group_of(moving), obs.view(), fut.view(), space)
    };
    Ok((group(true)?, group(false)?))
}

/// k-means on the rows of `points`, returning the centres as rows.
///
/// # Shapes
/// `points`: `(N, D)` → `(S, D)`.
fn kmeans(points: ArrayView2<f64>, params: &CheckedAnchorParams) -> Result<Array2<f64>> {
    let p = &params.0;
    if points.nrows() < p.n_anchors {
        return Err(Error::TooFewPoints { anchors: p.n_anchors, points: points.nrows() });
    }
    if p.algorithm == KMeansAlgorithm::Sklearn {
        return Ok(lloyd::kmeans(points, p.n_anchors, p.n_runs, p.max_iterations, p.tolerance, p.seed));
    }
    // scikit-learn's tolerance is relative to the data's mean variance and compares the summed
    // *squared* shift; linfa compares the Euclidean norm of the shift against an absolute value.
    let mean_variance = points.var_axis(Axis(0), 0.0).mean().unwrap_or(0.0);
    let tolerance = (p.tolerance * mean_variance).sqrt().max(f64::MIN_POSITIVE);
    let model = KMeans::params_with_rng(p.n_anchors, Xoshiro256Plus::seed_from_u64(p.seed))
        .init_method(KMeansInit::KMeansPlusPlus)
        .n_runs(p.n_runs)
        .max_n_iterations(p.max_iterations)
        .tolerance(tolerance)
        .fit(&DatasetBase::from(points.to_owned()))?;
    Ok(model.centroids().clone())
}
