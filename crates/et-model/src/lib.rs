//! The EigenTrajectory model (reference §3.1): two descriptor groups with their own anchors, any
//! [`Backbone`] predicting per-anchor corrections, reconstruction into S futures, and the loss.
//!
//! This crate is the one seam between ndarray (descriptor, anchors, metrics) and libtorch: a batch
//! is converted once by [`EigenTrajectory::prepare`] and can then be run every epoch.
//!
//! (Compiled, not run, by `cargo test`: doctest binaries live outside the rpath that finds
//! libtorch; the crate's tests run the same calls.)
//!
//! ```no_run,standalone_crate
//! use et_anchors::AnchorParams;
//! use et_data::{Dataset, SequenceConfig, Split, default_data_root};
//! use et_model::{EigenTrajectory, EtState};
//! use tch::{Device, nn::VarStore};
//!
//! let config = SequenceConfig::default();
//! let (obs, fut) = Dataset::Zara1.load_stacked(&default_data_root(), &[Split::Train, Split::Val], &config)?;
//! let state = EtState::fit(obs.view(), fut.view(), 6, Dataset::Zara1.static_dist(), &AnchorParams::new(20))?;
//! let vs = VarStore::new(Device::Cpu);
//! let backbone = Box::new(et_stgcnn::EtStgcnn::new(&vs.root(), 6, 20, &Default::default()));
//! let model = EigenTrajectory { state, backbone, device: Device::Cpu };
//! let scene = &Dataset::Zara1.load(&default_data_root(), Split::Test, &config)?.scenes[0];
//! let batch = model.prepare(scene.obs.view(), Some(scene.fut.view()), vec![scene.num_peds() as i64])?;
//! let loss = model.training_loss(&batch, false)?;
//! println!("untrained loss {}", loss.total.double_value(&[]));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

/// The `ndarray` this crate's API uses (0.16): depend on it through this re-export, so that your
/// arrays are the same type as ours (`cargo add ndarray` may pick an incompatible major version).
pub use ndarray;

mod official;
pub use official::OFFICIAL_STATE_NAMES;

use et_anchors::{AnchorParams, AnchorSpace, Anchors, SpaceAnchors};
use et_backbone::{Backbone, EtInput};
use et_descriptor::{EtSpace, NormParams, TruncatedBasis, with_y_mirror};
use et_loss::{EtLoss, et_loss, euclidean_norm, wta_loss};
use ndarray::{Array2, Array4, ArrayView3, Axis};
use tch::{Device, Kind, Tensor};

