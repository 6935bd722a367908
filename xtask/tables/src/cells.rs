//! Cells: one trained and tested (backbone, space, dataset, seed) under `results/cells/<name>/`,
//! shared by every table that reports it (Table 2's ET cells are Table 3's). A cell trains
//! resumably; a finished one (`cell.json` with all its epochs) is skipped.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::{Context, Result, bail};
use et_metrics::PedMetrics;
use et_train::{
    AgentformerRun, AgentformerStage, Anchoring, EUCLIDEAN_RECIPES, InputSpace, ProtocolMetrics, RunOptions, Space,
    TrainConfig, load_trained, train,
};
use serde_json::{Value, json};

use crate::progress::{self, CellProgress};
use crate::provenance::{invocation, provenance};
use et_fs::write_file_atomic;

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
    /// Print where each cell asked for stands (epochs, selected epoch, pace, hours left at that
    /// pace, whether a process trains it now), then stop; trains and writes nothing.
    #[arg(long, conflicts_with_all = ["list_cells", "report_only"])]
    progress: bool,
    /// Where cells and the table go.
    #[arg(long, default_value = "results")]
    pub out_dir: PathBuf,
}

impl RunArgs {
    /// `<out_dir>/cells`.
    pub fn cells_dir(&self) -> PathBuf {
        self.out_dir.join("cells")
    }

    /// Whether a report of this invocation is written (not `--report-only` without `--write`).
    pub fn writes(&self) -> bool {
        !self.report_only || self.write
    }

    /// The device the cells train and test on.
    pub fn device(&self) -> &str {
        &self.device
    }

    /// Checks every cell's recipe before anything runs, then either prints the missing cells'
    /// commands (`--list-cells`) or their progress (`--progress`; both return `None`, nothing to
    /// report) or trains the missing cells (unless `--report-only`) and returns whether the
    /// report is to be written.
    pub fn execute(&self, cells: &[Cell]) -> Result<Option<bool>> {
        let cells_dir = self.cells_dir();
        for cell in cells {
            cell.stages(&cells_dir.join(cell.name()), self.epochs)?;
        }
        if self.list_cells {
            list_missing(cells, &cells_dir, self.epochs, &self.device)?;
            return Ok(None);
        }
        if self.progress {
            let mut progress = Vec::new();
            for cell in cells {
                // An early-stopped cell whose full-recipe twin finished is served by the twin.
                let serving = cell.full_recipe_twin(&cells_dir, self.epochs)?.unwrap_or_else(|| cell.clone());
                progress.push(CellProgress::read(&serving, &cells_dir, self.epochs)?);
            }
            print!("{}", progress::report(&progress));
            return Ok(None);
        }
        if !self.report_only {
            let failures = run_missing(cells, &cells_dir, self.epochs, &self.device, self.jobs);
            if !failures.is_empty() {
                eprintln!("cells that failed: {failures:?}");
            }
        }
        Ok(Some(self.writes()))
    }
}

/// "1 cell" or "`n` cells", for every line that counts cells.
pub fn cell_count(n: usize) -> String {
    format!("{n} cell{}", if n == 1 { "" } else { "s" })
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

/// A cell's model: its space's own, one of Table 4's steps from the original to the method
/// (docs/ablations.md), or a named deviation from the reference, named in the cell after the space.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Variant {
    /// The method in ET space, the original in Euclidean space.
    Model,
    /// ET space with every anchor zero (Table 4's "+ Predicted trajectory"): `-et-noanchors-`.
    NoAnchors,
    /// The original's output on the ET input (Table 4's "+ Observed trajectory"):
    /// `-euclidean-etinput-`.
    EtInput,
    /// ET space with every anchor zero and the future predicted in coordinates, without its SVD
    /// (`"pred_svd": false`; Table 4's "+ Observed trajectory" read as that official flag):
    /// `-et-coords-`.
    Coordinates,
    /// ET-AgentFormer attending within each scene of a collated batch, not across the batch
    /// (`AgentformerConfig::scene_attention`; docs/table3.md): `-et-sceneattn-`.
    SceneAttention,
}

