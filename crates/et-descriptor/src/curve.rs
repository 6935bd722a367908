//! The parametric curves of Table 1 (linear interpolation, Bézier, clamped B-spline) and their two
//! fits: exact linear least squares, and the official iterative fit (reference §6).

use ndarray::{Array2, Array3, ArrayView3, Axis};
use ndarray_linalg::SVD;
use rayon::prelude::*;

use crate::error::{Error, Result, check_trajectories};

/// A curve family with a fixed number of control points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Curve {
    /// The reference's 2-column basis `[t, 1 − t]` (column order kept: see [`Curve::basis`]).
    Linear,
    /// Bézier curve of the given degree (degree + 1 control points).
    Bezier {
        /// Polynomial degree, ≥ 1.
        degree: usize,
    },
    /// Clamped B-spline with `segments + 1` control points.
    BSpline {
        /// `n_curve` of the reference: control points − 1.
        segments: usize,
        /// Spline degree, `1 ≤ degree < segments`.
        degree: usize,
    },
}

impl Curve {
    /// Checks the hyper-parameters.
    pub fn validate(self) -> Result<Self> {
        let bad = |name, value: usize, reason: &str| {
            Err(Error::InvalidParameter { name, value: value.to_string(), reason: reason.into() })
        };
        match self {
            Curve::Bezier { degree: 0 } => bad("degree", 0, "a Bézier curve needs degree ≥ 1"),
            Curve::BSpline { degree: 0, .. } => bad("degree", 0, "a B-spline needs degree ≥ 1"),
            Curve::BSpline { segments, degree } if segments <= degree => {
                bad("segments", segments, "a B-spline needs more segments than its degree")
            }
            _ => Ok(self),
        }
    }

    /// Number of control points.
    pub fn num_control_points(self) -> usize {
        match self {
            Curve::Linear => 2,
            Curve::Bezier { degree } => degree + 1,
            Curve::BSpline { segments, .. } => segments + 1,
        }
    }

    /// Short label used in result files: `linear`, `bezier_D`, `bspline_N_D`.
    pub fn label(self) -> String {
        match self {
            Curve::Linear => "linear".into(),
            Curve::Bezier { degree } => format!("bezier_{degree}"),
            Curve::BSpline { segments, degree } => format!("bspline_{segments}_{degree}"),
        }
    }

    /// Basis matrix over `t = linspace(0, 1, steps)`; point `i` of a curve is `Σ_j B[i, j] · P_j`.
    ///
    /// Linear keeps the reference's column order `[t, 1 − t]`, so its first control point is the
    /// trajectory's *end*; with the chord initialisation of [`fit_official`] the iterative fit
    /// therefore starts from the reversed straight line.
    ///
    /// # Shapes
    /// → `(steps, num_control_points)`.
    pub fn basis(self, steps: usize) -> Array2<f64> {
        let ts: Vec<f64> = (0..steps).map(|i| if steps > 1 { i as f64 / (steps - 1) as f64 } else { 0.0 }).collect();
        let n = self.num_control_points();
        let mut b = Array2::zeros((steps, n));
        for (i, &t) in ts.iter().enumerate() {
            match self {
                Curve::Linear => {
                    b[[i, 0]] = t;
                    b[[i, 1]] = 1.0 - t;
                }
                Curve::Bezier { degree } => {
                    for j in 0..=degree {
                        b[[i, j]] = binomial(degree, j) * t.powi(j as i32) * (1.0 - t).powi((degree - j) as i32);
                    }
                }
                Curve::BSpline { segments, degree } => {
                    let knots = clamped_knots(segments, degree);
                    for (j, value) in bspline_basis(&knots, degree, n, t).into_iter().enumerate() {
                        b[[i, j]] = value;
                    }
                }
            }
        }
        b
    }

    /// Least-squares approximation of every trajectory: the orthogonal projection of each coordinate
    /// series onto the basis' column space.
    ///
    /// # Shapes
    /// `trajs`: `(N, T, 2)` → `(N, T, 2)`.
    pub fn fit_least_squares(self, trajs: ArrayView3<f64>) -> Result<Array3<f64>> {
        check_trajectories("trajectories", trajs.shape(), None)?;
        let steps = trajs.shape()[1];
        let (u, sigma, _) = self.validate()?.basis(steps).svd(true, false)?;
        let u = u.expect("U was requested");
        let tol = sigma.first().copied().unwrap_or(0.0) * 1e-12 * steps as f64;
        let rank = sigma.iter().filter(|&&s| s > tol).count();
        let u = u.slice(ndarray::s![.., ..rank]);
        let hat = u.dot(&u.t());
        let mut out = Array3::zeros(trajs.raw_dim());
        for (mut o, x) in out.axis_iter_mut(Axis(0)).zip(trajs.axis_iter(Axis(0))) {
            o.assign(&hat.dot(&x));
        }
        Ok(out)
    }
}

fn binomial(n: usize, k: usize) -> f64 {
    (0..k).fold(1.0, |acc, i| acc * (n - i) as f64 / (i + 1) as f64)
}

