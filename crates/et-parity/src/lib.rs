//! Parity with the official EigenTrajectory code, tensor by tensor.
//!
//! A fixture folder (`<root>/<backbone>/`, see `tests/fixtures/parity/README.md`) holds the
//! official model's weights under their official names, one real test batch, the intermediate
//! tensors of its forward pass, its loss terms and every parameter's gradient, and a README whose
//! tables give, per tensor, the float32-vs-float64 difference of the official code itself. A port
//! is checked against each tensor within a multiple of that difference ([`Fixture::tolerance`]).
//!
//! The root is `$ET_PARITY_FIXTURES` when set (so that further batches made the same way can be
//! checked without a code change), else the workspace's `tests/fixtures/parity`.
//!
//! A backbone's parity test builds its module with the official weights
//! ([`Fixture::official_backbone`]) and runs [`check_backbone`] ([`check_model`] for a whole
//! model), which compares the wrapper input, the backbone output `(k, N, S)`, the refined
//! coefficients, the reconstruction, the three loss terms and every gradient, and returns a
//! [`Report`]. The backbone's own intermediates (`hook.bb.*`), traced on the official input
//! ([`Fixture::backbone_input`]), are compared with [`Fixture::compare_trace`] (or
//! [`Fixture::compare_forward`], output and trace together), which also reports every hook the
//! port does not trace and every traced name the fixture lacks.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use et_backbone::{Backbone, EtInput};
use et_model::{EigenTrajectory, EtState};
use ndarray::Array3;
use tch::nn::VarStore;
use tch::{Kind, Tensor};

/// The environment variable that points at another fixture root.
pub const FIXTURES_ENV: &str = "ET_PARITY_FIXTURES";

/// Safety factor over the official code's own float32-vs-float64 difference: an independent
/// float32 computation lands within a few times it.
pub const FACTOR: f64 = 10.0;

/// Absolute floor of every tolerance (float32 rounding of values of order 1).
pub const FLOOR: f64 = 1e-6;