/// Errors of the model.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Descriptor fitting or projection failed.
    #[error(transparent)]
    Descriptor(#[from] et_descriptor::Error),
    /// Anchor clustering failed.
    #[error(transparent)]
    Anchors(#[from] et_anchors::Error),
    /// Inputs that do not fit together.
    #[error("shape mismatch: {0}")]
    Shape(String),
    /// The backbone's forward pass failed.
    #[error(transparent)]
    Backbone(#[from] et_backbone::Error),
    /// A loss was asked of a batch prepared without its futures.
    #[error("this batch was prepared without futures, so it has no loss")]
    NoFutures,
    /// An official model's descriptor state could not be read ([`EtState::read_official`]).
    #[error("official descriptor state: {0}")]
    OfficialState(String),
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// The descriptor-side state of a model: both groups' bases and anchors. Fitted once before
/// training; stored in checkpoints.
#[derive(Debug, Clone, PartialEq)]
pub struct EtState {
    /// The two-group descriptor.
    pub space: EtSpace,
    /// Anchors of each group.
    pub anchors: SpaceAnchors,
}

impl EtState {
    /// Fits the descriptors and anchors on train + val doubled by the y-mirror (reference §2).
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)`, `fut`: `(N, T_pred, 2)`.
    pub fn fit(
        obs: ArrayView3<f64>,
        fut: ArrayView3<f64>,
        k: usize,
        static_dist: f64,
        anchor_params: &AnchorParams,
    ) -> Result<Self> {
        Self::fit_in(obs, fut, k, static_dist, anchor_params, AnchorSpace::Et)
    }

    /// [`fit`](Self::fit) with the anchors clustered in the given space: Table 4's "Euclidean
    /// anchor" clusters the normalised future coordinates and projects the centres.
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)`, `fut`: `(N, T_pred, 2)`.
    pub fn fit_in(
        obs: ArrayView3<f64>,
        fut: ArrayView3<f64>,
        k: usize,
        static_dist: f64,
        anchor_params: &AnchorParams,
        anchor_space: AnchorSpace,
    ) -> Result<Self> {
        let (obs, fut) = with_y_mirror(obs, fut);
        let space = EtSpace::fit(obs.view(), fut.view(), k, static_dist)?;
        let params = anchor_params.clone().check()?;
        let anchors = Anchors::fit_space(&space, obs.view(), fut.view(), anchor_space, &params)?;
        Ok(Self { space, anchors })
    }

    /// The S anchors of each pedestrian's group reconstructed in its frame, in world coordinates:
    /// what the model predicts when the backbone's corrections are zero (Table 4's anchor rows,
    /// "without any refinement"). Computed in float64 without libtorch.
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)` → `(S, N, T_pred, 2)`.
    pub fn anchor_futures(&self, obs: ArrayView3<f64>) -> Result<Array4<f64>> {
        let n = obs.shape()[0];
        let mask = self.space.moving_mask(obs);
        let t_pred = self.space.moving.pred.dim() / 2;
        let mut out = Array4::zeros((self.samples(), n, t_pred, 2));
        for moving in [true, false] {
            let rows: Vec<usize> = (0..n).filter(|&i| mask[i] == moving).collect();
            if rows.is_empty() {
                continue;
            }
            let descriptor = self.space.group_of(moving);
            let anchors = if moving { &self.anchors.moving } else { &self.anchors.stationary };
            let (_, params) = descriptor.project_obs(obs.select(Axis(0), &rows).view())?;
            for (s, anchor) in anchors.centers().columns().into_iter().enumerate() {
                let coeffs = Array2::from_shape_fn((anchor.len(), rows.len()), |(j, _)| anchor[j]);
                let paths = descriptor.reconstruct_future(coeffs.view(), &params)?;
                for (j, &i) in rows.iter().enumerate() {
                    out.slice_mut(ndarray::s![s, i, .., ..]).assign(&paths.index_axis(Axis(0), j));
                }
            }
        }
        Ok(out)
    }

    /// What the model sees of an observation: each pedestrian's group (moving or static), its
    /// normalisation from its own observation, and its observed ET coefficients under its
    /// group's basis (reference §3.1 steps 1–2).
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)` → `coeffs` `(k, N)`, N parameters and flags.
    pub fn observe(&self, obs: ArrayView3<f64>) -> Result<Observed> {
        let n = obs.shape()[0];
        let moving = self.space.moving_mask(obs);
        let mut coeffs = Array2::zeros((self.k(), n));
        let mut params = vec![None; n];
        for group in [true, false] {
            let rows: Vec<usize> = (0..n).filter(|&i| moving[i] == group).collect();
            if rows.is_empty() {
                continue;
            }
            let descriptor = self.space.group_of(group);
            let (group_coeffs, group_params) = descriptor.project_obs(obs.select(Axis(0), &rows).view())?;
            for (j, &i) in rows.iter().enumerate() {
                coeffs.column_mut(i).assign(&group_coeffs.column(j));
                params[i] = Some(group_params[j]);
            }
        }
        let params = params.into_iter().map(|p| p.expect("every pedestrian is in a group")).collect();
        Ok(Observed { coeffs, params, moving })
    }

    /// Rank k of the observation's basis: the coefficients the backbone observes.
    pub fn k(&self) -> usize {
        self.space.moving.k()
    }

    /// Columns of the future's basis: the coefficients the backbone predicts per sample (k, or
    /// 2·T_pred where the future is predicted in coordinates, [`without_future_basis`](Self::without_future_basis)).
    pub fn pred_k(&self) -> usize {
        self.space.moving.pred.k()
    }

    /// The state with each group's future basis replaced by the identity of 2·T_pred and every
    /// anchor zero: the backbone then predicts each pedestrian's future in its normalised frame
    /// coordinate by coordinate, with nothing of the descriptor on the output side (Table 4's
    /// "+ Observed trajectory" read as the official config's `pred_svd: false`).
    pub fn without_future_basis(mut self) -> Self {
        let samples = self.samples();
        for (descriptor, anchors) in [
            (&mut self.space.moving, &mut self.anchors.moving),
            (&mut self.space.stationary, &mut self.anchors.stationary),
        ] {
            let dim = descriptor.pred.dim();
            descriptor.pred = TruncatedBasis::from_vectors(Array2::eye(dim));
            *anchors = Anchors::from_centers(Array2::zeros((dim, samples)));
        }
        self
    }

    /// Each pedestrian's group basis of the future, float32, from its group flags
    /// ([`Observed::moving`]).
    ///
    /// # Shapes
    /// N flags → `(N, 2·T_pred, pred_k)`.
    pub fn future_bases(&self, moving: &[bool]) -> Tensor {
        let u_moving = tensor2(&self.space.moving.pred.vectors().to_owned());
        let u_static = tensor2(&self.space.stationary.pred.vectors().to_owned());
        Tensor::stack(&moving.iter().map(|&m| if m { &u_moving } else { &u_static }).collect::<Vec<_>>(), 0)
    }

    /// Number of anchors (S).
    pub fn samples(&self) -> usize {
        self.anchors.moving.centers().ncols()
    }
}

/// An observation as the model sees it ([`EtState::observe`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Observed {
    /// The observed ET coefficients, one column per pedestrian.
    ///
    /// # Shapes
    /// `(k, N)`
    pub coeffs: Array2<f64>,
    /// Each pedestrian's normalisation (its group's mode, parameters from its observation).
    pub params: Vec<NormParams>,
    /// Whether each pedestrian is in the moving group (else the static one).
    pub moving: Vec<bool>,
}