/// Clamped knot vector of the reference: `degree` zeros, `linspace(0, 1, segments − degree + 2)`,
/// `degree` ones.
fn clamped_knots(segments: usize, degree: usize) -> Vec<f64> {
    let inner = segments - degree + 2;
    let mut knots = vec![0.0; degree];
    knots.extend((0..inner).map(|i| i as f64 / (inner - 1) as f64));
    knots.extend(std::iter::repeat_n(1.0, degree));
    knots
}

/// All `n` B-spline basis functions at `t` by the Cox–de Boor recursion. Like SciPy's `BSpline`,
/// the right end `t = 1` belongs to the last non-empty knot span.
fn bspline_basis(knots: &[f64], degree: usize, n: usize, t: f64) -> Vec<f64> {
    let last_span = (0..knots.len() - 1).rev().find(|&i| knots[i] < knots[i + 1]).unwrap_or(0);
    let span = (0..knots.len() - 1).find(|&i| knots[i] <= t && t < knots[i + 1]).unwrap_or(last_span);
    // Degree-0 functions, then raise the degree.
    let mut values: Vec<f64> = (0..knots.len() - 1).map(|i| if i == span { 1.0 } else { 0.0 }).collect();
    for p in 1..=degree {
        let next: Vec<f64> = (0..knots.len() - 1 - p)
            .map(|i| {
                let left = knots[i + p] - knots[i];
                let right = knots[i + p + 1] - knots[i + 1];
                let a = if left > 0.0 { (t - knots[i]) / left * values[i] } else { 0.0 };
                let b = if right > 0.0 { (knots[i + p + 1] - t) / right * values[i + 1] } else { 0.0 };
                a + b
            })
            .collect();
        values = next;
    }
    values.truncate(n);
    values
}

/// Settings of the official iterative fit (`script/descriptor_evaluation.py` of the reference).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OfficialFit {
    /// Adam iterations (100,000 in the reference).
    pub iterations: usize,
    /// Adam learning rate (1e-4).
    pub lr: f32,
}

impl Default for OfficialFit {
    fn default() -> Self {
        Self { iterations: 100_000, lr: 1e-4 }
    }
}

const BETA1: f32 = 0.9;
const BETA2: f32 = 0.999;
const EPS: f32 = 1e-8;
/// Pedestrians advanced together, one per SIMD lane.
const LANES: usize = 8;
/// Lane groups per work unit. Fixed, so the loss sums (and so the chosen iteration) do not depend
/// on the number of threads.
const GROUPS_PER_CHUNK: usize = 8;

type Lanes = [f32; LANES];

/// `LANES` pedestrians' state in the official fit, float32 like the reference. Padding lanes hold
/// an all-zero trajectory, which stays at zero loss and zero gradient.
#[derive(Clone)]
struct LaneGroup {
    /// `(T·2)` rows of interleaved x, y.
    traj: Vec<Lanes>,
    /// `(P·2)` rows each of control points, accumulated gradient and Adam moments.
    cp: Vec<Lanes>,
    grad: Vec<Lanes>,
    m: Vec<Lanes>,
    v: Vec<Lanes>,
}

impl LaneGroup {
    /// Control points evenly spaced on the chord, accumulated as the reference does.
    fn new(traj: Vec<Lanes>, ncp: usize) -> Self {
        let steps = traj.len() / 2;
        let mut cp = vec![[0.0; LANES]; ncp * 2];
        for d in 0..2 {
            let (first, last) = (traj[d], traj[2 * (steps - 1) + d]);
            cp[d] = first;
            for i in 1..ncp {
                for l in 0..LANES {
                    cp[2 * i + d][l] = cp[2 * (i - 1) + d][l] + (last[l] - first[l]) / (ncp - 1) as f32;
                }
            }
        }
        let zeros = vec![[0.0; LANES]; ncp * 2];
        Self { traj, cp, grad: zeros.clone(), m: zeros.clone(), v: zeros }
    }

    /// One Adam iteration; writes the reconstruction before the step into `recon` and returns
    /// the summed point distances of the group.
    fn iterate(&mut self, basis: &[f32], scale: f32, lr: f32, step: i32, recon: &mut [Lanes]) -> f64 {
        let ncp = self.cp.len() / 2;
        let mut loss = [0.0f32; LANES];
        for t in 0..self.traj.len() / 2 {
            let row = &basis[t * ncp..(t + 1) * ncp];
            let (mut x, mut y) = ([0.0f32; LANES], [0.0f32; LANES]);
            for (j, &b) in row.iter().enumerate() {
                for l in 0..LANES {
                    x[l] += b * self.cp[2 * j][l];
                    y[l] += b * self.cp[2 * j + 1][l];
                }
            }
            let (mut gx, mut gy) = ([0.0f32; LANES], [0.0f32; LANES]);
            for l in 0..LANES {
                let (dx, dy) = (x[l] - self.traj[2 * t][l], y[l] - self.traj[2 * t + 1][l]);
                let dist = (dx * dx + dy * dy).sqrt();
                loss[l] += dist;
                let inv = if dist > 0.0 { scale / dist } else { 0.0 };
                gx[l] = dx * inv;
                gy[l] = dy * inv;
            }
            recon[2 * t] = x;
            recon[2 * t + 1] = y;
            for (j, &b) in row.iter().enumerate() {
                for l in 0..LANES {
                    self.grad[2 * j][l] += b * gx[l];
                    self.grad[2 * j + 1][l] += b * gy[l];
                }
            }
        }
        // PyTorch's Adam: bias corrections in double precision, moments in float32.
        let step_size = (f64::from(lr) / (1.0 - f64::from(BETA1).powi(step))) as f32;
        let bias2_sqrt = (1.0 - f64::from(BETA2).powi(step)).sqrt() as f32;
        for i in 0..self.cp.len() {
            for l in 0..LANES {
                let g = self.grad[i][l];
                self.m[i][l] = BETA1 * self.m[i][l] + (1.0 - BETA1) * g;
                self.v[i][l] = BETA2 * self.v[i][l] + (1.0 - BETA2) * g * g;
                let denom = self.v[i][l].sqrt() / bias2_sqrt + EPS;
                self.cp[i][l] -= step_size * self.m[i][l] / denom;
            }
        }
        loss.iter().map(|&d| f64::from(d)).sum()
    }
}

