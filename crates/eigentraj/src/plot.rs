//! `eigentraj plot`: the paper's Fig. 3 (the first ET descriptors) and Fig. 4 (trajectories rebuilt
//! with growing rank k), as PNG and SVG.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow};
use et_data::{Dataset, SequenceConfig, Split};
use et_descriptor::{EtSpace, NormMode, denormalize, fit_params, normalize, with_y_mirror};
use ndarray::{Array3, ArrayView2, s};
use plotters::coord::Shift;
use plotters::prelude::*;

/// The figures.
#[derive(clap::Subcommand)]
pub enum Figure {
    /// Fig. 3: the first six future descriptors of the moving group, as 2-D paths and as x, y over time.
    Eigenvectors(Args),
    /// Fig. 4: four test trajectories (straight, turning, decelerating, complex) rebuilt with k = 1, 2, 4, 6.
    RankK(Args),
}

/// Options shared by the figures.
#[derive(clap::Args)]
pub struct Args {
    /// The dataset whose train + val split fits the descriptor.
    #[arg(long, default_value = "zara1")]
    dataset: Dataset,
    /// Output folder; the figure is written as `<name>-<dataset>.png` and `.svg`.
    #[arg(long, default_value = "results/figures")]
    out: PathBuf,
    #[command(flatten)]
    data: crate::DataDir,
}

const K: usize = 6;
const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// Draws a figure into both formats.
pub fn run(figure: &Figure) -> Result<()> {
    plotters::style::register_font("sans-serif", FontStyle::Normal, include_bytes!("../assets/DejaVuSans.ttf"))
        .map_err(|_| anyhow!("the bundled font could not be loaded"))?;
    let (args, name, size) = match figure {
        Figure::Eigenvectors(a) => (a, "eigenvectors", (1500, 560)),
        Figure::RankK(a) => (a, "rank-k", (1400, 420)),
    };
    let root = args.data.path();
    let (obs, fut) = train_val(&root, args.dataset)?;
    let space = EtSpace::fit(obs.view(), fut.view(), K, args.dataset.static_dist())?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let stem = args.out.join(format!("{name}-{}", args.dataset));
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    match figure {
        Figure::Eigenvectors(_) => {
            let u = space.moving.pred.vectors().to_owned();
            draw_both(&png, &svg, size, &Content::Eigenvectors { u: u.view(), dataset: args.dataset })?;
        }
        Figure::RankK(_) => {
            let test = args.dataset.load(&root, Split::Test, &SequenceConfig::default())?;
            let (obs, fut) = test.stacked();
            let picks = pick_examples(&obs, &fut);
            let panels = picks
                .iter()
                .map(|&(label, p)| rebuild(&space, &obs, &fut, p).map(|r| (label, p, r)))
                .collect::<Result<Vec<_>>>()?;
            let content = Content::RankK { obs: &obs, fut: &fut, panels: &panels, unit: args.dataset.unit() };
            draw_both(&png, &svg, size, &content)?;
        }
    }
    println!("wrote {} and {}", png.display(), svg.display());
    Ok(())
}

/// Train + val doubled by the y-mirror: the descriptor's fitting set.
fn train_val(root: &Path, dataset: Dataset) -> Result<(Array3<f64>, Array3<f64>)> {
    let (obs, fut) = dataset.load_stacked(root, &[Split::Train, Split::Val], &SequenceConfig::default())?;
    Ok(with_y_mirror(obs.view(), fut.view()))
}

type Drawing<DB> = DrawingArea<DB, Shift>;

/// What a figure shows, drawable on any backend.
enum Content<'a> {
    Eigenvectors { u: ArrayView2<'a, f64>, dataset: Dataset },
    RankK { obs: &'a Array3<f64>, fut: &'a Array3<f64>, panels: &'a [Panel], unit: &'static str },
}

