//! The original PECNet (Mangalam et al., ECCV 2020) in coordinate space, as NPSN's fixed ETH/UCY
//! port trains it (euclidean-baselines.md §3, the "†" of the paper's Table 2).
//!
//! The blocks are the ET bridge's ([`EtPecnet`](crate::EtPecnet)) under the same official module
//! paths, so an official `state_dict` maps 1:1; what differs is the sizes and the paths that run:
//! - `encoder_past` reads the flattened normalised past `[x₁, y₁, …, x₈, y₈]` (16 values);
//! - the CVAE runs: `encoder_latent` on `[E_p; E_d(dest)]` gives μ and log σ², `decoder` on
//!   `[E_p; z]` gives the destination d̂ (§3.1);
//! - the predictor emits the 11 intermediate points (22 values) through d̂;
//! - `initial_pos` is the absolute last observed point / 1000, not the ET origin.
//!
//! Normalisation (§3.2): per pedestrian the first observed point is subtracted from all 20 and
//! the result is multiplied by `data_scale` (170 on ETH/UCY); losses and the protocol's errors
//! are in those scaled units until the protocol divides by `data_scale`.
//!
//! The random draws are inputs here (ε of the training forward, z of the samples), so that the
//! caller decides where they come from and every function is deterministic.

use et_backbone::layers::Mlp;
use tch::nn::{self, Module};
use tch::{Kind, Reduction, Tensor};

use crate::error::{Error, Result};
use crate::{DEST_DIM, PecnetConfig, SocialPooling};

/// The model's name in its errors.
const NAME: &str = "pecnet (Euclidean)";

/// σ of the latent prior at test time, `optimal.yaml`'s "truncation trick": z ~ N(0, σ² I).
pub const SIGMA: f64 = 1.3;

/// `data_scale` on ETH/UCY (metres), as NPSN's `optimal_ethucy.yaml` fixes it.
pub const DATA_SCALE_ETH_UCY: f64 = 170.0;

/// `data_scale` on SDD (pixels), `optimal.yaml`'s.
pub const DATA_SCALE_SDD: f64 = 1.86;

/// `initial_pos` is the absolute last observed point divided by this.
const INITIAL_POS_DIVISOR: f64 = 1000.0;

/// Weight of the KL term in the loss (`kld_reg`).
const KLD_REG: f64 = 1.0;

/// Weight of the trajectory term in the loss (`adl_reg`).
const ADL_REG: f64 = 1.0;

/// A batch of whole scenes, normalised as the original's training and test scripts do (§3.2).
#[derive(Debug)]
pub struct PecnetInput {
    /// The flattened normalised past `[x₁, y₁, …]`, ×`data_scale`.
    ///
    /// # Shapes
    /// `(N, 2·T_obs)`
    pub past: Tensor,
    /// The absolute last observed point / 1000 (neither shifted nor scaled).
    ///
    /// # Shapes
    /// `(N, 2)`
    pub initial_pos: Tensor,
    /// The first observed point, absolute: what normalisation subtracted.
    ///
    /// # Shapes
    /// `(N, 2)`
    pub origin: Tensor,
    /// The block-diagonal same-scene mask, as float.
    ///
    /// # Shapes
    /// `(N, N)`
    pub mask: Tensor,
    /// The normalised ground-truth endpoint (`dest`), when the future is known.
    ///
    /// # Shapes
    /// `(N, 2)`
    pub dest: Option<Tensor>,
    /// The normalised ground-truth intermediate points (frames 9–19, interleaved), when known.
    ///
    /// # Shapes
    /// `(N, 2·(T_pred − 1))`
    pub future: Option<Tensor>,
}

impl PecnetInput {
    /// Pedestrians in the batch.
    pub fn num_peds(&self) -> i64 {
        self.past.size()[0]
    }

