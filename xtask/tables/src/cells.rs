//! Cells: one trained and tested (backbone, space, dataset, seed) under `results/cells/<name>/`,
//! shared by every table that reports it (Table 2's ET cells are Table 3's). A cell trains
//! resumably; a finished one (`cell.json` with all its epochs) is skipped.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::{Context, Result, bail};
use et_metrics::PedMetrics;
use et_train::{Anchoring, InputSpace, ProtocolMetrics, RunOptions, Space, TrainConfig, load_trained, train};
use serde_json::{Value, json};

use crate::files::write_file_atomic;
use crate::provenance::provenance;

/// Fitted ET states shared by every cell on the same split (git-ignored).
pub const STATE_CACHE: &str = "runs/cache/et-state";

/// How a table command runs its cells: the options every table shares.
#[derive(clap::Args)]
pub struct RunArgs {
    /// Epochs per cell (default: the recipe's, 256 in ET space, 250 for Euclidean STGCNN and 300
    /// for Euclidean SGCN).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Seeds to train, comma-separated (the report shows every finished seed).
    #[arg(long, value_delimiter = ',', default_value = "0")]
    pub seeds: Vec<u64>,
    /// Early stopping after this many epochs without improvement (a recorded recipe change: the
    /// cells are named `…-p<P>` and footnoted in the table); unset trains every epoch.
    #[arg(long)]
    pub patience: Option<usize>,
    /// Cells trained at once (each in its own process, on one thread).
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// cpu, or cuda where a CUDA libtorch and a GPU exist.
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Only print the table from the finished cells (results/ is left as it is unless --write).
    #[arg(long)]
    report_only: bool,
    /// With --report-only: also rewrite the committed table files.
    #[arg(long, requires = "report_only")]
    write: bool,
    /// Print one self-contained command per cell asked for that has not finished (for a
    /// scheduler to run anywhere; cells merge by their folders), then stop.
    #[arg(long)]
    list_cells: bool,
    /// Where cells and the table go.
    #[arg(long, default_value = "results")]
    pub out_dir: PathBuf,
}

impl RunArgs {
    /// `<out_dir>/cells`.
    pub fn cells_dir(&self) -> PathBuf {
        self.out_dir.join("cells")
    }

    /// Checks every cell's recipe before anything runs, then either prints the missing cells'
    /// commands (`--list-cells`: returns `None`, nothing to report) or trains the missing cells
    /// (unless `--report-only`) and returns whether the report is to be written.
    pub fn execute(&self, cells: &[Cell]) -> Result<Option<bool>> {
        for cell in cells {
            cell.config(self.epochs)?;
        }
        let cells_dir = self.cells_dir();
        if self.list_cells {
            list_missing(cells, &cells_dir, self.epochs, &self.device)?;
            return Ok(None);
        }
        if !self.report_only {
            let failures = run_missing(cells, &cells_dir, self.epochs, &self.device, self.jobs);
            if !failures.is_empty() {
                eprintln!("cells that failed: {failures:?}");
            }
        }
        Ok(Some(!self.report_only || self.write))
    }
}

/// One cell.
#[derive(Clone, Debug, PartialEq)]
pub struct Cell {
    /// A registered backbone.
    pub backbone: String,
    /// ET or the original model.
    pub space: Space,
    /// eth … zara2, sdd, gcs.
    pub dataset: String,
    /// Training seed.
    pub seed: u64,
    /// Early stopping (a recorded recipe change, named in the cell: `…-p<P>`); `None` trains the
    /// reference's every epoch.
    pub patience: Option<usize>,
    /// The model of the space, or one of Table 4's steps between the two.
    pub variant: Variant,
}

/// A cell's model: its space's own, or one of Table 4's steps from the original to the method
/// (docs/ablations.md), named in the cell after the space.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Variant {
    /// The method in ET space, the original in Euclidean space.
    Model,
    /// ET space with every anchor zero (Table 4's "+ Predicted trajectory"): `-et-noanchors-`.
    NoAnchors,
    /// The original's output on the ET input (Table 4's "+ Observed trajectory"):
    /// `-euclidean-etinput-`.
    EtInput,
}

