//! Every EigenTrajectory backbone, by name: the one place that lists them.
//!
//! Each [`Entry`] gives a backbone's name (as in the official configs' `"baseline"` key), its
//! paper name, the batching regime its reference trainer uses (reference §4.2) and the default
//! of its typed sizes, a [`BackboneConfig`] variant. Configs, the CLI and the xtask take names from
//! here; an unknown name is an error listing the valid ones. Adding a backbone is a new crate
//! plus one variant and one entry below.
//!
//! (Compiled, not run, by `cargo test`: doctest binaries live outside the rpath that finds
//! libtorch; the crate's tests check the same.)
//!
//! ```no_run,standalone_crate
//! use et_registry::{Batching, entry};
//!
//! assert_eq!(entry("stgcnn").expect("registered").regime, Batching::Sequenced);
//! let error = entry("stgcn").expect_err("a typo");
//! assert!(error.to_string().contains("stgcnn"), "{error}");
//! ```

pub use et_agentformer::AgentformerConfig;
use et_backbone::Backbone;
use serde::{Deserialize, Serialize};
use tch::nn;

/// What can go wrong choosing or building a backbone.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A name that is not registered.
    #[error("unknown backbone {name:?}; the backbones are: {}", names().join(", "))]
    Unknown {
        /// The name asked for.
        name: String,
    },
    /// Sizes a backbone cannot be built with.
    #[error("backbone {backbone}: {message}")]
    Invalid {
        /// The backbone.
        backbone: &'static str,
        /// What is wrong.
        message: String,
    },
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// How training scenes are grouped into optimizer steps (reference §1.4, §4.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Batching {
    /// One scene per forward, in fixed order; the losses of `batch_size` scenes are summed,
    /// divided by `batch_size` and give one step (STGCNN, SGCN, Implicit).
    Sequenced,
    /// Whole scenes, freshly permuted every epoch, concatenated until a batch holds at least
    /// `batch_size` pedestrians; one forward and one step per batch; the partial last training
    /// batch is dropped (PECNet, AgentFormer, LB-EBM).
    Collated,
}

/// A backbone's own sizes, tagged by its name (`{"stgcnn": {"n_txpcnn": 5}}` in JSON).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BackboneConfig {
    /// Social-STGCNN.
    Stgcnn(et_stgcnn::EtStgcnnConfig),
    /// SGCN.
    Sgcn(et_sgcn::SgcnConfig),
    /// PECNet.
    Pecnet(et_pecnet::PecnetConfig),
    /// AgentFormer.
    Agentformer(AgentformerConfig),
    /// LB-EBM.
    Lbebm(et_lbebm::LbebmConfig),
    /// Social-Implicit.
    Implicit(et_implicit::ImplicitConfig),
}

/// One registered backbone.
#[derive(Debug)]
pub struct Entry {
    /// Name in configs, cells and the CLI.
    pub name: &'static str,
    /// The paper's name.
    pub title: &'static str,
    /// The reference trainer's regime.
    pub regime: Batching,
    /// The reference sizes.
    default_config: fn() -> BackboneConfig,
}

impl Entry {
    /// The reference sizes of this backbone.
    pub fn default_config(&self) -> BackboneConfig {
        (self.default_config)()
    }
}

/// Every backbone, in the paper's order.
pub const BACKBONES: &[Entry] = &[
    Entry {
        name: "stgcnn",
        title: "Social-STGCNN",
        regime: Batching::Sequenced,
        default_config: || BackboneConfig::Stgcnn(Default::default()),
    },
    Entry {
        name: "sgcn",
        title: "SGCN",
        regime: Batching::Sequenced,
        default_config: || BackboneConfig::Sgcn(Default::default()),
    },
    Entry {
        name: "pecnet",
        title: "PECNet",
        regime: Batching::Collated,
        default_config: || BackboneConfig::Pecnet(Default::default()),
    },
    Entry {
        name: "agentformer",
        title: "AgentFormer",
        regime: Batching::Collated,
        default_config: || BackboneConfig::Agentformer(Default::default()),
    },
    Entry {
        name: "lbebm",
        title: "LB-EBM",
        regime: Batching::Collated,
        default_config: || BackboneConfig::Lbebm(Default::default()),
    },
    Entry {
        name: "implicit",
        title: "Social-Implicit",
        regime: Batching::Sequenced,
        default_config: || BackboneConfig::Implicit(Default::default()),
    },
];

/// The names of every backbone, in the paper's order.
pub fn names() -> Vec<&'static str> {
    BACKBONES.iter().map(|e| e.name).collect()
}

