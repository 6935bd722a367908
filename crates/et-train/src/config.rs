//! The training configuration: the official JSON keys, checked.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Which space the backbone works in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Space {
    /// EigenTrajectory: ET coefficients and anchors.
    Et,
    /// The backbone's original coordinate-space model.
    Euclidean,
}

pub use et_registry::Batching;

/// Every key of the official configs (`eigentrajectory-<baseline>-<scene>.json`), plus `seed`,
/// `space`, `batching`, `backbone` (the backbone's typed sizes) and `data_dir`. Unknown keys are an error; missing keys take the official defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// eth, hotel, univ, zara1, zara2, sdd, gcs.
    pub dataset: String,
    /// Ignored: the data comes from `data_dir` (kept so official configs load).
    pub dataset_dir: Option<String>,
    /// Ignored (kept so official configs load).
    pub checkpoint_dir: Option<String>,
    /// Observed steps.
    pub obs_len: usize,
    /// Predicted steps.
    pub pred_len: usize,
    /// Unused by the reference (it never subsamples frames).
    pub obs_step: usize,
    /// Unused by the reference.
    pub pred_step: usize,
    /// Unused by the reference (the window stride is always 1).
    pub skip: usize,
    /// Coordinate dimension (2).
    pub traj_dim: usize,
    /// ET rank.
    pub k: usize,
    /// Moving/static threshold per step; `None` takes the dataset's.
    pub static_dist: Option<f64>,
    /// Unused by the reference.
    pub obs_svd: bool,
    /// Unused by the reference.
    pub pred_svd: bool,
    /// Number of samples / anchors (S).
    pub num_samples: usize,
    /// Backbone name, one of the registry's (`stgcnn`, `sgcn`, …).
    pub baseline: String,
    /// Scenes per optimizer step (sequenced regime) or pedestrians per batch (collated).
    pub batch_size: usize,
    /// Epochs.
    pub num_epochs: usize,
    /// Learning rate.
    pub lr: f64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Global gradient-norm clip.
    pub clip_grad: Option<f64>,
    /// Use the step schedule.
    pub lr_schd: bool,
    /// Epochs per schedule step.
    pub lr_schd_step: usize,
    /// Schedule factor.
    pub lr_schd_gamma: f64,
    /// Seed of weight initialisation, anchors and sampling.
    pub seed: u64,
    /// ET or Euclidean.
    pub space: Space,
    /// The data folder (default: the workspace's `data/`).
    pub data_dir: Option<String>,
    /// The batching regime of ET-space training; unset takes the backbone's (reference §4.2).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub batching: Option<Batching>,
    /// Early stopping (not in the reference, which always trains `num_epochs`): stop once this
    /// many epochs have passed without a strict improvement of the validation metric. Unset
    /// trains every epoch.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub patience: Option<usize>,
    /// The backbone's own sizes, tagged by its name (`{"sgcn": {...}}`); unset takes the
    /// reference sizes of `baseline`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub backbone: Option<et_registry::BackboneConfig>,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            dataset: "eth".into(),
            dataset_dir: None,
            checkpoint_dir: None,
            obs_len: 8,
            pred_len: 12,
            obs_step: 10,
            pred_step: 10,
            skip: 1,
            traj_dim: 2,
            k: 6,
            static_dist: None,
            obs_svd: true,
            pred_svd: true,
            num_samples: 20,
            baseline: "stgcnn".into(),
            batch_size: 128,
            num_epochs: 256,
            lr: 1e-3,
            weight_decay: 1e-4,
            clip_grad: Some(10.0),
            lr_schd: true,
            lr_schd_step: 64,
            lr_schd_gamma: 0.5,
            seed: 0,
            space: Space::Et,
            data_dir: None,
            batching: None,
            backbone: None,
            patience: None,
        }
    }
}

impl TrainConfig {
    /// The Euclidean Social-STGCNN recipe (euclidean-baselines.md §1.3): SGD 0.01, StepLR(150, 0.2),
    /// 250 epochs, no clipping, no weight decay.
    pub fn euclidean_stgcnn(dataset: &str) -> Self {
        Self {
            dataset: dataset.into(),
            space: Space::Euclidean,
            num_epochs: 250,
            lr: 0.01,
            weight_decay: 0.0,
            clip_grad: None,
            lr_schd_step: 150,
            lr_schd_gamma: 0.2,
            ..Self::default()
        }
    }