/// A batch converted for the model once: its ET input, per-pedestrian bases, anchors and
/// denormalisation, and (for training or validation) the targets.
pub struct PreparedBatch {
    /// What the backbone sees.
    pub input: EtInput,
    /// `(N, 2·T_pred, k)`: each pedestrian's group basis.
    u_pred: Tensor,
    /// `(N, k, S)`: each pedestrian's group anchors.
    anchors: Tensor,
    /// `(N, 2, 2)`: `Rᵀ / s`, so that world = normalised · this + origin.
    denorm: Tensor,
    /// `(N, 1, 2)`: last observed positions.
    origin: Tensor,
    /// `(N, 2)`: the same in float64, to centre the origins of a collated batch exactly as
    /// [`EigenTrajectory::prepare`] would.
    last_obs: Array2<f64>,
    /// What the loss needs, when the futures are known.
    targets: Option<Targets>,
}

impl PreparedBatch {
    /// Pedestrians in the batch.
    pub fn num_peds(&self) -> i64 {
        self.origin.size()[0]
    }

    /// The ground-truth future coefficients `(k, N)`, if the batch was prepared with futures.
    pub fn future_coeffs(&self) -> Option<&Tensor> {
        self.targets.as_ref().map(|t| &t.coeffs)
    }
}

/// Training targets of a batch.
struct Targets {
    /// `(k, N)` future ET coefficients.
    coeffs: Tensor,
    /// `(N, T_pred, 2)` futures in world coordinates.
    futures: Tensor,
    /// `(N, 2·T_pred, 1)` futures in each pedestrian's normalised frame.
    normalised: Tensor,
    /// `(N, 1, 1)`: 1 / scale, turning normalised distances into world distances.
    inv_scale: Tensor,
}

