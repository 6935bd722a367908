//! Training and evaluation of EigenTrajectory models on libtorch (CPU by default): the reference
//! recipe (§4.2), atomic and resumable checkpoints, and the test pass.

mod checkpoint;
mod config;
mod error;
mod optim;
mod trainer;

pub use checkpoint::{et_state_from_json, et_state_json};
pub use config::{Space, TrainConfig};
pub use error::{Error, Result};
pub use optim::{AdamW, Optimizer, Sgd};
pub use trainer::{
    EuclideanScene, RunOptions, TrainSummary, Trained, build_model, device, euclidean_accumulate, load_split,
    load_trained, metrics_json, prepare_scenes, train, train_epoch,
};