/// What can go wrong reading a fixture.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file is missing or unreadable.
    #[error("{path}: {message}")]
    File {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A tensor the check needs is not in the fixture.
    #[error("{file}: no tensor {name:?}")]
    Missing {
        /// The fixture file.
        file: PathBuf,
        /// The tensor's name.
        name: String,
    },
    /// The official weights and the port's parameters do not map 1:1.
    #[error("weights do not map 1:1 onto the port: {0}")]
    Mapping(String),
    /// The model under test failed.
    #[error(transparent)]
    Model(#[from] et_model::Error),
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// One fixture folder, read.
pub struct Fixture {
    /// The folder.
    pub dir: PathBuf,
    /// The dataset the official model was built for (from the README's heading).
    pub dataset: et_data::Dataset,
    weights: BTreeMap<String, Tensor>,
    io: BTreeMap<String, Tensor>,
    grads: BTreeMap<String, Tensor>,
    /// Official float32-vs-float64 difference per io tensor; `None` for exact (bool, integer).
    f64_delta: BTreeMap<String, Option<f64>>,
    /// Max |grad difference| relative to each tensor's max |grad|, official float32 vs float64.
    grad_relative_delta: f64,
}

/// The official names of the backbone's parameters start with this.
pub const BACKBONE_PREFIX: &str = "baseline_model.";

fn read_safetensors(path: &Path) -> Result<BTreeMap<String, Tensor>> {
    let tensors = Tensor::read_safetensors(path)
        .map_err(|e| Error::File { path: path.to_path_buf(), message: first_line(&e.to_string()) })?;
    Ok(tensors.into_iter().collect())
}

fn first_line(message: &str) -> String {
    message.lines().next().unwrap_or_default().to_string()
}

/// The fixture root: `$ET_PARITY_FIXTURES`, else the workspace's `tests/fixtures/parity`.
pub fn root() -> PathBuf {
    std::env::var_os(FIXTURES_ENV)
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/parity"))
}

impl Fixture {
    /// Reads `<root>/<backbone>/`.
    pub fn load(backbone: &str) -> Result<Self> {
        Self::load_dir(&root().join(backbone))
    }

    /// Reads a fixture folder.
    pub fn load_dir(dir: &Path) -> Result<Self> {
        let readme_path = dir.join("README.md");
        let readme = std::fs::read_to_string(&readme_path)
            .map_err(|e| Error::File { path: readme_path.clone(), message: e.to_string() })?;
        let (f64_delta, grad_relative_delta, dataset) = parse_readme(&readme, &readme_path)?;
        Ok(Self {
            dir: dir.to_path_buf(),
            dataset,
            weights: read_safetensors(&dir.join("weights.safetensors"))?,
            io: read_safetensors(&dir.join("io.safetensors"))?,
            grads: read_safetensors(&dir.join("grads.safetensors"))?,
            f64_delta,
            grad_relative_delta,
        })
    }

    /// A tensor of `io.safetensors`.
    pub fn io(&self, name: &str) -> Result<&Tensor> {
        self.io.get(name).ok_or_else(|| Error::Missing { file: self.dir.join("io.safetensors"), name: name.into() })
    }

    /// A tensor of `weights.safetensors`, by its official name.
    pub fn weight(&self, name: &str) -> Result<&Tensor> {
        self.weights
            .get(name)
            .ok_or_else(|| Error::Missing { file: self.dir.join("weights.safetensors"), name: name.into() })
    }

    /// The names of `io.safetensors`.
    pub fn io_names(&self) -> impl Iterator<Item = &str> {
        self.io.keys().map(String::as_str)
    }

    /// The allowed absolute difference for an io tensor: [`FACTOR`] × the official code's own
    /// float32-vs-float64 difference on it, plus [`FLOOR`]; `None` means exact (bool, integer).
    pub fn tolerance(&self, name: &str) -> Result<Option<f64>> {
        let delta = self
            .f64_delta
            .get(name)
            .ok_or_else(|| Error::Missing { file: self.dir.join("README.md"), name: format!("{name} (its f64 Δ)") })?;
        Ok(delta.map(|d| FACTOR * d + FLOOR))
    }

    /// The descriptor state of the official model: both groups' U matrices and anchors, loaded
    /// rather than refitted (their SVD signs depend on the thread count; README).
    pub fn et_state(&self) -> Result<EtState> {
        let origin = self.dir.join("weights.safetensors").display().to_string();
        Ok(EtState::from_official(|name| self.weights.get(name), self.dataset.static_dist(), &origin)?)
    }

    /// The batch: observed and future trajectories (as the official loader stores them, in
    /// float32, widened) and the pedestrians per scene.
    ///
    /// # Shapes
    /// → `(N, T_obs, 2)`, `(N, T_pred, 2)`, sizes summing to N.
    pub fn batch(&self) -> Result<(Array3<f64>, Array3<f64>, Vec<i64>)> {
        let array = |name: &str| -> Result<Array3<f64>> {
            let t = self.io(name)?;
            let size: Vec<usize> = t.size().iter().map(|&d| d as usize).collect();
            Ok(Array3::from_shape_vec((size[0], size[1], size[2]), to_f64(t)).expect("size matches"))
        };
        let sizes: Vec<i64> = Vec::try_from(self.io("in.scene_sizes")?.to_kind(Kind::Int64))
            .map_err(|e| Error::Mapping(format!("in.scene_sizes: {e}")))?;
        Ok((array("in.obs_traj")?, array("in.pred_traj")?, sizes))
    }

    /// A backbone built by `build` in a fresh CPU [`VarStore`], with the official weights loaded
    /// into it ([`load_backbone_weights`](Self::load_backbone_weights) with `not_built`).
    pub fn official_backbone<B>(
        &self,
        build: impl FnOnce(&tch::nn::Path) -> B,
        not_built: &[&str],
    ) -> Result<(VarStore, B)> {
        let mut vars = VarStore::new(tch::Device::Cpu);
        let backbone = build(&vars.root());
        self.load_backbone_weights(&mut vars, not_built)?;
        Ok((vars, backbone))
    }

    /// The backbone's input as the official code fed it: `hook.X` with the batch's scene sizes
    /// (`in.scene_sizes`), prepared by `backbone`.
    ///
    /// # Shapes
    /// → `x` `(k + 2, N)`, sizes summing to N.
    pub fn backbone_input(&self, backbone: &dyn Backbone) -> Result<EtInput> {
        let x = self.io("hook.X")?.shallow_clone();
        let (_, _, scene_sizes) = self.batch()?;
        Ok(EtInput { prepared: backbone.prepare(&x, &scene_sizes), x, scene_sizes })
    }

    /// Compares a traced forward pass: `output` with the io tensor `output_name`, and the
    /// intermediates of `trace` (the fixture's names without their `hook.` prefix) both ways as
    /// [`compare_trace`](Self::compare_trace) does for `hooks`.
    pub fn compare_forward(
        &self,
        output_name: &str,
        output: &Tensor,
        trace: &[(String, Tensor)],
        hooks: &[&str],
    ) -> Result<Report> {
        let mut report = Report::default();
        report.push(self.compare(output_name, output)?);
        let trace = trace.iter().map(|(name, tensor)| (format!("hook.{name}"), tensor));
        report.extend(self.compare_trace(trace, hooks).comparisons);
        Ok(report)
    }

    /// Copies the official backbone weights (`baseline_model.*`) into `vars`, whose names are the
    /// official ones without that prefix. The mapping must be 1:1, except for BatchNorm's
    /// `num_batches_tracked` counters (never read in the reference's use) and the parameters
    /// under `not_built` (official modules that are never called, which a port may leave out,
    /// e.g. STGCNN's `tpcnns.4`). Shapes must agree.
    pub fn load_backbone_weights(&self, vars: &mut VarStore, not_built: &[&str]) -> Result<()> {
        let ours = vars.variables();
        let mut problems = Vec::new();
        let mut used = 0;
        for (official, tensor) in &self.weights {
            let Some(name) = official.strip_prefix(BACKBONE_PREFIX) else { continue };
            if name.ends_with("num_batches_tracked") || not_built.iter().any(|p| is_under(name, p)) {
                continue;
            }
            match ours.get(name) {
                Some(var) if var.size() == tensor.size() => {
                    tch::no_grad(|| var.shallow_clone().copy_(tensor));
                    used += 1;
                }
                Some(var) => problems.push(format!("{name}: ours {:?}, official {:?}", var.size(), tensor.size())),
                None => problems.push(format!("{official}: not in the port")),
            }
        }
        for name in ours.keys() {
            if !self.weights.contains_key(&format!("{BACKBONE_PREFIX}{name}")) {
                problems.push(format!("{name}: the port has it, the official model does not"));
            }
        }
        for prefix in not_built {
            if !self.weights.keys().any(|k| k.strip_prefix(BACKBONE_PREFIX).is_some_and(|n| is_under(n, prefix))) {
                problems.push(format!("{prefix}: listed as not built, but the official model has no such module"));
            }
        }
        if !problems.is_empty() || used == 0 {
            return Err(Error::Mapping(if problems.is_empty() {
                "no backbone weights".into()
            } else {
                problems.join("; ")
            }));
        }
        Ok(())
    }

    /// Compares `ours` with the io tensor `name` within its [`tolerance`](Self::tolerance).
    pub fn compare(&self, name: &str, ours: &Tensor) -> Result<Comparison> {
        let expected = self.io(name)?;
        let tolerance = self.tolerance(name)?;
        Ok(Comparison::of(name, ours, expected, tolerance))
    }

    /// Compares a backbone's traced intermediates with the fixture's hooks, both ways: each
    /// `(name, tensor)` of `trace` (names as in the fixture, `hook.` included) with the io tensor of
    /// that name, and every io tensor whose name starts with one of `hooks` must be traced. A hook
    /// the trace lacks, or a traced name the fixture lacks, is a failed comparison of its own, so
    /// the report lists every gap at once.
    pub fn compare_trace<'t>(&self, trace: impl IntoIterator<Item = (String, &'t Tensor)>, hooks: &[&str]) -> Report {
        let mut report = Report::default();
        let mut traced = Vec::new();
        for (name, tensor) in trace {
            report.push(match self.compare(&name, tensor) {
                Ok(comparison) => comparison,
                Err(_) => Comparison::missing(format!("{name} (traced, but the fixture has no such tensor)")),
            });
            traced.push(name);
        }
        for name in self.io_names().filter(|n| hooks.iter().any(|h| n.starts_with(h))) {
            if !traced.iter().any(|t| t == name) {
                report.push(Comparison::missing(format!("{name} (in the fixture, not traced)")));
            }
        }
        report
    }

    /// Compares every parameter's gradient in `vars` with `grads.safetensors`: each official
    /// gradient must have a counterpart within [`FACTOR`] × the official relative difference of
    /// that tensor's max |grad|, plus [`FLOOR`] × 0.1; a parameter the official model leaves
    /// without gradient must have none (or an all-zero one) here.
    pub fn compare_grads(&self, vars: &VarStore) -> Vec<Comparison> {
        let mut out = Vec::new();
        let ours = vars.variables();
        for (name, var) in &ours {
            let official = format!("grad.{BACKBONE_PREFIX}{name}");
            let grad = var.grad();
            match self.grads.get(&official) {
                Some(expected) => {
                    let scale = expected.abs().max().double_value(&[]);
                    let tolerance = FACTOR * self.grad_relative_delta * scale + 0.1 * FLOOR;
                    let ours = if grad.defined() { grad } else { var.zeros_like() };
                    out.push(Comparison::of(&official, &ours, expected, Some(tolerance)));
                }
                None => {
                    let max = if grad.defined() { grad.abs().max().double_value(&[]) } else { 0.0 };
                    out.push(Comparison {
                        name: format!("{official} (none officially)"),
                        max_diff: max,
                        tolerance: Some(0.0),
                        shape_ok: true,
                        worst: None,
                    });
                }
            }
        }
        for official in self.grads.keys() {
            let name = official.trim_start_matches("grad.").trim_start_matches(BACKBONE_PREFIX);
            if official.starts_with(&format!("grad.{BACKBONE_PREFIX}")) && !ours.contains_key(name) {
                out.push(Comparison::missing(format!("{official} (not in the port)")));
            }
        }
        out
    }
}

