//! Losses of EigenTrajectory (reference §4.1) and of the Euclidean Gaussian baselines.
//!
//! (Not run by `cargo test`: doctest binaries live outside the rpath that finds libtorch; the
//! same code runs in this crate's tests.)
//!
//! ```no_run,standalone_crate
//! use et_loss::{EtLoss, et_loss};
//! use tch::{Kind, Tensor};
//!
//! // One pedestrian, two samples: sample 1 is exact, so every winner-takes-all term is 0.
//! let gt = Tensor::ones([1, 12, 2], (Kind::Float, tch::Device::Cpu));
//! let pred = Tensor::stack(&[gt.zeros_like(), gt.copy()], 0); // (2, 1, 12, 2)
//! let c_gt = Tensor::zeros([6, 1], (Kind::Float, tch::Device::Cpu));
//! let c_hat = Tensor::zeros([6, 1, 2], (Kind::Float, tch::Device::Cpu));
//! let EtLoss { total, .. } = et_loss(&c_hat, &c_gt, &pred, &gt);
//! assert_eq!(total.double_value(&[]), 0.0);
//! ```

use tch::{Kind, Tensor};

/// The three terms and their sum.
pub struct EtLoss {
    /// `coeff + ade + fde` (or [weighted](EtLoss::weighted)). The reference replaces a NaN total by 0; check [`EtLoss::is_nan`]
    /// and skip the backward pass, which contributes the same zero gradient.
    pub total: Tensor,
    /// `mean_n min_s ‖ĉ − c‖₂` in normalised units.
    pub coeff: Tensor,
    /// `mean_n min_s mean_t ‖Ŷ − Y‖₂`.
    pub ade: Tensor,
    /// `mean_n min_s ‖Ŷ_T − Y_T‖₂`.
    pub fde: Tensor,
}

impl EtLoss {
    /// Whether the total is NaN (the reference's guard then uses 0).
    pub fn is_nan(&self) -> bool {
        self.total.double_value(&[]).is_nan()
    }

    /// The same terms with the total re-weighted; the reference's weights leave it untouched.
    pub fn weighted(self, weights: &LossWeights) -> Self {
        if *weights == LossWeights::default() {
            return self;
        }
        let total = &self.coeff * weights.coeff + &self.ade * weights.ade + &self.fde * weights.fde;
        Self { total, ..self }
    }
}

/// Weights of the three terms in `L = w·L_coeff + α·L_dist + β·L_end` (the paper's Eq. 10 with
/// α = β = 1, and the coefficient term's own weight, 1 in the paper and the reference code).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossWeights {
    /// Of `L_coeff`.
    pub coeff: f64,
    /// Of `L_dist` (the ADE term), the paper's α.
    pub ade: f64,
    /// Of `L_end` (the FDE term), the paper's β.
    pub fde: f64,
}

impl Default for LossWeights {
    fn default() -> Self {
        Self { coeff: 1.0, ade: 1.0, fde: 1.0 }
    }
}

impl LossWeights {
    /// Why these weights cannot train, if they cannot: each finite and non-negative, and some
    /// weight on a term of the predicted paths (the coefficient term alone never sees them).
    pub fn problem(&self) -> Option<String> {
        let all = [("coeff", self.coeff), ("ade", self.ade), ("fde", self.fde)];
        if let Some((name, w)) = all.iter().find(|(_, w)| !(w.is_finite() && *w >= 0.0)) {
            return Some(format!("loss weight {name} = {w}: expected a finite number ≥ 0"));
        }
        (self.ade + self.fde == 0.0).then(|| "loss weights: ade and fde cannot both be 0".into())
    }
}

/// The Euclidean norm over `dim`, with the values and gradients of libtorch's
/// `norm(2, dim)` (gradient `x / ‖x‖`, and 0 where the norm is 0), computed as a sum of squares
/// and a square root.
///
/// libtorch's own 2-norm reduction goes through a generic, unvectorised kernel that builds an
/// iterator per output element; over the 2 coordinates or k coefficients of ≈ 10⁵ outputs per
/// batch it was about half of a collated training epoch (the `norm` bench of this crate measures
/// both).
///
/// # Shapes
/// `x`: any shape → `x` without `dim`.
pub fn euclidean_norm(x: &Tensor, dim: i64) -> Tensor {
    let squares = x.square().sum_dim_intlist(&[dim][..], false, Kind::Float);
    // The square root's gradient is infinite at 0: take the root only where the sum is not 0
    // (a NaN sum stays NaN, as in libtorch's norm).
    let nonzero = squares.ne(0.0);
    squares.where_scalarother(&nonzero, 1.0).sqrt().where_scalarother(&nonzero, 0.0)
}

