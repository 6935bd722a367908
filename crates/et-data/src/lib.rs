//! Trajectory data for eigentraj: the `frame ped x y` reader, the reference sequence cutter and the
//! seven datasets of the EigenTrajectory paper (ETH, HOTEL, UNIV, ZARA1, ZARA2, SDD, GCS).
//!
//! ```no_run
//! use et_data::{Dataset, SequenceConfig, Split, default_data_root};
//!
//! let eth = Dataset::Eth.load(&default_data_root(), Split::Test, &SequenceConfig::default())?;
//! println!("{} scenes, {} pedestrians", eth.scenes.len(), eth.num_peds());
//! # Ok::<(), et_data::Error>(())
//! ```
//!
//! Every error names the file and, where there is one, the line and what was expected.

/// The `ndarray` this crate's API uses (0.16): depend on it through this re-export, so that your
/// arrays are the same type as ours (`cargo add ndarray` may pick an incompatible major version).
pub use ndarray;

mod batching;
mod dataset;
mod error;
mod reader;
mod sequence;

pub use batching::collated_batches;
pub use dataset::{
    Dataset, GCS_LAST_FRAME, GCS_SPLIT_FRAMES, GCS_STEP, Recording, SDD_TRAIN_FRACTION, Split, SplitData, TIME_STEP_S,
    default_data_root, read_sdd_ratios, stack_splits,
};
pub use error::{Error, Result};
pub use reader::{Row, parse_rows, read_rows};
pub use sequence::{Scene, SequenceConfig, cut_sequences, quadratic_fit_sse};
