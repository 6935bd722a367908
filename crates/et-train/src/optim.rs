//! Optimizers with inspectable state (PyTorch's updates, so a checkpoint can hold the moments and
//! a resumed run continues exactly), and global-norm gradient clipping.

mod fused;

use tch::{Kind, Tensor};

/// What the trainer needs of an optimizer.
pub trait Optimizer {
    /// Zeroes every gradient.
    fn zero_grad(&mut self);
    /// One update with learning rate `lr`.
    fn step(&mut self, lr: f64);
    /// Rescales gradients to a global L2 norm of at most `max_norm`; returns the norm before.
    fn clip_grad_norm(&mut self, max_norm: f64) -> f64;
    /// State to checkpoint.
    fn state(&self) -> Vec<(String, Tensor)>;
    /// Restores [`state`](Self::state); returns the names that were missing.
    fn load_state(&mut self, state: &[(String, Tensor)]) -> Vec<String>;
}

fn zero_grads(params: &mut [(String, Tensor)]) {
    for (_, p) in params {
        let mut g = p.grad();
        if g.defined() {
            let _ = g.zero_();
        }
    }
}

/// Like `torch.nn.utils.clip_grad_norm_`.
fn clip_grads(params: &[(String, Tensor)], max_norm: f64) -> f64 {
    let grads: Vec<Tensor> = params.iter().map(|(_, p)| p.grad()).filter(Tensor::defined).collect();
    let square_norm =
        |g: &Tensor| fused::sum_of_squares(g).unwrap_or_else(|| g.square().sum(Kind::Double).double_value(&[]));
    let total = grads.iter().map(square_norm).sum::<f64>().sqrt();
    let coef = max_norm / (total + 1e-6);
    if coef < 1.0 {
        for mut g in grads {
            let _ = g.g_mul_scalar_(coef);
        }
    }
    total
}

/// Plain SGD (no momentum, no weight decay): the Euclidean Social-STGCNN recipe.
pub struct Sgd {
    params: Vec<(String, Tensor)>,
}

impl Sgd {
    /// Over the trainable variables.
    pub fn new(params: Vec<(String, Tensor)>) -> Self {
        Self { params }
    }
}

impl Optimizer for Sgd {
    fn zero_grad(&mut self) {
        zero_grads(&mut self.params);
    }
    fn step(&mut self, lr: f64) {
        tch::no_grad(|| {
            for (_, p) in &mut self.params {
                let g = p.grad();
                if g.defined() {
                    let _ = p.g_sub_(&(g * lr));
                }
            }
        });
    }
    fn clip_grad_norm(&mut self, max_norm: f64) -> f64 {
        clip_grads(&self.params, max_norm)
    }
    fn state(&self) -> Vec<(String, Tensor)> {
        vec![("stateless".to_string(), Tensor::from_slice(&[0i64]))]
    }
    fn load_state(&mut self, _: &[(String, Tensor)]) -> Vec<String> {
        Vec::new()
    }
}

/// PyTorch's β₁, β₂ and ε with one step's scalars.
fn adam_constants(step_size: f64, bias2_sqrt: f64, decay: f64) -> fused::AdamConstants {
    fused::AdamConstants { beta1: BETA1, beta2: BETA2, eps: EPS, step_size, bias2_sqrt, decay }
}

/// One parameter's Adam update, in place, with PyTorch's single-tensor arithmetic:
/// `θ ← decay · θ` (AdamW's `mul_`), `m ← m + (1 − β₁)(g − m)` (its `lerp_`),
/// `v ← β₂·v + (1 − β₂)·g²`, `θ ← θ − step_size · m / (√v / bias2_sqrt + ε)`.
///
/// The update is memory-bound: on contiguous CPU tensors of one float kind it is a single fused
/// pass over θ, m, v and g ([`fused`]); otherwise (CUDA, mixed kinds) libtorch's in-place ops.
fn adam_update(p: &mut Tensor, m: &mut Tensor, v: &mut Tensor, g: &Tensor, constants: &fused::AdamConstants) {
    if fused::adam(p, m, v, g, constants) {
        return;
    }
    let fused::AdamConstants { step_size, bias2_sqrt, decay, .. } = *constants;
    if decay != 1.0 {
        let _ = p.g_mul_scalar_(decay);
    }
    let _ = m.lerp_(g, 1.0 - BETA1);
    let _ = v.g_mul_scalar_(BETA2).addcmul_(g, &(g * (1.0 - BETA2)));
    // tch's addcdiv_ has no `value`: the step's sign and size go into the denominator.
    let mut denom = v.sqrt();
    let _ = denom.g_div_scalar_(bias2_sqrt).g_add_scalar_(EPS).g_div_scalar_(-step_size);
    let _ = p.addcdiv_(m, &denom);
}

/// PyTorch's `AdamW` (β = (0.9, 0.999), ε = 1e-8, decoupled weight decay).
pub struct AdamW {
    params: Vec<(String, Tensor)>,
    exp_avg: Vec<Tensor>,
    exp_avg_sq: Vec<Tensor>,
    /// Optimizer steps taken.
    pub step: i64,
    weight_decay: f64,
}

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-8;

impl AdamW {
    /// Over the trainable variables, in name order.
    pub fn new(mut params: Vec<(String, Tensor)>, weight_decay: f64) -> Self {
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let exp_avg = params.iter().map(|(_, p)| p.zeros_like()).collect();
        let exp_avg_sq = params.iter().map(|(_, p)| p.zeros_like()).collect();
        Self { params, exp_avg, exp_avg_sq, step: 0, weight_decay }
    }
}

