//! Errors of training and evaluation.

use std::path::PathBuf;

/// What can go wrong.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A bad configuration.
    #[error("config: {0}")]
    Config(String),
    /// Loading data failed.
    #[error(transparent)]
    Data(#[from] et_data::Error),
    /// The model failed.
    #[error(transparent)]
    Model(#[from] et_model::Error),
    /// The Euclidean AgentFormer failed (its data, sizes or shapes).
    #[error(transparent)]
    Agentformer(#[from] et_agentformer::euclidean::Error),
    /// The metrics failed.
    #[error(transparent)]
    Metrics(#[from] et_metrics::Error),
    /// libtorch failed.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// The weights became NaN or infinite: stop rather than train on. (A non-finite validation
    /// metric of finite weights is recorded, never selected, and training goes on, as in the
    /// reference.)
    #[error(
        "training diverged at epoch {epoch}: the weights are not finite (mean training loss {loss}); the last good snapshot is kept"
    )]
    Diverged {
        /// The epoch (0-based).
        epoch: usize,
        /// Its mean training loss.
        loss: f64,
    },
    /// A checkpoint file is missing or unreadable.
    #[error("{path}: {message}")]
    Checkpoint {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// File system error.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

pub(crate) fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io { path: path.to_path_buf(), source }
}
