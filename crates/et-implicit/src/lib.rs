//! Social-Implicit for EigenTrajectory: the ET-space bridge "SocialImplicitLight" (reference §3.7).
//!
//! The ET input `X = [C_obs ; o]`, `(k + 2, N)`, is viewed as `(1, 1, k + 2, N)`. Each pedestrian
//! falls into a *zone* by the size of its first ET coefficient, and each zone has its own cell: a
//! global stream (2-D convolutions over the (row × pedestrian) plane) and a local stream (1-D
//! convolutions over each pedestrian's column alone), mixed by two learnable scalars. The cells'
//! `(1, S, k, n)` outputs are scattered back into `(1, S, k, N)`, then permuted to `f`, `(k, N, S)`.
//!
//! Parity quirks kept on purpose (reference §8 item 10), each named in the code:
//! - the zone is `bucketize(|X[0, n]|, bins, right = True) − 1` with bins `[0, 0.01, 0.1, 1.2]`:
//!   only the *first ET coefficient* decides (the official inf-norm runs over a size-1 axis);
//! - one cell per zone, applied to that zone's pedestrians *in pedestrian order*, results
//!   scattered back to their columns; a zone with no pedestrian does not run its cell (its
//!   parameters exist and get no gradient);
//! - the global stream's 3×3 convolutions mix neighbouring pedestrians *of the selected subset*,
//!   so the order of pedestrians matters (and, in a batch of several scenes, the kernels reach
//!   across a scene boundary, as the official code's would; Implicit trains one scene per batch);
//! - the local stream's `(n, k, S)` result is *reshaped* (memory reinterpreted) to `(1, n, S, k)`
//!   before the permute to `(1, S, k, n)`, not transposed;
//! - the stream weights `global_w`, `local_w` start at 0, so the untrained output is exactly 0 and
//!   the prediction is the anchors;
//! - SocialImplicitLight's noise tensor is all zeros, so the learnable `noise_w` (initialised to 0)
//!   and the per-zone noise weights `[0.05, 1, 4, 8]` only ever scale zeros: `noise_w` is built, so
//!   that the official weights map 1:1, but not computed with (its official gradient is exactly 0).
//!
//! (Compiled, not run, by `cargo test`: doctest binaries live outside the rpath that finds
//! libtorch; the crate's tests run the same calls.)
//!
//! ```no_run,standalone_crate
//! use et_backbone::{Backbone, EtInput};
//! use et_implicit::{EtImplicit, ImplicitConfig};
//! use tch::{Device, Kind, Tensor, nn::VarStore};
//!
//! let vs = VarStore::new(Device::Cpu);
//! let implicit = EtImplicit::new(&vs.root(), 6, 20, &ImplicitConfig::default());
//! let x = Tensor::randn([8, 4], (Kind::Float, Device::Cpu)); // 6 coefficients + 2 origin rows, 4 pedestrians
//! let input = EtInput { prepared: implicit.prepare(&x, &[4]), x, scene_sizes: vec![4] };
//! let f = implicit.forward(&input, false)?;
//! assert_eq!(f.size(), [6, 4, 20]);
//! assert_eq!(f.abs().max().double_value(&[]), 0.0); // stream weights start at 0
//! # Ok::<(), et_backbone::Error>(())
//! ```

use et_backbone::{Backbone, EtInput};
use tch::nn::{self, Module};
use tch::{Kind, Tensor};

/// The registry name of this backbone.
const NAME: &str = "implicit";

/// The reference's zone edges of `|first ET coefficient|`.
const REFERENCE_BINS: [f64; 4] = [0.0, 0.01, 0.1, 1.2];

/// Sizes of the bridge beyond `k` and S (which fix the convolutions' channels: 1 → S spatial,
/// k + 2 → k temporal).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImplicitConfig {
    /// Left edges of the zones of `|X[0, n]|`, ascending; one cell per edge. Zone z holds the
    /// pedestrians with `bins[z] ≤ |X[0, n]| < bins[z + 1]` (the last zone is open above); one
    /// below `bins[0]` is in no zone and gets a zero correction. Reference: `[0, 0.01, 0.1, 1.2]`.
    pub bins: Vec<f64>,
}

impl ImplicitConfig {
    /// Checks the sizes; the error names the offending field.
    pub fn validate(&self) -> Result<(), String> {
        let increasing = self.bins.windows(2).all(|w| w[0] < w[1]);
        if self.bins.len() < 2 || !increasing || self.bins.iter().any(|b| !b.is_finite()) {
            return Err(format!("bins {:?}: need at least two finite, strictly increasing edges", self.bins));
        }
        Ok(())
    }
}

