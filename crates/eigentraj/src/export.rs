//! What `test` and `evaluate` write — predictions and metrics as JSON, CSV or NPZ, chosen by the
//! output file's extension — and the scene record both commands fill.

use std::io::{Cursor, Write};
use std::path::Path;

use anyhow::{Context, Result, bail};
use et_metrics::PedMetrics;
use ndarray::{Array1, Array2, Array3, Array4, ArrayView3, ArrayView4, Axis, concatenate};
use ndarray_npy::NpzWriter;
use serde::Serialize;
use serde::ser::{SerializeMap, Serializer};
use serde_json::{Value, json};

/// An output format, named by the file's extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Format {
    Json,
    Csv,
    Npz,
}

impl Format {
    fn of(path: &Path) -> Result<Format> {
        match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
            Some("json") => Ok(Format::Json),
            Some("csv") => Ok(Format::Csv),
            Some("npz") => Ok(Format::Npz),
            _ => bail!("{}: unknown output format: the file name must end in .json, .csv or .npz", path.display()),
        }
    }
}

/// One scene's arrays and, where known, where it comes from.
pub struct SceneRecord {
    /// File name of the recording it was cut from.
    pub file: Option<String>,
    /// Frame ids of the observed steps (when `obs` is given), then of the future steps.
    pub frames: Option<Vec<i64>>,
    /// Pedestrian ids, in the order of the arrays' pedestrian axis.
    pub peds: Option<Vec<i64>>,
    /// Observed positions.
    ///
    /// # Shapes
    /// `(N, T_obs, 2)`
    pub obs: Option<Array3<f64>>,
    /// Ground-truth futures.
    ///
    /// # Shapes
    /// `(N, T, 2)`
    pub gt: Array3<f64>,
    /// Predicted futures.
    ///
    /// # Shapes
    /// `(S, N, T, 2)`
    pub pred: Array4<f64>,
}

impl SceneRecord {
    /// Pedestrian `p`'s id: the recorded one, else its index in the scene.
    fn ped(&self, p: usize) -> i64 {
        self.peds.as_ref().map_or(p as i64, |ids| ids[p])
    }

    /// The frame id of step `t` of the observed (`future` false) or future steps.
    fn frame(&self, future: bool, t: usize) -> Option<i64> {
        let obs_len = self.obs.as_ref().map_or(0, |o| o.shape()[1]);
        self.frames.as_ref().map(|f| f[if future { obs_len + t } else { t }])
    }
}

/// An id read as a float (the 4-column text format) as the integer it must be.
pub fn integer_id(value: f64, what: &str) -> Result<i64> {
    // Exactly representable integers only (|v| ≤ 2^53).
    if value.is_finite() && value.fract() == 0.0 && value.abs() <= 9_007_199_254_740_992.0 {
        Ok(value as i64)
    } else {
        bail!("{what} {value} is not an integer id")
    }
}

/// Writes `bytes` to `path` through a temporary file and a rename.
fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    et_fs::write_file_atomic(path, bytes).with_context(|| format!("{}: cannot write", path.display()))
}

/// Writes predictions: JSON in `evaluate`'s input schema (so the file can be scored again), CSV
/// with one row per point, or NPZ with the scenes concatenated along the pedestrian axis. JSON
/// and CSV are streamed to the file (a GCS test split's are gigabytes: built in memory, its JSON
/// once took 21 GB and the process was killed).
pub fn write_predictions(path: &Path, scenes: &[SceneRecord], unit: &str, time_step_s: f64) -> Result<()> {
    let written = match Format::of(path)? {
        Format::Json => et_fs::write_file_atomic_with(path, |out| {
            let document = PredictionsJson { unit, time_step_s, scenes: SceneList(scenes) };
            Ok(serde_json::to_writer_pretty(out, &document)?)
        }),
        Format::Csv => {
            et_fs::write_file_atomic_with(path, |out| predictions_csv(out, scenes).map_err(std::io::Error::other))
        }
        Format::Npz => {
            let bytes = predictions_npz(scenes).with_context(|| path.display().to_string())?;
            et_fs::write_file_atomic(path, &bytes)
        }
    };
    written.with_context(|| format!("{}: cannot write", path.display()))
}

/// `evaluate`'s input document, serialised straight from the arrays.
#[derive(Serialize)]
struct PredictionsJson<'a> {
    unit: &'a str,
    time_step_s: f64,
    scenes: SceneList<'a>,
}

struct SceneList<'a>(&'a [SceneRecord]);

impl Serialize for SceneList<'_> {
    fn serialize<S: Serializer>(&self, serializer: S) -> std::result::Result<S::Ok, S::Error> {
        serializer.collect_seq(self.0.iter().map(SceneJson))
    }
}