/// The entry of a backbone; an error listing the valid names otherwise.
pub fn entry(name: &str) -> Result<&'static Entry> {
    BACKBONES.iter().find(|e| e.name == name).ok_or_else(|| Error::Unknown { name: name.into() })
}

impl BackboneConfig {
    /// The backbone these sizes belong to.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Stgcnn(_) => "stgcnn",
            Self::Sgcn(_) => "sgcn",
            Self::Pecnet(_) => "pecnet",
            Self::Agentformer(_) => "agentformer",
            Self::Lbebm(_) => "lbebm",
            Self::Implicit(_) => "implicit",
        }
    }

    /// The registry entry of this backbone.
    pub fn entry(&self) -> &'static Entry {
        entry(self.name()).expect("every variant is registered")
    }

    /// Checks the sizes for a model of `k` coefficients.
    pub fn validate(&self, k: i64) -> Result<()> {
        let checked = match self {
            Self::Stgcnn(c) => c.validate(),
            Self::Sgcn(c) => c.validate(),
            Self::Pecnet(c) => c.validate(),
            Self::Agentformer(c) => c.validate(k),
            Self::Lbebm(c) => c.validate(),
            Self::Implicit(c) => c.validate(),
        };
        checked.map_err(|message| Error::Invalid { backbone: self.name(), message })
    }

    /// The backbone with these sizes for `k` coefficients and `samples` anchors, its parameters
    /// under `path` (drawn from libtorch's global generator: seed it first).
    pub fn build(&self, path: &nn::Path, k: i64, samples: i64) -> Result<Box<dyn Backbone>> {
        self.build_predicting(path, k, k, samples)
    }

    /// [`build`](Self::build) for a backbone that observes `k` coefficients and predicts
    /// `pred_k` per sample, its output `(pred_k, N, S)`: the future in coordinates (`pred_k` =
    /// 2·T_pred, Table 4's `pred_svd: false`), which SGCN's head is built for.
    pub fn build_predicting(&self, path: &nn::Path, k: i64, pred_k: i64, samples: i64) -> Result<Box<dyn Backbone>> {
        self.validate(k)?;
        if pred_k != k {
            return match self {
                Self::Sgcn(c) => Ok(Box::new(et_sgcn::EtSgcn::with_head(path, k, pred_k, samples, c))),
                _ => Err(Error::Invalid {
                    backbone: self.name(),
                    message: format!(
                        "predicts its k = {k} observed coefficients' count per sample; {pred_k} per sample \
                         (the future in coordinates) is built for sgcn"
                    ),
                }),
            };
        }
        Ok(match self {
            Self::Stgcnn(c) => Box::new(et_stgcnn::EtStgcnn::new(path, k, samples, c)),
            Self::Sgcn(c) => Box::new(et_sgcn::EtSgcn::new(path, k, samples, c)),
            Self::Pecnet(c) => Box::new(et_pecnet::EtPecnet::new(path, k, samples, c)),
            Self::Agentformer(c) => Box::new(et_agentformer::EtAgentformer::new(path, k, samples, c)),
            Self::Lbebm(c) => Box::new(et_lbebm::EtLbebm::new(path, k, samples, c)),
            Self::Implicit(c) => Box::new(et_implicit::EtImplicit::new(path, k, samples, c)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_entry_builds_its_own_backbone_with_the_reference_sizes() {
        for entry in BACKBONES {
            let config = entry.default_config();
            assert_eq!(config.name(), entry.name);
            assert_eq!(config.entry().name, entry.name);
            let vars = nn::VarStore::new(tch::Device::Cpu);
            let backbone = config.build(&vars.root(), 6, 20).expect("reference sizes build");
            assert_eq!(backbone.name(), entry.name);
            assert!(!vars.variables().is_empty(), "{} has parameters", entry.name);
        }
    }

    #[test]
    fn names_are_unique_and_unknown_names_list_the_valid_ones() {
        let mut names = names();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), BACKBONES.len());
        let message = entry("STGCNN").expect_err("case matters").to_string();
        for name in super::names() {
            assert!(message.contains(name), "{message}");
        }
    }

    #[test]
    fn configs_round_trip_through_json_tagged_by_name() {
        for entry in BACKBONES {
            let config = entry.default_config();
            let text = serde_json::to_string(&config).expect("serialises");
            assert!(text.starts_with(&format!("{{\"{}\"", entry.name)), "{text}");
            assert_eq!(serde_json::from_str::<BackboneConfig>(&text).expect("parses"), config);
        }
        let error = serde_json::from_str::<BackboneConfig>(r#"{"stgcnn": {"n_txpnn": 5}}"#).expect_err("typo");
        assert!(error.to_string().contains("n_txpnn"), "{error}");
    }
}
