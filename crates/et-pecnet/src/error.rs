//! Errors of the original (Euclidean) PECNet.

/// What can go wrong building or running [`EuclideanPecnet`](crate::EuclideanPecnet).
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Sizes, windows or scales that cannot make a model.
    #[error("pecnet (Euclidean): {0}")]
    Config(String),
    /// A tensor of the wrong shape or kind.
    #[error(transparent)]
    Shape(#[from] et_backbone::Error),
    /// A training forward or the test protocol was asked of an input built without its future.
    #[error("pecnet (Euclidean): the {0} needs the ground-truth future (an input built with `fut`)")]
    NoFuture(&'static str),
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
