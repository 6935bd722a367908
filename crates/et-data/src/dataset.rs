//! The seven datasets of the paper and how each split is assembled from the files in `data/`.

use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use ndarray::{Array3, ArrayView3, Axis, concatenate};

use crate::error::{Error, Result};
use crate::reader::{Row, parse_rows, read_rows};
use crate::sequence::{Scene, SequenceConfig, cut_sequences};

/// A dataset of the paper. ETH/UCY scenes are leave-one-out folders in metres; SDD and GCS are in
/// image pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Dataset {
    /// ETH (biwi_eth held out).
    Eth,
    /// HOTEL (biwi_hotel held out).
    Hotel,
    /// UNIV (students001 + students003 held out).
    Univ,
    /// ZARA1 (crowds_zara01 held out).
    Zara1,
    /// ZARA2 (crowds_zara02 held out).
    Zara2,
    /// Stanford Drone Dataset, TrajNet split, pixels.
    Sdd,
    /// Grand Central Station, from the raw annotations, pixels.
    Gcs,
}

/// A data split.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Split {
    /// Training data.
    Train,
    /// Validation data (checkpoint selection; the descriptor is fitted on train + val).
    Val,
    /// Held-out test data.
    Test,
}

impl Split {
    /// All splits in the order train, val, test.
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];

    /// Lower-case name, as used for folders.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

impl fmt::Display for Split {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Split {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Split::ALL.into_iter().find(|d| d.name() == s).ok_or_else(|| Error::UnknownName {
            what: "split",
            name: s.to_string(),
            expected: "train, val, test".into(),
        })
    }
}

/// SDD: the author's loader hint (EigenTrajectory issues #5 and #7): "divide by 20", since SDD is
/// in pixels; see [`Dataset::model_scale`].
const PIXEL_SCALE: f64 = 20.0;
/// Fraction of each SDD training recording's frame range that stays in train; the rest is val.
pub const SDD_TRAIN_FRACTION: f64 = 0.8;
/// Seconds between two time steps, in every dataset (ETH/UCY and SDD at 2.5 fps, GCS resampled).
pub const TIME_STEP_S: f64 = 0.4;
/// GCS: annotations past this frame are dropped ("officially only up to 100,000 frames are labeled").
pub const GCS_LAST_FRAME: f64 = 100_000.0;
/// GCS: the interpolation step in video frames (10 frames = 0.4 s at 25 fps).
pub const GCS_STEP: f64 = 10.0;
/// ETH/UCY: frame ids advance by 10 per time step in the Social-GAN files.
const ETH_UCY_FRAME_STEP: f64 = 10.0;
/// SDD: TrajNet's frame ids advance by 12 per time step (30 fps video, 2.5 fps annotations).
const SDD_FRAME_STEP: f64 = 12.0;
/// GCS split boundaries in frames: train `[0, 60000)`, val `[60000, 80000)`, test `[80000, 100000]`.
pub const GCS_SPLIT_FRAMES: [f64; 2] = [60_000.0, 80_000.0];

impl Dataset {
    /// Every dataset, ETH/UCY first.
    pub const ALL: [Dataset; 7] =
        [Dataset::Eth, Dataset::Hotel, Dataset::Univ, Dataset::Zara1, Dataset::Zara2, Dataset::Sdd, Dataset::Gcs];
    /// The five leave-one-out ETH/UCY scenes.
    pub const ETH_UCY: [Dataset; 5] = [Dataset::Eth, Dataset::Hotel, Dataset::Univ, Dataset::Zara1, Dataset::Zara2];

