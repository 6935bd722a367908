//! Fig. 3 (the first ET descriptors of the future) and Fig. 4 (test trajectories rebuilt from k
//! ET coefficients).

use std::path::{Path, PathBuf};

use anyhow::Result;
use et_data::{Dataset, SequenceConfig, Split};
use et_descriptor::{EtSpace, NormMode, denormalize, fit_params, normalize, with_y_mirror};
use ndarray::{Array3, ArrayView2, s};
use plotters::prelude::*;

use super::{
    AXIS_FONT, CAPTION_FONT, Draw, Drawing, Layout, OBSERVED_GREY, PALETTE, Swatch, TICK_FONT, Ticked, bounds,
    draw_legend, entry, fixed, frame, integer_label, integer_step, path_of, plot_error, spatial_chart, write_both,
};

/// Options of the descriptor figures.
#[derive(clap::Args)]
pub struct Args {
    /// The dataset whose train + val split fits the descriptor.
    #[arg(long, default_value = "zara1")]
    dataset: Dataset,
    /// Output folder; the figure is written as `<figure>-<dataset>.png` and `.svg`.
    #[arg(long, visible_alias = "out-dir", default_value = "results/figures")]
    out: PathBuf,
    #[command(flatten)]
    data: crate::DataDir,
}

/// Descriptors shown in Fig. 3.
const K: usize = 6;
/// Ranks shown in Fig. 4.
const RANKS: [usize; 4] = [1, 2, 4, 6];

/// Fig. 3 pixel size.
pub(super) const EIGENVECTORS_SIZE: (u32, u32) = (1620, 920);
/// Fig. 4 pixel size.
pub(super) const RANK_K_SIZE: (u32, u32) = (1500, 540);

/// Writes Fig. 3, `eigenvectors-<dataset>`.
pub fn run_eigenvectors(args: &Args) -> Result<()> {
    let space = fit(&args.data.path(), args.dataset)?;
    let u = space.moving.pred.vectors().to_owned();
    let name = format!("eigenvectors-{}", args.dataset);
    write_both(&args.out, &name, EIGENVECTORS_SIZE, &Eigenvectors { u: u.view(), dataset: args.dataset })?;
    Ok(())
}

/// Writes Fig. 4, `rank-k-<dataset>`.
pub fn run_rank_k(args: &Args) -> Result<()> {
    let root = args.data.path();
    let space = fit(&root, args.dataset)?;
    let test = args.dataset.load(&root, Split::Test, &SequenceConfig::default())?;
    let (obs, fut) = test.stacked();
    let picks = pick_examples(&obs, &fut)?;
    let panels = picks
        .iter()
        .map(|&(label, p)| rebuild(&space, &obs, &fut, p).map(|r| (label, p, r)))
        .collect::<Result<Vec<_>>>()?;
    let content = RankK { obs: &obs, fut: &fut, panels: &panels, dataset: args.dataset };
    write_both(&args.out, &format!("rank-k-{}", args.dataset), RANK_K_SIZE, &content)?;
    Ok(())
}

/// The descriptor fitted on train + val doubled by the y-mirror.
fn fit(root: &Path, dataset: Dataset) -> Result<EtSpace> {
    let (obs, fut) = dataset.load_stacked(root, &[Split::Train, Split::Val], &SequenceConfig::default())?;
    let (obs, fut) = with_y_mirror(obs.view(), fut.view());
    Ok(EtSpace::fit(obs.view(), fut.view(), K, dataset.static_dist())?)
}

/// Label areas of the descriptor panels.
const TIME: Layout = Layout { margin: 8, margin_right: 20, x_label_area: 50, y_label_area: 64 };

struct Eigenvectors<'a> {
    u: ArrayView2<'a, f64>,
    dataset: Dataset,
}