impl Variant {
    /// The name part after the space, and the space it belongs to.
    fn tag(self) -> Option<(&'static str, Space)> {
        match self {
            Variant::Model => None,
            Variant::NoAnchors => Some(("noanchors", Space::Et)),
            Variant::EtInput => Some(("etinput", Space::Euclidean)),
        }
    }
}

/// `et` or `euclidean`.
pub fn space_name(space: Space) -> &'static str {
    match space {
        Space::Et => "et",
        Space::Euclidean => "euclidean",
    }
}

/// The spaces a `--space` option names.
pub fn parse_spaces(name: &str) -> Result<Vec<Space>> {
    Ok(match name {
        "et" => vec![Space::Et],
        "euclidean" => vec![Space::Euclidean],
        "both" => vec![Space::Euclidean, Space::Et],
        other => bail!("--space {other:?}: expected et, euclidean or both"),
    })
}

/// Checks backbone names against the registry (an unknown name is an error listing the valid
/// ones).
pub fn check_backbones(names: &[String]) -> Result<()> {
    for name in names {
        et_registry::entry(name)?;
    }
    Ok(())
}

/// Checks dataset names.
pub fn check_datasets(names: &[String]) -> Result<()> {
    for name in names {
        name.parse::<et_data::Dataset>().map_err(|e| anyhow::anyhow!("--datasets: {e}"))?;
    }
    Ok(())
}

impl Cell {
    /// `<backbone>-<space>[-<variant>]-<dataset>-s<seed>[-p<patience>]`, the cell's folder name.
    pub fn name(&self) -> String {
        let patience = self.patience.map_or(String::new(), |p| format!("-p{p}"));
        let variant = self.variant.tag().map_or(String::new(), |(tag, _)| format!("-{tag}"));
        format!("{}-{}{variant}-{}-s{}{patience}", self.backbone, space_name(self.space), self.dataset, self.seed)
    }

    /// Inverse of [`Cell::name`], checking each part.
    pub fn parse(name: &str) -> Result<Self> {
        let mut parts: Vec<&str> = name.split('-').collect();
        let tagged = [Variant::NoAnchors, Variant::EtInput].into_iter().find(|variant| {
            variant.tag().is_some_and(|(tag, space)| {
                parts.get(1) == Some(&space_name(space)) && parts.get(2) == Some(&tag)
            })
        });
        if tagged.is_some() {
            parts.remove(2);
        }
        let variant = tagged.unwrap_or(Variant::Model);
        let (backbone, space, dataset, seed, patience) = match parts[..] {
            [backbone, space, dataset, seed] => (backbone, space, dataset, seed, None),
            [backbone, space, dataset, seed, patience] => (backbone, space, dataset, seed, Some(patience)),
            _ => bail!(
                "cell {name:?}: expected <backbone>-<et[-noanchors]|euclidean[-etinput]>-<dataset>-s<seed>[-p<patience>]"
            ),
        };
        let patience = patience
            .map(|p| {
                let value = p.strip_prefix('p').and_then(|p| p.parse::<usize>().ok()).filter(|&p| p > 0);
                value.with_context(|| format!("cell {name:?}: {p:?} is not p<positive integer>"))
            })
            .transpose()?;
        et_registry::entry(backbone)?;
        let space = match space {
            "et" => Space::Et,
            "euclidean" => Space::Euclidean,
            other => bail!("cell {name:?}: space {other:?} is neither et nor euclidean"),
        };
        check_datasets(&[dataset.to_string()])?;
        let seed = seed
            .strip_prefix('s')
            .and_then(|s| s.parse().ok())
            .with_context(|| format!("cell {name:?}: seed {seed:?} is not s<integer>"))?;
        Ok(Self { backbone: backbone.into(), space, dataset: dataset.into(), seed, patience, variant })
    }