    /// The normalised ground truth of all `T_pred` points, or the error naming `what` needs it.
    ///
    /// # Shapes
    /// `(N, T_pred, 2)`
    fn ground_truth(&self, what: &'static str) -> Result<(&Tensor, Tensor)> {
        match (&self.dest, &self.future) {
            (Some(dest), Some(future)) => {
                let n = self.num_peds();
                Ok((dest, Tensor::cat(&[future.view([n, -1, 2]), dest.unsqueeze(1)], 1)))
            }
            _ => Err(Error::NoFuture(what)),
        }
    }
}

/// What the training forward returns.
#[derive(Debug)]
pub struct PecnetTrainOutput {
    /// The generated destination d̂.
    ///
    /// # Shapes
    /// `(N, 2)`
    pub dest: Tensor,
    /// μ of the latent posterior.
    ///
    /// # Shapes
    /// `(N, zdim)`
    pub mu: Tensor,
    /// log σ² of the latent posterior.
    ///
    /// # Shapes
    /// `(N, zdim)`
    pub logvar: Tensor,
    /// The predicted intermediate points (through d̂), interleaved.
    ///
    /// # Shapes
    /// `(N, 2·(T_pred − 1))`
    pub future: Tensor,
}

/// The training loss (§3.3) and its terms, scalars in scaled units.
#[derive(Debug)]
pub struct PecnetLoss {
    /// `rcl + kld_reg·kld + adl_reg·adl` (both weights 1).
    pub total: Tensor,
    /// MSE of d̂ against the endpoint, the mean over N × 2.
    pub rcl: Tensor,
    /// `−½ Σ (1 + log σ² − μ² − σ²)`, **summed** over the batch and the latent dimensions.
    pub kld: Tensor,
    /// MSE of the intermediate points, the mean over N × 2·(T_pred − 1).
    pub adl: Tensor,
}

/// The errors of the original test protocol (§3.4), per pedestrian, in the data's unit
/// (divided by `data_scale`).
#[derive(Debug)]
pub struct ProtocolErrors {
    /// ADE of the single trajectory through the destination closest to the true endpoint.
    ///
    /// # Shapes
    /// `(N,)`
    pub ade: Tensor,
    /// The smallest distance of the sampled destinations to the true endpoint.
    ///
    /// # Shapes
    /// `(N,)`
    pub fde: Tensor,
}

/// The original PECNet (`optimal.yaml` sizes with [`PecnetConfig::default`]): 2,099,692
/// parameters for 8 → 12 steps. Parameter paths are the official ones (`encoder_past.layers.0.weight`, …).
#[derive(Debug)]
pub struct EuclideanPecnet {
    encoder_past: Mlp,
    encoder_dest: Mlp,
    encoder_latent: Mlp,
    decoder: Mlp,
    pooling: SocialPooling,
    predictor: Mlp,
    zdim: i64,
    obs_len: i64,
    pred_len: i64,
    data_scale: f64,
}

impl EuclideanPecnet {
    /// `obs_len` observed and `pred_len` predicted steps (8 and 12), normalised by `data_scale`
    /// ([`DATA_SCALE_ETH_UCY`], [`DATA_SCALE_SDD`]); PyTorch's default initialisation, the
    /// modules drawn in the original's order.
    ///
    /// # Errors
    /// [`Error::Config`] for `obs_len < 1`, `pred_len < 2`, a non-positive or non-finite
    /// `data_scale`, or sizes [`PecnetConfig::validate`] rejects.
    pub fn new(path: &nn::Path, obs_len: i64, pred_len: i64, config: &PecnetConfig, data_scale: f64) -> Result<Self> {
        if obs_len < 1 || pred_len < 2 {
            return Err(Error::Config(format!("windows {obs_len} → {pred_len}: need obs_len ≥ 1 and pred_len ≥ 2")));
        }
        if !(data_scale.is_finite() && data_scale > 0.0) {
            return Err(Error::Config(format!("data_scale = {data_scale}: must be positive and finite")));
        }
        config.validate().map_err(Error::Config)?;
        let c = config;
        let features = 2 * c.fdim + DEST_DIM;
        Ok(Self {
            encoder_past: Mlp::new(path / "encoder_past", 2 * obs_len, &c.enc_past_size, c.fdim),
            encoder_dest: Mlp::new(path / "encoder_dest", DEST_DIM, &c.enc_dest_size, c.fdim),
            encoder_latent: Mlp::new(path / "encoder_latent", 2 * c.fdim, &c.enc_latent_size, 2 * c.zdim),
            decoder: Mlp::new(path / "decoder", c.fdim + c.zdim, &c.dec_size, DEST_DIM),
            pooling: SocialPooling::new(path, c),
            predictor: Mlp::new(path / "predictor", features, &c.predictor_hidden_size, DEST_DIM * (pred_len - 1)),
            zdim: c.zdim,
            obs_len,
            pred_len,
            data_scale,
        })
    }