    /// Lower-case name, as used on the command line and for folders.
    pub fn name(self) -> &'static str {
        match self {
            Dataset::Eth => "eth",
            Dataset::Hotel => "hotel",
            Dataset::Univ => "univ",
            Dataset::Zara1 => "zara1",
            Dataset::Zara2 => "zara2",
            Dataset::Sdd => "sdd",
            Dataset::Gcs => "gcs",
        }
    }

    /// Unit of the coordinates: `"m"` or `"px"`.
    pub fn unit(self) -> &'static str {
        match self {
            Dataset::Sdd | Dataset::Gcs => "px",
            _ => "m",
        }
    }

    /// What the models see is the data divided by this: 20 on SDD and GCS, 1 on ETH/UCY.
    ///
    /// The author trains on SDD with its pixel coordinates divided by 20 and reports ADE/FDE in
    /// pixels (EigenTrajectory issues #5 and #7); GCS, in pixels too and never described, gets the
    /// same. The data here stay in their own unit ([`Dataset::unit`]): the trainer divides what
    /// it trains on and what a model is given, and multiplies the predictions back.
    pub fn model_scale(self) -> f64 {
        match self {
            Dataset::Sdd | Dataset::Gcs => PIXEL_SCALE,
            _ => 1.0,
        }
    }

    /// Speed threshold (units per 0.4 s step) between the "static" and "moving" descriptor groups.
    ///
    /// ETH/UCY: the official configs. SDD: the author's 0.326 for coordinates divided by 20, so
    /// 6.52 px. GCS has no published value; we use the SDD one (documented in `data/README.md`).
    pub fn static_dist(self) -> f64 {
        match self {
            Dataset::Eth => 0.419,
            Dataset::Hotel => 0.353,
            Dataset::Univ => 0.227,
            Dataset::Zara1 => 0.338,
            Dataset::Zara2 => 0.350,
            Dataset::Sdd | Dataset::Gcs => 0.326 * PIXEL_SCALE,
        }
    }

    /// Frame ids between two consecutive time steps (0.4 s): 10 on ETH/UCY (the Social-GAN files)
    /// and GCS (resampled every [`GCS_STEP`] video frames), 12 on SDD (TrajNet's 30 fps ids).
    pub fn frame_step(self) -> f64 {
        match self {
            Dataset::Sdd => SDD_FRAME_STEP,
            Dataset::Gcs => GCS_STEP,
            _ => ETH_UCY_FRAME_STEP,
        }
    }

    /// The recordings one split is made of, before cutting: ETH/UCY's files, SDD's with train and
    /// val divided and test in pixels, GCS's interpolated annotations of the split's frames.
    ///
    /// `data_root` is the project's `data/` folder (see [`default_data_root`]).
    pub fn recordings(self, data_root: &Path, split: Split) -> Result<Vec<Recording>> {
        match self {
            Dataset::Sdd => sdd_recordings(data_root, split),
            Dataset::Gcs => gcs_recordings(data_root, split),
            _ => folder_recordings(&data_root.join(self.name()).join(split.name())),
        }
    }

    /// Loads one split and cuts it into scenes.
    ///
    /// `data_root` is the project's `data/` folder (see [`default_data_root`]).
    pub fn load(self, data_root: &Path, split: Split, config: &SequenceConfig) -> Result<SplitData> {
        let recordings = self.recordings(data_root, split)?;
        let mut scenes = Vec::new();
        for (source, recording) in recordings.iter().enumerate() {
            scenes.extend(cut_sequences(&recording.rows, &recording.path, source, config)?);
        }
        let folder = match self {
            Dataset::Sdd => data_root.join("sdd"),
            Dataset::Gcs => data_root.join("gcs"),
            _ => data_root.join(self.name()).join(split.name()),
        };
        if scenes.is_empty() {
            return Err(Error::EmptySplit {
                path: folder,
                expected: format!(
                    "window of {} frames with at least {} pedestrians present throughout",
                    config.seq_len(),
                    config.min_peds
                ),
            });
        }
        Ok(SplitData { dataset: self, split, files: recordings.into_iter().map(|r| r.path).collect(), scenes })
    }
}

impl Dataset {
    /// Observations and futures of several splits, stacked in the given order (e.g. train + val,
    /// the descriptor's fitting set).
    ///
    /// # Shapes
    /// → `(N_total, obs_len, 2)`, `(N_total, pred_len, 2)`.
    pub fn load_stacked(
        self,
        data_root: &Path,
        splits: &[Split],
        config: &SequenceConfig,
    ) -> Result<(Array3<f64>, Array3<f64>)> {
        let loaded = splits.iter().map(|&s| self.load(data_root, s, config)).collect::<Result<Vec<_>>>()?;
        Ok(stack_splits(&loaded.iter().collect::<Vec<_>>()))
    }
}