fn is_under(name: &str, prefix: &str) -> bool {
    name == prefix || name.strip_prefix(prefix).is_some_and(|rest| rest.starts_with('.'))
}

/// The row-major index of element `flat` of a tensor of `shape`.
fn unravel(mut flat: i64, shape: &[i64]) -> Vec<i64> {
    let mut index = vec![0; shape.len()];
    for (axis, &len) in shape.iter().enumerate().rev() {
        index[axis] = flat % len;
        flat /= len;
    }
    index
}

fn to_f64(t: &Tensor) -> Vec<f64> {
    Vec::try_from(t.to_kind(Kind::Double).contiguous().view([-1])).expect("numeric tensor")
}

/// Reads the per-tensor "f64 Δ" column and the bb list, the gradients' relative difference and
/// the dataset from a fixture README.
fn parse_readme(text: &str, path: &Path) -> Result<(BTreeMap<String, Option<f64>>, f64, et_data::Dataset)> {
    let bad = |message: String| Error::File { path: path.to_path_buf(), message };
    let mut deltas = BTreeMap::new();
    let parse_delta = |cell: &str, line: usize| -> Result<Option<f64>> {
        match cell.trim() {
            "same" => Ok(None),
            v => v
                .parse::<f64>()
                .map(Some)
                .map_err(|_| bad(format!("line {line}: f64 Δ {v:?} is neither a number nor \"same\""))),
        }
    };
    for (i, line) in text.lines().enumerate() {
        // Table rows: | `name` | dtype | [shape] | f64 Δ | meaning |
        if let Some(rest) = line.strip_prefix("| `") {
            let cells: Vec<&str> = rest.split('|').collect();
            if cells.len() >= 4 && cells[2].trim().starts_with('[') {
                let name = cells[0].trim().trim_end_matches('`').to_string();
                deltas.insert(name, parse_delta(cells[3], i + 1)?);
            }
        } else if line.starts_with("hook.bb.") {
            // Sub-module list: `hook.bb.<path>   [shape]   f64 Δ <value>`
            let name = line.split_whitespace().next().unwrap_or_default().to_string();
            let value = line
                .split("f64 Δ")
                .nth(1)
                .ok_or_else(|| bad(format!("line {}: no \"f64 Δ\" in a hook.bb line", i + 1)))?;
            deltas.insert(name, parse_delta(value, i + 1)?);
        }
    }
    let grad_line =
        text.lines().find(|l| l.starts_with("Gradients:")).ok_or_else(|| bad("no \"Gradients:\" line".into()))?;
    let relative = grad_line
        .split("max |grad|")
        .nth(1)
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|v| v.parse::<f64>().ok())
        .ok_or_else(|| bad(format!("cannot read the relative gradient difference from {grad_line:?}")))?;
    let heading = text.lines().next().unwrap_or_default();
    let dataset = heading
        .split("model built for ")
        .nth(1)
        .and_then(|rest| rest.split([',', ')']).next())
        .and_then(|name| name.trim().parse().ok())
        .ok_or_else(|| bad(format!("line 1: expected \"(model built for <dataset>, …\", got {heading:?}")))?;
    if deltas.is_empty() {
        return Err(bad("no tensor table".into()));
    }
    Ok((deltas, relative, dataset))
}