/// One scene: `gt`, `pred`, then whichever of `file`, `frames`, `peds` and `obs` it has.
struct SceneJson<'a>(&'a SceneRecord);

impl Serialize for SceneJson<'_> {
    fn serialize<S: Serializer>(&self, serializer: S) -> std::result::Result<S::Ok, S::Error> {
        let s = self.0;
        let mut map = serializer.serialize_map(None)?;
        map.serialize_entry("gt", &Nested3(s.gt.view()))?;
        map.serialize_entry("pred", &Samples(s.pred.view()))?;
        if let Some(file) = &s.file {
            map.serialize_entry("file", file)?;
        }
        if let Some(frames) = &s.frames {
            map.serialize_entry("frames", frames)?;
        }
        if let Some(peds) = &s.peds {
            map.serialize_entry("peds", peds)?;
        }
        if let Some(obs) = &s.obs {
            map.serialize_entry("obs", &Nested3(obs.view()))?;
        }
        map.end()
    }
}

/// `[N][T][2]` nested lists.
struct Nested3<'a>(ArrayView3<'a, f64>);

impl Serialize for Nested3<'_> {
    fn serialize<S: Serializer>(&self, serializer: S) -> std::result::Result<S::Ok, S::Error> {
        serializer.collect_seq(
            self.0.outer_iter().map(|path| {
                path.outer_iter().map(|point| point.iter().copied().collect::<Vec<f64>>()).collect::<Vec<_>>()
            }),
        )
    }
}

/// `[S][N][T][2]` nested lists.
struct Samples<'a>(ArrayView4<'a, f64>);

impl Serialize for Samples<'_> {
    fn serialize<S: Serializer>(&self, serializer: S) -> std::result::Result<S::Ok, S::Error> {
        serializer.collect_seq(self.0.outer_iter().map(Nested3))
    }
}

/// One row per point: observed, ground-truth and predicted.
fn predictions_csv(out: &mut impl Write, scenes: &[SceneRecord]) -> csv::Result<()> {
    let mut out = csv::Writer::from_writer(out);
    out.write_record(["scene", "file", "ped", "kind", "sample", "step", "frame", "x", "y"])?;
    for (index, s) in scenes.iter().enumerate() {
        let file = s.file.as_deref().unwrap_or("");
        let mut row = |p: usize, kind: &str, sample: Option<usize>, future: bool, t: usize, xy: [f64; 2]| {
            let frame = s.frame(future, t).map_or(String::new(), |f| f.to_string());
            let sample = sample.map_or(String::new(), |k| k.to_string());
            let fields = [index.to_string(), file.to_string(), s.ped(p).to_string(), kind.into(), sample];
            let rest = [t.to_string(), frame, xy[0].to_string(), xy[1].to_string()];
            out.write_record(fields.iter().chain(&rest))
        };
        for p in 0..s.gt.shape()[0] {
            if let Some(obs) = &s.obs {
                for t in 0..obs.shape()[1] {
                    row(p, "obs", None, false, t, [obs[[p, t, 0]], obs[[p, t, 1]]])?;
                }
            }
            for t in 0..s.gt.shape()[1] {
                row(p, "gt", None, true, t, [s.gt[[p, t, 0]], s.gt[[p, t, 1]]])?;
            }
            for k in 0..s.pred.shape()[0] {
                for t in 0..s.gt.shape()[1] {
                    row(p, "pred", Some(k), true, t, [s.pred[[k, p, t, 0]], s.pred[[k, p, t, 1]]])?;
                }
            }
        }
    }
    out.flush()?;
    Ok(())
}

/// The scenes concatenated along the pedestrian axis: `gt (P, T, 2)`, `pred (S, P, T, 2)`,
/// `scene (P)`, `ped (P)`, and `obs (P, T_obs, 2)` and `frames (P, T_obs + T)` when every scene
/// has them.
fn predictions_npz(scenes: &[SceneRecord]) -> Result<Vec<u8>> {
    let Some(first) = scenes.first() else { bail!("no scenes to write") };
    for (index, s) in scenes.iter().enumerate() {
        let (shape, first_shape) = (s.pred.shape(), first.pred.shape());
        if (shape[0], shape[2]) != (first_shape[0], first_shape[2]) {
            bail!("NPZ needs one sample count and horizon: scene {index} has pred {shape:?}, scene 0 {first_shape:?}");
        }
    }
    let mut npz = NpzWriter::new(Cursor::new(Vec::new()));
    let gt: Vec<_> = scenes.iter().map(|s| s.gt.view()).collect();
    npz.add_array("gt", &concatenate(Axis(0), &gt)?)?;
    let pred: Vec<_> = scenes.iter().map(|s| s.pred.view()).collect();
    npz.add_array("pred", &concatenate(Axis(1), &pred)?)?;
    let ids = |f: &dyn Fn(usize, &SceneRecord, usize) -> i64| -> Array1<i64> {
        scenes.iter().enumerate().flat_map(|(i, s)| (0..s.gt.shape()[0]).map(move |p| f(i, s, p))).collect()
    };
    npz.add_array("scene", &ids(&|i, _, _| i as i64))?;
    npz.add_array("ped", &ids(&|_, s, p| s.ped(p)))?;
    if let Some(obs) = scenes.iter().map(|s| s.obs.as_ref().map(Array3::view)).collect::<Option<Vec<_>>>() {
        npz.add_array("obs", &concatenate(Axis(0), &obs)?)?;
    }
    if scenes.iter().all(|s| s.frames.as_ref().is_some_and(|f| f.len() == first.frames.as_ref().map_or(0, Vec::len))) {
        let rows: Vec<i64> = scenes
            .iter()
            .flat_map(|s| (0..s.gt.shape()[0]).flat_map(move |_| s.frames.iter().flatten().copied()))
            .collect();
        let width = first.frames.as_ref().map_or(0, Vec::len);
        npz.add_array("frames", &Array2::from_shape_vec((rows.len() / width.max(1), width), rows)?)?;
    }
    Ok(npz.finish()?.into_inner())
}