    /// The cell a `cell.json` record is of (its backbone, space, dataset, seed, patience, and the
    /// variant its config trained); `None` for a record without those fields.
    pub fn of_record(record: &Value) -> Option<Self> {
        let space = match record["space"].as_str()? {
            "et" => Space::Et,
            "euclidean" => Space::Euclidean,
            _ => return None,
        };
        let variant = match (record["config"]["anchors"].as_str(), record["config"]["input"].as_str()) {
            (Some("none"), _) => Variant::NoAnchors,
            (_, Some("et")) => Variant::EtInput,
            _ => Variant::Model,
        };
        Some(Self {
            backbone: record["backbone"].as_str()?.into(),
            space,
            dataset: record["dataset"].as_str()?.into(),
            seed: record["seed"].as_u64()?,
            patience: record["patience"].as_u64().map(|p| p as usize),
            variant,
        })
    }

    /// The training recipe of this cell: the reference's for the backbone in ET space, the
    /// original's in Euclidean space; `epochs` overrides the epoch count.
    pub fn config(&self, epochs: Option<usize>) -> Result<TrainConfig> {
        if (self.space, self.backbone.as_str()) == (Space::Euclidean, "agentformer") {
            bail!(
                "cell {}: the original AgentFormer trains in two runs (the VAE, then DLow on the frozen \
                 VAE, `\"agentformer\": {{\"stage\": …}}` in the config) that cells do not chain yet; \
                 train it with `eigentraj train --config`",
                self.name()
            );
        }
        let mut config = match self.space {
            Space::Et => TrainConfig { dataset: self.dataset.clone(), ..TrainConfig::default() },
            Space::Euclidean => TrainConfig::euclidean(&self.dataset, &self.backbone)
                .with_context(|| format!("cell {}", self.name()))?,
        };
        config.baseline = self.backbone.clone();
        config.seed = self.seed;
        config.patience = self.patience;
        match self.variant {
            Variant::Model => {}
            Variant::NoAnchors => config.anchors = Some(Anchoring::None),
            Variant::EtInput => config.input = Some(InputSpace::Et),
        }
        // Cells on SDD and GCS are a family of their own, begun after the k-means of
        // scikit-learn's algorithm landed: they use it (the reference's), not linfa's, which the
        // ETH/UCY cells were fitted with.
        if crate::paper::PIXEL_DATASETS.contains(&self.dataset.as_str()) {
            config.kmeans = Some(et_anchors::KMeansAlgorithm::Sklearn);
        }
        if let Some(epochs) = epochs {
            config.num_epochs = epochs;
        }
        config.validated().with_context(|| format!("cell {}", self.name()))
    }

    /// Whether the cell finished with the epochs its recipe (and `epochs`) asks for, or stopped
    /// early under its patience.
    pub fn is_done(&self, cells_dir: &Path, epochs: Option<usize>) -> Result<bool> {
        let wanted = self.config(epochs)?.num_epochs as u64;
        Ok(self.finished(cells_dir)?.is_some_and(|done| {
            done["epochs"].as_u64() == Some(wanted) || (self.patience.is_some() && done["stopped_early"] == true)
        }))
    }

    /// The cell's result, if it finished.
    pub fn finished(&self, cells_dir: &Path) -> Result<Option<Value>> {
        let path = cells_dir.join(self.name()).join("cell.json");
        match std::fs::read_to_string(&path) {
            Ok(text) => Ok(Some(serde_json::from_str(&text).with_context(|| format!("{}", path.display()))?)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e).with_context(|| format!("{}", path.display())),
        }
    }
}

/// The command that runs one cell on its own, as `--jobs` > 1 does (one process per cell, so that
/// no two cells share libtorch's global generator, e.g. AgentFormer's dropout).
pub fn cell_command(cell: &Cell, epochs: Option<usize>, device: &str, cells_dir: &Path) -> String {
    let epochs = epochs.map_or(String::new(), |e| format!(" --epochs {e}"));
    format!("cargo xtask cell {} --device {device} --cells-dir {}{epochs}", cell.name(), cells_dir.display())
}

