//! The truncated SVD basis: the top-k left singular vectors of a matrix whose columns are flattened
//! trajectories (reference §2.3), with projection and reconstruction.

use ndarray::{Array2, Array3, ArrayView2, ArrayView3, Axis, s};
use ndarray_linalg::SVD;

use crate::error::{Error, Result, check_trajectories};

/// Flattens trajectories into matrix columns, interleaving x and y per step: `[x₁, y₁, x₂, y₂, …]`.
///
/// # Shapes
/// `(N, T, 2)` → `(2T, N)`.
pub fn flatten(trajs: ArrayView3<f64>) -> Array2<f64> {
    let (n, t, d) = trajs.dim();
    trajs
        .as_standard_layout()
        .into_shape_with_order((n, t * d))
        .expect("a standard-layout array reshapes")
        .reversed_axes()
        .to_owned()
}

/// Inverse of [`flatten`].
///
/// # Shapes
/// `(2T, N)` → `(N, T, 2)`.
pub fn unflatten(columns: ArrayView2<f64>) -> Array3<f64> {
    let (d, n) = columns.dim();
    columns
        .t()
        .as_standard_layout()
        .into_shape_with_order((n, d / 2, 2))
        .expect("a standard-layout array reshapes")
        .to_owned()
}

/// An orthonormal basis `U_k` of the dominant subspace of a set of flattened trajectories.
///
/// ```
/// use et_descriptor::TruncatedBasis;
/// use ndarray::array;
///
/// // Three 2-step trajectories as columns (4 × 3); their dominant direction.
/// let m = array![[1.0, 2.0, 3.0], [0.0, 0.0, 0.0], [2.0, 4.0, 6.0], [0.0, 0.0, 0.0]];
/// let basis = TruncatedBasis::fit(m.view(), 1)?;
/// let back = basis.reconstruct(basis.project(m.view())?.view())?;
/// assert!((&back - &m).iter().all(|e| e.abs() < 1e-12));
/// # Ok::<(), et_descriptor::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct TruncatedBasis {
    u: Array2<f64>,
    singular_values: Vec<f64>,
}

impl TruncatedBasis {
    /// Fits `U_k` by a reduced SVD of `matrix` (no mean-centring). Each singular vector's sign is
    /// fixed so that its entry of largest magnitude is positive, so the basis does not depend on
    /// the LAPACK build.
    ///
    /// # Shapes
    /// `matrix`: `(D, N)` → basis `(D, k)`, `1 ≤ k ≤ D`.
    pub fn fit(matrix: ArrayView2<f64>, k: usize) -> Result<Self> {
        let (d, n) = matrix.dim();
        if n == 0 {
            return Err(Error::Empty(n));
        }
        if k == 0 || k > d {
            return Err(Error::InvalidParameter {
                name: "k",
                value: k.to_string(),
                reason: format!("must be in 1..={d} for {d}-dimensional trajectories"),
            });
        }
        let (u, sigma, _) = matrix.to_owned().svd(true, false)?;
        let mut u = u.expect("U was requested").slice(s![.., ..k]).to_owned();
        for mut column in u.axis_iter_mut(Axis(1)) {
            let pivot = column.iter().copied().reduce(|a, b| if b.abs() > a.abs() { b } else { a }).unwrap_or(1.0);
            if pivot < 0.0 {
                column.mapv_inplace(|v| -v);
            }
        }
        let mut singular_values = sigma.to_vec();
        singular_values.resize(d.min(n).max(k), 0.0);
        singular_values.truncate(k);
        Ok(Self { u, singular_values })
    }

    /// Builds a basis from stored singular vectors (e.g. a checkpoint). The columns are used as given.
    ///
    /// # Shapes
    /// `u`: `(D, k)`.
    pub fn from_vectors(u: Array2<f64>) -> Self {
        let k = u.ncols();
        Self { u, singular_values: vec![f64::NAN; k] }
    }

    /// The singular vectors.
    ///
    /// # Shapes
    /// `(D, k)`.
    pub fn vectors(&self) -> ArrayView2<'_, f64> {
        self.u.view()
    }

    /// The k leading singular values (NaN when built from stored vectors).
    pub fn singular_values(&self) -> &[f64] {
        &self.singular_values
    }

    /// Rank k.
    pub fn k(&self) -> usize {
        self.u.ncols()
    }

    /// Dimension D = 2T of the flattened trajectories.
    pub fn dim(&self) -> usize {
        self.u.nrows()
    }

    /// The same basis truncated to its first `k` vectors.
    pub fn truncated(&self, k: usize) -> Result<Self> {
        if k == 0 || k > self.k() {
            return Err(Error::InvalidParameter {
                name: "k",
                value: k.to_string(),
                reason: format!("must be in 1..={}", self.k()),
            });
        }
        Ok(Self { u: self.u.slice(s![.., ..k]).to_owned(), singular_values: self.singular_values[..k].to_vec() })
    }

    /// Coefficients `C = U_kᵀ X`.
    ///
    /// # Shapes
    /// `columns`: `(D, N)` → `(k, N)`.
    pub fn project(&self, columns: ArrayView2<f64>) -> Result<Array2<f64>> {
        if columns.nrows() != self.dim() {
            return Err(Error::Shape {
                what: "flattened trajectories",
                expected: format!("({}, N)", self.dim()),
                got: columns.shape().to_vec(),
            });
        }
        Ok(self.u.t().dot(&columns))
    }

    /// Flattened trajectories `U_k C`.
    ///
    /// # Shapes
    /// `coeffs`: `(k, N)` → `(D, N)`.
    pub fn reconstruct(&self, coeffs: ArrayView2<f64>) -> Result<Array2<f64>> {
        if coeffs.nrows() != self.k() {
            return Err(Error::Shape {
                what: "coefficients",
                expected: format!("({}, N)", self.k()),
                got: coeffs.shape().to_vec(),
            });
        }
        Ok(self.u.dot(&coeffs))
    }

    /// Projects trajectories and rebuilds them: the rank-k approximation of each.
    ///
    /// # Shapes
    /// `trajs`: `(N, T, 2)` with `2T = D` → `(N, T, 2)`.
    pub fn approximate(&self, trajs: ArrayView3<f64>) -> Result<Array3<f64>> {
        check_trajectories("trajectories", trajs.shape(), Some(self.dim() / 2))?;
        let coeffs = self.project(flatten(trajs).view())?;
        Ok(unflatten(self.reconstruct(coeffs.view())?.view()))
    }
}
