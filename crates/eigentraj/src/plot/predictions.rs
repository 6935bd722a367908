//! Fig. 5: a checkpoint's predictions for chosen test scenes.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use et_data::{Scene, Split};
use ndarray::{Array4, ArrayView3, ArrayView4, s};
use plotters::prelude::*;

use super::{
    CAPTION_FONT, Draw, Drawing, PALETTE, Swatch, draw_legend, entry, frame, path_of, plot_error, spatial_chart,
    write_both,
};

/// Options of `plot predictions`.
#[derive(clap::Args)]
pub struct Args {
    /// A checkpoint: a snapshot folder with `state.json` and `weights.safetensors` (e.g. a run's `best/`).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Test scenes to draw, one panel each: indices into the test split of the checkpoint's dataset, comma-separated.
    #[arg(long, value_delimiter = ',', num_args = 1.., required = true)]
    scenes: Vec<usize>,
    /// Output folder; the figure is written as `<name>.png` and `.svg`.
    #[arg(long, visible_alias = "out-dir", default_value = "results/figures")]
    out: PathBuf,
    /// File name without extension (default: `predictions-<dataset>`).
    #[arg(long)]
    name: Option<String>,
    /// Which sample is each pedestrian's best of S: lowest ADE or lowest FDE.
    #[arg(long, value_enum, default_value_t = BestBy::Ade)]
    best_by: BestBy,
    /// The data folder (default: the checkpoint's `data_dir`, else `$EIGENTRAJ_DATA`, else the workspace's `data/`).
    #[arg(long)]
    data_dir: Option<PathBuf>,
}

/// The error that picks each pedestrian's best sample.
#[derive(Clone, Copy, PartialEq, Eq, Debug, clap::ValueEnum)]
pub enum BestBy {
    /// Mean displacement over the future.
    Ade,
    /// Displacement at the last step.
    Fde,
}

impl BestBy {
    fn name(self) -> &'static str {
        match self {
            BestBy::Ade => "ADE",
            BestBy::Fde => "FDE",
        }
    }
}

/// Width of one scene's panel, in pixels.
pub(super) const PANEL_WIDTH: u32 = 560;
/// Height of one scene's panel, in pixels.
pub(super) const PANEL_HEIGHT: u32 = 600;
/// Most panels in a row.
const COLUMNS: usize = 4;
/// Height of the figure title, in pixels (the title font's line plus padding).
const TITLE_HEIGHT: u32 = 39;

/// The figure's size for `n` panels: up to four in a row, the legend strip taller where the
/// rows are narrow, so that it wraps.
pub(super) fn figure_size(n: usize) -> (u32, u32) {
    let cols = n.clamp(1, COLUMNS);
    let rows = n.div_ceil(cols).max(1);
    (PANEL_WIDTH * cols as u32, TITLE_HEIGHT + PANEL_HEIGHT * rows as u32 + legend_height(cols))
}

fn legend_height(cols: usize) -> u32 {
    match cols {
        1 => 130,
        2 => 100,
        _ => 64,
    }
}

