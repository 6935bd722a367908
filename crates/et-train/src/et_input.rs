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
use tch::{Kind, Tensor, nn};

use crate::config::{GaussianOutput, OutputFrame, TrainConfig};
use crate::error::{Error, Result};
use crate::euclidean::{EuclideanModel, EuclideanScene, Forecast, NormalisedObservation};

/// Raw head outputs per step and pedestrian: `(μx, μy, log σx, log σy, atanh ρ)`, as the
/// original's.
const GAUSSIAN_PARAMS: i64 = 5;

/// Raw head outputs per coefficient and pedestrian: `(μ, log σ)`.
const COEFFICIENT_PARAMS: i64 = 2;

/// SGCN on the ET input with the original's Gaussian output, observing through a fitted ET state.
struct EtInputSgcn {
    net: EtSgcn,
    state: EtState,
    output_frame: OutputFrame,
    output: GaussianOutput,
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
    let output = config.gaussian_output.unwrap_or_default();
    let (rows, channels) = match output {
        GaussianOutput::Displacements => (config.pred_len as i64, GAUSSIAN_PARAMS),
        GaussianOutput::Coefficients => (config.k as i64, COEFFICIENT_PARAMS),
    };
    let net = EtSgcn::with_head(path, config.k as i64, rows, channels, &sizes);
    Ok(Box::new(EtInputSgcn { net, state, output_frame: config.output_frame.unwrap_or_default(), output }))
}

impl EuclideanModel for EtInputSgcn {
    fn name(&self) -> &'static str {
        "sgcn"
    }

    /// The method's input and each pedestrian's output frame, from its group's descriptor.
    fn normalised_observation(&self, obs: ndarray::ArrayView3<f64>) -> Result<Option<NormalisedObservation>> {
        let Observed { coeffs, mut params, moving } = self.state.observe(obs)?;
        self.output_frame.of_descriptor(&mut params);
        let last_obs = obs.index_axis(ndarray::Axis(1), obs.shape()[1] - 1).to_owned();
        let future_basis = (self.output == GaussianOutput::Coefficients).then(|| self.state.future_bases(&moving));
        Ok(Some(NormalisedObservation { input: backbone_input(&coeffs, &last_obs), params, future_basis }))
    }

    fn et_state(&self) -> Option<&EtState> {
        Some(&self.state)
    }

    /// The Gaussians of every future displacement in each pedestrian's frame, or of every future
    /// coefficient.
    ///
    /// # Shapes
    /// `scene.graph()`: `(k + 2, N)` → `(T_pred, N, 5)`, or `(k, N, 2)` for coefficients.
    fn forward(&self, scene: &EuclideanScene, train: bool) -> Result<Tensor> {
        let x = scene.graph().ok_or_else(|| {
            Error::Config(
                "the ET-input SGCN needs scenes converted for it (EuclideanScene::new with this model)".into(),
            )
        })?;
        self.net.forward_scene(x, train).map_err(|e| Error::Model(e.into()))
    }

    /// The displacements' bivariate NLL, or the coefficients' per-element Gaussian NLL.
    fn scene_nll(&self, scene: &EuclideanScene, train: bool) -> Result<Tensor> {
        let params = self.forward(scene, train)?;
        let no_futures = || Error::Model(et_model::Error::NoFutures);
        match self.output {
            GaussianOutput::Displacements => {
                Ok(et_loss::bivariate_nll(&params, scene.rel_fut().ok_or_else(no_futures)?))
            }
            GaussianOutput::Coefficients => {
                Ok(et_loss::diagonal_gaussian_nll(&params, scene.future_coeffs().ok_or_else(no_futures)?))
            }
        }
    }

    /// Displacements: the default sampler. Coefficients: `samples` draws of every coefficient
    /// from libtorch's generator, reconstructed in each pedestrian's frame and mapped back.
    ///
    /// # Shapes
    /// `scene.obs()`: `(N, T_obs, 2)` → `futures` `(S, N, T_pred, 2)`.
    fn forecast(&self, scene: &EuclideanScene, samples: i64) -> Result<Forecast> {
        if self.output == GaussianOutput::Displacements {
            return crate::euclidean::forecast_gaussian_displacements(self, scene, samples);
        }
        let params = self.forward(scene, false)?; // (k, N, 2)
        let basis = scene.future_basis().ok_or_else(|| {
            Error::Config("the coefficient head needs scenes converted for it (EuclideanScene::new)".into())
        })?; // (N, 2T, k)
        let (mu, sigma) = (params.select(2, 0), params.select(2, 1).exp());
        let [k, n] = mu.size()[..] else { unreachable!("(k, N) means") };
        let noise = Tensor::randn([samples, k, n], (Kind::Float, mu.device()));
        let coeffs = (noise * &sigma + &mu).permute([2, 1, 0]); // (N, k, S)
        let t = basis.size()[1] / 2;
        let normalised = basis.bmm(&coeffs).view([n, t, 2, samples]).permute([3, 0, 1, 2]);
        Ok(Forecast { futures: scene.frames_to_world(&normalised), protocol: None })
    }
}
