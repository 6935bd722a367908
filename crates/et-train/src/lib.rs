//! Training and evaluation of EigenTrajectory models on libtorch (CPU by default): the reference
//! recipe (§4.2), atomic and resumable checkpoints, and the test pass.
//!
//! (Compiled, not run, by `cargo test`: doctest binaries live outside the rpath that finds
//! libtorch; the crate's tests run the same calls.)
//!
//! ```no_run,standalone_crate
//! use et_train::{RunOptions, TrainConfig, load_trained, train};
//!
//! let config = TrainConfig { dataset: "zara1".into(), num_epochs: 2, ..TrainConfig::default() };
//! let summary = train(&config, "runs/zara1".as_ref(), &RunOptions::default())?; // rerun to resume
//! let metrics = load_trained("runs/zara1/best".as_ref(), tch::Device::Cpu)?.test(None)?.mean();
//! println!("{} epochs, test ADE {:.3} FDE {:.3}", summary.epochs, metrics.ade, metrics.fde);
//! # Ok::<(), et_train::Error>(())
//! ```

mod agentformer;
mod checkpoint;
mod config;
mod error;
mod et_input;
mod euclidean;
mod lock;
mod optim;
mod record;
mod state_cache;
mod trainer;

// libtorch_cpu ahead of OpenBLAS in every binary with et-train. libtorch_cpu exports the BLAS of
// the MKL it bundles (`sgemm_`, `sgemv_`, `dgemm_`, …) and calls it through those exported names;
// OpenBLAS (et-descriptor's SVD, `dgesvd_`) defines them too, and the dynamic linker binds them
// to the first NEEDED library that has them. The NEEDED order follows the `-l` order of the link
// line, i.e. the crate order: with et-agentformer in et-train, `-lopenblas` came before
// `-ltorch_cpu`, libtorch's convolutions and matmuls ran on OpenBLAS's sgemm instead of MKL's,
// and training rounded differently (the committed stgcnn-euclidean-zara1 epoch no longer
// retraced exactly). Naming torch_cpu here puts it at et-train's place, before all of its
// dependencies; OpenBLAS still serves `dgesvd_`, which libtorch_cpu lacks.
#[allow(unsafe_code)]
#[link(name = "torch_cpu")]
unsafe extern "C" {}

pub use agentformer::{
    AgentformerRun, AgentformerStage, EuclideanAgentformer, REDUCED_LABEL, agentformer_label, agentformer_reductions,
};
pub use checkpoint::{et_state_from_json, et_state_json};
pub use config::{Anchoring, Batching, GaussianOutput, InputSpace, OutputFrame, Space, TrainConfig};
pub use error::{Error, Result};
pub use euclidean::{
    BatchLoss, EUCLIDEAN_RECIPES, EuclideanModel, EuclideanRecipe, EuclideanScene, Forecast, NormalisedObservation,
    OptimizerKind, PECNET_VAL_PEDS, ProtocolMetrics, Schedule, accumulation_groups, build_euclidean,
    euclidean_accumulate, gaussian_group_loss, pecnet_data_scale, recipe as euclidean_recipe,
    recipe_of as euclidean_recipe_of, sample_paths,
};
pub use lock::lock_holder;
pub use optim::{Adam, AdamW, Optimizer, Sgd};
pub use record::{EpochRecord, Invocation, RECORD_VERSION, RunRecord};
pub use state_cache::{CacheOutcome, StateCache};
pub use trainer::{
    NoiseTarget, ObsNoise, RunOptions, ScenePrediction, TrainSummary, Trained, build_model, device, load_split,
    load_split_with, load_trained, prepare_collated, prepare_scenes, select_pedestrians, to_model_units, train,
    train_collated_epoch, train_epoch,
};
