//! Errors of the descriptor crate.

/// What can go wrong when fitting or applying a descriptor.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An array does not have the shape the operation needs.
    #[error("shape mismatch in {what}: expected {expected}, got {got:?}")]
    Shape {
        /// Which argument.
        what: &'static str,
        /// The expected shape, in words.
        expected: String,
        /// The actual shape.
        got: Vec<usize>,
    },
    /// A hyper-parameter is out of range.
    #[error("invalid parameter {name} = {value}: {reason}")]
    InvalidParameter {
        /// Parameter name.
        name: &'static str,
        /// Its value, formatted.
        value: String,
        /// Why it is rejected.
        reason: String,
    },
    /// Too few trajectories to fit a basis.
    #[error("cannot fit a descriptor on {0} trajectories")]
    Empty(usize),
    /// The LAPACK call failed.
    #[error("SVD failed: {0}")]
    Linalg(#[from] ndarray_linalg::error::LinalgError),
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Checks that `shape` is `(_, t, 2)` (any `t` when `t` is `None`).
pub(crate) fn check_trajectories(what: &'static str, shape: &[usize], t: Option<usize>) -> Result<()> {
    let ok = shape.len() == 3 && shape[2] == 2 && t.is_none_or(|t| shape[1] == t);
    if ok {
        Ok(())
    } else {
        Err(Error::Shape {
            what,
            expected: match t {
                Some(t) => format!("(N, {t}, 2)"),
                None => "(N, T, 2)".into(),
            },
            got: shape.to_vec(),
        })
    }
}