impl Content<'_> {
    fn draw<DB: DrawingBackend>(&self, area: &Drawing<DB>) -> Result<()> {
        area.fill(&WHITE).map_err(plot_error)?;
        match self {
            Content::Eigenvectors { u, dataset } => draw_eigenvectors(area, *u, *dataset)?,
            Content::RankK { obs, fut, panels, unit } => draw_rank_k(area, obs, fut, panels, unit)?,
        }
        area.present().map_err(plot_error)
    }
}

fn draw_both(png: &Path, svg: &Path, size: (u32, u32), content: &Content<'_>) -> Result<()> {
    content.draw(&BitMapBackend::new(png, size).into_drawing_area())?;
    content.draw(&SVGBackend::new(svg, size).into_drawing_area())
}

fn plot_error<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("drawing failed: {e:?}")
}

fn bounds(values: impl Iterator<Item = f64> + Clone) -> (f64, f64) {
    let lo = values.clone().fold(f64::INFINITY, f64::min);
    let hi = values.fold(f64::NEG_INFINITY, f64::max);
    let pad = ((hi - lo) * 0.08).max(1e-3);
    (lo - pad, hi + pad)
}

/// Square bounds around 2-D points, so paths keep their shape.
fn square_bounds(points: &[(f64, f64)]) -> ((f64, f64), (f64, f64)) {
    let (x0, x1) = bounds(points.iter().map(|p| p.0));
    let (y0, y1) = bounds(points.iter().map(|p| p.1));
    let half = (x1 - x0).max(y1 - y0) / 2.0;
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    ((cx - half, cx + half), (cy - half, cy + half))
}

fn draw_eigenvectors<DB: DrawingBackend>(area: &Drawing<DB>, u: ArrayView2<f64>, dataset: Dataset) -> Result<()> {
    let area = area
        .titled(
            &format!("ET descriptors u1..u{K} of the future (moving group, {dataset} train + val)"),
            ("sans-serif", 22),
        )
        .map_err(plot_error)?;
    let rows = area.split_evenly((2, K));
    let steps = u.nrows() / 2;
    for i in 0..K {
        let path: Vec<(f64, f64)> = (0..steps).map(|t| (u[[2 * t, i]], u[[2 * t + 1, i]])).collect();
        let ((x0, x1), (y0, y1)) = square_bounds(&path);
        let mut chart = ChartBuilder::on(&rows[i])
            .caption(format!("u{} in 2-D", i + 1), ("sans-serif", 16))
            .margin(6)
            .x_label_area_size(22)
            .y_label_area_size(36)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(plot_error)?;
        chart.configure_mesh().x_labels(4).y_labels(4).draw().map_err(plot_error)?;
        chart.draw_series(LineSeries::new(path.clone(), COLORS[i].stroke_width(2))).map_err(plot_error)?;
        chart.draw_series(path.iter().map(|&p| Circle::new(p, 3, COLORS[i].filled()))).map_err(plot_error)?;

        let (lo, hi) = bounds(u.column(i).iter().copied());
        let mut chart = ChartBuilder::on(&rows[K + i])
            .caption(format!("u{}: x (solid), y (dashed) over t", i + 1), ("sans-serif", 14))
            .margin(6)
            .x_label_area_size(22)
            .y_label_area_size(36)
            .build_cartesian_2d(1.0..steps as f64, lo..hi)
            .map_err(plot_error)?;
        chart.configure_mesh().x_labels(6).y_labels(4).draw().map_err(plot_error)?;
        let series = |d: usize| (0..steps).map(move |t| ((t + 1) as f64, u[[2 * t + d, i]]));
        chart.draw_series(LineSeries::new(series(0), COLORS[i].stroke_width(2))).map_err(plot_error)?;
        chart
            .draw_series(DashedLineSeries::new(series(1).collect::<Vec<_>>(), 6, 4, COLORS[i].stroke_width(2)))
            .map_err(plot_error)?;
    }
    Ok(())
}

/// Ranks shown in Fig. 4.
const RANKS: [usize; 4] = [1, 2, 4, 6];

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