/// The winner-takes-all terms from distances: each term takes its own best sample.
///
/// # Shapes
/// `coeff_dist`: `(N, S)` coefficient distances; `point_errors`: `(N, T, S)` Euclidean errors.
pub fn wta_loss(coeff_dist: &Tensor, point_errors: &Tensor) -> EtLoss {
    let coeff = coeff_dist.min_dim(1, false).0.mean(Kind::Float);
    let ade = point_errors.mean_dim(&[1i64][..], false, Kind::Float).min_dim(1, false).0.mean(Kind::Float);
    let fde = point_errors.select(1, -1).min_dim(1, false).0.mean(Kind::Float);
    let total = &coeff + &ade + &fde;
    EtLoss { total, coeff, ade, fde }
}

/// EigenTrajectory's loss from world-space futures: three winner-takes-all terms.
///
/// # Shapes
/// `c_hat`: `(k, N, S)`, `c_gt`: `(k, N)`, `pred`: `(S, N, T, 2)`, `gt`: `(N, T, 2)`.
pub fn et_loss(c_hat: &Tensor, c_gt: &Tensor, pred: &Tensor, gt: &Tensor) -> EtLoss {
    let coeff_dist = euclidean_norm(&(c_hat - c_gt.unsqueeze(2)), 0); // (N, S)
    let errors = euclidean_norm(&(pred - gt.unsqueeze(0)), 3); // (S, N, T)
    wta_loss(&coeff_dist, &errors.permute([1, 2, 0]))
}

/// Per-element negative log-likelihood of displacements under bivariate Gaussians, clamped as the
/// original Social-STGCNN: `−log(max(pdf, 1e-20))`, averaged over all elements.
///
/// `params` holds the raw head outputs `(μx, μy, log σx, log σy, atanh ρ)` in its last dimension.
///
/// # Shapes
/// `params`: `(T, N, 5)`, `target`: `(T, N, 2)` → scalar.
pub fn bivariate_nll(params: &Tensor, target: &Tensor) -> Tensor {
    let (mu_x, mu_y) = (params.select(2, 0), params.select(2, 1));
    let (sx, sy, rho) = (params.select(2, 2).exp(), params.select(2, 3).exp(), params.select(2, 4).tanh());
    let dx = target.select(2, 0) - mu_x;
    let dy = target.select(2, 1) - mu_y;
    let sxsy = &sx * &sy;
    let z: Tensor = (&dx / &sx).square() + (&dy / &sy).square() - &rho * &dx * &dy * 2.0 / &sxsy;
    let neg_rho: Tensor = -rho.square() + 1.0;
    let pdf = (-z / (&neg_rho * 2.0)).exp() / (sxsy * neg_rho.sqrt() * (2.0 * std::f64::consts::PI));
    -pdf.clamp_min(1e-20).log().mean(Kind::Float)
}

/// Per-element negative log-likelihood under independent univariate Gaussians, clamped as
/// [`bivariate_nll`]: `−log(max(pdf, 1e-20))`, averaged over all elements. The head of Table 4's
/// Gaussian over future ET coefficients.
///
/// `params` holds the raw head outputs `(μ, log σ)` in its last dimension.
///
/// # Shapes
/// `params`: `(…, 2)`, `target`: `(…)` → scalar.
pub fn diagonal_gaussian_nll(params: &Tensor, target: &Tensor) -> Tensor {
    let last = params.dim() as i64 - 1;
    let (mu, sigma) = (params.select(last, 0), params.select(last, 1).exp());
    let z = ((target - mu) / &sigma).square();
    let pdf = (-z / 2.0).exp() / (sigma * (2.0 * std::f64::consts::PI).sqrt());
    -pdf.clamp_min(1e-20).log().mean(Kind::Float)
}