/// The reference's iterative curve fit, reproduced faithfully (reference §6):
/// control points start evenly spaced on the chord from the first to the last point; the loss is
/// the mean L2 distance over all pedestrians and steps; Adam(lr, β = (0.9, 0.999), ε = 1e-8) in
/// float32; **the gradient is never reset**, so each step uses the sum of all gradients so far; the
/// reconstruction of the iteration with the lowest loss (taken before its step) is returned.
///
/// Pedestrians only interact through the loss normalisation and the choice of the best iteration,
/// so chunks of pedestrians advance independently for a block of iterations, keeping each
/// iteration's reconstruction; the block's totals then tell whether one of them is the new best.
///
/// # Shapes
/// `trajs`: `(N, T, 2)` → `(N, T, 2)`.
pub fn fit_official(curve: Curve, trajs: ArrayView3<f64>, settings: OfficialFit) -> Result<Array3<f64>> {
    /// Iterations between synchronisations.
    const BLOCK: usize = 32;
    check_trajectories("trajectories", trajs.shape(), None)?;
    let (n, steps, _) = trajs.dim();
    if n == 0 {
        return Err(Error::Empty(0));
    }
    let basis: Vec<f32> = curve.validate()?.basis(steps).iter().map(|&b| b as f32).collect();
    let ncp = curve.num_control_points();
    let scale = 1.0 / (n * steps) as f32;
    let rows = steps * 2;
    let groups: Vec<LaneGroup> = (0..n.div_ceil(LANES))
        .map(|g| {
            let mut traj = vec![[0.0f32; LANES]; rows];
            let peds = trajs.slice(ndarray::s![g * LANES..n.min((g + 1) * LANES), .., ..]);
            for (l, ped) in peds.outer_iter().enumerate() {
                for (row, &v) in traj.iter_mut().zip(ped.iter()) {
                    row[l] = v as f32;
                }
            }
            LaneGroup::new(traj, ncp)
        })
        .collect();
    let mut chunks: Vec<Vec<LaneGroup>> = groups.chunks(GROUPS_PER_CHUNK).map(<[_]>::to_vec).collect();
    // Per chunk: the reconstructions of every iteration of the current block.
    let mut history: Vec<Vec<Lanes>> = chunks.iter().map(|c| vec![[0.0; LANES]; BLOCK * c.len() * rows]).collect();
    let mut best_recon: Vec<Lanes> = vec![[0.0; LANES]; groups.len() * rows];
    let mut best_loss = f64::INFINITY;

    for block_start in (0..settings.iterations).step_by(BLOCK) {
        let len = BLOCK.min(settings.iterations - block_start);
        let losses: Vec<Vec<f64>> = chunks
            .par_iter_mut()
            .zip(history.par_iter_mut())
            .map(|(chunk, history)| {
                (0..len)
                    .map(|i| {
                        let step = (block_start + i + 1) as i32;
                        let slot = &mut history[i * chunk.len() * rows..(i + 1) * chunk.len() * rows];
                        chunk
                            .iter_mut()
                            .zip(slot.chunks_mut(rows))
                            .map(|(g, recon)| g.iterate(&basis, scale, settings.lr, step, recon))
                            .sum()
                    })
                    .collect()
            })
            .collect();
        let mut best_in_block = None;
        for i in 0..len {
            let total: f64 = losses.iter().map(|c| c[i]).sum();
            if total < best_loss {
                best_loss = total;
                best_in_block = Some(i);
            }
        }
        if let Some(i) = best_in_block {
            let mut offset = 0;
            for (chunk, history) in chunks.iter().zip(&history) {
                let size = chunk.len() * rows;
                best_recon[offset..offset + size].copy_from_slice(&history[i * size..(i + 1) * size]);
                offset += size;
            }
        }
    }
    Ok(Array3::from_shape_fn((n, steps, 2), |(p, t, d)| {
        f64::from(best_recon[(p / LANES) * rows + 2 * t + d][p % LANES])
    }))
}