    /// Parses a JSON config; unknown keys and wrong types are errors naming the file.
    pub fn from_json(text: &str, origin: &str) -> Result<Self> {
        let config: Self = serde_json::from_str(text).map_err(|e| Error::Config(format!("{origin}: {e}")))?;
        config.validated().map_err(|e| match e {
            Error::Config(message) => Error::Config(format!("{origin}: {message}")),
            other => other,
        })
    }

    /// Checks ranges and combinations.
    pub fn validated(self) -> Result<Self> {
        let bad = |msg: String| Err(Error::Config(msg));
        if self.dataset.parse::<et_data::Dataset>().is_err() {
            return bad(format!("dataset {:?} is not one of eth, hotel, univ, zara1, zara2, sdd, gcs", self.dataset));
        }
        let entry = et_registry::entry(&self.baseline).map_err(|e| Error::Config(format!("baseline: {e}")))?;
        if let Some(backbone) = &self.backbone {
            if backbone.name() != entry.name {
                return bad(format!("backbone sizes are for {:?} but baseline is {:?}", backbone.name(), entry.name));
            }
            backbone.validate(self.k as i64).map_err(|e| Error::Config(e.to_string()))?;
        }
        if self.space == Space::Euclidean && self.baseline != "stgcnn" {
            return bad(format!(
                "space euclidean: only the original Social-STGCNN is implemented, not {:?}",
                self.baseline
            ));
        }
        if self.obs_len < 3 || self.pred_len < 2 || self.traj_dim != 2 {
            return bad("obs_len ≥ 3, pred_len ≥ 2 and traj_dim = 2 are required".into());
        }
        if self.k == 0 || self.k > 2 * self.obs_len.min(self.pred_len) {
            return bad(format!("k = {} must be in 1..={}", self.k, 2 * self.obs_len.min(self.pred_len)));
        }
        if self.num_samples == 0 || self.batch_size == 0 || self.num_epochs == 0 || self.lr_schd_step == 0 {
            return bad("num_samples, batch_size, num_epochs and lr_schd_step must be positive".into());
        }
        if self.patience == Some(0) {
            return bad("patience must be positive (unset trains every epoch)".into());
        }
        if !(self.lr > 0.0 && self.weight_decay >= 0.0 && self.clip_grad.is_none_or(|c| c > 0.0)) {
            return bad("lr must be positive, weight_decay non-negative, clip_grad positive".into());
        }
        if !(self.lr_schd_gamma > 0.0 && self.lr_schd_gamma.is_finite()) {
            return bad(format!("lr_schd_gamma = {}: must be positive and finite", self.lr_schd_gamma));
        }
        if self.space == Space::Euclidean && self.batching.is_some() {
            return bad(
                "batching applies to ET-space training; the Euclidean baseline keeps its original recipe".into()
            );
        }
        Ok(self)
    }

    /// The batching regime: the configured one, or the backbone's in the reference (§4.2).
    pub fn batching(&self) -> Batching {
        self.batching.unwrap_or_else(|| self.entry().regime)
    }