impl Default for ImplicitConfig {
    fn default() -> Self {
        Self { bins: REFERENCE_BINS.to_vec() }
    }
}

/// Named intermediate tensors of one forward pass, in the order they were computed.
pub type Trace = Vec<(String, Tensor)>;

/// Records `tensor` under `name()` when tracing.
fn record(trace: &mut Option<&mut Trace>, name: impl FnOnce() -> String, tensor: &Tensor) {
    if let Some(trace) = trace {
        trace.push((name(), tensor.shallow_clone()));
    }
}

/// The layers shared by both streams, `C` being `Conv2D` (global) or `Conv1D` (local): on an
/// input `(·, 1, T, ·)` (spatial channel 1, T = k + 2 rows), `ReLU(feat(v)) + highway_input(v)`
/// to S channels, channels and rows swapped, then `tpcnn(·) + highway(·)` from T to k rows.
#[derive(Debug)]
struct Stream<C> {
    feat: C,
    highway_input: C,
    tpcnn: C,
    highway: C,
}

impl<C: Module> Stream<C> {
    /// `conv(path, c_in, c_out, kernel)` builds one layer with "same" padding.
    fn new(path: &nn::Path, k: i64, samples: i64, conv: impl Fn(nn::Path, i64, i64, i64) -> C) -> Self {
        Self {
            feat: conv(path / "feat", 1, samples, 3),
            highway_input: conv(path / "highway_input", 1, samples, 1),
            tpcnn: conv(path / "tpcnn", k + 2, k, 3),
            highway: conv(path / "highway", k + 2, k, 1),
        }
    }

    /// # Shapes
    /// `v`: `(B, 1, T, …)` → `(B, k, S, …)`; the trace names are `<prefix>.<layer>`.
    fn forward(&self, v: &Tensor, prefix: &str, trace: &mut Option<&mut Trace>) -> Tensor {
        let feat = self.feat.forward(v);
        record(trace, || format!("{prefix}.feat"), &feat);
        let feat_act = feat.relu();
        record(trace, || format!("{prefix}.feat_act"), &feat_act);
        let highway_input = self.highway_input.forward(v);
        record(trace, || format!("{prefix}.highway_input"), &highway_input);
        // (B, S, T, …) → (B, T, S, …): the rows become the channels of the temporal convolutions.
        let h = (feat_act + highway_input).transpose(1, 2);
        let tpcnn = self.tpcnn.forward(&h);
        record(trace, || format!("{prefix}.tpcnn"), &tpcnn);
        let highway = self.highway.forward(&h);
        record(trace, || format!("{prefix}.highway"), &highway);
        tpcnn + highway
    }
}

/// One zone's cell (official `implicit_cells.<z>`).
#[derive(Debug)]
struct Cell {
    global: Stream<nn::Conv2D>,
    local: Stream<nn::Conv1D>,
    global_w: Tensor,
    local_w: Tensor,
}

impl Cell {
    fn new(path: &nn::Path, k: i64, samples: i64) -> Self {
        let conv2d = |p: nn::Path, c_in, c_out, kernel: i64| {
            et_backbone::layers::conv2d(p, c_in, c_out, [kernel, kernel], [kernel / 2, kernel / 2], true)
        };
        let conv1d = |p: nn::Path, c_in, c_out, kernel: i64| {
            et_backbone::layers::conv1d(p, c_in, c_out, kernel, kernel / 2, true)
        };
        // Built only so that the official weights map 1:1: it scales SocialImplicitLight's
        // all-zero noise, so it never changes the output (see the module docs).
        let _noise_w = path.var("noise_w", &[1], nn::Init::Const(0.0));
        Self {
            global: Stream::new(path, k, samples, conv2d),
            local: Stream::new(&(path / "ped"), k, samples, conv1d),
            // Zero: the untrained bridge predicts the anchors themselves.
            global_w: path.var("global_w", &[1], nn::Init::Const(0.0)),
            local_w: path.var("local_w", &[1], nn::Init::Const(0.0)),
        }
    }