impl fmt::Display for Dataset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Dataset {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Dataset::ALL.into_iter().find(|d| d.name() == s.to_ascii_lowercase()).ok_or_else(|| Error::UnknownName {
            what: "dataset",
            name: s.to_string(),
            expected: Dataset::ALL.map(Dataset::name).join(", "),
        })
    }
}

/// The project's `data/` folder, looked up at run time: `$EIGENTRAJ_DATA` if set; else the
/// nearest `data/` (holding `README.md` and `eth/`) in the working directory or one of its
/// parents, so that an installed binary finds a clone's data when run inside it; else the
/// workspace this crate was built in, if it still exists; else `./data`, whose absence the loader
/// then reports by name.
pub fn default_data_root() -> PathBuf {
    if let Some(root) = std::env::var_os("EIGENTRAJ_DATA") {
        return PathBuf::from(root);
    }
    let is_data = |dir: &Path| dir.join("README.md").is_file() && dir.join("eth").is_dir();
    let from_cwd =
        std::env::current_dir().ok().and_then(|cwd| cwd.ancestors().map(|a| a.join("data")).find(|d| is_data(d)));
    let built_in = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data");
    from_cwd.or_else(|| is_data(&built_in).then_some(built_in)).unwrap_or_else(|| PathBuf::from("data"))
}

/// Observations and futures of several splits, stacked in order; splits without scenes add
/// nothing, and none at all give no trajectories (`(0, 0, 2)` each), which every fit downstream
/// refuses by name.
///
/// # Panics
/// If the splits were cut with different window lengths (load them with one config).
///
/// # Shapes
/// → `(N_total, obs_len, 2)`, `(N_total, pred_len, 2)`.
pub fn stack_splits(splits: &[&SplitData]) -> (Array3<f64>, Array3<f64>) {
    let splits: Vec<&&SplitData> = splits.iter().filter(|s| !s.scenes.is_empty()).collect();
    if splits.is_empty() {
        return (Array3::zeros((0, 0, 2)), Array3::zeros((0, 0, 2)));
    }
    let (obs, fut): (Vec<_>, Vec<_>) = splits.iter().map(|s| s.stacked()).unzip();
    let cat = |parts: &[Array3<f64>]| {
        let views: Vec<ArrayView3<f64>> = parts.iter().map(Array3::view).collect();
        concatenate(Axis(0), &views).expect("splits share their window lengths")
    };
    (cat(&obs), cat(&fut))
}

/// A split cut into scenes.
#[derive(Debug, Clone)]
pub struct SplitData {
    /// Which dataset.
    pub dataset: Dataset,
    /// Which split.
    pub split: Split,
    /// The source recordings, in the order they were read (`Scene::source` indexes this).
    pub files: Vec<PathBuf>,
    /// All scenes of all recordings.
    pub scenes: Vec<Scene>,
}

impl SplitData {
    /// Pedestrians summed over scenes (a pedestrian in several windows counts in each).
    pub fn num_peds(&self) -> usize {
        self.scenes.iter().map(Scene::num_peds).sum()
    }

    /// Observations and futures of every pedestrian of every scene, stacked in scene order.
    ///
    /// # Shapes
    /// → `(N_total, obs_len, 2)`, `(N_total, pred_len, 2)`.
    pub fn stacked(&self) -> (Array3<f64>, Array3<f64>) {
        if self.scenes.is_empty() {
            return (Array3::zeros((0, 0, 2)), Array3::zeros((0, 0, 2)));
        }
        let cat = |f: fn(&Scene) -> ArrayView3<'_, f64>| {
            let views: Vec<ArrayView3<f64>> = self.scenes.iter().map(f).collect();
            concatenate(Axis(0), &views).expect("scenes share their window lengths")
        };
        (cat(|s| s.obs.view()), cat(|s| s.fut.view()))
    }

    /// Pedestrians flagged non-linear.
    pub fn num_nonlinear(&self) -> usize {
        self.scenes.iter().flat_map(|s| &s.nonlinear).filter(|&&f| f).count()
    }
}