impl Draw for Eigenvectors<'_> {
    fn draw<DB: DrawingBackend>(&self, area: &Drawing<DB>) -> Result<()> {
        let u = self.u;
        let title = format!(
            "First {K} ET descriptors u1..u{K} of the future (moving pedestrians, {} train + val)",
            self.dataset
        );
        let (body, legend) = frame(area, &title, 56)?;
        let cells = body.split_evenly((3, K));
        let steps = u.nrows() / 2;
        let step = integer_step(steps.saturating_sub(1), 7);
        let first = if step == 1 { 1 } else { step };
        let ticks: Vec<f64> = (first..=steps).step_by(step).map(|t| t as f64).collect();
        // One value axis for all time panels, so that their amplitudes compare.
        let (y_axis, yd) = Ticked::nice(bounds(u.slice(s![.., ..K]).iter().copied()), 5);
        for i in 0..K {
            let color = PALETTE[i];
            let path: Vec<(f64, f64)> = (0..steps).map(|t| (u[[2 * t, i]], u[[2 * t + 1, i]])).collect();
            let panel = cells[i].titled(&format!("u{}", i + 1), CAPTION_FONT).map_err(plot_error)?;
            let y_desc = if i == 0 { "y (normalised)" } else { "" };
            let mut chart = spatial_chart(&panel, &path, "x (normalised)", y_desc)?;
            chart.draw_series(LineSeries::new(path.clone(), color.stroke_width(2))).map_err(plot_error)?;
            chart.draw_series(path.iter().map(|&p| Circle::new(p, 3, color.filled()))).map_err(plot_error)?;
            chart.draw_series(path.first().map(|&p| Circle::new(p, 7, BLACK.stroke_width(2)))).map_err(plot_error)?;

            for (row, d) in [(1, 0), (2, 1)] {
                let values: Vec<(f64, f64)> = (0..steps).map(|t| ((t + 1) as f64, u[[2 * t + d, i]])).collect();
                let x = Ticked::new(0.5..steps as f64 + 0.5, ticks.clone());
                let y = Ticked::new(y_axis.range(), y_axis.ticks.clone());
                let cell = &cells[row * K + i];
                let mut chart = TIME.builder(cell).build_cartesian_2d(x, y).map_err(plot_error)?;
                let component = if d == 0 { "x (normalised)" } else { "y (normalised)" };
                chart
                    .configure_mesh()
                    .x_desc(if row == 2 { "future time step (0.4 s)" } else { "" })
                    .y_desc(if i == 0 { component } else { "" })
                    .x_label_formatter(&integer_label)
                    .y_label_formatter(&|v| fixed(*v, yd))
                    .label_style(TICK_FONT)
                    .axis_desc_style(AXIS_FONT)
                    .draw()
                    .map_err(plot_error)?;
                chart.draw_series(LineSeries::new(values.clone(), color.stroke_width(2))).map_err(plot_error)?;
                chart.draw_series(values.iter().map(|&p| Circle::new(p, 3, color.filled()))).map_err(plot_error)?;
            }
        }
        let mut entries: Vec<_> =
            (0..K).map(|i| entry(Swatch::dotted_line(PALETTE[i], 2), format!("u{}", i + 1))).collect();
        entries.push(entry(Swatch::Ring { color: BLACK.to_rgba(), size: 7 }, "first future step (t = 1)"));
        entries.push(entry(
            Swatch::Note,
            "dots: one 0.4 s step; top row: (x, y) path; middle: x over t; bottom: y over t; unitless (normalised frame)",
        ));
        draw_legend(&legend, &entries)
    }
}

/// One pedestrian's future rebuilt with each of [`RANKS`], in world coordinates.
fn rebuild(space: &EtSpace, obs: &Array3<f64>, fut: &Array3<f64>, p: usize) -> Result<Vec<Array3<f64>>> {
    let (o, f) = (obs.slice(s![p..p + 1, .., ..]), fut.slice(s![p..p + 1, .., ..]));
    let descriptor = space.group_of(space.moving_mask(o)[0]);
    let params = fit_params(o, descriptor.mode)?;
    let normalised = normalize(f, &params)?;
    RANKS
        .iter()
        .map(|&k| {
            let approx = descriptor.pred.truncated(k)?.approximate(normalised.view())?;
            Ok(denormalize(approx.view(), &params)?)
        })
        .collect()
}

/// Shape of a future in its heading frame.
struct Shape {
    mean_speed: f64,
    /// |heading at the end − heading at the start| (rad).
    turn: f64,
    /// Summed absolute heading changes between steps (rad).
    wiggle: f64,
    /// Speed over the last three steps / over the first three.
    speed_ratio: f64,
}

