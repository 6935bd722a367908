//! Per-pedestrian normalisation (reference §2.2): origin at the last observed point, heading on +x,
//! optionally speed-scaled. Parameters come from the observation only and are returned as values.

use ndarray::{Array3, ArrayView3, Axis, Zip};

use crate::error::{Result, check_trajectories};

/// Which normalisations to apply. The origin is always moved to the last observed point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct NormMode {
    /// Rotate so that the last observed heading points along +x.
    pub rotate: bool,
    /// Scale so that the last observed per-step speed is 1.
    pub scale: bool,
}

impl NormMode {
    /// Origin + rotation + scale: the "moving" group of the ET descriptor.
    pub const MOVING: NormMode = NormMode { rotate: true, scale: true };
    /// Origin + rotation: the "static" group, and Table 1.
    pub const STATIC: NormMode = NormMode { rotate: true, scale: false };
}

/// One pedestrian's normalisation: origin `o`, heading `(cos θ, sin θ)` and scale `s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormParams {
    /// Last observed position.
    pub origin: [f64; 2],
    /// cos θ of the heading (1 without rotation).
    pub cos: f64,
    /// sin θ of the heading (0 without rotation).
    pub sin: f64,
    /// 2 / ‖p_T − p_{T−2}‖, or 1 without scaling (or for a pedestrian that did not move).
    pub scale: f64,
}

impl NormParams {
    /// Maps a point into the normalised frame: `((p − o) · R) · s`.
    pub fn normalize_point(&self, p: [f64; 2]) -> [f64; 2] {
        let (x, y) = (p[0] - self.origin[0], p[1] - self.origin[1]);
        [(x * self.cos + y * self.sin) * self.scale, (-x * self.sin + y * self.cos) * self.scale]
    }

    /// Exact inverse of [`normalize_point`](Self::normalize_point): `(p / s) · Rᵀ + o`.
    pub fn denormalize_point(&self, p: [f64; 2]) -> [f64; 2] {
        let (x, y) = (p[0] / self.scale, p[1] / self.scale);
        [x * self.cos - y * self.sin + self.origin[0], x * self.sin + y * self.cos + self.origin[1]]
    }
}

/// Normalisation parameters of every pedestrian, from its observation.
///
/// The heading is θ = atan2(d) with d = p_T − p_{T−2}; a pedestrian with d = 0 gets θ = 0 (no
/// rotation) and, if scaling is asked for, scale 1 instead of the reference's division by zero.
///
/// # Shapes
/// `obs`: `(N, T_obs, 2)` with `T_obs ≥ 3` → `N` parameters.
pub fn fit_params(obs: ArrayView3<f64>, mode: NormMode) -> Result<Vec<NormParams>> {
    check_trajectories("obs", obs.shape(), None)?;
    let t = obs.shape()[1];
    if t < 3 {
        return Err(crate::Error::Shape { what: "obs", expected: "(N, T ≥ 3, 2)".into(), got: obs.shape().to_vec() });
    }
    Ok(obs
        .outer_iter()
        .map(|ped| {
            let origin = [ped[[t - 1, 0]], ped[[t - 1, 1]]];
            let d = [origin[0] - ped[[t - 3, 0]], origin[1] - ped[[t - 3, 1]]];
            let theta = if mode.rotate { d[1].atan2(d[0]) } else { 0.0 };
            let norm = d[0].hypot(d[1]);
            let scale = if mode.scale && norm > 0.0 { 2.0 / norm } else { 1.0 };
            NormParams { origin, cos: theta.cos(), sin: theta.sin(), scale }
        })
        .collect())
}

fn map_points(
    what: &'static str,
    trajs: ArrayView3<f64>,
    params: &[NormParams],
    f: impl Fn(&NormParams, [f64; 2]) -> [f64; 2] + Sync,
) -> Result<Array3<f64>> {
    check_trajectories(what, trajs.shape(), None)?;
    if trajs.shape()[0] != params.len() {
        return Err(crate::Error::Shape {
            what,
            expected: format!("({}, T, 2) to match the parameters", params.len()),
            got: trajs.shape().to_vec(),
        });
    }
    let mut out = trajs.to_owned();
    Zip::from(out.axis_iter_mut(Axis(0))).and(params).for_each(|mut ped, p| {
        for mut point in ped.outer_iter_mut() {
            let [x, y] = f(p, [point[0], point[1]]);
            point[0] = x;
            point[1] = y;
        }
    });
    Ok(out)
}

/// Applies each pedestrian's parameters to its trajectory (observed or future).
///
/// # Shapes
/// `trajs`: `(N, T, 2)`, `params`: `N` → `(N, T, 2)`.
pub fn normalize(trajs: ArrayView3<f64>, params: &[NormParams]) -> Result<Array3<f64>> {
    map_points("trajectories", trajs, params, NormParams::normalize_point)
}

/// Inverse of [`normalize`].
///
/// # Shapes
/// `trajs`: `(N, T, 2)`, `params`: `N` → `(N, T, 2)`.
pub fn denormalize(trajs: ArrayView3<f64>, params: &[NormParams]) -> Result<Array3<f64>> {
    map_points("trajectories", trajs, params, NormParams::denormalize_point)
}

/// Speed proxy of every pedestrian, ‖(p_T − p_{T−2}) / 2‖, per step (reference §2.1).
///
/// # Shapes
/// `obs`: `(N, T_obs, 2)` → `N`.
pub fn speeds(obs: ArrayView3<f64>) -> Vec<f64> {
    let t = obs.shape()[1];
    obs.outer_iter()
        .map(|ped| {
            let dx = (ped[[t - 1, 0]] - ped[[t - 3, 0]]) / 2.0;
            let dy = (ped[[t - 1, 1]] - ped[[t - 3, 1]]) / 2.0;
            dx.hypot(dy)
        })
        .collect()
}

/// The moving/static split: `true` where the speed proxy exceeds `static_dist`.
///
/// # Shapes
/// `obs`: `(N, T_obs, 2)` → `N`.
pub fn moving_mask(obs: ArrayView3<f64>, static_dist: f64) -> Vec<bool> {
    speeds(obs).into_iter().map(|v| v > static_dist).collect()
}

/// The y-mirror used to double the descriptor's fitting set (reference §1.5): y → −y.
///
/// # Shapes
/// `(N, T, 2)` → `(N, T, 2)`.
pub fn mirror_y(trajs: ArrayView3<f64>) -> Array3<f64> {
    let mut out = trajs.to_owned();
    out.index_axis_mut(Axis(2), 1).mapv_inplace(|y| -y);
    out
}