/// [`cell_command`] for every cell that has not finished, in order.
pub fn missing_commands(cells: &[Cell], cells_dir: &Path, epochs: Option<usize>, device: &str) -> Result<Vec<String>> {
    let mut commands = Vec::new();
    for cell in cells {
        if !cell.is_done(cells_dir, epochs)? {
            commands.push(cell_command(cell, epochs, device, cells_dir));
        }
    }
    Ok(commands)
}

/// Prints [`missing_commands`], one per line (for a scheduler: `docs/cluster.md`).
pub fn list_missing(cells: &[Cell], cells_dir: &Path, epochs: Option<usize>, device: &str) -> Result<()> {
    for command in missing_commands(cells, cells_dir, epochs, device)? {
        println!("{command}");
    }
    Ok(())
}

/// Trains and tests every cell that has not finished: in this process with `jobs` = 1, else
/// one child process per cell, `jobs` at a time. Returns the names of the cells that failed.
pub fn run_missing(cells: &[Cell], cells_dir: &Path, epochs: Option<usize>, device: &str, jobs: usize) -> Vec<String> {
    let queue = Mutex::new(cells.iter());
    let failures = Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..jobs.max(1) {
            scope.spawn(|| {
                loop {
                    // Bound first: a guard in the `while let` scrutinee would live through the
                    // whole cell and serialise the jobs.
                    let next = queue.lock().expect("queue").next();
                    let Some(cell) = next else { break };
                    let outcome = if jobs <= 1 {
                        run_cell(cell, cells_dir, epochs, device)
                    } else {
                        run_cell_process(cell, cells_dir, epochs, device)
                    };
                    if let Err(e) = outcome {
                        eprintln!("{}: {e:#}", cell.name());
                        failures.lock().expect("failures").push(cell.name());
                    }
                }
            });
        }
    });
    failures.into_inner().expect("failures")
}

fn run_cell_process(cell: &Cell, cells_dir: &Path, epochs: Option<usize>, device: &str) -> Result<()> {
    let mut command = std::process::Command::new(std::env::current_exe()?);
    command.args(["cell", &cell.name(), "--device", device, "--cells-dir"]).arg(cells_dir);
    if let Some(epochs) = epochs {
        command.args(["--epochs", &epochs.to_string()]);
    }
    let status = command.status().with_context(|| format!("starting {}", cell.name()))?;
    if !status.success() {
        bail!("the cell's process exited with {status}");
    }
    Ok(())
}