/// One recording of a split: its rows as the split has them (SDD test in pixels, GCS
/// interpolated and cut to the split's frames), and the file they came from.
#[derive(Debug, Clone)]
pub struct Recording {
    /// The source file, as error messages name it.
    pub path: PathBuf,
    /// Its rows, in file order.
    pub rows: Vec<Row>,
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io { path: path.to_path_buf(), source }
}

/// Every `*.txt` of a folder, sorted by name (the reference uses `os.listdir` order).
fn folder_recordings(folder: &Path) -> Result<Vec<Recording>> {
    let mut paths = Vec::new();
    for entry in std::fs::read_dir(folder).map_err(io_error(folder))? {
        let path = entry.map_err(io_error(folder))?.path();
        if path.extension().is_some_and(|e| e == "txt") {
            paths.push(path);
        }
    }
    if paths.is_empty() {
        return Err(Error::EmptySplit { path: folder.to_path_buf(), expected: "*.txt data file".into() });
    }
    paths.sort();
    paths.into_iter().map(|path| Ok(Recording { rows: read_rows(&path)?, path })).collect()
}

/// SDD. Train and val come from the pixel training files: each recording's first
/// [`SDD_TRAIN_FRACTION`] of its frame range is train, the rest val, assigned per 20-step track by
/// its first frame. Test exists only in metres and is converted back with the scene's version-A
/// ratio from `H_SDD.txt`, rounded to 2 decimals (lossless, see `data/README.md`).
fn sdd_recordings(data_root: &Path, split: Split) -> Result<Vec<Recording>> {
    let sdd = data_root.join("sdd");
    match split {
        Split::Train | Split::Val => {
            let mut recordings = folder_recordings(&sdd.join("pixel/train"))?;
            for recording in &mut recordings {
                let (lo, hi) = recording
                    .rows
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), r| (lo.min(r.frame), hi.max(r.frame)));
                let cutoff = lo + SDD_TRAIN_FRACTION * (hi - lo);
                let mut track_start: HashMap<u64, f64> = HashMap::new();
                for r in &recording.rows {
                    let start = track_start.entry(r.ped.to_bits()).or_insert(r.frame);
                    *start = start.min(r.frame);
                }
                let in_val = |r: &Row| track_start[&r.ped.to_bits()] >= cutoff;
                recording.rows.retain(|r| in_val(r) == (split == Split::Val));
            }
            Ok(recordings)
        }
        Split::Test => {
            let ratios = read_sdd_ratios(&sdd.join("H_SDD.txt"))?;
            let mut recordings = folder_recordings(&sdd.join("meter/test"))?;
            for recording in &mut recordings {
                let scene = recording.path.file_stem().and_then(|s| s.to_str()).unwrap_or_default().to_string();
                let ratio = *ratios.get(&scene).ok_or_else(|| Error::Malformed {
                    path: sdd.join("H_SDD.txt"),
                    line: 0,
                    expected: format!("a version-A row for scene {scene} (needed by {})", recording.path.display()),
                    found: "no such row".into(),
                })?;
                for r in &mut recording.rows {
                    r.x = (r.x / ratio * 100.0).round() / 100.0;
                    r.y = (r.y / ratio * 100.0).round() / 100.0;
                }
            }
            Ok(recordings)
        }
    }
}

