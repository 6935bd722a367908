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