    /// The backbone's registry entry.
    pub fn entry(&self) -> &'static et_registry::Entry {
        et_registry::entry(&self.baseline).expect("validated")
    }

    /// The backbone's sizes: the configured ones, or the reference's.
    pub fn backbone_config(&self) -> et_registry::BackboneConfig {
        self.backbone.clone().unwrap_or_else(|| self.entry().default_config())
    }

    /// The dataset.
    pub fn dataset(&self) -> et_data::Dataset {
        self.dataset.parse().expect("validated")
    }

    /// `static_dist`, or the dataset's official value.
    pub fn static_dist(&self) -> f64 {
        self.static_dist.unwrap_or_else(|| self.dataset().static_dist())
    }

    /// Whether a run with `epochs_done` epochs whose best was `best_epoch` stops here under
    /// [`patience`](Self::patience): that many epochs since the best. A function of the record
    /// alone, so a resumed run stops where an uninterrupted one would.
    pub fn stops_early(&self, epochs_done: usize, best_epoch: Option<usize>) -> bool {
        match (self.patience, best_epoch) {
            // Saturating: `best + 1 + patience` wrapped for a huge patience (`u64::MAX` as "never")
            // and stopped the run at once (release) or panicked (debug).
            (Some(patience), Some(best)) => epochs_done >= best.saturating_add(1).saturating_add(patience),
            _ => false,
        }
    }

    /// Learning rate of an epoch under the step schedule.
    pub fn lr_at(&self, epoch: usize) -> f64 {
        if self.lr_schd { self.lr * self.lr_schd_gamma.powi((epoch / self.lr_schd_step) as i32) } else { self.lr }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batching_defaults_to_the_backbones_regime_and_can_be_chosen() {
        let default = TrainConfig::from_json(r#"{"dataset": "zara1"}"#, "default.json").expect("valid");
        assert_eq!(default.batching(), Batching::Sequenced);
        let collated =
            TrainConfig::from_json(r#"{"dataset": "zara1", "batching": "collated"}"#, "collated.json").expect("valid");
        assert_eq!(collated.batching(), Batching::Collated);
        let error = TrainConfig::from_json(r#"{"batching": "shuffled"}"#, "bad.json").expect_err("unknown regime");
        assert!(error.to_string().contains("bad.json") && error.to_string().contains("shuffled"), "{error}");
    }

    #[test]
    fn an_unset_regime_is_not_written_so_earlier_configs_stay_byte_identical() {
        let written = serde_json::to_value(TrainConfig::default()).expect("serialises");
        assert!(written.get("batching").is_none());
        let chosen = TrainConfig { batching: Some(Batching::Collated), ..TrainConfig::default() };
        assert_eq!(serde_json::to_value(chosen).expect("serialises")["batching"], "collated");
    }

    #[test]
    fn unknown_backbones_are_errors_that_list_the_registered_ones() {
        let error = TrainConfig::from_json(r#"{"baseline": "sgcnn"}"#, "typo.json").expect_err("unknown");
        let message = error.to_string();
        assert!(message.contains("sgcnn") && message.contains("stgcnn"), "{message}");
    }

    #[test]
    fn backbone_sizes_must_belong_to_the_baseline_and_be_valid() {
        let config =
            TrainConfig::from_json(r#"{"backbone": {"stgcnn": {"n_txpcnn": 4}}}"#, "sizes.json").expect("valid");
        assert_eq!(config.backbone_config(), et_registry::BackboneConfig::Stgcnn(et_stgcnn_sizes(4)));
        let error = TrainConfig::from_json(r#"{"backbone": {"stgcnn": {"n_txpcnn": 1}}}"#, "small.json")
            .expect_err("too few layers");
        assert!(error.to_string().contains("n_txpcnn"), "{error}");
    }

    fn et_stgcnn_sizes(n_txpcnn: usize) -> et_stgcnn::EtStgcnnConfig {
        et_stgcnn::EtStgcnnConfig { n_txpcnn }
    }

    #[test]
    fn range_errors_name_the_file_and_a_non_positive_gamma_is_refused() {
        for (json, field) in [(r#"{"lr_schd_gamma": 0}"#, "lr_schd_gamma"), (r#"{"lr": -1}"#, "lr")] {
            let error = TrainConfig::from_json(json, "configs/bad.json").expect_err("out of range").to_string();
            assert!(error.contains("configs/bad.json") && error.contains(field), "{error}");
        }
    }

    #[test]
    fn patience_stops_that_many_epochs_after_the_best() {
        let config = TrainConfig { patience: Some(3), ..TrainConfig::default() };
        // Best at epoch 4: epochs 5, 6, 7 bring no improvement, so the run stops after 8 epochs.
        assert!(!config.stops_early(7, Some(4)));
        assert!(config.stops_early(8, Some(4)));
        assert!(!TrainConfig::default().stops_early(200, Some(4)));
        assert!(TrainConfig { patience: Some(0), ..TrainConfig::default() }.validated().is_err());
    }

    #[test]
    fn the_euclidean_baseline_refuses_a_batching_regime() {
        let config = TrainConfig { batching: Some(Batching::Sequenced), ..TrainConfig::euclidean_stgcnn("eth") };
        let error = config.validated().expect_err("euclidean has its own recipe");
        assert!(error.to_string().contains("batching"), "{error}");
    }
}
