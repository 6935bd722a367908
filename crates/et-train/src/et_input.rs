//! Table 4's "+ Observed trajectory" (docs/ablations.md): "we only replace the input of the
//! baseline models with the ET space and keep the output space". The network is ET-SGCN's trunk
//! on the method's input `X = [C_obs ; o]` (reference §3.1, §3.3); its head is the original
//! SGCN's, a bivariate Gaussian over every future displacement, trained with its NLL and its
//! recipe (euclidean-baselines.md §2) and sampled best-of-S at test.
//!
//! The ET input carries no heading and no speed (the descriptor normalises them away), so the
//! Gaussians are over the displacements in each pedestrian's normalised frame — the descriptor's
//! own: origin at the last observed point, heading on +x, the moving group scaled by 1 / speed
//! (reference §2.2). The sampled paths go back to world coordinates through the same
//! normalisation ([`EuclideanModel::forecast`]'s default on a scene with frames).

use et_model::{EtState, Observed, backbone_input};
use et_sgcn::EtSgcn;
use tch::{Tensor, nn};

use crate::config::{OutputFrame, TrainConfig};
use crate::error::{Error, Result};
use crate::euclidean::{EuclideanModel, EuclideanScene, NormalisedObservation};

/// Raw head outputs per step and pedestrian: `(μx, μy, log σx, log σy, atanh ρ)`, as the
/// original's.
const GAUSSIAN_PARAMS: i64 = 5;

/// SGCN on the ET input with the original's Gaussian output, observing through a fitted ET state.
struct EtInputSgcn {
    net: EtSgcn,
    state: EtState,
    output_frame: OutputFrame,
}

/// The model of a validated `"input": "et"` config on `state` (fitted on train + val, as every ET
/// cell's), its parameters under `path` by the official module names.
///
/// # Errors
/// [`Error::Config`] for other sizes than SGCN's, or a state of another rank than the config's k.
pub(crate) fn build(path: &nn::Path, config: &TrainConfig, state: EtState) -> Result<Box<dyn EuclideanModel>> {
    let sizes = match config.backbone_config() {
        et_registry::BackboneConfig::Sgcn(sizes) => sizes,
        other => return Err(Error::Config(format!("sgcn needs sgcn sizes, not {}", other.name()))),
    };
    if state.k() != config.k {
        return Err(Error::Config(format!("the ET state has rank {}, the config k = {}", state.k(), config.k)));
    }
    let net = EtSgcn::with_head(path, config.k as i64, config.pred_len as i64, GAUSSIAN_PARAMS, &sizes);
    Ok(Box::new(EtInputSgcn { net, state, output_frame: config.output_frame.unwrap_or_default() }))
}

impl EuclideanModel for EtInputSgcn {
    fn name(&self) -> &'static str {
        "sgcn"
    }

    /// The method's input and each pedestrian's output frame, from its group's descriptor.
    fn normalised_observation(&self, obs: ndarray::ArrayView3<f64>) -> Result<Option<NormalisedObservation>> {
        let Observed { coeffs, mut params, .. } = self.state.observe(obs)?;
        self.output_frame.of_descriptor(&mut params);
        let last_obs = obs.index_axis(ndarray::Axis(1), obs.shape()[1] - 1).to_owned();
        Ok(Some(NormalisedObservation { input: backbone_input(&coeffs, &last_obs), params }))
    }

    fn et_state(&self) -> Option<&EtState> {
        Some(&self.state)
    }

    /// The Gaussians of every future displacement in each pedestrian's frame.
    ///
    /// # Shapes
    /// `scene.graph()`: `(k + 2, N)` → `(T_pred, N, 5)`.
    fn forward(&self, scene: &EuclideanScene, train: bool) -> Result<Tensor> {
        let x = scene.graph().ok_or_else(|| {
            Error::Config(
                "the ET-input SGCN needs scenes converted for it (EuclideanScene::new with this model)".into(),
            )
        })?;
        self.net.forward_scene(x, train).map_err(|e| Error::Model(e.into()))
    }
}