    /// # Shapes
    /// `v`: `(1, 1, T, n)` → `(1, S, k, n)`.
    fn forward(&self, v: &Tensor, prefix: &str, trace: &mut Option<&mut Trace>) -> Tensor {
        let (t, n) = (v.size()[2], v.size()[3]);
        // Local: each pedestrian's column on its own, as an (n, 1 channel, T) batch.
        let local_in = v.permute([0, 3, 1, 2]).reshape([n, 1, t]);
        let local_prefix = format!("{prefix}.ped");
        let local = self.local.forward(&local_in, &local_prefix, trace); // (n, k, S)
        let (k, samples) = (local.size()[1], local.size()[2]);
        // The official code *reshapes* (n, k, S) memory as (1, n, S, k): not a transpose.
        let local = local.reshape([1, n, samples, k]).permute([0, 2, 3, 1]);
        record(trace, || local_prefix.clone(), &local);
        // Global: the (T × n) plane, 3×3 kernels mixing neighbouring pedestrians of this zone.
        let global = self.global.forward(v, prefix, trace).permute([0, 2, 1, 3]); // (1, S, k, n)
        let out = &self.global_w * global + &self.local_w * local;
        record(trace, || prefix.to_string(), &out);
        out
    }
}

/// The ET bridge of Social-Implicit (SocialImplicitLight): input `(k + 2, N)`, output `(k, N, S)`.
#[derive(Debug)]
pub struct EtImplicit {
    cells: Vec<Cell>,
    bins: Vec<f64>,
    k: i64,
    samples: i64,
}

impl EtImplicit {
    /// `k` ET coefficients, `samples` anchors (S); one cell per zone of `config.bins`, with
    /// PyTorch's default initialisation and the stream weights at 0. Parameters live under
    /// `implicit_cells.<z>.*`, as in the official `state_dict`.
    pub fn new(path: &nn::Path, k: i64, samples: i64, config: &ImplicitConfig) -> Self {
        let cells = (0..config.bins.len()).map(|z| Cell::new(&(path / "implicit_cells" / z), k, samples)).collect();
        Self { cells, bins: config.bins.clone(), k, samples }
    }

    /// The zone of each pedestrian: `torch.bucketize(|X[0]|, bins, right = True) − 1`, i.e. the
    /// number of bin edges `≤ |X[0, n]|` minus 1 (compared in `X`'s precision); −1 for a value below
    /// every edge (or NaN), which no cell handles.
    ///
    /// # Shapes
    /// `x`: `(k + 2, N)` → `(N,)`, int64.
    pub fn zones(&self, x: &Tensor) -> Tensor {
        let bins = Tensor::from_slice(&self.bins).to_kind(x.kind()).to_device(x.device());
        let first = x.select(0, 0).abs();
        first.unsqueeze(1).ge_tensor(&bins.unsqueeze(0)).sum_dim_intlist(1, false, Kind::Int64) - 1
    }

    /// [`Backbone::forward`] that also returns the intermediates of every cell that ran, named by
    /// their official module paths under `baseline_model` (`implicit_cells.3.feat`,
    /// `implicit_cells.3.ped.tpcnn`, `implicit_cells.3` for the cell's output, …), with the
    /// official shapes.
    ///
    /// # Shapes
    /// `input.x`: `(k + 2, N)` → `(k, N, S)` and the trace.
    pub fn forward_traced(&self, input: &EtInput) -> et_backbone::Result<(Tensor, Trace)> {
        let mut trace = Trace::new();
        let f = self.run(input, Some(&mut trace))?;
        Ok((f, trace))
    }

    fn run(&self, input: &EtInput, mut trace: Option<&mut Trace>) -> et_backbone::Result<Tensor> {
        let x = &input.x;
        let n = x.size().get(1).copied().unwrap_or(0);
        et_backbone::check_shape(NAME, "X", x, &[self.k + 2, n])?;
        let zones = self.zones(x);
        let v = x.view([1, 1, self.k + 2, n]);
        let mut out = Tensor::zeros([1, self.samples, self.k, n], (x.kind(), x.device()));
        for (z, cell) in self.cells.iter().enumerate() {
            // This zone's pedestrians, in pedestrian order (the 3×3 kernels see them as neighbours).
            let peds = zones.eq(z as i64).nonzero().squeeze_dim(1);
            if peds.numel() == 0 {
                continue;
            }
            let cell_out = cell.forward(&v.index_select(3, &peds), &format!("implicit_cells.{z}"), &mut trace);
            out = out.f_index_copy(3, &peds, &cell_out).map_err(|e| et_backbone::Error::torch(NAME, e))?;
        }
        Ok(out.squeeze_dim(0).permute([1, 2, 0]))
    }
}

impl Backbone for EtImplicit {
    fn name(&self) -> &'static str {
        NAME
    }

    /// No dropout or batch statistics: `train` changes nothing.
    fn forward(&self, input: &EtInput, _train: bool) -> et_backbone::Result<Tensor> {
        self.run(input, None)
    }
}