/// `H_SDD.txt`: scene (file name without `.jpg`) → metres per pixel of its version-A row.
pub fn read_sdd_ratios(path: &Path) -> Result<HashMap<String, f64>> {
    let text = std::fs::read_to_string(path).map_err(io_error(path))?;
    let mut ratios = HashMap::new();
    for (index, line) in text.lines().enumerate().skip(1) {
        let fields: Vec<&str> = line.trim().split('\t').collect();
        if line.trim().is_empty() {
            continue;
        }
        let malformed = |expected: &str, found: &str| Error::Malformed {
            path: path.to_path_buf(),
            line: index + 1,
            expected: expected.into(),
            found: found.into(),
        };
        if fields.len() != 13 {
            return Err(malformed("13 tab-separated columns (File … Ratio)", line));
        }
        if fields[3] != "A" {
            continue;
        }
        let ratio: f64 = fields[12]
            .parse()
            .ok()
            .filter(|r: &f64| r.is_finite() && *r > 0.0)
            .ok_or_else(|| malformed("a positive Ratio in the last column", fields[12]))?;
        let scene = fields[0].trim_end_matches(".jpg").to_string();
        ratios.insert(scene, ratio);
    }
    Ok(ratios)
}

/// GCS from `gcs/raw/annotations.tsv` (`ped_id frame x_px y_px`): points past
/// [`GCS_LAST_FRAME`] are dropped, each pedestrian is linearly interpolated at [`GCS_STEP`]-frame
/// steps from its first to its last annotated frame, and the interpolated points are split by frame
/// at [`GCS_SPLIT_FRAMES`] (6:2:2 of the 100,000 labelled frames).
fn gcs_recordings(data_root: &Path, split: Split) -> Result<Vec<Recording>> {
    let path = data_root.join("gcs/raw/annotations.tsv");
    let text = std::fs::read_to_string(&path).map_err(io_error(&path))?;
    // The raw column order differs from the 4-column format: swap ped and frame after parsing.
    let body: String = text.lines().map(|l| if l.starts_with('#') { "" } else { l }).collect::<Vec<_>>().join("\n");
    let raw = parse_rows(&body, &path)?;
    // Per pedestrian: its id and its (frame, x, y) points.
    type Track = (f64, Vec<(f64, f64, f64)>);
    let mut tracks: Vec<Track> = Vec::new();
    let mut index_of: HashMap<u64, usize> = HashMap::new();
    for r in &raw {
        let (ped, frame) = (r.frame, r.ped);
        // Frame ids are non-negative integers; anything else would make the interpolation below
        // walk an absurd range (a frame of −1e17 once grew the process past 4.5 GB).
        if !(frame >= 0.0 && frame.fract() == 0.0) {
            return Err(Error::Malformed {
                path: path.clone(),
                line: r.line,
                expected: "a non-negative integer frame id in the second column".into(),
                found: format!("{frame}"),
            });
        }
        if frame > GCS_LAST_FRAME {
            continue;
        }
        let i = *index_of.entry(ped.to_bits()).or_insert_with(|| {
            tracks.push((ped, Vec::new()));
            tracks.len() - 1
        });
        tracks[i].1.push((frame, r.x, r.y));
    }
    let (lo, hi) = match split {
        Split::Train => (f64::NEG_INFINITY, GCS_SPLIT_FRAMES[0]),
        Split::Val => (GCS_SPLIT_FRAMES[0], GCS_SPLIT_FRAMES[1]),
        Split::Test => (GCS_SPLIT_FRAMES[1], f64::INFINITY),
    };
    let mut rows = Vec::new();
    for (ped, mut points) in tracks {
        points.sort_by(|a, b| a.0.total_cmp(&b.0));
        let first = points[0].0;
        let last = points[points.len() - 1].0;
        let mut segment = 0;
        let mut step = 0.0;
        loop {
            let frame = first + step * GCS_STEP;
            if frame > last {
                break;
            }
            step += 1.0;
            while segment + 1 < points.len() && points[segment + 1].0 < frame {
                segment += 1;
            }
            let (f0, x0, y0) = points[segment];
            let (f1, x1, y1) = points[(segment + 1).min(points.len() - 1)];
            let w = if f1 > f0 { (frame - f0) / (f1 - f0) } else { 0.0 };
            if frame >= lo && frame < hi {
                rows.push(Row { frame, ped, x: x0 + w * (x1 - x0), y: y0 + w * (y1 - y0), line: 0 });
            }
        }
    }
    Ok(vec![Recording { path, rows }])
}
