//! The training curves of a run, from its run record (`state.json`).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use et_train::{EpochRecord, RunRecord, Space};
use plotters::prelude::*;

use super::{
    AXIS_FONT, CAPTION_FONT, Draw, Drawing, Layout, PALETTE, Swatch, TICK_FONT, Ticked, bounds, draw_legend, entry,
    fixed, frame, integer_label, integer_ticks, plot_error, write_both,
};

/// Options of `plot history`.
#[derive(clap::Args)]
pub struct Args {
    /// A run folder (its `latest/state.json` is read), a snapshot folder with `state.json`, or a
    /// `state.json` itself.
    #[arg(long)]
    run: PathBuf,
    /// Output folder; the figure is written as `<name>.png` and `.svg`.
    #[arg(long, visible_alias = "out-dir", default_value = "results/figures")]
    out: PathBuf,
    /// File name without extension (default: `history-<baseline>-<space>-<dataset>` from the run's config).
    #[arg(long)]
    name: Option<String>,
}

/// The figure's pixel size.
pub(super) const SIZE: (u32, u32) = (1500, 600);

/// Writes `<out>/<name>.png` and `.svg`.
pub fn run(args: &Args) -> Result<()> {
    let path = record_path(&args.run)?;
    let record = read_record(&path)?;
    if record.history.is_empty() {
        bail!("{}: the run record has no epochs (its history is empty)", path.display());
    }
    let name = args.name.clone().unwrap_or_else(|| match &record.config {
        Some(c) => format!("history-{}-{}-{}", c.baseline, space_name(c.space), c.dataset),
        None => "history".into(),
    });
    write_both(&args.out, &name, SIZE, &History { record: &record })?;
    Ok(())
}

fn space_name(space: Space) -> &'static str {
    match space {
        Space::Et => "et",
        Space::Euclidean => "euclidean",
    }
}

/// The record a `--run` argument names.
fn record_path(run: &Path) -> Result<PathBuf> {
    if run.is_file() {
        return Ok(run.to_path_buf());
    }
    let candidates = [run.join("latest").join("state.json"), run.join("state.json")];
    match candidates.iter().find(|p| p.is_file()) {
        Some(p) => Ok(p.clone()),
        None if !run.exists() => bail!("{}: no such run folder", run.display()),
        None => bail!(
            "{}: no run record here (expected {} or {})",
            run.display(),
            candidates[0].display(),
            candidates[1].display()
        ),
    }
}

fn read_record(path: &Path) -> Result<RunRecord> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let value = serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    Ok(RunRecord::from_json(value, path)?)
}

/// How the record's metrics read on the axes.
struct Names {
    train_axis: String,
    train_legend: String,
    val_axis: String,
    val_legend: String,
    /// The metric's unit after a value, with a leading space, or empty.
    val_unit: String,
    /// The loss terms' axis title.
    terms_axis: String,
}

fn names(record: &RunRecord) -> Names {
    let unit = record.config.as_ref().map_or("m", |c| c.dataset().unit());
    let samples = record.config.as_ref().map_or(20, |c| c.num_samples);
    let et = record.config.as_ref().map_or(record.val_metric == "min_fde", |c| c.space == Space::Et);
    let (train_axis, train_legend) = if et {
        (
            "training loss (coefficient + ADE + FDE, mixed units)".to_string(),
            format!(
                "training loss: coefficient distance (normalised) + ADE + FDE ({unit}) of the best of {samples}, mean per forward"
            ),
        )
    } else if record.val_metric == "pecnet_ade" {
        (
            "training loss (RCL + KLD + ADL, scaled)".to_string(),
            "training loss: PECNet's RCL + KLD + ADL (normalised ×data_scale units), mean per step".to_string(),
        )
    } else {
        (
            "training loss (bivariate Gaussian NLL)".to_string(),
            "training loss: bivariate Gaussian NLL, mean per forward".to_string(),
        )
    };
    let (val_axis, val_legend, val_unit) = match record.val_metric.as_str() {
        "min_fde" => (
            format!("validation min-FDE ({unit})"),
            format!("validation min-FDE, best of {samples} ({unit})"),
            format!(" {unit}"),
        ),
        "nll" => (
            "validation NLL (bivariate Gaussian)".to_string(),
            "validation NLL (bivariate Gaussian, the reference's per-scene mean)".to_string(),
            String::new(),
        ),
        "pecnet_ade" => (
            format!("validation ADE, PECNet protocol ({unit})"),
            format!("validation ADE, PECNet's protocol with {samples} destinations ({unit})"),
            format!(" {unit}"),
        ),
        other => (format!("validation {other}"), format!("validation {other}"), String::new()),
    };
    let terms_axis = if record.val_metric == "pecnet_ade" {
        "loss term (×data_scale units)".to_string()
    } else {
        format!("loss term (coefficients normalised, ADE/FDE in {unit})")
    };
    Names { train_axis, train_legend, val_axis, val_legend, val_unit, terms_axis }
}