/// One tensor compared.
#[derive(Debug, Clone)]
pub struct Comparison {
    /// The fixture's name of the tensor.
    pub name: String,
    /// Max |ours − official| (∞ on a shape mismatch or a tensor on one side only).
    pub max_diff: f64,
    /// The allowed difference; `None` = exact.
    pub tolerance: Option<f64>,
    /// Whether both sides have the tensor, of one shape.
    pub shape_ok: bool,
    /// Where the largest difference is, when both tensors are numbers of one shape: so that a
    /// failure that does not recur (a flaky run) still says which element and by how much.
    pub worst: Option<Worst>,
}

/// The element of the largest difference of a [`Comparison`].
#[derive(Debug, Clone, PartialEq)]
pub struct Worst {
    /// Its index, one entry per axis.
    pub index: Vec<i64>,
    /// Our value there.
    pub ours: f64,
    /// The official value there.
    pub official: f64,
}

impl Comparison {
    /// Compares two tensors (both widened to float64).
    pub fn of(name: &str, ours: &Tensor, expected: &Tensor, tolerance: Option<f64>) -> Self {
        let shape_ok = ours.size() == expected.size();
        let (max_diff, worst) = if !shape_ok {
            (f64::INFINITY, None)
        } else if ours.numel() == 0 {
            (0.0, None)
        } else {
            let ours = ours.to_kind(Kind::Double);
            let expected = expected.to_kind(Kind::Double).to_device(ours.device());
            let diff = (&ours - &expected).abs();
            // NaN in either side counts as a mismatch.
            if diff.isnan().any().int64_value(&[]) != 0 {
                (f64::NAN, None)
            } else {
                let flat = diff.argmax(None, false).int64_value(&[]);
                let index = unravel(flat, &ours.size());
                let worst = Worst { ours: ours.double_value(&index), official: expected.double_value(&index), index };
                (diff.max().double_value(&[]), Some(worst))
            }
        };
        Self { name: name.into(), max_diff, tolerance, shape_ok, worst }
    }

