//! The EigenTrajectory descriptor: normalisation + truncated SVD bases for the observed and the
//! future part, for one group of pedestrians, and the two-group ET space (reference §2).

use ndarray::{Array2, Array3, ArrayView2, ArrayView3, Axis, concatenate};

use crate::basis::{TruncatedBasis, flatten, unflatten};
use crate::error::{Error, Result, check_trajectories};
use crate::normalize::{NormMode, NormParams, denormalize, fit_params, mirror_y, moving_mask, normalize};

/// One group's descriptor: `U_obs,k` `(2T_obs, k)`, `U_pred,k` `(2T_pred, k)` and its normalisation.
#[derive(Debug, Clone, PartialEq)]
pub struct EtDescriptor {
    /// Basis of the normalised observations.
    pub obs: TruncatedBasis,
    /// Basis of the normalised futures.
    pub pred: TruncatedBasis,
    /// The group's normalisation.
    pub mode: NormMode,
}

impl EtDescriptor {
    /// Fits both bases on normalised trajectories of one group.
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)`, `fut`: `(N, T_pred, 2)`.
    pub fn fit(obs: ArrayView3<f64>, fut: ArrayView3<f64>, k: usize, mode: NormMode) -> Result<Self> {
        check_trajectories("fut", fut.shape(), None)?;
        if obs.shape()[0] != fut.shape()[0] {
            return Err(Error::Shape {
                what: "fut",
                expected: format!("({}, T_pred, 2) to match obs", obs.shape()[0]),
                got: fut.shape().to_vec(),
            });
        }
        let params = fit_params(obs, mode)?;
        let obs_basis = TruncatedBasis::fit(flatten(normalize(obs, &params)?.view()).view(), k)?;
        let pred_basis = TruncatedBasis::fit(flatten(normalize(fut, &params)?.view()).view(), k)?;
        Ok(Self { obs: obs_basis, pred: pred_basis, mode })
    }

    /// Rank k.
    pub fn k(&self) -> usize {
        self.obs.k()
    }

    /// Normalisation parameters and ET coefficients of observations.
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)` → `(k, N)`.
    pub fn project_obs(&self, obs: ArrayView3<f64>) -> Result<(Array2<f64>, Vec<NormParams>)> {
        let params = fit_params(obs, self.mode)?;
        let coeffs = self.obs.project(flatten(normalize(obs, &params)?.view()).view())?;
        Ok((coeffs, params))
    }

    /// ET coefficients of futures, normalised with the observation's parameters.
    ///
    /// # Shapes
    /// `fut`: `(N, T_pred, 2)` → `(k, N)`.
    pub fn project_future(&self, fut: ArrayView3<f64>, params: &[NormParams]) -> Result<Array2<f64>> {
        self.pred.project(flatten(normalize(fut, params)?.view()).view())
    }

    /// Futures in world coordinates from ET coefficients.
    ///
    /// # Shapes
    /// `coeffs`: `(k, N)` → `(N, T_pred, 2)`.
    pub fn reconstruct_future(&self, coeffs: ArrayView2<f64>, params: &[NormParams]) -> Result<Array3<f64>> {
        denormalize(unflatten(self.pred.reconstruct(coeffs)?.view()).view(), params)
    }

    /// Observations in world coordinates from ET coefficients.
    ///
    /// # Shapes
    /// `coeffs`: `(k, N)` → `(N, T_obs, 2)`.
    pub fn reconstruct_obs(&self, coeffs: ArrayView2<f64>, params: &[NormParams]) -> Result<Array3<f64>> {
        denormalize(unflatten(self.obs.reconstruct(coeffs)?.view()).view(), params)
    }
}

/// Training trajectories doubled by the y-mirror, the descriptor's fitting set (reference §1.5).
///
/// # Shapes
/// `(N, T_obs, 2)`, `(N, T_pred, 2)` → `(2N, T_obs, 2)`, `(2N, T_pred, 2)`.
pub fn with_y_mirror(obs: ArrayView3<f64>, fut: ArrayView3<f64>) -> (Array3<f64>, Array3<f64>) {
    fn cat(a: ArrayView3<f64>) -> Array3<f64> {
        let mirrored = mirror_y(a);
        concatenate(Axis(0), &[a.view(), mirrored.view()]).expect("same shapes")
    }
    (cat(obs), cat(fut))
}

/// The ET space of the reference: a "moving" descriptor (origin, rotation, scale) for pedestrians
/// faster than `static_dist` and a "static" one (origin, rotation) for the others.
#[derive(Debug, Clone, PartialEq)]
pub struct EtSpace {
    /// Descriptor of pedestrians with speed proxy > `static_dist`.
    pub moving: EtDescriptor,
    /// Descriptor of the others.
    pub stationary: EtDescriptor,
    /// Speed threshold per step.
    pub static_dist: f64,
}

impl EtSpace {
    /// Fits both groups on `obs`/`fut` (typically train + val, see [`with_y_mirror`]).
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)`, `fut`: `(N, T_pred, 2)`.
    pub fn fit(obs: ArrayView3<f64>, fut: ArrayView3<f64>, k: usize, static_dist: f64) -> Result<Self> {
        let mask = moving_mask(obs, static_dist);
        let group = |moving: bool, mode: NormMode| {
            let rows: Vec<usize> = (0..mask.len()).filter(|&i| mask[i] == moving).collect();
            if rows.is_empty() {
                return Err(Error::Empty(0));
            }
            EtDescriptor::fit(obs.select(Axis(0), &rows).view(), fut.select(Axis(0), &rows).view(), k, mode)
        };
        Ok(Self { moving: group(true, NormMode::MOVING)?, stationary: group(false, NormMode::STATIC)?, static_dist })
    }

    /// The descriptor of each pedestrian's group.
    pub fn group_of(&self, moving: bool) -> &EtDescriptor {
        if moving { &self.moving } else { &self.stationary }
    }

    /// Moving mask of observations under this space's threshold.
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)` → `N`.
    pub fn moving_mask(&self, obs: ArrayView3<f64>) -> Vec<bool> {
        moving_mask(obs, self.static_dist)
    }
}