/// Trains (or resumes) one cell, tests its best checkpoint and writes `cell.json`; a finished
/// cell is skipped.
pub fn run_cell(cell: &Cell, cells_dir: &Path, epochs: Option<usize>, device: &str) -> Result<()> {
    let device = et_train::device(device)?;
    let dir = cells_dir.join(cell.name());
    let config = cell.config(epochs)?;
    if cell.is_done(cells_dir, epochs)? {
        eprintln!("{}: finished earlier, skipped", cell.name());
        return Ok(());
    }
    eprintln!("{}: training ({} epochs, resumes if interrupted)", cell.name(), config.num_epochs);
    let options = RunOptions {
        device,
        progress: true,
        provenance: provenance(0.0, json!({})),
        state_cache: Some(STATE_CACHE.into()),
        ..RunOptions::default()
    };
    let summary = train(&config, &dir.join("run"), &options)?;
    let trained = load_trained(&dir.join("run/best"), device)?;
    let (mut all, mut protocol) = (PedMetrics::default(), None::<ProtocolMetrics>);
    for scene in trained.test_predictions(None, trained.config.seed)? {
        all.extend(scene.metrics()?);
        match (&mut protocol, scene.protocol) {
            (Some(sum), Some(more)) => sum.extend(more),
            (sum @ None, more) => *sum = more,
            (Some(_), None) => bail!("{}: a scene without the model's test protocol", cell.name()),
        }
    }
    let metrics = all.mean();
    let record: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("run/latest/state.json"))?)?;
    let history = record["history"].as_array().cloned().unwrap_or_default();
    let seconds = |key: &str| history.iter().filter_map(|h| h[key].as_f64()).sum::<f64>();
    let wall_s = seconds("train_seconds") + seconds("val_seconds") + record["init_seconds"].as_f64().unwrap_or(0.0);
    let mut value = json!({
        "backbone": cell.backbone, "space": space_name(cell.space),
        "dataset": cell.dataset, "seed": cell.seed, "epochs": summary.epochs,
        "best_epoch": summary.best_epoch, "best_val": summary.best_val,
        "patience": cell.patience, "stopped_early": summary.stopped_early,
        "ade": metrics.ade, "fde": metrics.fde, "tcc": metrics.tcc, "col": metrics.col,
        "jade": metrics.jade, "jfde": metrics.jfde,
        "train_seconds_per_epoch": seconds("train_seconds") / history.len().max(1) as f64,
        "wall_s": wall_s,
        "invocations": record["invocations"],
        "config": serde_json::to_value(&config)?,
        "provenance": provenance(wall_s, json!({})),
    });
    value["commit"] = value["provenance"]["commit"].clone();
    if let Some(p) = &protocol {
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        value["protocol"] = json!({"name": p.protocol, "ade": mean(&p.ade), "fde": mean(&p.fde)});
        eprintln!("{}: {} ADE {:.3} FDE {:.3}", cell.name(), p.protocol, mean(&p.ade), mean(&p.fde));
    }
    write_file_atomic(&dir.join("cell.json"), serde_json::to_string_pretty(&value)?.as_bytes())?;
    eprintln!(
        "{}: ADE {:.3} FDE {:.3} TCC {:.3} COL {:.3}",
        cell.name(),
        metrics.ade,
        metrics.fde,
        metrics.tcc,
        metrics.col
    );
    Ok(())
}

/// A k-means implementation by name (`--kmeans`), checked against the list.
pub fn parse_kmeans(name: &str) -> Result<et_anchors::KMeansAlgorithm, String> {
    et_anchors::KMeansAlgorithm::from_name(name).ok_or_else(|| {
        let names: Vec<&str> = et_anchors::KMeansAlgorithm::ALL.iter().map(|a| a.name()).collect();
        format!("unknown k-means implementation {name:?}; expected one of {}", names.join(", "))
    })
}

