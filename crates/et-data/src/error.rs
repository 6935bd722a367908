//! Errors of the loaders: every variant names the file and, where there is one, the line.

use std::path::PathBuf;

/// Everything that can go wrong while reading or cutting trajectory data.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file or folder could not be read.
    #[error("{path}: cannot read: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The operating-system error.
        source: std::io::Error,
    },
    /// A line of a data file is not what its format requires.
    #[error("{path}:{line}: expected {expected}, found {found:?}")]
    Malformed {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What the format requires at that place.
        expected: String,
        /// The offending text.
        found: String,
    },
    /// A pedestrian appears twice in the same frame.
    #[error("{path}:{line}: pedestrian {ped} appears twice in frame {frame} (first at line {first_line})")]
    DuplicateRow {
        /// The file.
        path: PathBuf,
        /// 1-based line number of the second occurrence.
        line: usize,
        /// 1-based line number of the first occurrence.
        first_line: usize,
        /// Frame id.
        frame: f64,
        /// Pedestrian id.
        ped: f64,
    },
    /// A split produced no sequence at all, so nothing downstream could use it.
    #[error("{path}: split is empty: expected at least one {expected}")]
    EmptySplit {
        /// The split's folder.
        path: PathBuf,
        /// What was missing (data files, or qualifying sequences).
        expected: String,
    },
    /// A dataset or split name that is not known.
    #[error("unknown {what} {name:?}; expected one of {expected}")]
    UnknownName {
        /// "dataset" or "split".
        what: &'static str,
        /// The name given.
        name: String,
        /// The accepted names.
        expected: String,
    },
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