fn features(obs: &Array3<f64>, fut: &Array3<f64>) -> Result<Vec<Shape>> {
    let params = fit_params(obs.view(), NormMode::STATIC)?;
    let f = normalize(fut.view(), &params)?;
    let wrap = |a: f64| (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI;
    Ok((0..f.shape()[0])
        .map(|p| {
            let mut pts = vec![(0.0, 0.0)];
            pts.extend((0..f.shape()[1]).map(|t| (f[[p, t, 0]], f[[p, t, 1]])));
            let d: Vec<(f64, f64)> = pts.windows(2).map(|w| (w[1].0 - w[0].0, w[1].1 - w[0].1)).collect();
            let speed: Vec<f64> = d.iter().map(|v| v.0.hypot(v.1)).collect();
            let heading: Vec<f64> = d.iter().map(|v| v.1.atan2(v.0)).collect();
            let mean_speed = speed.iter().sum::<f64>() / speed.len() as f64;
            let turn = wrap(heading[heading.len() - 1] - heading[0]).abs();
            let wiggle: f64 = heading.windows(2).map(|w| wrap(w[1] - w[0]).abs()).sum();
            let first = speed[..3].iter().sum::<f64>();
            let ratio = if first > 0.0 { speed[speed.len() - 3..].iter().sum::<f64>() / first } else { 1.0 };
            Shape { mean_speed, turn, wiggle, speed_ratio: ratio }
        })
        .collect())
}

/// Deterministic picks of the four kinds of trajectory, among pedestrians walking at least half
/// the median speed.
fn pick_examples(obs: &Array3<f64>, fut: &Array3<f64>) -> Result<Vec<(&'static str, usize)>> {
    let feats = features(obs, fut)?;
    let mut speeds: Vec<f64> = feats.iter().map(|f| f.mean_speed).collect();
    speeds.sort_by(f64::total_cmp);
    let median = speeds.get(speeds.len() / 2).copied().unwrap_or(0.0);
    let walking: Vec<usize> = (0..feats.len()).filter(|&p| feats[p].mean_speed >= 0.5 * median).collect();
    let best = |score: &dyn Fn(&Shape) -> f64| {
        walking.iter().copied().min_by(|&a, &b| score(&feats[a]).total_cmp(&score(&feats[b]))).unwrap_or(0)
    };
    let inf = f64::INFINITY;
    Ok(vec![
        ("straight", best(&|f| f.wiggle + (1.0 - f.speed_ratio).abs())),
        (
            "turning",
            best(&|f| if f.wiggle <= 1.5 * f.turn && (0.7..1.4).contains(&f.speed_ratio) { -f.turn } else { inf }),
        ),
        ("decelerating", best(&|f| if f.wiggle <= 0.5 { f.speed_ratio } else { inf })),
        ("complex", best(&|f| f.turn - f.wiggle)),
    ])
}

type Panel = (&'static str, usize, Vec<Array3<f64>>);

struct RankK<'a> {
    obs: &'a Array3<f64>,
    fut: &'a Array3<f64>,
    panels: &'a [Panel],
    dataset: Dataset,
}

impl Draw for RankK<'_> {
    fn draw<DB: DrawingBackend>(&self, area: &Drawing<DB>) -> Result<()> {
        let unit = self.dataset.unit();
        let title = format!("{} test trajectories rebuilt from the first k ET coefficients", self.dataset);
        let (body, legend) = frame(area, &title, 56)?;
        let (x_desc, y_desc) = (format!("x ({unit})"), format!("y ({unit})"));
        for (cell, (label, p, recons)) in body.split_evenly((1, self.panels.len())).iter().zip(self.panels) {
            let observed = path_of(self.obs.slice(s![*p, .., ..]));
            let truth = path_of(self.fut.slice(s![*p, .., ..]));
            let mut all: Vec<(f64, f64)> = observed.iter().chain(&truth).copied().collect();
            for r in recons {
                all.extend(path_of(r.slice(s![0, .., ..])));
            }
            let panel = cell.titled(&format!("{label} (test window {p})"), CAPTION_FONT).map_err(plot_error)?;
            let mut chart = spatial_chart(&panel, &all, &x_desc, &y_desc)?;
            chart.draw_series(LineSeries::new(observed.clone(), OBSERVED_GREY.stroke_width(3))).map_err(plot_error)?;
            chart
                .draw_series(observed.iter().map(|&q| Circle::new(q, 3, OBSERVED_GREY.filled())))
                .map_err(plot_error)?;
            for (j, r) in recons.iter().enumerate() {
                let mut joined = observed.last().copied().into_iter().collect::<Vec<_>>();
                joined.extend(path_of(r.slice(s![0, .., ..])));
                chart.draw_series(LineSeries::new(joined, PALETTE[j].stroke_width(2))).map_err(plot_error)?;
            }
            // The ground truth last, on top.
            let mut joined = observed.last().copied().into_iter().collect::<Vec<_>>();
            joined.extend(&truth);
            chart.draw_series(LineSeries::new(joined, BLACK.stroke_width(2))).map_err(plot_error)?;
            chart.draw_series(truth.iter().map(|&q| Circle::new(q, 3, BLACK.filled()))).map_err(plot_error)?;
        }
        let steps = |a: &Array3<f64>| a.shape()[1];
        let mut entries = vec![
            entry(Swatch::dotted_line(OBSERVED_GREY, 3), format!("observed ({} steps)", steps(self.obs))),
            entry(Swatch::dotted_line(BLACK, 2), format!("ground truth ({} steps)", steps(self.fut))),
        ];
        entries
            .extend(RANKS.iter().enumerate().map(|(j, k)| entry(Swatch::line(PALETTE[j], 2), format!("rank k = {k}"))));
        entries.push(entry(Swatch::Note, "dots: 0.4 s steps"));
        draw_legend(&legend, &entries)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plot::SPATIAL;

    #[test]
    fn the_sizes_leave_square_spatial_panels_in_fig_3() {
        // Three rows of K panels under a title and a legend: the 2-D row is about square.
        let (w, h) = EIGENVECTORS_SIZE;
        let panel = (w / K as u32, (h - 40 - 56) / 3);
        let (pw, ph) = SPATIAL.plot_size((panel.0, panel.1 - 28));
        assert!((f64::from(pw) / f64::from(ph) - 1.0).abs() < 0.2, "{pw} x {ph}");
    }
}