/// Writes per-pedestrian metrics with their scene and pedestrian ids: JSON (`evaluate`'s report),
/// CSV (one row per pedestrian) or NPZ (one array per column). `scenes` are the scenes the metrics
/// were computed from, in the same order.
pub fn write_metrics(path: &Path, metrics: &PedMetrics, scenes: &[SceneRecord]) -> Result<()> {
    let ids: Vec<(usize, i64)> =
        scenes.iter().enumerate().flat_map(|(i, s)| (0..s.gt.shape()[0]).map(move |p| (i, s.ped(p)))).collect();
    if ids.len() != metrics.len() {
        bail!("internal: {} pedestrians in the scenes but {} metric rows", ids.len(), metrics.len());
    }
    let columns: [(&str, &Vec<f64>); 7] = [
        ("ade", &metrics.ade),
        ("fde", &metrics.fde),
        ("tcc", &metrics.tcc),
        ("col", &metrics.col),
        ("jade", &metrics.jade),
        ("jfde", &metrics.jfde),
        ("ade_of_best_fde", &metrics.ade_of_best_fde),
    ];
    let bytes = match Format::of(path)? {
        Format::Json => {
            let mut report = report(metrics);
            report["per_ped"]["scene"] = json!(ids.iter().map(|id| id.0).collect::<Vec<_>>());
            report["per_ped"]["ped"] = json!(ids.iter().map(|id| id.1).collect::<Vec<_>>());
            if scenes.iter().all(|s| s.file.is_some()) {
                report["scene_files"] = json!(scenes.iter().map(|s| s.file.clone()).collect::<Vec<_>>());
            }
            serde_json::to_vec_pretty(&report)?
        }
        Format::Csv => {
            let mut out = csv::Writer::from_writer(Vec::new());
            let header = ["scene", "file", "ped"].into_iter().chain(columns.iter().map(|c| c.0));
            out.write_record(header)?;
            for (row, &(scene, ped)) in ids.iter().enumerate() {
                let file = scenes[scene].file.clone().unwrap_or_default();
                let values = columns.iter().map(|c| c.1[row].to_string());
                out.write_record([scene.to_string(), file, ped.to_string()].into_iter().chain(values))?;
            }
            out.into_inner().context("cannot finish the CSV")?
        }
        Format::Npz => {
            let mut npz = NpzWriter::new(Cursor::new(Vec::new()));
            npz.add_array("scene", &ids.iter().map(|id| id.0 as i64).collect::<Array1<i64>>())?;
            npz.add_array("ped", &ids.iter().map(|id| id.1).collect::<Array1<i64>>())?;
            for (name, values) in columns {
                npz.add_array(name, &Array1::from(values.clone()))?;
            }
            npz.finish()?.into_inner()
        }
    };
    write(path, &bytes)
}

/// The JSON report: per-pedestrian values in input order and their means.
pub fn report(metrics: &PedMetrics) -> Value {
    let mean = metrics.mean();
    json!({
        "per_ped": {
            "ade": metrics.ade, "fde": metrics.fde, "tcc": metrics.tcc, "col": metrics.col,
            "jade": metrics.jade, "jfde": metrics.jfde, "ade_of_best_fde": metrics.ade_of_best_fde,
        },
        "mean": {
            "ade": mean.ade, "fde": mean.fde, "tcc": mean.tcc, "col": mean.col,
            "jade": mean.jade, "jfde": mean.jfde, "ade_of_best_fde": mean.ade_of_best_fde,
        },
        "pedestrians": metrics.len(),
    })
}
