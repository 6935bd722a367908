//! The descriptor state of an official EigenTrajectory model, read from its `state_dict`.
//!
//! The official trainer stores both groups' truncated bases and anchors as parameters of the
//! model (reference §2.7): `ET_{m,s}_descriptor.U_{obs,pred}_trunc` `(2·T, k)` and
//! `ET_{m,s}_anchor.C_anchor` `(k, S)`, `m` the moving group, `s` the static one. Reading them
//! instead of refitting gives exactly the official basis signs and k-means optimum, which a refit
//! does not reproduce (the SVD's signs vary with the thread count; k-means with its RNG).

use std::collections::HashMap;
use std::path::Path;

use et_anchors::{Anchors, SpaceAnchors};
use et_descriptor::{EtDescriptor, EtSpace, NormMode, TruncatedBasis};
use ndarray::Array2;
use tch::{Kind, Tensor};

use crate::{Error, EtState, Result};

/// The official names of the six descriptor-state tensors, group prefix `m` (moving) or `s`.
pub const OFFICIAL_STATE_NAMES: [&str; 6] = [
    "ET_m_descriptor.U_obs_trunc",
    "ET_m_descriptor.U_pred_trunc",
    "ET_m_anchor.C_anchor",
    "ET_s_descriptor.U_obs_trunc",
    "ET_s_descriptor.U_pred_trunc",
    "ET_s_anchor.C_anchor",
];

impl EtState {
    /// The state held by an official model's tensors, looked up by official name; `origin`
    /// names where they come from in errors. `static_dist` is the dataset's (the official model
    /// does not store it). Other tensors of the `state_dict` are ignored.
    ///
    /// # Shapes
    /// `U_*_trunc`: `(2·T, k)`; `C_anchor`: `(k, S)`.
    pub fn from_official<'t>(
        tensor: impl Fn(&str) -> Option<&'t Tensor>,
        static_dist: f64,
        origin: &str,
    ) -> Result<Self> {
        let bad = |name: &str, message: String| Error::OfficialState(format!("{origin}: {name}: {message}"));
        let matrix = |name: &str| -> Result<Array2<f64>> {
            let t = tensor(name).ok_or_else(|| bad(name, "missing".into()))?;
            let [rows, cols] = t.size()[..] else {
                return Err(bad(name, format!("shape {:?}, expected a matrix", t.size())));
            };
            let values = Vec::<f64>::try_from(t.to_kind(Kind::Double).contiguous().view([-1]))
                .map_err(|e| bad(name, e.to_string()))?;
            if values.iter().any(|v| !v.is_finite()) {
                return Err(bad(name, "holds non-finite values".into()));
            }
            Ok(Array2::from_shape_vec((rows as usize, cols as usize), values).expect("the size is the shape's"))
        };
        let group = |prefix: &str, mode| -> Result<(EtDescriptor, Anchors)> {
            let descriptor = EtDescriptor {
                obs: TruncatedBasis::from_vectors(matrix(&format!("ET_{prefix}_descriptor.U_obs_trunc"))?),
                pred: TruncatedBasis::from_vectors(matrix(&format!("ET_{prefix}_descriptor.U_pred_trunc"))?),
                mode,
            };
            let name = format!("ET_{prefix}_anchor.C_anchor");
            let anchors = matrix(&name)?;
            if anchors.nrows() != descriptor.pred.k() || descriptor.obs.k() != descriptor.pred.k() {
                return Err(bad(
                    &name,
                    format!(
                        "{} coefficients per anchor, but the bases have {} (obs) and {} (pred) columns",
                        anchors.nrows(),
                        descriptor.obs.k(),
                        descriptor.pred.k()
                    ),
                ));
            }
            Ok((descriptor, Anchors::from_centers(anchors)))
        };
        let (moving, moving_anchors) = group("m", NormMode::MOVING)?;
        let (stationary, static_anchors) = group("s", NormMode::STATIC)?;
        if moving_anchors.centers().dim() != static_anchors.centers().dim() {
            return Err(bad(
                "ET_s_anchor.C_anchor",
                format!(
                    "shape {:?}, but the moving group's anchors are {:?}",
                    static_anchors.centers().dim(),
                    moving_anchors.centers().dim()
                ),
            ));
        }
        Ok(Self {
            space: EtSpace { moving, stationary, static_dist },
            anchors: SpaceAnchors { moving: moving_anchors, stationary: static_anchors },
        })
    }

    /// The six tensors an official model holds for this state, by official name, in float32 as
    /// the official code stores them: the inverse of [`from_official`](Self::from_official) up to
    /// that rounding.
    pub fn official_tensors(&self) -> Vec<(String, Tensor)> {
        let groups =
            [("m", &self.space.moving, &self.anchors.moving), ("s", &self.space.stationary, &self.anchors.stationary)];
        groups
            .into_iter()
            .flat_map(|(prefix, descriptor, anchors)| {
                [
                    (
                        format!("ET_{prefix}_descriptor.U_obs_trunc"),
                        crate::tensor2(&descriptor.obs.vectors().to_owned()),
                    ),
                    (
                        format!("ET_{prefix}_descriptor.U_pred_trunc"),
                        crate::tensor2(&descriptor.pred.vectors().to_owned()),
                    ),
                    (format!("ET_{prefix}_anchor.C_anchor"), crate::tensor2(&anchors.centers().to_owned())),
                ]
            })
            .collect()
    }

    /// Writes [`official_tensors`](Self::official_tensors) as safetensors, readable by
    /// [`read_official`](Self::read_official) and by the official code's `load_state_dict(strict=False)`.
    pub fn write_official(&self, path: &Path) -> Result<()> {
        Tensor::write_safetensors(&self.official_tensors(), path).map_err(|e| {
            Error::OfficialState(format!(
                "{}: {}",
                path.display(),
                e.to_string().lines().next().unwrap_or("unwritable")
            ))
        })
    }

    /// [`from_official`](Self::from_official) on an official `state_dict` saved as safetensors
    /// (such as a parity fixture's `weights.safetensors`).
    pub fn read_official(path: &Path, static_dist: f64) -> Result<Self> {
        let origin = path.display().to_string();
        let tensors: HashMap<String, Tensor> = Tensor::read_safetensors(path)
            .map_err(|e| {
                Error::OfficialState(format!("{origin}: {}", e.to_string().lines().next().unwrap_or("unreadable")))
            })?
            .into_iter()
            .collect();
        Self::from_official(|name| tensors.get(name), static_dist, &origin)
    }
}

