//! Table 1: how well each descriptor reconstructs the test trajectories of each ETH/UCY scene.
//!
//! Per scene: all test pedestrians, normalised by origin + rotation (no scale), observation and
//! future fitted separately; error = mean L2 distance over pedestrians and steps, in mm.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use et_data::{Dataset, SequenceConfig, Split};
use et_descriptor::{
    Curve, NormMode, OfficialFit, TruncatedBasis, denormalize, fit_official, fit_params, flatten, mean_point_error,
    normalize,
};
use ndarray::Array3;
use serde_json::{Value, json};

use crate::provenance::{elapsed_s, provenance};
use et_fs::write_file_atomic;

/// How the curve descriptors are fitted.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Fit {
    /// Exact linear least squares (the correct fit; default).
    LeastSquares,
    /// The official iterative fit: Adam, never-reset gradients, best iteration kept (slow).
    Official,
}

impl Fit {
    fn name(self) -> &'static str {
        match self {
            Fit::LeastSquares => "least-squares",
            Fit::Official => "official",
        }
    }
}

/// Options of `cargo xtask reproduce table1`.
#[derive(clap::Args)]
pub struct Args {
    /// Curve fitting method.
    #[arg(long, value_enum, default_value = "least-squares")]
    fit: Fit,
    /// Adam iterations of `--fit official` (the reference uses 100,000).
    #[arg(long, default_value_t = 100_000)]
    iterations: usize,
    /// With `--fit official`: fit every curve variant, not only the paper's rows (linear, bezier_5,
    /// bspline_5_*).
    #[arg(long)]
    all_curves: bool,
    /// Scenes, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "eth,hotel,univ,zara1,zara2")]
    datasets: Vec<String>,
    /// Where `table1.json` and `table1.md` (or `table1-official-fit.*`) go.
    #[arg(long, default_value = "results")]
    out_dir: PathBuf,
    /// The data folder.
    #[arg(long)]
    data_dir: Option<PathBuf>,
}

/// The paper's Table 1 (mm, observation/prediction). B-spline's degree is not stated; every
/// `bspline_5_*` row is set beside it.
const PAPER: [(&str, [[f64; 2]; 5]); 8] = [
    ("linear", [[386., 703.], [143., 215.], [163., 344.], [256., 426.], [155., 232.]]),
    ("bezier_5", [[24., 47.], [17., 23.], [18., 20.], [18., 19.], [18., 18.]]),
    ("bspline_5", [[25., 45.], [19., 24.], [21., 21.], [20., 20.], [21., 20.]]),
    ("et_4", [[40., 107.], [20., 36.], [14., 45.], [13., 38.], [8., 28.]]),
    ("et_6", [[27., 65.], [14., 27.], [8., 23.], [7., 20.], [4., 14.]]),
    ("et_8", [[19., 50.], [11., 23.], [5., 15.], [4., 12.], [3., 9.]]),
    ("et_10", [[13., 39.], [7., 20.], [3., 11.], [3., 9.], [2., 6.]]),
    ("et_12", [[6., 33.], [3., 17.], [1., 8.], [1., 7.], [1., 5.]]),
];
/// The paper's AVG column.
const PAPER_AVG: [(&str, [f64; 2]); 8] = [
    ("linear", [221., 384.]),
    ("bezier_5", [19., 25.]),
    ("bspline_5", [21., 26.]),
    ("et_4", [19., 51.]),
    ("et_6", [12., 30.]),
    ("et_8", [8., 22.]),
    ("et_10", [6., 17.]),
    ("et_12", [3., 14.]),
];

/// Paper row a label is compared with (`bspline_5_D` → `bspline_5`).
fn paper_row(label: &str) -> Option<&'static str> {
    let key = if label.starts_with("bspline_5_") { "bspline_5" } else { label };
    PAPER.iter().map(|(k, _)| *k).find(|k| *k == key)
}

fn curves(all: bool) -> Vec<Curve> {
    let mut curves = vec![Curve::Linear];
    curves.extend((2..=5).map(|degree| Curve::Bezier { degree }));
    for segments in 2..=5 {
        for degree in 1..=3usize.min(segments - 1) {
            curves.push(Curve::BSpline { segments, degree });
        }
    }
    if !all {
        curves.retain(|c| paper_row(&c.label()).is_some());
    }
    curves
}

/// Error in mm of a reconstruction made in the normalised frame.
fn error_mm(recon_normalised: &Array3<f64>, truth: &Array3<f64>, params: &[et_descriptor::NormParams]) -> Result<f64> {
    let recon = denormalize(recon_normalised.view(), params)?;
    Ok(mean_point_error(recon.view(), truth.view())? * 1000.0)
}

type Cells = BTreeMap<String, [f64; 2]>;