impl Variant {
    /// The name part after the space, and the space it belongs to.
    fn tag(self) -> Option<(&'static str, Space)> {
        match self {
            Variant::Model => None,
            Variant::NoAnchors => Some(("noanchors", Space::Et)),
            Variant::Coordinates => Some(("coords", Space::Et)),
            Variant::EtInput => Some(("etinput", Space::Euclidean)),
            Variant::SceneAttention => Some(("sceneattn", Space::Et)),
        }
    }
}

/// One training run of a cell ([`Cell::stages`]).
#[derive(Clone, Debug)]
pub struct Stage {
    /// Its folder under the cell's.
    pub dir: &'static str,
    /// Its config.
    pub config: TrainConfig,
}

/// What the Euclidean AgentFormer's cells train with: euclidean-baselines.md §7's reductions in
/// its order of preference, each recorded in the runs' configs (so Table 2 labels these cells
/// "AgentFormer (reduced)"). A faithful run is about 75 h per stage-1 split on this machine
/// (≈ 3,000 frame-scenes per epoch at ≈ 0.9 s each, 100 epochs).
pub struct AgentformerReductions {
    /// Items 1–4 and 6: KV-cached decoding (exact), every 4th training frame, sample loss over 5
    /// prior samples, at most 32 agents per training scene, both stages selected on validation.
    pub run: AgentformerRun,
    /// Item 5: stage 1's epochs (the original 100); its step schedule shrinks in proportion.
    pub vae_epochs: usize,
    /// Item 5: DLow's epochs (the original 50), likewise.
    pub dlow_epochs: usize,
}

/// The Euclidean SGCN's GCS cell leaves out the pedestrians stepping farther than this per 0.4 s
/// (`TrainConfig::train_max_step`): 28 of GCS's 12,684 do, where the median step is 14.3 px and
/// the 99.9th percentile 56.7 px (`results/studies/gcs-jumps.md`).
pub const GCS_MAX_STEP_PX: f64 = 150.0;

/// The reductions of every Euclidean AgentFormer cell.
pub static AGENTFORMER_REDUCTIONS: std::sync::LazyLock<AgentformerReductions> =
    std::sync::LazyLock::new(|| AgentformerReductions {
        run: AgentformerRun {
            train_frame_stride: 4,
            sample_k: 5,
            max_train_agents: Some(32),
            select_on_val: true,
            ..AgentformerRun::default()
        },
        vae_epochs: 25,
        dlow_epochs: 10,
    });