const TRAIN_COLOR: RGBColor = PALETTE[0];
const VAL_COLOR: RGBColor = PALETTE[1];
const BEST_COLOR: RGBColor = PALETTE[3];
const LR_COLOR: RGBColor = RGBColor(120, 120, 120);

/// One line of a panel: its colour and the value it plots for each epoch.
type Series<'a> = (RGBColor, &'a dyn Fn(&EpochRecord) -> f64);

const CURVES: Layout = Layout { margin: 10, margin_right: 24, x_label_area: 50, y_label_area: 80 };

struct History<'a> {
    record: &'a RunRecord,
}

impl History<'_> {
    /// The best epoch and its metric: the record's, else the history's lowest.
    fn best(&self) -> Option<(usize, f64)> {
        let r = self.record;
        match (r.best_epoch, r.best_val) {
            (Some(e), Some(v)) => Some((e, v)),
            _ => r
                .history
                .iter()
                .filter(|h| h.val.is_finite())
                .min_by(|a, b| a.val.total_cmp(&b.val))
                .map(|h| (h.epoch, h.val)),
        }
    }

    /// Epochs whose learning rate differs from the previous epoch's, and the ratio if it is the same at all of them.
    fn lr_changes(&self) -> (Vec<usize>, Option<f64>) {
        let h = &self.record.history;
        let changes: Vec<(usize, f64)> =
            h.windows(2).filter(|w| w[1].lr != w[0].lr).map(|w| (w[1].epoch, w[1].lr / w[0].lr)).collect();
        let ratio = changes.first().map(|c| c.1).filter(|r| changes.iter().all(|c| (c.1 - r).abs() < 1e-9 * r.abs()));
        (changes.iter().map(|c| c.0).collect(), ratio)
    }

    fn panel<DB: DrawingBackend>(
        &self,
        cell: &Drawing<DB>,
        caption: &str,
        y_desc: &str,
        series: &[Series<'_>],
        mark_best_value: bool,
    ) -> Result<()> {
        let h = &self.record.history;
        let (first, last) = (h.first().map_or(0, |e| e.epoch), h.last().map_or(0, |e| e.epoch));
        let pad = ((last - first) as f64 * 0.02).max(0.5);
        let x = Ticked::new(first as f64 - pad..last as f64 + pad, integer_ticks(first, last, 9));
        let curves: Vec<(RGBColor, Vec<(f64, f64)>)> = series
            .iter()
            .map(|(color, value)| {
                (*color, h.iter().map(|e| (e.epoch as f64, value(e))).filter(|p| p.1.is_finite()).collect())
            })
            .collect();
        let best = self.best();
        let values = curves.iter().flat_map(|c| c.1.iter().map(|p| p.1));
        let y = bounds(values.chain(best.filter(|_| mark_best_value).map(|b| b.1)));
        let cell = cell.titled(caption, CAPTION_FONT).map_err(plot_error)?;
        let (y_axis, yd) = Ticked::nice(y.clone(), 7);
        let mut chart = CURVES.builder(&cell).build_cartesian_2d(x, y_axis).map_err(plot_error)?;
        chart
            .configure_mesh()
            .x_desc("epoch")
            .y_desc(y_desc)
            .x_label_formatter(&integer_label)
            .y_label_formatter(&|v| fixed(*v, yd))
            .label_style(TICK_FONT)
            .axis_desc_style(AXIS_FONT)
            .draw()
            .map_err(plot_error)?;
        let vertical = |e: usize| vec![(e as f64, y.start), (e as f64, y.end)];
        for e in self.lr_changes().0 {
            chart
                .draw_series(DashedLineSeries::new(vertical(e), 3, 5, LR_COLOR.stroke_width(1)))
                .map_err(plot_error)?;
        }
        if let Some((e, _)) = best {
            chart
                .draw_series(DashedLineSeries::new(vertical(e), 8, 5, BEST_COLOR.stroke_width(2)))
                .map_err(plot_error)?;
        }
        for (color, points) in &curves {
            chart.draw_series(LineSeries::new(points.clone(), color.stroke_width(2))).map_err(plot_error)?;
            if points.len() <= 60 {
                chart.draw_series(points.iter().map(|&p| Circle::new(p, 3, color.filled()))).map_err(plot_error)?;
            }
        }
        if let Some((e, v)) = best.filter(|_| mark_best_value) {
            chart
                .draw_series(std::iter::once(Circle::new((e as f64, v), 6, BEST_COLOR.filled())))
                .map_err(plot_error)?;
        }
        Ok(())
    }
}