    /// A tensor present on one side only: always failed.
    pub fn missing(name: String) -> Self {
        Self { name, max_diff: f64::INFINITY, tolerance: Some(0.0), shape_ok: false, worst: None }
    }

    /// Within tolerance (exact ones must be 0).
    pub fn passed(&self) -> bool {
        self.shape_ok && self.max_diff <= self.tolerance.unwrap_or(0.0)
    }
}

impl fmt::Display for Comparison {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let verdict = if self.passed() { "ok" } else { "FAIL" };
        let tolerance = self.tolerance.map_or("exact".into(), |t| format!("{t:.1e}"));
        if self.shape_ok {
            write!(f, "{verdict:4} {:<60} max |Δ| {:.2e}  (tol {tolerance})", self.name, self.max_diff)?;
            match &self.worst {
                Some(w) if !self.passed() => {
                    write!(f, "  at {:?}: ours {:e}, official {:e}", w.index, w.ours, w.official)
                }
                _ => Ok(()),
            }
        } else {
            write!(f, "{verdict:4} {:<60} not comparable: missing on one side, or another shape", self.name)
        }
    }
}

/// Every comparison of a parity run.
#[derive(Debug, Default)]
pub struct Report {
    /// In the order they were made.
    pub comparisons: Vec<Comparison>,
}

impl Report {
    /// Adds comparisons.
    pub fn extend(&mut self, comparisons: impl IntoIterator<Item = Comparison>) {
        self.comparisons.extend(comparisons);
    }

    /// Whether every comparison passed (and there was at least one).
    pub fn passed(&self) -> bool {
        !self.comparisons.is_empty() && self.comparisons.iter().all(Comparison::passed)
    }

    /// Panics with the whole table unless every comparison passed (for tests).
    pub fn assert_passed(&self) {
        assert!(self.passed(), "parity failed:\n{self}");
        println!("{self}");
    }
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for c in &self.comparisons {
            writeln!(f, "{c}")?;
        }
        Ok(())
    }
}