    /// Width of the latent code z.
    pub fn zdim(&self) -> i64 {
        self.zdim
    }

    /// Observed steps (T_obs).
    pub fn obs_len(&self) -> i64 {
        self.obs_len
    }

    /// Predicted steps (T_pred).
    pub fn pred_len(&self) -> i64 {
        self.pred_len
    }

    /// The normalisation factor.
    pub fn data_scale(&self) -> f64 {
        self.data_scale
    }

    /// Normalises a batch of whole scenes (absolute positions) as §3.2 says.
    ///
    /// # Errors
    /// [`Error::Shape`] unless `obs` is float32 `(N, T_obs, 2)` with N ≥ 1, `fut` float32
    /// `(N, T_pred, 2)` and `scene_sizes` non-negative sizes summing to N.
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)`, `fut`: `(N, T_pred, 2)` → [`PecnetInput`].
    pub fn input(&self, obs: &Tensor, fut: Option<&Tensor>, scene_sizes: &[i64]) -> Result<PecnetInput> {
        let n = obs.size().first().copied().unwrap_or(0);
        check_positions("obs", obs, n, self.obs_len)?;
        if let Some(fut) = fut {
            check_positions("fut", fut, n, self.pred_len)?;
        }
        if scene_sizes.iter().any(|&s| s < 0) || scene_sizes.iter().sum::<i64>() != n {
            return Err(shape_error(
                "scene_sizes",
                scene_sizes.to_vec(),
                format!("non-negative sizes summing to N = {n}"),
            ));
        }
        let origin = obs.select(1, 0);
        let normalise = |t: &Tensor| (t - origin.unsqueeze(1)) * self.data_scale;
        let (dest, future) = fut
            .map(|fut| {
                let y = normalise(fut);
                (y.select(1, self.pred_len - 1), y.narrow(1, 0, self.pred_len - 1).reshape([n, -1]))
            })
            .unzip();
        Ok(PecnetInput {
            past: normalise(obs).reshape([n, -1]),
            initial_pos: obs.select(1, self.obs_len - 1) / INITIAL_POS_DIVISOR,
            mask: et_backbone::scene_mask(scene_sizes, obs.device()).to_kind(obs.kind()),
            origin,
            dest,
            future,
        })
    }

    /// The training forward (§3.1): z = μ + σ ⊙ ε from the posterior on the true endpoint, d̂ from
    /// z, and the intermediate points predicted through **d̂**.
    ///
    /// # Errors
    /// [`Error::NoFuture`] for an input without its future, [`Error::Shape`] for `eps` not
    /// `(N, zdim)`.
    ///
    /// # Shapes
    /// `eps`: `(N, zdim)` standard normal → [`PecnetTrainOutput`].
    pub fn forward_train(&self, input: &PecnetInput, eps: &Tensor) -> Result<PecnetTrainOutput> {
        let dest = input.dest.as_ref().ok_or(Error::NoFuture("training forward"))?;
        et_backbone::check_shape(NAME, "eps", eps, &[input.num_peds(), self.zdim])?;
        let past_features = self.encoder_past.forward(&input.past);
        let latent = self.encoder_latent.forward(&Tensor::cat(&[&past_features, &self.encoder_dest.forward(dest)], 1));
        let (mu, logvar) = (latent.narrow(1, 0, self.zdim), latent.narrow(1, self.zdim, self.zdim));
        let z = eps * (&logvar * 0.5).exp() + &mu;
        let generated = self.decoder.forward(&Tensor::cat(&[&past_features, &z], 1));
        let future = self.interpolate(&past_features, &generated, input);
        Ok(PecnetTrainOutput { dest: generated, mu, logvar, future })
    }

    /// The loss of a training forward against the input's ground truth (§3.3).
    ///
    /// # Errors
    /// [`Error::NoFuture`] for an input without its future.
    ///
    /// # Shapes
    /// scalars.
    pub fn loss(&self, input: &PecnetInput, out: &PecnetTrainOutput) -> Result<PecnetLoss> {
        let (Some(dest), Some(future)) = (&input.dest, &input.future) else {
            return Err(Error::NoFuture("loss"));
        };
        let rcl = dest.mse_loss(&out.dest, Reduction::Mean);
        let adl = future.mse_loss(&out.future, Reduction::Mean);
        let kld = (&out.logvar + 1.0 - out.mu.square() - out.logvar.exp()).sum(Kind::Float) * -0.5;
        let total = &rcl + &kld * KLD_REG + &adl * ADL_REG;
        Ok(PecnetLoss { total, rcl, kld, adl })
    }

    /// The destinations of S latent draws, `d̂_s = decoder([E_p; σ·z_s])` (the inference forward).
    ///
    /// # Errors
    /// [`Error::Shape`] for `z` not `(S, N, zdim)`.
    ///
    /// # Shapes
    /// `z`: `(S, N, zdim)` standard normal → `(S, N, 2)`, normalised.
    pub fn destinations(&self, input: &PecnetInput, z: &Tensor) -> Result<Tensor> {
        let (n, s) = (input.num_peds(), z.size().first().copied().unwrap_or(0));
        et_backbone::check_shape(NAME, "z", z, &[s, n, self.zdim])?;
        let past_features = self.encoder_past.forward(&input.past);
        let past_features = past_features.unsqueeze(0).expand([s, n, past_features.size()[1]], false);
        Ok(self.decoder.forward(&Tensor::cat(&[past_features, z * SIGMA], 2)))
    }

    /// The original's `predict`: the intermediate points through destination `dest`, followed by
    /// `dest` itself, i.e. the whole predicted future.
    ///
    /// # Errors
    /// [`Error::Shape`] for `dest` not `(N, 2)`.
    ///
    /// # Shapes
    /// `dest`: `(N, 2)` → `(N, T_pred, 2)`, normalised.
    pub fn predict(&self, input: &PecnetInput, dest: &Tensor) -> Result<Tensor> {
        self.trajectories(input, &dest.unsqueeze(0)).map(|t| t.squeeze_dim(0))
    }

    /// [`predict`](Self::predict) once per destination sample: S whole futures.
    ///
    /// # Errors
    /// [`Error::Shape`] for `destinations` not `(S, N, 2)`.
    ///
    /// # Shapes
    /// `destinations`: `(S, N, 2)` → `(S, N, T_pred, 2)`, normalised.
    pub fn trajectories(&self, input: &PecnetInput, destinations: &Tensor) -> Result<Tensor> {
        let (n, s) = (input.num_peds(), destinations.size().first().copied().unwrap_or(0));
        et_backbone::check_shape(NAME, "destinations", destinations, &[s, n, DEST_DIM])?;
        let past_features = self.encoder_past.forward(&input.past);
        let paths: Vec<Tensor> = (0..s)
            .map(|i| {
                let dest = destinations.get(i);
                let points = self.interpolate(&past_features, &dest, input).view([n, self.pred_len - 1, DEST_DIM]);
                Tensor::cat(&[points, dest.unsqueeze(1)], 1)
            })
            .collect();
        Ok(Tensor::stack(&paths, 0))
    }

    /// Normalised points back in world coordinates: `p / data_scale + origin`.
    ///
    /// # Shapes
    /// `points`: `(…, N, T, 2)` → `(…, N, T, 2)`.
    pub fn to_world(&self, input: &PecnetInput, points: &Tensor) -> Tensor {
        points / self.data_scale + input.origin.unsqueeze(1)
    }

    /// The original test protocol (§3.4) on S sampled destinations: per pedestrian the one closest
    /// to the true endpoint, one `predict` with those, ADE of that single trajectory and FDE =
    /// the smallest endpoint distance, both divided by `data_scale`.
    ///
    /// # Errors
    /// [`Error::NoFuture`] for an input without its future, [`Error::Shape`] for `destinations`
    /// not `(S, N, 2)` with S ≥ 1.
    ///
    /// # Shapes
    /// `destinations`: `(S, N, 2)` → `(N,)` ADE and FDE.
    pub fn protocol(&self, input: &PecnetInput, destinations: &Tensor) -> Result<ProtocolErrors> {
        let (dest, truth) = input.ground_truth("test protocol")?;
        let n = input.num_peds();
        let s = destinations.size().first().copied().unwrap_or(0);
        if s < 1 {
            return Err(shape_error("destinations", destinations.size(), format!("[S ≥ 1, {n}, 2]")));
        }
        et_backbone::check_shape(NAME, "destinations", destinations, &[s, n, DEST_DIM])?;
        let distances = (destinations - dest.unsqueeze(0)).norm_scalaropt_dim(2, [2i64].as_slice(), false); // (S, N)
        let (fde, best) = distances.min_dim(0, false);
        let index = best.view([1, n, 1]).expand([1, n, DEST_DIM], false);
        let best_dest = destinations.gather(0, &index, false).squeeze_dim(0);
        let path = self.predict(input, &best_dest)?;
        let ade = (path - truth).norm_scalaropt_dim(2, [2i64].as_slice(), false).mean_dim(1, false, Kind::Float);
        Ok(ProtocolErrors { ade: ade / self.data_scale, fde: fde / self.data_scale })
    }

    /// The predictor on the pooled features `[E_p; E_d(dest); initial_pos]`.
    ///
    /// # Shapes
    /// `past_features`: `(N, fdim)`, `dest`: `(N, 2)` → `(N, 2·(T_pred − 1))`.
    fn interpolate(&self, past_features: &Tensor, dest: &Tensor, input: &PecnetInput) -> Tensor {
        let features = Tensor::cat(&[past_features, &self.encoder_dest.forward(dest), &input.initial_pos], 1);
        self.predictor.forward(&self.pooling.forward_traced(&features, &input.mask, &mut None))
    }
}

/// The whole-batch time reversal of the training augmentation (§3.5): the 20-frame windows read
/// backwards, so the observation becomes the original frames 20…13 and the future 12…1.
///
/// # Shapes
/// `obs`: `(N, T_obs, 2)`, `fut`: `(N, T_pred, 2)` → the same shapes.
pub fn time_reversed(obs: &Tensor, fut: &Tensor) -> (Tensor, Tensor) {
    let t_obs = obs.size().get(1).copied().unwrap_or(0);
    let window = Tensor::cat(&[obs, fut], 1).flip([1]);
    let t = window.size()[1];
    (window.narrow(1, 0, t_obs), window.narrow(1, t_obs, t - t_obs))
}

/// Checks positions are float32 `(N, steps, 2)` with N ≥ 1.
fn check_positions(name: &'static str, positions: &Tensor, n: i64, steps: i64) -> Result<()> {
    et_backbone::check_shape(NAME, name, positions, &[n, steps, DEST_DIM])?;
    if n < 1 || positions.kind() != Kind::Float {
        return Err(shape_error(
            name,
            positions.size(),
            format!("float32 [N ≥ 1, {steps}, 2] (got {:?})", positions.kind()),
        ));
    }
    Ok(())
}

fn shape_error(tensor: &'static str, got: Vec<i64>, expected: String) -> Error {
    Error::Shape(et_backbone::Error::Shape { backbone: NAME, tensor, got, expected })
}