fn scene_cells(data_dir: &Path, dataset: Dataset, args: &Args, cache_dir: &Path) -> Result<Cells> {
    let (obs, fut) = dataset.load(data_dir, Split::Test, &SequenceConfig::default())?.stacked();
    let params = fit_params(obs.view(), NormMode::STATIC)?;
    let parts = [(obs.clone(), normalize(obs.view(), &params)?), (fut.clone(), normalize(fut.view(), &params)?)];
    let mut cells = Cells::new();

    for curve in curves(args.fit == Fit::LeastSquares || args.all_curves) {
        let label = curve.label();
        let cell = match args.fit {
            Fit::LeastSquares => {
                let mut cell = [0.0; 2];
                for (value, (truth, normalised)) in cell.iter_mut().zip(&parts) {
                    *value = error_mm(&curve.fit_least_squares(normalised.view())?, truth, &params)?;
                }
                cell
            }
            Fit::Official => official_cell(dataset, curve, &parts, &params, args, cache_dir)?,
        };
        cells.insert(label, cell);
    }
    // ET: fitted in-sample on the scene's own test set, as the reference's script does.
    let bases = [
        TruncatedBasis::fit(flatten(parts[0].1.view()).view(), 12)?,
        TruncatedBasis::fit(flatten(parts[1].1.view()).view(), 12)?,
    ];
    for k in 1..=12 {
        let mut cell = [0.0; 2];
        for ((value, basis), (truth, normalised)) in cell.iter_mut().zip(&bases).zip(&parts) {
            *value = error_mm(&basis.truncated(k)?.approximate(normalised.view())?, truth, &params)?;
        }
        cells.insert(format!("et_{k}"), cell);
    }
    Ok(cells)
}

/// Seconds spent in official fits, over the cells of this table (cached ones included).
static FIT_SECONDS: std::sync::Mutex<f64> = std::sync::Mutex::new(0.0);

fn add_fit_seconds(seconds: f64) {
    *FIT_SECONDS.lock().unwrap_or_else(std::sync::PoisonError::into_inner) += seconds;
}

/// One official-fit cell, cached under `results/cells/` so an interrupted run resumes.
fn official_cell(
    dataset: Dataset,
    curve: Curve,
    parts: &[(Array3<f64>, Array3<f64>); 2],
    params: &[et_descriptor::NormParams],
    args: &Args,
    cache_dir: &Path,
) -> Result<[f64; 2]> {
    let path = cache_dir.join(format!("{dataset}-{}.json", curve.label()));
    if let Ok(text) = std::fs::read_to_string(&path) {
        let v: Value = serde_json::from_str(&text).with_context(|| format!("reading cell {}", path.display()))?;
        if let (Some(o), Some(p)) = (v["obs_mm"].as_f64(), v["pred_mm"].as_f64()) {
            add_fit_seconds(v["provenance"]["wall_s"].as_f64().unwrap_or(0.0));
            return Ok([o, p]);
        }
        bail!("{}: expected obs_mm and pred_mm numbers; delete the file to recompute it", path.display());
    }
    let start = Instant::now();
    let settings = OfficialFit { iterations: args.iterations, ..OfficialFit::default() };
    let mut cell = [0.0; 2];
    for (value, (truth, normalised)) in cell.iter_mut().zip(parts) {
        *value = error_mm(&fit_official(curve, normalised.view(), settings)?, truth, params)?;
    }
    let wall_s = start.elapsed().as_secs_f64();
    add_fit_seconds(wall_s);
    eprintln!("  {dataset} {:<14} {:>8.1} / {:>8.1} mm  ({wall_s:.0} s)", curve.label(), cell[0], cell[1]);
    let record = json!({
        "obs_mm": cell[0], "pred_mm": cell[1], "iterations": args.iterations,
        "peds": parts[0].0.shape()[0], "provenance": provenance(wall_s, json!({})),
    });
    write_file_atomic(&path, serde_json::to_string_pretty(&record)?.as_bytes())?;
    Ok(cell)
}