/// What one forward pass returns.
pub struct Output {
    /// Refined coefficients, `(k, N, S)`.
    pub coeffs: Tensor,
    /// Futures in world coordinates, `(S, N, T_pred, 2)`.
    pub futures: Tensor,
}

/// The EigenTrajectory model: descriptor state plus a backbone.
pub struct EigenTrajectory {
    /// Descriptors and anchors (frozen).
    pub state: EtState,
    /// The learned part.
    pub backbone: Box<dyn Backbone>,
    /// Where batches are placed (the backbone's weights must live there too).
    pub device: Device,
}

fn tensor2(a: &Array2<f64>) -> Tensor {
    let (r, c) = a.dim();
    Tensor::from_slice(&a.iter().map(|&v| v as f32).collect::<Vec<f32>>()).view([r as i64, c as i64])
}

impl EigenTrajectory {
    /// Converts a batch (one or several whole scenes) for the model.
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)`, `fut`: `(N, T_pred, 2)`; `scene_sizes` sums to N.
    pub fn prepare(
        &self,
        obs: ArrayView3<f64>,
        fut: Option<ArrayView3<f64>>,
        scene_sizes: Vec<i64>,
    ) -> Result<PreparedBatch> {
        let n = obs.shape()[0];
        if scene_sizes.iter().sum::<i64>() != n as i64 || fut.is_some_and(|f| f.shape()[0] != n) {
            return Err(Error::Shape(format!(
                "{n} observed pedestrians, scenes {scene_sizes:?}, futures {:?}",
                fut.map(|f| f.shape().to_vec())
            )));
        }
        let (k, samples) = (self.state.pred_k(), self.state.samples());
        let Observed { coeffs: c_obs, params, moving: mask } = self.state.observe(obs)?;
        let mut c_fut = Array2::zeros((k, n));
        if let Some(fut) = fut {
            for moving in [true, false] {
                let rows: Vec<usize> = (0..n).filter(|&i| mask[i] == moving).collect();
                if rows.is_empty() {
                    continue;
                }
                let group_params: Vec<NormParams> = rows.iter().map(|&i| params[i]).collect();
                let descriptor = self.state.space.group_of(moving);
                let future = descriptor.project_future(fut.select(Axis(0), &rows).view(), &group_params)?;
                for (j, &i) in rows.iter().enumerate() {
                    c_fut.column_mut(i).assign(&future.column(j));
                }
            }
        }

        let last_obs = obs.index_axis(Axis(1), obs.shape()[1] - 1).to_owned();
        let x = backbone_input(&c_obs, &last_obs).to_device(self.device);

        let per_ped = |f: &dyn Fn(bool) -> Tensor| Tensor::stack(&mask.iter().map(|&m| f(m)).collect::<Vec<_>>(), 0);
        let a_moving = tensor2(&self.state.anchors.moving.centers().to_owned());
        let a_static = tensor2(&self.state.anchors.stationary.centers().to_owned());
        let u_pred = self.state.future_bases(&mask);
        let anchors = per_ped(&|m| if m { a_moving.shallow_clone() } else { a_static.shallow_clone() });
        debug_assert_eq!(anchors.size(), [n as i64, k as i64, samples as i64]);
        let (denorm, origin) = frame_tensors(&params);
        let targets = fut.map(|f| {
            let t = f.shape()[1] as i64;
            let gt: Vec<f32> = f.iter().map(|&v| v as f32).collect();
            let inv_scale: Vec<f32> = params.iter().map(|p| (1.0 / p.scale) as f32).collect();
            let futures = Tensor::from_slice(&gt).view([n as i64, t, 2]);
            // U_k C_gt is the rank-k future; the loss compares with the true future, so normalise it.
            let normalised = et_descriptor::normalize(f, &params).map(|a| {
                Tensor::from_slice(&a.iter().map(|&v| v as f32).collect::<Vec<f32>>()).view([n as i64, 2 * t, 1])
            });
            normalised.map(|normalised| Targets {
                coeffs: tensor2(&c_fut),
                futures,
                normalised,
                inv_scale: Tensor::from_slice(&inv_scale).view([n as i64, 1, 1]),
            })
        });
        let targets = targets.transpose()?;
        let prepared = self.backbone.prepare(&x, &scene_sizes);
        let on = |t: Tensor| t.to_device(self.device);
        Ok(PreparedBatch {
            input: EtInput { x, prepared, scene_sizes },
            u_pred: on(u_pred),
            anchors: on(anchors),
            denorm: on(denorm),
            origin: on(origin),
            last_obs,
            targets: targets.map(|t| Targets {
                coeffs: on(t.coeffs),
                futures: on(t.futures),
                normalised: on(t.normalised),
                inv_scale: on(t.inv_scale),
            }),
        })
    }

    /// Several prepared batches as one (the collated regime's batch of whole scenes): the same as
    /// [`prepare`](Self::prepare) on their concatenated pedestrians, without projecting them
    /// again. Only the batch-centred origins and the backbone's preparation (e.g. its graph) are
    /// recomputed. Futures are kept only if every part has them.
    pub fn collate(&self, parts: &[&PreparedBatch]) -> PreparedBatch {
        let k = self.state.k() as i64;
        let cat = |f: fn(&PreparedBatch) -> &Tensor| Tensor::cat(&parts.iter().map(|p| f(p)).collect::<Vec<_>>(), 0);
        let views: Vec<_> = parts.iter().map(|p| p.last_obs.view()).collect();
        let last_obs = ndarray::concatenate(Axis(0), &views).expect("every part has (N, 2) origins");
        let coeffs: Vec<Tensor> = parts.iter().map(|p| p.input.x.narrow(0, 0, k)).collect();
        let x = Tensor::cat(&[Tensor::cat(&coeffs, 1), centred_origins(&last_obs).to_device(self.device)], 0);
        let scene_sizes: Vec<i64> = parts.iter().flat_map(|p| p.input.scene_sizes.iter().copied()).collect();
        let prepared = self.backbone.prepare(&x, &scene_sizes);
        let targets = parts.iter().all(|p| p.targets.is_some()).then(|| {
            let cat = |f: fn(&Targets) -> &Tensor, dim: i64| {
                Tensor::cat(&parts.iter().map(|p| f(p.targets.as_ref().expect("checked"))).collect::<Vec<_>>(), dim)
            };
            Targets {
                coeffs: cat(|t| &t.coeffs, 1), // (k, N)
                futures: cat(|t| &t.futures, 0),
                normalised: cat(|t| &t.normalised, 0),
                inv_scale: cat(|t| &t.inv_scale, 0),
            }
        });
        PreparedBatch {
            input: EtInput { x, prepared, scene_sizes },
            u_pred: cat(|p| &p.u_pred),
            anchors: cat(|p| &p.anchors),
            denorm: cat(|p| &p.denorm),
            origin: cat(|p| &p.origin),
            last_obs,
            targets,
        }
    }

    /// Anchors plus the backbone's corrections, reconstructed into world coordinates.
    pub fn forward(&self, batch: &PreparedBatch, train: bool) -> Result<Output> {
        let n = batch.num_peds();
        let correction = self.backbone.forward(&batch.input, train)?; // (k, N, S)
        let c_hat = &batch.anchors + correction.permute([1, 0, 2]); // (N, k, S)
        let s = c_hat.size()[2];
        let t = batch.u_pred.size()[1] / 2;
        let normalised = batch.u_pred.bmm(&c_hat).view([n, t, 2, s]).permute([0, 3, 1, 2]).reshape([n, s * t, 2]);
        let world = (normalised.bmm(&batch.denorm) + &batch.origin).view([n, s, t, 2]).permute([1, 0, 2, 3]);
        Ok(Output { coeffs: c_hat.permute([1, 0, 2]), futures: world })
    }

    /// The loss of a batch prepared with futures, from world-space futures; `None` without them.
    pub fn loss(&self, batch: &PreparedBatch, output: &Output) -> Option<EtLoss> {
        let targets = batch.targets.as_ref()?;
        Some(et_loss(&output.coeffs, &targets.coeffs, &output.futures, &targets.futures))
    }

    /// The same loss computed in each pedestrian's normalised frame, without building world
    /// coordinates: rotation keeps distances and the scale is undone per pedestrian
    /// (‖Ŷ − Y‖ = ‖Ŷ' − Y'‖ / s), so it equals [`loss`](Self::loss) up to rounding with about half
    /// the tensor operations. An error without futures.
    pub fn training_loss(&self, batch: &PreparedBatch, train: bool) -> Result<EtLoss> {
        let targets = batch.targets.as_ref().ok_or(Error::NoFutures)?;
        let n = batch.num_peds();
        let correction = self.backbone.forward(&batch.input, train)?; // (k, N, S)
        let c_hat = &batch.anchors + correction.permute([1, 0, 2]); // (N, k, S)
        let coeff_dist = euclidean_norm(&(&c_hat - targets.coeffs.transpose(0, 1).unsqueeze(2)), 1);
        let s = c_hat.size()[2];
        let diff = batch.u_pred.bmm(&c_hat) - &targets.normalised; // (N, 2T, S)
        let t = diff.size()[1] / 2;
        let errors = euclidean_norm(&diff.view([n, t, 2, s]), 2) * &targets.inv_scale; // (N, T, S)
        Ok(wta_loss(&coeff_dist, &errors))
    }
}

/// The backbone's input `X = [C_obs ; o]` (reference §3.1 steps 3–4): the observed coefficients
/// over the origins of [`centred_origins`], float32.
///
/// # Shapes
/// `coeffs`: `(k, N)`, `last_obs`: `(N, 2)` → `(k + 2, N)`.
pub fn backbone_input(coeffs: &Array2<f64>, last_obs: &Array2<f64>) -> Tensor {
    Tensor::cat(&[tensor2(coeffs), centred_origins(last_obs)], 0)
}

/// Each pedestrian's way back from its normalised frame, as float32 tensors: `Rᵀ / s`, so that
/// world = normalised · `denorm` + `origin` (row-vector points).
///
/// # Shapes
/// N parameters → `denorm` `(N, 2, 2)`, `origin` `(N, 1, 2)`.
pub fn frame_tensors(params: &[NormParams]) -> (Tensor, Tensor) {
    let n = params.len() as i64;
    let denorm: Vec<f32> = params
        .iter()
        .flat_map(|p| [p.cos / p.scale, p.sin / p.scale, -p.sin / p.scale, p.cos / p.scale])
        .map(|v| v as f32)
        .collect();
    let origin: Vec<f32> = params.iter().flat_map(|p| p.origin).map(|v| v as f32).collect();
    (Tensor::from_slice(&denorm).view([n, 2, 2]), Tensor::from_slice(&origin).view([n, 1, 2]))
}

/// The backbone's origin rows: each pedestrian's last observed position minus the mean over the
/// whole batch (the reference centres across the scenes of a batch).
///
/// # Shapes
/// `(N, 2)` → `(2, N)`, float32.
fn centred_origins(last_obs: &Array2<f64>) -> Tensor {
    let mean = last_obs.mean_axis(Axis(0)).expect("N ≥ 1");
    tensor2(&(last_obs - &mean).reversed_axes())
}

/// Futures as an ndarray for the metrics.
///
/// # Shapes
/// `(S, N, T, 2)` tensor → same array, float64.
pub fn to_array4(futures: &Tensor) -> Array4<f64> {
    let size: Vec<usize> = futures.size().iter().map(|&d| d as usize).collect();
    let flat: Vec<f32> = Vec::try_from(futures.to_device(Device::Cpu).to_kind(Kind::Float).contiguous().view([-1]))
        .expect("float tensor");
    Array4::from_shape_vec((size[0], size[1], size[2], size[3]), flat.into_iter().map(f64::from).collect())
        .expect("size matches")
}