fn features(obs: &Array3<f64>, fut: &Array3<f64>) -> Vec<Shape> {
    let params = fit_params(obs.view(), NormMode::STATIC).expect("obs has 8 steps");
    let f = normalize(fut.view(), &params).expect("matching shapes");
    let wrap = |a: f64| (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI;
    (0..f.shape()[0])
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
        .collect()
}

/// Deterministic picks of the four kinds of trajectory, among pedestrians walking at least half
/// the median speed.
fn pick_examples(obs: &Array3<f64>, fut: &Array3<f64>) -> Vec<(&'static str, usize)> {
    let feats = features(obs, fut);
    let mut speeds: Vec<f64> = feats.iter().map(|f| f.mean_speed).collect();
    speeds.sort_by(f64::total_cmp);
    let median = speeds[speeds.len() / 2];
    let walking: Vec<usize> = (0..feats.len()).filter(|&p| feats[p].mean_speed >= 0.5 * median).collect();
    let best = |score: &dyn Fn(&Shape) -> f64| {
        walking.iter().copied().min_by(|&a, &b| score(&feats[a]).total_cmp(&score(&feats[b]))).unwrap_or(0)
    };
    let inf = f64::INFINITY;
    vec![
        ("straight", best(&|f| f.wiggle + (1.0 - f.speed_ratio).abs())),
        (
            "turning",
            best(&|f| if f.wiggle <= 1.5 * f.turn && (0.7..1.4).contains(&f.speed_ratio) { -f.turn } else { inf }),
        ),
        ("decelerating", best(&|f| if f.wiggle <= 0.5 { f.speed_ratio } else { inf })),
        ("complex", best(&|f| f.turn - f.wiggle)),
    ]
}

type Panel = (&'static str, usize, Vec<Array3<f64>>);

fn draw_rank_k<DB: DrawingBackend>(
    area: &Drawing<DB>,
    obs: &Array3<f64>,
    fut: &Array3<f64>,
    panels: &[Panel],
    unit: &str,
) -> Result<()> {
    let area = area
        .titled(
            "Test trajectories rebuilt from k ET coefficients (grey: observed, black: true future)",
            ("sans-serif", 20),
        )
        .map_err(plot_error)?;
    for (cell, (label, p, recons)) in area.split_evenly((1, panels.len())).iter().zip(panels) {
        let path = |a: &Array3<f64>, q: usize| -> Vec<(f64, f64)> {
            a.outer_iter().nth(q).map(|t| t.outer_iter().map(|pt| (pt[0], pt[1])).collect()).unwrap_or_default()
        };
        let observed = path(obs, *p);
        let truth = path(fut, *p);
        let mut all: Vec<(f64, f64)> = observed.iter().chain(&truth).copied().collect();
        for r in recons {
            all.extend(path(r, 0));
        }
        let ((x0, x1), (y0, y1)) = square_bounds(&all);
        let mut chart = ChartBuilder::on(cell)
            .caption(format!("{label} (pedestrian {p})"), ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(26)
            .y_label_area_size(40)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(plot_error)?;
        chart.configure_mesh().x_desc(unit).y_desc(unit).x_labels(4).y_labels(4).draw().map_err(plot_error)?;
        chart
            .draw_series(LineSeries::new(observed.clone(), RGBColor(150, 150, 150).stroke_width(3)))
            .map_err(plot_error)?;
        let mut joined = vec![observed[observed.len() - 1]];
        joined.extend(&truth);
        chart.draw_series(LineSeries::new(joined, BLACK.stroke_width(3))).map_err(plot_error)?;
        for (i, (r, k)) in recons.iter().zip(RANKS).enumerate() {
            let color = COLORS[i];
            chart
                .draw_series(LineSeries::new(path(r, 0), color.stroke_width(2)))
                .map_err(plot_error)?
                .label(format!("k = {k}"))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 12))
            .draw()
            .map_err(plot_error)?;
    }
    Ok(())
}