/// Runs the reproduction, prints the table beside the paper and writes the results files.
pub fn run(args: &Args) -> Result<()> {
    let data_dir = args.data_dir.clone().unwrap_or_else(et_data::default_data_root);
    let datasets: Vec<Dataset> = args.datasets.iter().map(|d| d.parse()).collect::<Result<_, _>>()?;
    if let Some(d) = datasets.iter().find(|d| !Dataset::ETH_UCY.contains(d)) {
        bail!("Table 1 covers the ETH/UCY scenes only; {d} is not one of them");
    }
    let stem = match args.fit {
        Fit::LeastSquares => "table1".to_string(),
        Fit::Official => "table1-official-fit".to_string(),
    };
    let cache_dir = args.out_dir.join("cells").join(format!("table1-official-{}it", args.iterations));

    let mut scenes = BTreeMap::new();
    for &dataset in &datasets {
        eprintln!("{dataset}: fitting descriptors ({})", args.fit.name());
        scenes.insert(dataset, scene_cells(&data_dir, dataset, args, &cache_dir)?);
    }
    let labels: Vec<String> = scenes.values().next().map(|c| c.keys().cloned().collect()).unwrap_or_default();
    let mut labels = labels;
    labels.sort_by_key(|l| row_order(l));

    let average = |label: &str| -> [f64; 2] {
        let n = scenes.len() as f64;
        let sum = scenes.values().fold([0.0; 2], |acc, c| [acc[0] + c[label][0], acc[1] + c[label][1]]);
        [sum[0] / n, sum[1] / n]
    };
    let all_five = datasets.len() == 5;
    let table = render(&labels, &datasets, &scenes, &average, all_five, args);
    println!("{table}");

    let cell_json = |c: [f64; 2]| json!({"obs_mm": round3(c[0]), "pred_mm": round3(c[1])});
    let result = json!({
        "fit": args.fit.name(),
        "scenes": scenes.iter().map(|(d, cells)| (d.name().to_string(),
            Value::Object(cells.iter().map(|(l, c)| (l.clone(), cell_json(*c))).collect())))
            .collect::<serde_json::Map<_, _>>(),
        "average": labels.iter().map(|l| (l.clone(), cell_json(average(l)))).collect::<serde_json::Map<_, _>>(),
        "provenance": provenance(elapsed_s(), json!({
            "iterations": (args.fit == Fit::Official).then_some(args.iterations),
            "official_fit_seconds": (args.fit == Fit::Official)
                .then(|| *FIT_SECONDS.lock().unwrap_or_else(std::sync::PoisonError::into_inner)),
            "normalisation": "origin + rotation, no scale",
            "et_fit": "in-sample SVD of each scene's test split (as the reference script)",
        })),
    });
    write_file_atomic(&args.out_dir.join(format!("{stem}.json")), serde_json::to_string_pretty(&result)?.as_bytes())?;
    write_file_atomic(&args.out_dir.join(format!("{stem}.md")), table.as_bytes())?;
    eprintln!("wrote {0}/{stem}.json and {0}/{stem}.md", args.out_dir.display());
    Ok(())
}

fn round3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

fn row_order(label: &str) -> (usize, usize, usize) {
    let nums: Vec<usize> = label.split('_').filter_map(|p| p.parse().ok()).collect();
    let family = ["linear", "bezier", "bspline", "et"].iter().position(|f| label.starts_with(f)).unwrap_or(9);
    (family, nums.first().copied().unwrap_or(0), nums.get(1).copied().unwrap_or(0))
}

fn render(
    labels: &[String],
    datasets: &[Dataset],
    scenes: &BTreeMap<Dataset, Cells>,
    average: &dyn Fn(&str) -> [f64; 2],
    all_five: bool,
    args: &Args,
) -> String {
    let mut out = format!(
        "# Table 1: reconstruction error (mm, observation / prediction), {} fit\n\n\
         Each cell: ours, then the paper's value and our difference where the paper has that row.\n\n",
        args.fit.name()
    );
    let mut header = "| descriptor | dim |".to_string();
    for d in datasets {
        header += &format!(" {} |", d.name().to_uppercase());
    }
    if all_five {
        header += " AVG |";
    }
    out += &header;
    out += "\n|---|---|";
    out += &"---|".repeat(datasets.len() + usize::from(all_five));
    out += "\n";
    let fmt = |ours: [f64; 2], paper: Option<[f64; 2]>| match paper {
        Some(p) => format!(
            " {:.1} / {:.1} (paper {:.0} / {:.0}, Δ {:+.1} / {:+.1}) |",
            ours[0],
            ours[1],
            p[0],
            p[1],
            ours[0] - p[0],
            ours[1] - p[1]
        ),
        None => format!(" {:.1} / {:.1} |", ours[0], ours[1]),
    };
    let mut et_within = (0, 0);
    for label in labels {
        let dim = label_dim(label);
        let mut line = format!("| {label} | {dim} |");
        let paper = paper_row(label).and_then(|k| PAPER.iter().find(|(p, _)| *p == k));
        for d in datasets {
            let ours = scenes[d][label];
            let p = paper.map(|(_, v)| v[Dataset::ETH_UCY.iter().position(|x| x == d).unwrap_or(0)]);
            if let (Some(p), true) = (p, label.starts_with("et_")) {
                et_within.1 += 2;
                et_within.0 += (0..2).filter(|&i| (ours[i] - p[i]).abs() <= 1.0).count();
            }
            line += &fmt(ours, p);
        }
        if all_five {
            let p = paper_row(label).and_then(|k| PAPER_AVG.iter().find(|(p, _)| *p == k)).map(|(_, v)| *v);
            line += &fmt(average(label), p);
        }
        out += &line;
        out += "\n";
    }
    out += &format!("\nET cells with a paper value within 1 mm of it: {} of {}.\n", et_within.0, et_within.1);
    out
}

fn label_dim(label: &str) -> usize {
    let nums: Vec<usize> = label.split('_').filter_map(|p| p.parse().ok()).collect();
    match (label.split('_').next(), nums.as_slice()) {
        (Some("linear"), _) => 4,
        (Some("bezier"), [d]) => (d + 1) * 2,
        (Some("bspline"), [n, _]) => (n + 1) * 2,
        (Some("et"), [k]) => *k,
        _ => 0,
    }
}
