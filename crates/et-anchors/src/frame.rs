//! Anchors that never pass through an ET basis: the futures' coordinates clustered in a frame
//! taken from each pedestrian's own observation, and used in that frame. They are Euclidean
//! counterparts of the ET anchors for the study of what Table 4's "Euclidean anchor" row
//! measured, which neither the paper nor the reference code specifies (reference §2.6).

use et_descriptor::{NormMode, NormParams, fit_params, flatten, normalize, unflatten};
use ndarray::{Array3, Array4, ArrayView3, Axis, s};

use crate::{CheckedAnchorParams, Result, kmeans};

/// The frames a pedestrian's observation defines (reference §2.2): the origin always at the last
/// observed point, then optionally the heading on +x and the speed scaled to 1 per step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Frame {
    /// Translation only: world-axis displacements from the last observed point, in metres.
    Displacement,
    /// Normalised with the given rotation and scaling (the ET descriptor's moving group uses
    /// [`NormMode::MOVING`], its static group [`NormMode::STATIC`]).
    Normalised(NormMode),
}

impl Frame {
    /// Every pedestrian's parameters of this frame, from its observation.
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)` → `N` parameters.
    pub fn params(self, obs: ArrayView3<f64>) -> Result<Vec<NormParams>> {
        let mode = match self {
            Self::Displacement => NormMode { rotate: false, scale: false },
            Self::Normalised(mode) => mode,
        };
        Ok(fit_params(obs, mode)?)
    }
}

/// S anchors in a [`Frame`]: k-means centres of the futures' coordinates in each pedestrian's
/// frame, placed back into the world through each new pedestrian's own frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameAnchors {
    frame: Frame,
    centers: Array3<f64>,
}

impl FrameAnchors {
    /// Clusters the flattened futures (`2·T_pred` coordinates each) in `frame`.
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)`, `fut`: `(N, T_pred, 2)`; the centres are `(S, T_pred, 2)`.
    pub fn fit(obs: ArrayView3<f64>, fut: ArrayView3<f64>, frame: Frame, params: &CheckedAnchorParams) -> Result<Self> {
        let points = flatten(normalize(fut, &frame.params(obs)?)?.view()).reversed_axes();
        let centers = unflatten(kmeans(points.view(), params)?.t());
        Ok(Self { frame, centers })
    }

    /// The centres, in the frame.
    ///
    /// # Shapes
    /// `(S, T_pred, 2)`.
    pub fn centers(&self) -> ArrayView3<'_, f64> {
        self.centers.view()
    }

    /// Every anchor in every pedestrian's frame, in world coordinates.
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)` → `(S, N, T_pred, 2)`.
    pub fn futures(&self, obs: ArrayView3<f64>) -> Result<Array4<f64>> {
        let params = self.frame.params(obs)?;
        let (samples, t_pred, _) = self.centers.dim();
        let mut out = Array4::zeros((samples, params.len(), t_pred, 2));
        for (s, center) in self.centers.outer_iter().enumerate() {
            let copies = center.broadcast((params.len(), t_pred, 2)).expect("a centre broadcasts over pedestrians");
            out.slice_mut(s![s, .., .., ..]).assign(&et_descriptor::denormalize(copies, &params)?);
        }
        Ok(out)
    }

    /// The number of anchors (S).
    pub fn len(&self) -> usize {
        self.centers.len_of(Axis(0))
    }

    /// Whether there are no anchors (never, for fitted ones).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use ndarray::Array3;

    use super::*;
    use crate::AnchorParams;

    /// Pedestrians walking one of three path shapes (straight, left turn, right turn) defined in
    /// the normalised frame, each placed at its own origin, heading and speed: the first step of
    /// the future continues the observation's velocity, as it does for real walkers.
    fn walkers(n: usize) -> (Array3<f64>, Array3<f64>) {
        let (t_obs, t_pred) = (8, 12);
        let mut obs = Array3::zeros((n, t_obs, 2));
        let mut fut = Array3::zeros((n, t_pred, 2));
        for i in 0..n {
            let turn = [0.0, 0.08, -0.08][i % 3];
            let heading = i as f64 * 0.7;
            let speed = 0.3 + 0.1 * ((i * 7) % 5) as f64;
            let origin = [(i as f64 * 1.3).sin() * 10.0, (i as f64 * 0.9).cos() * 10.0];
            let at = |x: f64, y: f64| {
                let (x, y) = (x * speed, y * speed);
                [origin[0] + x * heading.cos() - y * heading.sin(), origin[1] + x * heading.sin() + y * heading.cos()]
            };
            for t in 0..t_obs {
                let p = at(t as f64 - (t_obs - 1) as f64, 0.0);
                obs[[i, t, 0]] = p[0];
                obs[[i, t, 1]] = p[1];
            }
            let (mut x, mut y, mut angle) = (0.0, 0.0, 0.0_f64);
            for t in 0..t_pred {
                x += angle.cos();
                y += angle.sin();
                angle += turn;
                let p = at(x, y);
                fut[[i, t, 0]] = p[0];
                fut[[i, t, 1]] = p[1];
            }
        }
        (obs, fut)
    }

    fn worst_error(pred: &Array4<f64>, fut: &Array3<f64>) -> f64 {
        let best = (0..fut.len_of(Axis(0))).map(|i| {
            (0..pred.len_of(Axis(0)))
                .map(|s| {
                    let d = &pred.slice(s![s, i, .., ..]) - &fut.slice(s![i, .., ..]);
                    d.iter().map(|v| v.abs()).fold(0.0, f64::max)
                })
                .fold(f64::INFINITY, f64::min)
        });
        best.fold(0.0, f64::max)
    }

    #[test]
    fn the_normalised_frame_recovers_each_path_shape_at_any_pose() {
        let (obs, fut) = walkers(60);
        let params = AnchorParams::new(3).algorithm(crate::KMeansAlgorithm::Sklearn).check().expect("valid");
        let anchors =
            FrameAnchors::fit(obs.view(), fut.view(), Frame::Normalised(NormMode::MOVING), &params).expect("fits");
        assert_eq!(anchors.centers().dim(), (3, 12, 2));
        let pred = anchors.futures(obs.view()).expect("places");
        assert_eq!(pred.dim(), (3, 60, 12, 2));
        assert!(worst_error(&pred, &fut) < 1e-9, "worst error {}", worst_error(&pred, &fut));
    }

    #[test]
    fn displacements_cannot_follow_a_heading_they_never_see() {
        let (obs, fut) = walkers(60);
        let params = AnchorParams::new(3).algorithm(crate::KMeansAlgorithm::Sklearn).check().expect("valid");
        let anchors = FrameAnchors::fit(obs.view(), fut.view(), Frame::Displacement, &params).expect("fits");
        let pred = anchors.futures(obs.view()).expect("places");
        // 60 headings spread round the circle, 3 anchors: some walker is at least a metre off.
        assert!(worst_error(&pred, &fut) > 1.0, "worst error {}", worst_error(&pred, &fut));
    }

    #[test]
    fn mismatched_observations_and_futures_are_an_error() {
        let (obs, fut) = walkers(6);
        let params = AnchorParams::new(2).check().expect("valid");
        let fut = fut.slice(s![..5, .., ..]).to_owned();
        assert!(FrameAnchors::fit(obs.view(), fut.view(), Frame::Displacement, &params).is_err());
    }
}