/// Mean and sample standard deviation.
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, var.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table4s_variants_are_named_parsed_and_configured_as_such() {
        let cell = Cell::parse("sgcn-et-noanchors-zara1-s0-p20").expect("parses");
        assert_eq!((cell.variant, cell.space, cell.patience), (Variant::NoAnchors, Space::Et, Some(20)));
        assert_eq!(cell.name(), "sgcn-et-noanchors-zara1-s0-p20");
        assert_eq!(cell.config(None).expect("config").anchors, Some(Anchoring::None));
        let plain = Cell::parse("sgcn-et-zara1-s0-p20").expect("parses");
        assert_eq!((plain.variant, plain.config(None).expect("config").anchors), (Variant::Model, None));
        let et_input = Cell::parse("sgcn-euclidean-etinput-hotel-s0").expect("parses");
        assert_eq!((et_input.variant, et_input.space, et_input.patience), (Variant::EtInput, Space::Euclidean, None));
        assert_eq!(et_input.name(), "sgcn-euclidean-etinput-hotel-s0");
        let config = et_input.config(None).expect("config");
        assert_eq!((config.input, config.num_epochs, config.anchors), (Some(InputSpace::Et), 300, None));
        assert!(Cell::parse("sgcn-euclidean-noanchors-zara1-s0").is_err());
        assert!(Cell::parse("sgcn-et-etinput-zara1-s0").is_err());
        let error = format!("{:#}", Cell::parse("stgcnn-euclidean-etinput-zara1-s0").expect("parses").config(None).unwrap_err());
        assert!(error.contains("Euclidean sgcn only"), "{error}");
    }

    #[test]
    fn listed_commands_cover_exactly_the_unfinished_cells_and_a_copied_result_counts_as_finished() {
        let root = tempfile::tempdir().expect("tempdir");
        let cells_dir = root.path().join("cells");
        let cell = |dataset: &str| Cell {
            backbone: "lbebm".into(),
            space: Space::Et,
            dataset: dataset.into(),
            seed: 0,
            patience: Some(20),
            variant: Variant::Model,
        };
        let cells = [cell("eth"), cell("hotel")];
        let listed = missing_commands(&cells, &cells_dir, None, "cpu").expect("lists");
        assert_eq!(listed.len(), 2);
        assert!(
            listed[0].starts_with("cargo xtask cell lbebm-et-eth-s0-p20 --device cpu --cells-dir"),
            "{}",
            listed[0]
        );
        // A cell run elsewhere merges by copying its folder: then it is no longer listed.
        let elsewhere = root.path().join("node7/cells/lbebm-et-hotel-s0-p20");
        std::fs::create_dir_all(&elsewhere).expect("dir");
        let record = serde_json::json!({"epochs": 31, "stopped_early": true, "patience": 20});
        std::fs::write(elsewhere.join("cell.json"), record.to_string()).expect("writes");
        std::fs::create_dir_all(&cells_dir).expect("dir");
        std::fs::rename(&elsewhere, cells_dir.join("lbebm-et-hotel-s0-p20")).expect("merges");
        let listed = missing_commands(&cells, &cells_dir, None, "cpu").expect("lists");
        assert_eq!(listed.len(), 1);
        assert!(listed[0].contains("lbebm-et-eth-s0-p20"));
        // Unfinished (fewer epochs, no early stop) is still listed.
        std::fs::write(cells_dir.join("lbebm-et-hotel-s0-p20/cell.json"), r#"{"epochs": 3}"#).expect("writes");
        assert_eq!(missing_commands(&cells, &cells_dir, None, "cpu").expect("lists").len(), 2);
    }

    #[test]
    fn a_record_names_its_cell_with_its_variant_and_patience() {
        let record = |config: Value, patience: Value| {
            json!({"backbone": "sgcn", "space": "et", "dataset": "univ", "seed": 0, "patience": patience, "config": config})
        };
        let name = |r: &Value| Cell::of_record(r).expect("a cell").name();
        assert_eq!(name(&record(json!({"anchors": "none"}), json!(20))), "sgcn-et-noanchors-univ-s0-p20");
        assert_eq!(name(&record(json!({}), Value::Null)), "sgcn-et-univ-s0");
        let et_input = json!({"backbone": "sgcn", "space": "euclidean", "dataset": "eth", "seed": 1,
            "patience": null, "config": {"input": "et"}});
        assert_eq!(name(&et_input), "sgcn-euclidean-etinput-eth-s1");
        assert!(Cell::of_record(&json!({"epochs": 3})).is_none());
    }

    #[test]
    fn cell_names_round_trip_and_bad_parts_are_named() {
        let cell = Cell {
            backbone: "stgcnn".into(),
            space: Space::Euclidean,
            dataset: "zara2".into(),
            seed: 3,
            patience: None,
            variant: Variant::Model,
        };
        assert_eq!(Cell::parse(&cell.name()).expect("parses"), cell);
        let stopped = Cell { patience: Some(20), space: Space::Et, ..cell };
        assert_eq!(stopped.name(), "stgcnn-et-zara2-s3-p20");
        assert_eq!(Cell::parse(&stopped.name()).expect("parses"), stopped);
        for (bad, part) in [
            ("stgcn-et-eth-s0", "stgcn"),
            ("stgcnn-eu-eth-s0", "eu"),
            ("stgcnn-et-eth-0", "0"),
            ("stgcnn-et-eth-s0-p0", "p0"),
            ("stgcnn-et-eth", "expected"),
        ] {
            let error = format!("{:#}", Cell::parse(bad).expect_err(bad));
            assert!(error.contains(part), "{error}");
        }
    }
}