impl Draw for History<'_> {
    fn draw<DB: DrawingBackend>(&self, area: &Drawing<DB>) -> Result<()> {
        let r = self.record;
        let names = names(r);
        let model = match &r.config {
            Some(c) if c.space == Space::Et => {
                format!("EigenTrajectory + {} on {}, seed {}", c.baseline, c.dataset, c.seed)
            }
            Some(c) => format!("{} (Euclidean space) on {}, seed {}", c.baseline, c.dataset, c.seed),
            None => "a run".to_string(),
        };
        let title = format!("Training curves of {model}: {} epochs", r.epochs_done);
        let (body, legend) = frame(area, &title, 90)?;
        // The loss terms get a panel of their own when the record has more than one.
        let terms: Vec<&String> =
            r.history.iter().flat_map(|e| e.train_terms.keys()).collect::<BTreeSet<_>>().into_iter().collect();
        let with_terms = terms.len() > 1;
        let cells = body.split_evenly((1, if with_terms { 3 } else { 2 }));
        let total = |e: &EpochRecord| e.train_loss;
        self.panel(&cells[0], "training loss per epoch", &names.train_axis, &[(TRAIN_COLOR, &total)], false)?;
        let val = |e: &EpochRecord| e.val;
        let val_cell = &cells[if with_terms { 2 } else { 1 }];
        let val_caption = "validation metric per epoch (selects the checkpoint)";
        self.panel(val_cell, val_caption, &names.val_axis, &[(VAL_COLOR, &val)], true)?;
        let mut entries = vec![
            entry(Swatch::line(TRAIN_COLOR, 2), names.train_legend),
            entry(Swatch::line(VAL_COLOR, 2), names.val_legend),
        ];
        if with_terms {
            let getters: Vec<_> = terms
                .iter()
                .map(|name| move |e: &EpochRecord| e.train_terms.get(*name).copied().unwrap_or(f64::NAN))
                .collect();
            let colors = PALETTE.iter().skip(4).cycle();
            let series: Vec<Series<'_>> =
                colors.zip(&getters).map(|(c, g)| (*c, g as &dyn Fn(&EpochRecord) -> f64)).collect();
            self.panel(&cells[1], "training loss terms per epoch", &names.terms_axis, &series, false)?;
            for ((color, _), name) in series.iter().zip(&terms) {
                entries.push(entry(Swatch::line(*color, 2), format!("term {name}")));
            }
        }
        if let Some((e, v)) = self.best() {
            entries.push(entry(Swatch::dashed(BEST_COLOR, 2), format!("best epoch {e}")));
            entries.push(entry(
                Swatch::Marker { color: BEST_COLOR.to_rgba(), size: 6 },
                format!("best validation {v:.3}{}", names.val_unit),
            ));
        }
        let (changes, ratio) = self.lr_changes();
        if !changes.is_empty() {
            let label = match ratio {
                Some(r) => format!("learning rate × {r}"),
                None => "learning-rate change".to_string(),
            };
            entries.push(entry(Swatch::dashed(LR_COLOR, 1), label));
        }
        entries.push(entry(Swatch::Note, "epochs are 0-based, as in the run record"));
        draw_legend(&legend, &entries)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(lrs: &[f64]) -> RunRecord {
        let mut r = RunRecord::fresh(0.0, "min_fde");
        r.history = lrs
            .iter()
            .enumerate()
            .map(|(epoch, &lr)| EpochRecord {
                epoch,
                lr,
                train_loss: 1.0,
                train_terms: Default::default(),
                steps: None,
                val: 1.0 / (epoch + 1) as f64,
                train_seconds: 0.0,
                val_seconds: None,
            })
            .collect();
        r
    }

    #[test]
    fn learning_rate_steps_and_their_ratio_are_found() {
        let r = record(&[1e-3, 1e-3, 5e-4, 5e-4, 2.5e-4]);
        assert_eq!(History { record: &r }.lr_changes(), (vec![2, 4], Some(0.5)));
        let r = record(&[1e-3, 5e-4, 4e-4]);
        assert_eq!(History { record: &r }.lr_changes().1, None);
    }

    #[test]
    fn without_a_recorded_best_the_lowest_validation_epoch_is_best() {
        let r = record(&[1e-3; 4]);
        assert_eq!(History { record: &r }.best(), Some((3, 0.25)));
    }
}