/// Writes `<out>/<name>.png` and `.svg`.
pub fn run(args: &Args) -> Result<()> {
    let trained = et_train::load_trained(&args.checkpoint, tch::Device::Cpu)
        .with_context(|| format!("loading the checkpoint {}", args.checkpoint.display()))?;
    let mut config = trained.config.clone();
    if let Some(dir) = &args.data_dir {
        config.data_dir = Some(dir.display().to_string());
    }
    let dataset = config.dataset();
    let test = et_train::load_split(&config, Split::Test, None)?;
    let n = test.scenes.len();
    for &i in &args.scenes {
        if i >= n {
            bail!("test scene {i} is out of range: the {dataset} test split has {n} scenes (0..={})", n - 1);
        }
    }
    // The Euclidean baseline samples from libtorch's generator: seed it, so that a figure repeats.
    tch::manual_seed(config.seed as i64);
    let panels = args
        .scenes
        .iter()
        .map(|&i| {
            let scene = &test.scenes[i];
            let futures = trained.predict(scene.obs.view()).with_context(|| format!("predicting test scene {i}"))?;
            let (n_ped, t) = (scene.fut.shape()[0], scene.fut.shape()[1]);
            let shape = futures.shape();
            if shape[1] != n_ped || shape[2] != t || shape[3] != 2 {
                bail!("test scene {i}: predictions of shape {shape:?} for {n_ped} pedestrians of {t} steps");
            }
            let source = test.files.get(scene.source).and_then(|f| f.file_stem()).map(|s| s.to_string_lossy().into());
            Ok(ScenePanel {
                index: i,
                scene,
                source,
                best: best_samples(futures.view(), scene.fut.view(), args.best_by),
                futures,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let samples = panels.first().map_or(config.num_samples, |p| p.futures.shape()[0]);
    let model = match config.space {
        et_train::Space::Et => format!("EigenTrajectory + {}", config.baseline),
        et_train::Space::Euclidean => format!("{} (Euclidean space)", config.baseline),
    };
    let content = Predictions {
        title: format!("{model} on {dataset} test scenes: {samples} predicted futures per pedestrian"),
        panels,
        samples,
        best_by: args.best_by,
        unit: dataset.unit(),
    };
    let name = args.name.clone().unwrap_or_else(|| format!("predictions-{dataset}"));
    write_both(&args.out, &name, figure_size(args.scenes.len()), &content)?;
    Ok(())
}

/// Each pedestrian's best sample and the scene's best-of-S ADE and FDE.
struct Best {
    /// The chosen sample per pedestrian.
    sample: Vec<usize>,
    /// Mean over pedestrians of the lowest ADE over samples.
    min_ade: f64,
    /// Mean over pedestrians of the lowest FDE over samples.
    min_fde: f64,
}

/// # Shapes
/// `pred`: `(S, N, T, 2)`; `truth`: `(N, T, 2)`.
fn best_samples(pred: ArrayView4<f64>, truth: ArrayView3<f64>, by: BestBy) -> Best {
    let (s, n, t) = (pred.shape()[0], pred.shape()[1], pred.shape()[2]);
    let dist = |k: usize, p: usize, step: usize| {
        (pred[[k, p, step, 0]] - truth[[p, step, 0]]).hypot(pred[[k, p, step, 1]] - truth[[p, step, 1]])
    };
    let ade = |k: usize, p: usize| (0..t).map(|step| dist(k, p, step)).sum::<f64>() / t.max(1) as f64;
    let fde = |k: usize, p: usize| if t == 0 { 0.0 } else { dist(k, p, t - 1) };
    let argmin = |f: &dyn Fn(usize) -> f64| (0..s).min_by(|&a, &b| f(a).total_cmp(&f(b))).unwrap_or(0);
    let lowest = |f: &dyn Fn(usize) -> f64| (0..s).map(f).fold(f64::INFINITY, f64::min);
    let sample = (0..n)
        .map(|p| match by {
            BestBy::Ade => argmin(&|k| ade(k, p)),
            BestBy::Fde => argmin(&|k| fde(k, p)),
        })
        .collect();
    let mean = |f: &dyn Fn(usize) -> f64| (0..n).map(f).sum::<f64>() / n.max(1) as f64;
    Best { sample, min_ade: mean(&|p| lowest(&|k| ade(k, p))), min_fde: mean(&|p| lowest(&|k| fde(k, p))) }
}

struct ScenePanel<'a> {
    index: usize,
    scene: &'a Scene,
    source: Option<String>,
    /// `(S, N, T_pred, 2)`
    futures: Array4<f64>,
    best: Best,
}

struct Predictions<'a> {
    title: String,
    panels: Vec<ScenePanel<'a>>,
    samples: usize,
    best_by: BestBy,
    unit: &'static str,
}

impl Draw for Predictions<'_> {
    fn draw<DB: DrawingBackend>(&self, area: &Drawing<DB>) -> Result<()> {
        let cols = self.panels.len().clamp(1, COLUMNS);
        let rows = self.panels.len().div_ceil(cols).max(1);
        let (body, legend) = frame(area, &self.title, legend_height(cols))?;
        let cells = body.split_evenly((rows, cols));
        let (x_desc, y_desc) = (format!("x ({})", self.unit), format!("y ({})", self.unit));
        for (cell, panel) in cells.iter().zip(&self.panels) {
            self.draw_panel(cell, panel, &x_desc, &y_desc)?;
        }
        let steps = |i: usize| self.panels.first().map_or(0, |p| p.scene.obs.shape()[i]);
        let fut_steps = self.panels.first().map_or(0, |p| p.scene.fut.shape()[1]);
        let s = self.samples;
        let entries = vec![
            entry(Swatch::dotted_line(PALETTE[0], 3), format!("observed ({} steps)", steps(1))),
            entry(Swatch::dotted_line(BLACK, 2), format!("ground truth ({fut_steps} steps)")),
            entry(Swatch::line(PALETTE[0].mix(0.35), 1), format!("{s} samples")),
            entry(Swatch::dashed(PALETTE[0], 3), format!("best of {s} (lowest {})", self.best_by.name())),
            entry(Swatch::Note, "colour: one per pedestrian; dots: 0.4 s steps"),
        ];
        draw_legend(&legend, &entries)
    }
}

impl Predictions<'_> {
    fn draw_panel<DB: DrawingBackend>(
        &self,
        cell: &Drawing<DB>,
        panel: &ScenePanel<'_>,
        x_desc: &str,
        y_desc: &str,
    ) -> Result<()> {
        let scene = panel.scene;
        let n = scene.num_peds();
        let place = match &panel.source {
            Some(file) => format!(" ({file}, frame {})", scene.frames[0]),
            None => format!(" (frame {})", scene.frames[0]),
        };
        let cell = cell.titled(&format!("test scene {}{place}", panel.index), CAPTION_FONT).map_err(plot_error)?;
        let summary = format!(
            "{n} pedestrian{}; best of {}: ADE {:.2} {u}, FDE {:.2} {u}",
            if n == 1 { "" } else { "s" },
            self.samples,
            panel.best.min_ade,
            panel.best.min_fde,
            u = self.unit,
        );
        let cell = cell.titled(&summary, ("sans-serif", 15)).map_err(plot_error)?;
        let observed: Vec<Vec<(f64, f64)>> = (0..n).map(|p| path_of(scene.obs.slice(s![p, .., ..]))).collect();
        let truth: Vec<Vec<(f64, f64)>> = (0..n).map(|p| path_of(scene.fut.slice(s![p, .., ..]))).collect();
        let sample = |k: usize, p: usize| path_of(panel.futures.slice(s![k, p, .., ..]));
        let joined = |p: usize, path: Vec<(f64, f64)>| {
            let mut joined: Vec<(f64, f64)> = observed[p].last().copied().into_iter().collect();
            joined.extend(path);
            joined
        };
        let mut all: Vec<(f64, f64)> = observed.iter().chain(&truth).flatten().copied().collect();
        let s = panel.futures.shape()[0];
        for k in 0..s {
            for p in 0..n {
                all.extend(sample(k, p));
            }
        }
        let mut chart = spatial_chart(&cell, &all, x_desc, y_desc)?;
        for p in 0..n {
            let color = PALETTE[p % PALETTE.len()];
            for k in 0..s {
                chart
                    .draw_series(LineSeries::new(joined(p, sample(k, p)), color.mix(0.3).stroke_width(1)))
                    .map_err(plot_error)?;
            }
        }
        for p in 0..n {
            let color = PALETTE[p % PALETTE.len()];
            chart.draw_series(LineSeries::new(observed[p].clone(), color.stroke_width(3))).map_err(plot_error)?;
            chart.draw_series(observed[p].iter().map(|&q| Circle::new(q, 3, color.filled()))).map_err(plot_error)?;
            let best = joined(p, sample(panel.best.sample[p], p));
            chart.draw_series(DashedLineSeries::new(best, 9, 5, color.stroke_width(3))).map_err(plot_error)?;
        }
        // The ground truth last, on top.
        for (p, path) in truth.iter().enumerate().take(n) {
            chart.draw_series(LineSeries::new(joined(p, path.clone()), BLACK.stroke_width(2))).map_err(plot_error)?;
            chart.draw_series(path.iter().map(|&q| Circle::new(q, 2, BLACK.filled()))).map_err(plot_error)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array3, Array4};

    #[test]
    fn the_best_sample_is_the_lowest_ade_or_fde() {
        // One pedestrian at the origin for 2 steps; sample 0 is off by 1 at both steps, sample 1
        // by 0 then 1.5: ADE picks 1 (0.75 < 1), FDE picks 0 (1 < 1.5).
        let truth = Array3::<f64>::zeros((1, 2, 2));
        let mut pred = Array4::<f64>::zeros((2, 1, 2, 2));
        pred[[0, 0, 0, 0]] = 1.0;
        pred[[0, 0, 1, 0]] = 1.0;
        pred[[1, 0, 1, 1]] = 1.5;
        let ade = best_samples(pred.view(), truth.view(), BestBy::Ade);
        assert_eq!(ade.sample, vec![1]);
        assert!((ade.min_ade - 0.75).abs() < 1e-12 && (ade.min_fde - 1.0).abs() < 1e-12);
        assert_eq!(best_samples(pred.view(), truth.view(), BestBy::Fde).sample, vec![0]);
    }

    #[test]
    fn figures_grow_by_panels_of_fixed_size() {
        assert_eq!(figure_size(2), (2 * PANEL_WIDTH, TITLE_HEIGHT + PANEL_HEIGHT + 100));
        assert_eq!(figure_size(6), (4 * PANEL_WIDTH, TITLE_HEIGHT + 2 * PANEL_HEIGHT + 64));
    }
}
