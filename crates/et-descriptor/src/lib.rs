//! The EigenTrajectory (ET) descriptor: per-pedestrian normalisation, the truncated SVD basis of
//! flattened trajectories, projection into and reconstruction from ET coefficients, the two-group
//! ET space of the reference implementation, and the curve descriptors it is compared with in
//! Table 1 of the paper.
//!
//! ```
//! use et_descriptor::{EtDescriptor, NormMode};
//! use ndarray::Array3;
//!
//! // 50 pedestrians walking straight along +x at different speeds, 8 + 12 steps.
//! let traj = Array3::from_shape_fn((50, 20, 2), |(n, t, d)| if d == 0 { (1.0 + n as f64 / 50.0) * t as f64 } else { 0.1 * n as f64 });
//! let (obs, fut) = (traj.slice(ndarray::s![.., ..8, ..]), traj.slice(ndarray::s![.., 8.., ..]));
//! let et = EtDescriptor::fit(obs, fut, 6, NormMode::MOVING)?;
//! let (c_obs, params) = et.project_obs(obs)?;
//! let c_fut = et.project_future(fut, &params)?;
//! let back = et.reconstruct_future(c_fut.view(), &params)?;
//! assert!((&back - &fut).iter().all(|e| e.abs() < 1e-9));
//! assert_eq!(c_obs.dim(), (6, 50));
//! # Ok::<(), et_descriptor::Error>(())
//! ```

/// The `ndarray` this crate's API uses (0.16): depend on it through this re-export, so that your
/// arrays are the same type as ours (`cargo add ndarray` may pick an incompatible major version).
pub use ndarray;

// Links OpenBLAS, the LAPACK behind ndarray-linalg.
extern crate openblas_src;

mod basis;
mod curve;
mod error;
mod et;
mod normalize;

pub use basis::{TruncatedBasis, flatten, unflatten};
pub use curve::{Curve, OfficialFit, fit_official};
pub use error::{Error, Result};
pub use et::{EtDescriptor, EtSpace, with_y_mirror};
pub use normalize::{NormMode, NormParams, denormalize, fit_params, mirror_y, moving_mask, normalize, speeds};

/// Mean Euclidean distance between corresponding points, over pedestrians and steps.
///
/// # Shapes
/// `a`, `b`: `(N, T, 2)` → scalar.
pub fn mean_point_error(a: ndarray::ArrayView3<f64>, b: ndarray::ArrayView3<f64>) -> Result<f64> {
    if a.shape() != b.shape() {
        return Err(Error::Shape {
            what: "reconstruction",
            expected: format!("{:?}", b.shape()),
            got: a.shape().to_vec(),
        });
    }
    let (n, t, _) = a.dim();
    let total: f64 = ndarray::Zip::from(a.lanes(ndarray::Axis(2)))
        .and(b.lanes(ndarray::Axis(2)))
        .fold(0.0, |acc, p, q| acc + (p[0] - q[0]).hypot(p[1] - q[1]));
    Ok(total / (n * t).max(1) as f64)
}