/// Runs the fixture's batch through `model` in eval mode, as the official generator did, and
/// compares what the wrapper and the backbone compute: `hook.moving_mask`, `hook.X`,
/// `hook.C_pred_gt`, the backbone output `hook.post_out` `(k, N, S)`, the refined coefficients
/// `hook.C_pred`, the reconstruction `out.recon_traj`, the loss terms (world-space and the
/// trainer's normalised-frame form) and, after `loss.total.backward()`, every gradient in `vars`.
///
/// `model.state` must come from [`Fixture::et_state`] and `vars` must hold the official weights
/// ([`Fixture::load_backbone_weights`]).
pub fn check_model(fixture: &Fixture, model: &EigenTrajectory, vars: &VarStore) -> Result<Report> {
    let mut report = Report::default();
    let (obs, fut, sizes) = fixture.batch()?;
    let mask: Vec<bool> = model.state.space.moving_mask(obs.view());
    report.push(fixture.compare("hook.moving_mask", &Tensor::from_slice(&mask))?);
    let batch = model.prepare(obs.view(), Some(fut.view()), sizes)?;
    report.push(fixture.compare("hook.X", &batch.input.x)?);
    let c_gt = batch.future_coeffs().ok_or(et_model::Error::NoFutures)?;
    report.push(fixture.compare("hook.C_pred_gt", c_gt)?);
    let correction = tch::no_grad(|| model.backbone.forward(&batch.input, false)).map_err(et_model::Error::from)?;
    report.push(fixture.compare("hook.post_out", &correction)?);

    for var in vars.variables().values() {
        let mut grad = var.grad();
        if grad.defined() {
            let _ = grad.zero_();
        }
    }
    let output = model.forward(&batch, false)?;
    report.push(fixture.compare("hook.C_pred", &output.coeffs)?);
    report.push(fixture.compare("out.recon_traj", &output.futures)?);
    let loss = model.loss(&batch, &output).ok_or(et_model::Error::NoFutures)?;
    let trainer_loss = tch::no_grad(|| model.training_loss(&batch, false))?;
    for (name, ours, normalised) in [
        ("loss.coeff", &loss.coeff, &trainer_loss.coeff),
        ("loss.ade", &loss.ade, &trainer_loss.ade),
        ("loss.fde", &loss.fde, &trainer_loss.fde),
        ("loss.total", &loss.total, &trainer_loss.total),
    ] {
        report.push(fixture.compare(name, ours)?);
        let mut trainer = fixture.compare(name, normalised)?;
        trainer.name = format!("{name} (trainer's normalised-frame loss)");
        report.push(trainer);
    }
    loss.total.backward();
    report.extend(fixture.compare_grads(vars));
    Ok(report)
}

/// [`check_model`] for a backbone whose official weights are already in `vars`, wrapped in the
/// fixture's own descriptor state.
pub fn check_backbone(fixture: &Fixture, backbone: Box<dyn Backbone>, vars: &VarStore) -> Result<Report> {
    let model = EigenTrajectory { state: fixture.et_state()?, backbone, device: vars.device() };
    check_model(fixture, &model, vars)
}

impl Report {
    fn push(&mut self, comparison: Comparison) {
        self.comparisons.push(comparison);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_comparison_names_the_worst_element_and_both_values() {
        let official = Tensor::from_slice(&[0.0f32, 1.0, 2.0, 3.0, 4.0, 5.0]).view([2, 3]);
        let ours = Tensor::from_slice(&[0.0f32, 1.0, 2.0, 3.0, 4.5, 5.1]).view([2, 3]);
        let comparison = Comparison::of("t", &ours, &official, Some(0.2));
        assert!(!comparison.passed());
        assert_eq!(comparison.worst, Some(Worst { index: vec![1, 1], ours: 4.5, official: 4.0 }));
        assert!(comparison.to_string().ends_with("at [1, 1]: ours 4.5e0, official 4e0"), "{comparison}");
        // A passing one keeps the line short.
        assert!(!Comparison::of("t", &ours, &official, Some(1.0)).to_string().contains(" at "));
    }

    #[test]
    fn a_trace_is_checked_both_ways() {
        let fixture = Fixture::load("pecnet").expect("the pecnet fixture");
        let x = fixture.io("hook.X").expect("X");
        let invented = Tensor::zeros([1], (Kind::Float, tch::Device::Cpu));
        let trace = [("hook.X".to_string(), x), ("hook.pre.invented".to_string(), &invented)];
        let report = fixture.compare_trace(trace, &["hook.pre."]);
        let failed: Vec<&str> = report.comparisons.iter().filter(|c| !c.passed()).map(|c| c.name.as_str()).collect();
        let untraced = fixture.io_names().filter(|n| n.starts_with("hook.pre.")).count();
        assert!(untraced > 0, "the fixture has hook.pre.* tensors");
        // hook.X agrees with itself; the invented name and every untraced hook fail.
        assert_eq!(failed.len(), 1 + untraced, "{report}");
        assert!(failed.contains(&"hook.pre.invented (traced, but the fixture has no such tensor)"));
        assert!(failed.contains(&"hook.pre.mask (in the fixture, not traced)"));
        assert!(!report.passed());
    }
}