/// `num_epochs` set to `epochs`, the recipe's schedule shrunk in proportion (§7 item 5): its step
/// every `lr_schd_step` epochs and AgentFormer's constant span before the linear decay, each
/// rounded, at least 1.
fn shorten_schedule(config: &mut TrainConfig, epochs: usize) {
    let ratio = epochs as f64 / config.num_epochs as f64;
    let scaled = |span: usize| ((span as f64 * ratio).round() as usize).max(1);
    config.lr_constant_epochs = config.lr_constant_epochs.map(scaled);
    config.lr_schd_step = scaled(config.lr_schd_step);
    config.num_epochs = epochs;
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
        let tagged = [Variant::NoAnchors, Variant::Coordinates, Variant::EtInput, Variant::SceneAttention]
            .into_iter()
            .find(|variant| {
                variant
                    .tag()
                    .is_some_and(|(tag, space)| parts.get(1) == Some(&space_name(space)) && parts.get(2) == Some(&tag))
            });
        if tagged.is_some() {
            parts.remove(2);
        }
        let variant = tagged.unwrap_or(Variant::Model);
        let (backbone, space, dataset, seed, patience) = match parts[..] {
            [backbone, space, dataset, seed] => (backbone, space, dataset, seed, None),
            [backbone, space, dataset, seed, patience] => (backbone, space, dataset, seed, Some(patience)),
            _ => bail!(
                "cell {name:?}: expected \
                 <backbone>-<et[-noanchors|-coords|-sceneattn]|euclidean[-etinput]>-<dataset>-s<seed>[-p<patience>]"
            ),
        };
        if variant == Variant::SceneAttention && backbone != "agentformer" {
            bail!("cell {name:?}: sceneattn (attention within each scene) is an AgentFormer option, not {backbone}'s");
        }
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
        let config = &record["config"];
        let variant = match (config["anchors"].as_str(), config["input"].as_str()) {
            (Some("none"), _) if config["pred_svd"] == false => Variant::Coordinates,
            (Some("none"), _) => Variant::NoAnchors,
            (_, Some("et")) => Variant::EtInput,
            _ if config["backbone"]["agentformer"]["scene_attention"] == true => Variant::SceneAttention,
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

    /// The training recipe of a cell trained in one run: the reference's for the backbone in ET
    /// space, the original's in Euclidean space; `epochs` overrides the epoch count. The Euclidean
    /// AgentFormer trains in two ([`stages`](Self::stages)), so its cells are an error here.
    pub fn config(&self, epochs: Option<usize>) -> Result<TrainConfig> {
        if self.is_agentformer_euclidean() {
            bail!(
                "cell {}: the original AgentFormer trains in two runs (the VAE, then DLow on the frozen VAE); \
                 see Cell::stages",
                self.name()
            );
        }
        self.single_config(epochs)
    }

    /// The runs of this cell in order, each in its folder under `cell_dir`: one, `run`, for every
    /// cell but the Euclidean AgentFormer's, whose VAE trains in `vae` and whose DLow, on the
    /// VAE's `vae/best`, in `run` (both with [`AGENTFORMER_REDUCTIONS`]). The last run is the one
    /// tested; `epochs` overrides every run's epoch count.
    pub fn stages(&self, cell_dir: &Path, epochs: Option<usize>) -> Result<Vec<Stage>> {
        if !self.is_agentformer_euclidean() {
            return Ok(vec![Stage { dir: "run", config: self.single_config(epochs)? }]);
        }
        let recipe = |stage: AgentformerStage| -> Result<TrainConfig> {
            let recipe = EUCLIDEAN_RECIPES
                .iter()
                .find(|r| r.name == "agentformer" && r.stage == Some(stage.name()))
                .context("the AgentFormer recipes")?;
            let mut config = recipe.config(&self.dataset);
            config.seed = self.seed;
            config.patience = self.patience;
            let vae_checkpoint = match stage {
                AgentformerStage::Vae => None,
                AgentformerStage::Dlow => Some(cell_dir.join("vae/best").display().to_string()),
            };
            config.agentformer = Some(AgentformerRun { stage, vae_checkpoint, ..AGENTFORMER_REDUCTIONS.run.clone() });
            let reduced = match stage {
                AgentformerStage::Vae => AGENTFORMER_REDUCTIONS.vae_epochs,
                AgentformerStage::Dlow => AGENTFORMER_REDUCTIONS.dlow_epochs,
            };
            shorten_schedule(&mut config, epochs.unwrap_or(reduced));
            config.validated().with_context(|| format!("cell {} ({} stage)", self.name(), stage.name()))
        };
        Ok(vec![
            Stage { dir: "vae", config: recipe(AgentformerStage::Vae)? },
            Stage { dir: "run", config: recipe(AgentformerStage::Dlow)? },
        ])
    }

    /// The original AgentFormer's cells, the only ones trained in two runs.
    fn is_agentformer_euclidean(&self) -> bool {
        (self.space, self.backbone.as_str()) == (Space::Euclidean, "agentformer")
    }

    /// [`config`](Self::config) of a one-run cell.
    fn single_config(&self, epochs: Option<usize>) -> Result<TrainConfig> {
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
            Variant::Coordinates => {
                config.anchors = Some(Anchoring::None);
                config.pred_svd = false;
            }
            Variant::EtInput => config.input = Some(InputSpace::Et),
            Variant::SceneAttention => {
                let sizes = et_registry::AgentformerConfig { scene_attention: true, ..Default::default() };
                config.backbone = Some(et_registry::BackboneConfig::Agentformer(sizes));
            }
        }
        // Cells on SDD and GCS are a family of their own, begun after the k-means of
        // scikit-learn's algorithm landed: they use it (the reference's), not linfa's, which the
        // ETH/UCY cells were fitted with.
        if crate::paper::PIXEL_DATASETS.contains(&self.dataset.as_str()) {
            config.kmeans = Some(et_anchors::KMeansAlgorithm::Sklearn);
        }
        // GCS's annotation jumps turn the original SGCN's weights NaN in its first epoch
        // (docs/pixels.md): its cell trains and validates without the pedestrians that jump, and
        // is tested on every one. The other GCS cells train on them.
        if (self.space, self.backbone.as_str(), self.dataset.as_str()) == (Space::Euclidean, "sgcn", "gcs") {
            config.train_max_step = Some(GCS_MAX_STEP_PX);
        }
        if let Some(epochs) = epochs {
            config.num_epochs = epochs;
        }
        config.validated().with_context(|| format!("cell {}", self.name()))
    }

    /// Whether the cell finished with the epochs its recipe (and `epochs`) asks for, or stopped
    /// early under its patience.
    pub fn is_done(&self, cells_dir: &Path, epochs: Option<usize>) -> Result<bool> {
        let stages = self.stages(&cells_dir.join(self.name()), epochs)?;
        let wanted = stages.last().context("a cell has a run")?.config.num_epochs as u64;
        Ok(self.finished(cells_dir)?.is_some_and(|done| {
            done["epochs"].as_u64() == Some(wanted) || (self.patience.is_some() && done["stopped_early"] == true)
        }))
    }

    /// The finished full-recipe cell that makes this early-stopped one redundant: the same
    /// backbone, space, variant, dataset and seed trained by every epoch of its recipe, whose
    /// checkpoint an early stop could at best have selected too (docs/early-stopping.md). `None`
    /// for a full-recipe cell, or when its full-recipe twin has not finished.
    pub fn full_recipe_twin(&self, cells_dir: &Path, epochs: Option<usize>) -> Result<Option<Cell>> {
        if self.patience.is_none() {
            return Ok(None);
        }
        let twin = Cell { patience: None, ..self.clone() };
        Ok(twin.is_done(cells_dir, epochs)?.then_some(twin))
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

/// [`cell_command`] for every cell that has not finished, in order, leaving out early-stopped
/// cells whose full-recipe twin has finished ([`Cell::full_recipe_twin`]).
pub fn missing_commands(cells: &[Cell], cells_dir: &Path, epochs: Option<usize>, device: &str) -> Result<Vec<String>> {
    let mut commands = Vec::new();
    for cell in cells {
        if !cell.is_done(cells_dir, epochs)? && cell.full_recipe_twin(cells_dir, epochs)?.is_none() {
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
/// one child process per cell, `jobs` at a time; an early-stopped cell whose full-recipe twin
/// has finished is skipped, saying so. Returns the names of the cells that failed.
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
                    let outcome = match cell.full_recipe_twin(cells_dir, epochs) {
                        Ok(Some(twin)) => {
                            eprintln!("{}: skipped, the full-recipe cell {} has finished", cell.name(), twin.name());
                            Ok(())
                        }
                        Err(e) => Err(e),
                        Ok(None) if jobs <= 1 => run_cell(cell, cells_dir, epochs, device),
                        Ok(None) => run_cell_process(cell, cells_dir, epochs, device),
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
    let stages = cell.stages(&dir, epochs)?;
    if cell.is_done(cells_dir, epochs)? {
        eprintln!("{}: finished earlier, skipped", cell.name());
        return Ok(());
    }
    let options = RunOptions {
        device,
        progress: true,
        provenance: invocation(),
        state_cache: Some(STATE_CACHE.into()),
        ..RunOptions::default()
    };
    let mut runs = Vec::new();
    for stage in &stages {
        let stage_name = stage.config.stage().map_or(String::new(), |s| format!(" {s} stage in {}/", stage.dir));
        eprintln!("{}:{stage_name} training ({} epochs, resumes if interrupted)", cell.name(), stage.config.num_epochs);
        let summary = train(&stage.config, &dir.join(stage.dir), &options)?;
        let record: Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join(stage.dir).join("latest/state.json"))?)?;
        runs.push((stage, summary, record));
    }
    let (last, summary, record) = runs.last().context("a cell has a run")?;
    let (config, tested) = (&last.config, dir.join(last.dir).join("best"));
    let trained = load_trained(&tested, device)?;
    let (mut all, mut protocol) = (PedMetrics::default(), None::<ProtocolMetrics>);
    for scene in trained.test_predictions(None, trained.config.seed)? {
        all.extend(scene.metrics()?);
        match (&mut protocol, scene.protocol) {
            (Some(sum), Some(more)) => sum.extend(more),
            (sum @ None, more) => *sum = more,
            (Some(_), None) => bail!("{}: a scene without the model's test protocol", cell.name()),
        }
    }
    // A model tested by its authors on items of its own (AgentFormer) reports that protocol
    // beside the windows, as PECNet reports its own on them.
    if protocol.is_none() {
        protocol = trained.test_own_items(None, trained.config.seed)?;
    }
    let metrics = all.mean();
    let epochs_recorded = record["history"].as_array().map_or(0, Vec::len);
    let wall_s: f64 = runs.iter().map(|(_, _, record)| run_wall_s(record)).sum();
    let mut value = json!({
        "backbone": cell.backbone, "space": space_name(cell.space),
        "dataset": cell.dataset, "seed": cell.seed, "epochs": summary.epochs,
        "best_epoch": summary.best_epoch, "best_val": summary.best_val,
        "patience": cell.patience, "stopped_early": summary.stopped_early,
        "ade": metrics.ade, "fde": metrics.fde, "tcc": metrics.tcc, "col": metrics.col,
        "jade": metrics.jade, "jfde": metrics.jfde,
        "train_seconds_per_epoch": history_seconds(record, "train_seconds") / epochs_recorded.max(1) as f64,
        "wall_s": wall_s,
        "invocations": record["invocations"],
        "config": serde_json::to_value(config)?,
        "provenance": provenance(wall_s, json!({})),
    });
    value["commit"] = value["provenance"]["commit"].clone();
    if runs.len() > 1 {
        // Every run but the tested one, e.g. the AgentFormer VAE under its DLow.
        let earlier: Vec<Value> = runs[..runs.len() - 1]
            .iter()
            .map(|(stage, summary, record)| {
                json!({"dir": stage.dir, "stage": stage.config.stage(), "epochs": summary.epochs,
                    "best_epoch": summary.best_epoch, "best_val": summary.best_val, "wall_s": run_wall_s(record),
                    "config": serde_json::to_value(&stage.config).unwrap_or(Value::Null)})
            })
            .collect();
        value["earlier_runs"] = Value::Array(earlier);
    }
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

/// The sum of one per-epoch duration (`train_seconds`, `val_seconds`) over a run record's history.
fn history_seconds(record: &Value, key: &str) -> f64 {
    record["history"].as_array().map_or(0.0, |history| history.iter().filter_map(|h| h[key].as_f64()).sum())
}

/// A run's measured seconds: its initialisation, every epoch's training and validation.
fn run_wall_s(record: &Value) -> f64 {
    history_seconds(record, "train_seconds")
        + history_seconds(record, "val_seconds")
        + record["init_seconds"].as_f64().unwrap_or(0.0)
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
        let coords = Cell::parse("sgcn-et-coords-univ-s0-p20").expect("parses");
        assert_eq!(
            (coords.variant, coords.space, coords.name()),
            (Variant::Coordinates, Space::Et, "sgcn-et-coords-univ-s0-p20".into())
        );
        let config = coords.config(None).expect("config");
        assert_eq!((config.anchors, config.pred_svd, config.pred_k()), (Some(Anchoring::None), false, 24));
        assert!(Cell::parse("sgcn-euclidean-coords-univ-s0").is_err());
        assert!(Cell::parse("sgcn-euclidean-noanchors-zara1-s0").is_err());
        assert!(Cell::parse("sgcn-et-etinput-zara1-s0").is_err());
        let stgcnn = Cell::parse("stgcnn-euclidean-etinput-zara1-s0").expect("parses");
        let error = format!("{:#}", stgcnn.config(None).expect_err("no ET-input STGCNN"));
        assert!(error.contains("Euclidean sgcn only"), "{error}");
    }

    #[test]
    fn only_the_euclidean_sgcn_gcs_cell_trains_without_the_annotation_jumps() {
        let limit = |name: &str| Cell::parse(name).expect("parses").config(None).expect("config").train_max_step;
        assert_eq!(limit("sgcn-euclidean-gcs-s0"), Some(GCS_MAX_STEP_PX));
        assert_eq!(limit("sgcn-euclidean-gcs-s1"), Some(GCS_MAX_STEP_PX), "every seed of it");
        for others in
            ["sgcn-et-gcs-s0-p20", "stgcnn-euclidean-gcs-s0", "pecnet-euclidean-gcs-s0", "sgcn-euclidean-sdd-s0"]
        {
            assert_eq!(limit(others), None, "{others}");
        }
    }

    #[test]
    fn scene_attention_cells_are_agentformer_et_cells_with_the_option_recorded() {
        let cell = Cell::parse("agentformer-et-sceneattn-univ-s0-p20").expect("parses");
        assert_eq!((cell.variant, cell.space, cell.patience), (Variant::SceneAttention, Space::Et, Some(20)));
        assert_eq!(cell.name(), "agentformer-et-sceneattn-univ-s0-p20");
        let config = cell.config(None).expect("config");
        let record = serde_json::json!({
            "space": "et", "backbone": "agentformer", "dataset": "univ", "seed": 0, "patience": 20,
            "config": serde_json::to_value(&config).expect("serialises"),
        });
        assert_eq!(Cell::of_record(&record).expect("a cell").name(), cell.name());
        // The reference's cell records no option, so its record names the reference's cell.
        let reference = Cell::parse("agentformer-et-univ-s0-p20").expect("parses").config(None).expect("config");
        let record = serde_json::json!({
            "space": "et", "backbone": "agentformer", "dataset": "univ", "seed": 0, "patience": 20,
            "config": serde_json::to_value(&reference).expect("serialises"),
        });
        assert_eq!(Cell::of_record(&record).expect("a cell").variant, Variant::Model);
        assert!(Cell::parse("sgcn-et-sceneattn-univ-s0").is_err(), "an AgentFormer option only");
        assert!(Cell::parse("agentformer-euclidean-sceneattn-univ-s0").is_err(), "ET space only");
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
        // A finished full-recipe run of the same seed makes the early-stopped cell redundant; an
        // unfinished one does not.
        let full = cells_dir.join("lbebm-et-eth-s0");
        std::fs::create_dir_all(&full).expect("dir");
        std::fs::write(full.join("cell.json"), r#"{"epochs": 255}"#).expect("writes");
        assert_eq!(missing_commands(&cells, &cells_dir, None, "cpu").expect("lists").len(), 2);
        assert_eq!(cell("eth").full_recipe_twin(&cells_dir, None).expect("reads"), None);
        std::fs::write(full.join("cell.json"), r#"{"epochs": 256}"#).expect("writes");
        let listed = missing_commands(&cells, &cells_dir, None, "cpu").expect("lists");
        assert_eq!(listed.len(), 1);
        assert!(listed[0].contains("lbebm-et-hotel-s0-p20"), "{}", listed[0]);
        let twin = cell("eth").full_recipe_twin(&cells_dir, None).expect("reads").expect("finished");
        assert_eq!(twin.name(), "lbebm-et-eth-s0");
    }

    #[test]
    fn the_euclidean_agentformer_cell_chains_its_reduced_vae_and_dlow() {
        let cell = Cell::parse("agentformer-euclidean-zara1-s2").expect("parses");
        assert!(format!("{:#}", cell.config(None).expect_err("two runs")).contains("two runs"));
        let cell_dir = Path::new("cells/agentformer-euclidean-zara1-s2");
        let stages = cell.stages(cell_dir, None).expect("stages");
        let dirs: Vec<&str> = stages.iter().map(|s| s.dir).collect();
        assert_eq!(dirs, ["vae", "run"]);
        let [vae, dlow] = [&stages[0].config, &stages[1].config];
        assert_eq!((vae.stage(), dlow.stage()), (Some("vae"), Some("dlow")));
        // ET-AgentFormer is one stage: its cell names none (it used to log "vae stage").
        let et = Cell::parse("agentformer-et-sceneattn-zara1-s0-p20").expect("parses");
        assert_eq!(et.config(None).expect("one run").stage(), None);
        // §7 item 5: 100 → 25 epochs with StepLR every 10 → 3 (2.5 rounded); 50 → 10 with 5 → 1,
        // and zara1's DLow keeps its rate constant for 10 → 2 epochs before the linear decay.
        assert_eq!((vae.num_epochs, vae.lr_schd_step, vae.lr), (25, 3, 1e-4));
        assert_eq!((dlow.num_epochs, dlow.lr_schd_step, dlow.lr_constant_epochs), (10, 1, Some(2)));
        assert_eq!((vae.seed, dlow.seed), (2, 2));
        let run = dlow.agentformer_run();
        assert_eq!(run.vae_checkpoint.as_deref(), Some("cells/agentformer-euclidean-zara1-s2/vae/best"));
        assert_eq!(
            (run.train_frame_stride, run.sample_k, run.max_train_agents, run.select_on_val),
            (4, 5, Some(32), true)
        );
        assert_eq!(vae.agentformer_run().vae_checkpoint, None);
        assert!(!et_train::agentformer_reductions(vae).is_empty());
        let quick = cell.stages(cell_dir, Some(1)).expect("stages");
        assert!(quick.iter().all(|s| s.config.num_epochs == 1 && s.config.lr_schd_step >= 1));
        let plain = Cell::parse("sgcn-euclidean-zara1-s0").expect("parses").stages(cell_dir, None).expect("stages");
        assert_eq!((plain.len(), plain[0].dir, plain[0].config.num_epochs), (1, "run", 300));
        // SDD and GCS, without an official AgentFormer config, chain the same reduced stages on
        // pixels ÷ 20.
        let zara1_reductions = et_train::agentformer_reductions(vae);
        for pixels in ["agentformer-euclidean-sdd-s0", "agentformer-euclidean-gcs-s0"] {
            let stages = Cell::parse(pixels).expect("parses").stages(cell_dir, None).expect(pixels);
            let [pixel_vae, pixel_dlow] = [&stages[0].config, &stages[1].config];
            let epochs = (pixel_vae.num_epochs, pixel_dlow.num_epochs);
            assert_eq!((epochs, pixel_vae.model_scale(), pixel_dlow.model_scale()), ((25, 10), 20.0, 20.0));
            assert_eq!(et_train::agentformer_reductions(pixel_vae), zara1_reductions, "{pixels}");
        }
    }

    #[test]
    fn a_record_names_its_cell_with_its_variant_and_patience() {
        let record = |config: Value, patience: Value| json!({"backbone": "sgcn", "space": "et", "dataset": "univ", "seed": 0, "patience": patience, "config": config});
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