#[cfg(test)]
mod tests {
    use ndarray::Array2;

    use super::*;

    fn state() -> EtState {
        let values = |rows: usize, cols: usize, offset: f64| {
            Array2::from_shape_fn((rows, cols), |(i, j)| ((i * cols + j) as f64 * 0.37 + offset).sin())
        };
        let group = |offset, mode| EtDescriptor {
            obs: TruncatedBasis::from_vectors(values(16, 6, offset)),
            pred: TruncatedBasis::from_vectors(values(24, 6, offset + 1.0)),
            mode,
        };
        EtState {
            space: EtSpace {
                moving: group(0.0, NormMode::MOVING),
                stationary: group(2.0, NormMode::STATIC),
                static_dist: 0.3,
            },
            anchors: SpaceAnchors {
                moving: Anchors::from_centers(values(6, 20, 4.0)),
                stationary: Anchors::from_centers(values(6, 20, 5.0)),
            },
        }
    }

    #[test]
    fn a_written_state_reads_back_to_float32_rounding() {
        let path = std::env::temp_dir().join(format!("et-model-official-{}.safetensors", std::process::id()));
        let original = state();
        original.write_official(&path).expect("writes");
        let read = EtState::read_official(&path, 0.3).expect("reads");
        std::fs::remove_file(&path).expect("removes");
        let pairs = [
            (original.space.moving.obs.vectors(), read.space.moving.obs.vectors()),
            (original.space.moving.pred.vectors(), read.space.moving.pred.vectors()),
            (original.space.stationary.obs.vectors(), read.space.stationary.obs.vectors()),
            (original.space.stationary.pred.vectors(), read.space.stationary.pred.vectors()),
            (original.anchors.moving.centers(), read.anchors.moving.centers()),
            (original.anchors.stationary.centers(), read.anchors.stationary.centers()),
        ];
        for (a, b) in pairs {
            assert_eq!(a.dim(), b.dim());
            let worst = a.iter().zip(b.iter()).fold(0.0_f64, |m, (x, y)| m.max((x - y).abs()));
            assert!(worst < 1e-7, "differs by {worst}");
        }
        assert_eq!((read.space.moving.mode, read.space.stationary.mode), (NormMode::MOVING, NormMode::STATIC));
    }

    #[test]
    fn mismatched_anchors_are_an_error_naming_the_tensor() {
        let mut tensors: HashMap<String, Tensor> = state().official_tensors().into_iter().collect();
        tensors.insert("ET_s_anchor.C_anchor".into(), Tensor::zeros([5, 20], (Kind::Float, tch::Device::Cpu)));
        let error = EtState::from_official(|name| tensors.get(name), 0.3, "here").expect_err("5 rows").to_string();
        assert!(
            error.contains("here") && error.contains("ET_s_anchor.C_anchor") && error.contains("5 coefficients"),
            "{error}"
        );
        tensors.remove("ET_m_descriptor.U_obs_trunc");
        let error = EtState::from_official(|name| tensors.get(name), 0.3, "here").expect_err("missing").to_string();
        assert!(error.contains("ET_m_descriptor.U_obs_trunc: missing"), "{error}");
    }
}