impl Optimizer for AdamW {
    fn zero_grad(&mut self) {
        zero_grads(&mut self.params);
    }

    fn clip_grad_norm(&mut self, max_norm: f64) -> f64 {
        clip_grads(&self.params, max_norm)
    }

    /// Parameters without a gradient are skipped, as PyTorch does.
    fn step(&mut self, lr: f64) {
        self.step += 1;
        let bias1 = 1.0 - BETA1.powi(self.step as i32);
        let bias2_sqrt = (1.0 - BETA2.powi(self.step as i32)).sqrt();
        tch::no_grad(|| {
            for (((_, p), m), v) in self.params.iter_mut().zip(&mut self.exp_avg).zip(&mut self.exp_avg_sq) {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                adam_update(p, m, v, &g, &adam_constants(lr / bias1, bias2_sqrt, 1.0 - lr * self.weight_decay));
            }
        });
    }

    /// The moments, named `exp_avg.<param>` / `exp_avg_sq.<param>`, plus the step count.
    fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = vec![("step".to_string(), Tensor::from_slice(&[self.step]))];
        for (((name, _), m), v) in self.params.iter().zip(&self.exp_avg).zip(&self.exp_avg_sq) {
            out.push((format!("exp_avg.{name}"), m.shallow_clone()));
            out.push((format!("exp_avg_sq.{name}"), v.shallow_clone()));
        }
        out
    }

    fn load_state(&mut self, state: &[(String, Tensor)]) -> Vec<String> {
        let find = |key: &str| state.iter().find(|(n, _)| n == key).map(|(_, t)| t);
        let mut missing = Vec::new();
        // A tensor of another shape or kind counts as missing (`copy_` would panic, or broadcast).
        match find("step").filter(|t| t.numel() == 1).and_then(|t| t.f_int64_value(&[0]).ok()) {
            Some(step) if step >= 0 => self.step = step,
            _ => missing.push("step".into()),
        }
        for (((name, _), m), v) in self.params.iter().zip(&mut self.exp_avg).zip(&mut self.exp_avg_sq) {
            for (prefix, target) in [("exp_avg", &mut *m), ("exp_avg_sq", &mut *v)] {
                let key = format!("{prefix}.{name}");
                match find(&key).filter(|t| t.size() == target.size() && t.kind() == target.kind()) {
                    Some(t) if tch::no_grad(|| target.f_copy_(t)).is_ok() => {}
                    _ => missing.push(key),
                }
            }
        }
        missing
    }
}

/// PyTorch's `Adam` (`torch.optim.Adam`, β = (0.9, 0.999), ε = 1e-8, no AMSGrad) with
/// **coupled** L2 weight decay: the decay is added to the gradient, `g ← g + wd·θ`, *before* the
/// moments, so it is rescaled by the adaptive denominator (unlike [`AdamW`], which shrinks the
/// weights directly). The Euclidean SGCN recipe (euclidean-baselines.md §2.3). Per step t, for
/// every parameter with a gradient (the others are skipped, as PyTorch does; the stored gradient
/// itself is left as it is):
/// - `m ← β₁·m + (1 − β₁)·g`, `v ← β₂·v + (1 − β₂)·g²`;
/// - `θ ← θ − lr/(1 − β₁ᵗ) · m / (√v / √(1 − β₂ᵗ) + ε)`.
///
/// Its state (the moments and the step count) has [`AdamW`]'s names and format.
pub struct Adam {
    /// The parameters, moments and step count, in [`AdamW`]'s layout (its own decay unused).
    moments: AdamW,
    weight_decay: f64,
}

impl Adam {
    /// Over the trainable variables, in name order, with L2 coefficient `weight_decay`.
    pub fn new(params: Vec<(String, Tensor)>, weight_decay: f64) -> Self {
        Self { moments: AdamW::new(params, 0.0), weight_decay }
    }

    /// Optimizer steps taken.
    pub fn steps(&self) -> i64 {
        self.moments.step
    }
}

impl Optimizer for Adam {
    fn zero_grad(&mut self) {
        self.moments.zero_grad();
    }

    fn clip_grad_norm(&mut self, max_norm: f64) -> f64 {
        self.moments.clip_grad_norm(max_norm)
    }

    fn step(&mut self, lr: f64) {
        let state = &mut self.moments;
        state.step += 1;
        let t = i32::try_from(state.step).unwrap_or(i32::MAX);
        let bias1 = 1.0 - BETA1.powi(t);
        let bias2_sqrt = (1.0 - BETA2.powi(t)).sqrt();
        let weight_decay = self.weight_decay;
        tch::no_grad(|| {
            for (((_, p), m), v) in state.params.iter_mut().zip(&mut state.exp_avg).zip(&mut state.exp_avg_sq) {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let g = if weight_decay != 0.0 { g + &*p * weight_decay } else { g };
                adam_update(p, m, v, &g, &adam_constants(lr / bias1, bias2_sqrt, 1.0));
            }
        });
    }

    /// [`AdamW`]'s: `step`, `exp_avg.<param>`, `exp_avg_sq.<param>`.
    fn state(&self) -> Vec<(String, Tensor)> {
        self.moments.state()
    }

    fn load_state(&mut self, state: &[(String, Tensor)]) -> Vec<String> {
        self.moments.load_state(state)
    }
}
