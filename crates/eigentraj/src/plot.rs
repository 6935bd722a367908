//! `eigentraj plot`: the paper's figures as PNG and SVG — Fig. 3 (the first ET descriptors),
//! Fig. 4 (trajectories rebuilt with growing rank k), Fig. 5 (a checkpoint's predictions for
//! chosen test scenes) and the training curves of a run.
//!
//! Every figure is a title, a grid of panels and a legend strip below them that names every
//! series, so that no legend covers data. Spatial panels have equal metres per pixel on both axes;
//! time and epoch axes have integer ticks.

mod descriptors;
mod history;
mod predictions;

use std::ops::Range;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

/// The figures.
#[derive(clap::Subcommand)]
pub enum Figure {
    /// Fig. 3: the first six future descriptors of the moving group, as 2-D paths and as x and y
    /// over the future time steps.
    Eigenvectors(descriptors::Args),
    /// Fig. 4: four test trajectories (straight, turning, decelerating, complex) rebuilt with k = 1, 2, 4, 6.
    RankK(descriptors::Args),
    /// Fig. 5: a checkpoint's predictions for chosen test scenes — observed paths, ground truth,
    /// all S samples and the best of S per pedestrian.
    Predictions(predictions::Args),
    /// The training curves of a run: training loss and validation metric per epoch, best epoch marked.
    History(history::Args),
}

/// Draws a figure into both formats.
pub fn run(figure: &Figure) -> Result<()> {
    plotters::style::register_font("sans-serif", FontStyle::Normal, include_bytes!("../assets/DejaVuSans.ttf"))
        .map_err(|_| anyhow!("the bundled font could not be loaded"))?;
    match figure {
        Figure::Eigenvectors(args) => descriptors::run_eigenvectors(args),
        Figure::RankK(args) => descriptors::run_rank_k(args),
        Figure::Predictions(args) => predictions::run(args),
        Figure::History(args) => history::run(args),
    }
}

type Drawing<DB> = DrawingArea<DB, Shift>;

/// Something drawable on any backend.
trait Draw {
    /// Draws onto a white-filled area.
    fn draw<DB: DrawingBackend>(&self, area: &Drawing<DB>) -> Result<()>;
}

/// Writes `<out>/<name>.png` and `.svg` of `size` pixels, creating `out`; returns both paths.
fn write_both(out: &Path, name: &str, size: (u32, u32), content: &impl Draw) -> Result<(PathBuf, PathBuf)> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let png = out.join(format!("{name}.png"));
    let svg = out.join(format!("{name}.svg"));
    for (path, result) in [
        (&png, draw_on(&BitMapBackend::new(&png, size).into_drawing_area(), content)),
        (&svg, draw_on(&SVGBackend::new(&svg, size).into_drawing_area(), content)),
    ] {
        result.with_context(|| format!("writing {}", path.display()))?;
    }
    println!("wrote {} and {}", png.display(), svg.display());
    Ok((png, svg))
}

fn draw_on<DB: DrawingBackend>(area: &Drawing<DB>, content: &impl Draw) -> Result<()> {
    area.fill(&WHITE).map_err(plot_error)?;
    content.draw(area)?;
    area.present().map_err(plot_error)
}

fn plot_error<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("drawing failed: {e:?}")
}

/// Font of the figure title.
const TITLE_FONT: (&str, u32) = ("sans-serif", 24);
/// Font of panel captions.
const CAPTION_FONT: (&str, u32) = ("sans-serif", 18);
/// Font of tick labels.
const TICK_FONT: (&str, u32) = ("sans-serif", 14);
/// Font of axis titles.
const AXIS_FONT: (&str, u32) = ("sans-serif", 16);
/// Font of legend entries.
const LEGEND_FONT: (&str, u32) = ("sans-serif", 16);

/// The tab10 palette.
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// Observed paths in figures where colour does not name a pedestrian.
const OBSERVED_GREY: RGBColor = RGBColor(150, 150, 150);

/// Splits a figure into its title, its panel area and a legend strip `legend_height` pixels high
/// at the bottom; returns the panel area and the strip.
fn frame<DB: DrawingBackend>(
    area: &Drawing<DB>,
    title: &str,
    legend_height: u32,
) -> Result<(Drawing<DB>, Drawing<DB>)> {
    let area = area.margin(6, 4, 4, 4);
    // The title font shrinks until the title fits the width (narrow one-panel figures).
    let width = area.dim_in_pixel().0.saturating_sub(16);
    let mut size = TITLE_FONT.1;
    while size > 12
        && area.estimate_text_size(title, &(TITLE_FONT.0, size).into_font().into()).map_err(plot_error)?.0 > width
    {
        size -= 1;
    }
    let body = area.titled(title, (TITLE_FONT.0, size)).map_err(plot_error)?;
    let (_, h) = body.dim_in_pixel();
    Ok(body.split_vertically(h.saturating_sub(legend_height)))
}

/// How a legend entry shows its series.
#[derive(Clone, Copy)]
enum Swatch {
    /// A line; `dashed` draws it in dashes, `dots` adds a marker at each end and in the middle.
    Line { color: RGBAColor, width: u32, dashed: bool, dots: bool },
    /// A filled marker.
    Marker { color: RGBAColor, size: u32 },
    /// A hollow ring.
    Ring { color: RGBAColor, size: u32 },
    /// No symbol: the label is a note.
    Note,
}

impl Swatch {
    fn line(color: impl Color, width: u32) -> Self {
        Swatch::Line { color: color.to_rgba(), width, dashed: false, dots: false }
    }
    fn dashed(color: impl Color, width: u32) -> Self {
        Swatch::Line { color: color.to_rgba(), width, dashed: true, dots: false }
    }
    fn dotted_line(color: impl Color, width: u32) -> Self {
        Swatch::Line { color: color.to_rgba(), width, dashed: false, dots: true }
    }
}

/// One legend entry.
struct Entry {
    swatch: Swatch,
    label: String,
}

fn entry(swatch: Swatch, label: impl Into<String>) -> Entry {
    Entry { swatch, label: label.into() }
}

const SWATCH_WIDTH: i32 = 40;

/// Draws `entries` centred in rows across `area`, wrapping where a row is full, in a light frame.
fn draw_legend<DB: DrawingBackend>(area: &Drawing<DB>, entries: &[Entry]) -> Result<()> {
    let (w, h) = area.dim_in_pixel();
    let style = TextStyle::from(LEGEND_FONT.into_font()).pos(Pos::new(HPos::Left, VPos::Center));
    let (gap, spacing, row_height) = (10, 30, 28);
    let widths = entries
        .iter()
        .map(|e| {
            let text = area.estimate_text_size(&e.label, &style).map_err(plot_error)?.0 as i32;
            Ok(match e.swatch {
                Swatch::Note => text,
                _ => SWATCH_WIDTH + gap + text,
            })
        })
        .collect::<Result<Vec<i32>>>()?;
    let usable = w as i32 - 40;
    let mut rows: Vec<Vec<usize>> = vec![vec![]];
    let mut used = 0;
    for (i, &width) in widths.iter().enumerate() {
        let row_full = rows.last().is_some_and(|r| !r.is_empty()) && used + spacing + width > usable;
        if row_full {
            rows.push(vec![]);
            used = 0;
        }
        used += if used > 0 { spacing } else { 0 } + width;
        match rows.last_mut() {
            Some(row) => row.push(i),
            None => rows.push(vec![i]),
        }
    }
    let row_width = |row: &[usize]| row.iter().map(|&i| widths[i]).sum::<i32>() + spacing * (row.len() as i32 - 1);
    let frame_w = rows.iter().map(|r| row_width(r)).max().unwrap_or(0) + 2 * spacing / 2;
    let frame_h = row_height * rows.len() as i32 + 8;
    let top = (h as i32 - frame_h) / 2;
    let left = (w as i32 - frame_w) / 2;
    area.draw(&Rectangle::new([(left, top), (left + frame_w, top + frame_h)], BLACK.mix(0.4).stroke_width(1)))
        .map_err(plot_error)?;
    for (r, row) in rows.iter().enumerate() {
        let mut x = (w as i32 - row_width(row)) / 2;
        let y = top + 4 + row_height * r as i32 + row_height / 2;
        for &i in row {
            let e = &entries[i];
            if !matches!(e.swatch, Swatch::Note) {
                draw_swatch(area, e.swatch, x, y)?;
                x += SWATCH_WIDTH + gap;
            }
            area.draw_text(&e.label, &style, (x, y)).map_err(plot_error)?;
            x += widths[i] - if matches!(e.swatch, Swatch::Note) { 0 } else { SWATCH_WIDTH + gap } + spacing;
        }
    }
    Ok(())
}

fn draw_swatch<DB: DrawingBackend>(area: &Drawing<DB>, swatch: Swatch, x: i32, y: i32) -> Result<()> {
    match swatch {
        Swatch::Line { color, width, dashed, dots } => {
            let style = color.stroke_width(width);
            if dashed {
                for k in 0..3 {
                    let x0 = x + k * 15;
                    area.draw(&PathElement::new(vec![(x0, y), (x0 + 10, y)], style)).map_err(plot_error)?;
                }
            } else {
                area.draw(&PathElement::new(vec![(x, y), (x + SWATCH_WIDTH, y)], style)).map_err(plot_error)?;
            }
            if dots {
                for px in [x + 4, x + SWATCH_WIDTH / 2, x + SWATCH_WIDTH - 4] {
                    area.draw(&Circle::new((px, y), width + 1, color.filled())).map_err(plot_error)?;
                }
            }
        }
        Swatch::Marker { color, size } => {
            area.draw(&Circle::new((x + SWATCH_WIDTH / 2, y), size, color.filled())).map_err(plot_error)?;
        }
        Swatch::Ring { color, size } => {
            area.draw(&Circle::new((x + SWATCH_WIDTH / 2, y), size, color.stroke_width(2))).map_err(plot_error)?;
        }
        Swatch::Note => {}
    }
    Ok(())
}

/// `lo..hi` of the finite values, padded by 8 % (at least `1e-3`); `0..1` without any.
fn bounds(values: impl Iterator<Item = f64>) -> Range<f64> {
    let (lo, hi) =
        values.filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if lo > hi {
        return 0.0..1.0;
    }
    let pad = ((hi - lo) * 0.08).max(1e-3);
    lo - pad..hi + pad
}

/// Margins and label areas of the panels, in pixels.
#[derive(Clone, Copy)]
struct Layout {
    margin: u32,
    margin_right: u32,
    x_label_area: u32,
    y_label_area: u32,
}

const SPATIAL: Layout = Layout { margin: 8, margin_right: 20, x_label_area: 50, y_label_area: 64 };

impl Layout {
    /// The plotting area's size in a panel of `(w, h)` pixels.
    fn plot_size(&self, (w, h): (u32, u32)) -> (u32, u32) {
        (
            w.saturating_sub(self.margin + self.margin_right + self.y_label_area).max(1),
            h.saturating_sub(2 * self.margin + self.x_label_area).max(1),
        )
    }

    fn builder<'a, 'b, DB: DrawingBackend>(&self, area: &'a Drawing<DB>) -> ChartBuilder<'a, 'b, DB> {
        let mut builder = ChartBuilder::on(area);
        builder
            .margin(self.margin)
            .margin_right(self.margin_right)
            .x_label_area_size(self.x_label_area)
            .y_label_area_size(self.y_label_area);
        builder
    }
}

/// Ranges around `points`, padded, with the same units per pixel on both axes of a plotting area
/// of `(w, h)` pixels, so that paths keep their shape.
fn equal_aspect(points: &[(f64, f64)], (w, h): (u32, u32)) -> (Range<f64>, Range<f64>) {
    let x = bounds(points.iter().map(|p| p.0));
    let y = bounds(points.iter().map(|p| p.1));
    let per_pixel = ((x.end - x.start) / f64::from(w)).max((y.end - y.start) / f64::from(h));
    let centred = |r: Range<f64>, pixels: u32| {
        let (c, half) = ((r.start + r.end) / 2.0, per_pixel * f64::from(pixels) / 2.0);
        c - half..c + half
    };
    (centred(x, w), centred(y, h))
}

/// A spatial chart on `area` (a panel below its caption) showing `points` at equal aspect.
fn spatial_chart<'a, DB: DrawingBackend>(
    area: &'a Drawing<DB>,
    points: &[(f64, f64)],
    x_desc: &str,
    y_desc: &str,
) -> Result<ChartContext<'a, DB, Cartesian2d<Ticked, Ticked>>> {
    let (x, y) = equal_aspect(points, SPATIAL.plot_size(area.dim_in_pixel()));
    let (x, xd) = Ticked::nice(x, 5);
    let (y, yd) = Ticked::nice(y, 6);
    let mut chart = SPATIAL.builder(area).build_cartesian_2d(x, y).map_err(plot_error)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .x_label_formatter(&|v| fixed(*v, xd))
        .y_label_formatter(&|v| fixed(*v, yd))
        .label_style(TICK_FONT)
        .axis_desc_style(AXIS_FONT)
        .draw()
        .map_err(plot_error)?;
    Ok(chart)
}

/// Round ticks for `range`: at most `max` multiples of 1, 2 or 5 times a power of ten, and the
/// decimals they need.
fn nice_ticks(range: &Range<f64>, max: usize) -> (Vec<f64>, usize) {
    let span = range.end - range.start;
    if !(span > 0.0 && span.is_finite()) {
        return (vec![range.start], 0);
    }
    let magnitude = 10f64.powf((span / max.max(1) as f64).log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * magnitude)
        .find(|step| span / step <= max.max(1) as f64)
        .unwrap_or(10.0 * magnitude);
    let first = (range.start / step).ceil() as i64;
    let last = (range.end / step + 1e-9).floor() as i64;
    let decimals = (-(step.log10() + 1e-9).floor()).max(0.0) as usize;
    let unit = 10f64.powi(decimals as i32);
    let ticks = (first..=last).map(|k| (k as f64 * step * unit).round() / unit).collect();
    (ticks, decimals)
}

/// `v` with `decimals` decimals, without a minus sign on zero.
fn fixed(v: f64, decimals: usize) -> String {
    let s = format!("{v:.decimals$}");
    if s.trim_start_matches('-').chars().all(|c| c == '0' || c == '.') {
        s.trim_start_matches('-').to_string()
    } else {
        s
    }
}

/// A step between integer ticks that puts at most about `target` ticks on `0..=span`: 1, 2 or 5
/// times a power of ten.
fn integer_step(span: usize, target: usize) -> usize {
    let mut step = 1;
    loop {
        for m in [1, 2, 5] {
            if span / (step * m) < target.max(1) {
                return step * m;
            }
        }
        step *= 10;
    }
}

/// Integer ticks `first, first + step, …` up to `last`, as `f64` key points.
fn integer_ticks(first: usize, last: usize, target: usize) -> Vec<f64> {
    let step = integer_step(last.saturating_sub(first), target);
    (first..=last).step_by(step).map(|v| v as f64).collect()
}

/// A linear `f64` axis whose ticks are given points (integer time steps and epochs on a padded
/// range, round values elsewhere), with grid lines at the ticks only.
struct Ticked {
    range: Range<f64>,
    ticks: Vec<f64>,
}

impl Ticked {
    fn new(range: Range<f64>, ticks: Vec<f64>) -> Self {
        Self { range, ticks }
    }

    /// A linear axis over `range` with [`nice_ticks`], and their decimals.
    fn nice(range: Range<f64>, max: usize) -> (Self, usize) {
        let (ticks, decimals) = nice_ticks(&range, max);
        (Self::new(range, ticks), decimals)
    }
}

impl Ranged for Ticked {
    type FormatOption = plotters::coord::ranged1d::DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, (lo, hi): (i32, i32)) -> i32 {
        let span = self.range.end - self.range.start;
        let fraction = if span > 0.0 { (value - self.range.start) / span } else { 0.5 };
        lo + (f64::from(hi - lo) * fraction).round() as i32
    }

    fn key_points<Hint: plotters::coord::ranged1d::KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        // No minor grid lines: only the ticks.
        if hint.weight().allow_light_points() { Vec::new() } else { self.ticks.clone() }
    }

    fn range(&self) -> Range<f64> {
        self.range.clone()
    }
}

/// Formats an integer tick.
fn integer_label(v: &f64) -> String {
    format!("{v:.0}")
}

/// A panel's `(x, y)` path from a `(T, 2)` view.
fn path_of(a: ndarray::ArrayView2<f64>) -> Vec<(f64, f64)> {
    a.outer_iter().map(|p| (p[0], p[1])).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integer_steps_are_round_and_give_few_ticks() {
        assert_eq!(integer_step(11, 12), 1);
        assert_eq!(integer_step(255, 9), 50);
        assert_eq!(integer_step(16, 9), 2);
        assert_eq!(integer_step(0, 9), 1);
        assert_eq!(integer_ticks(1, 12, 12), (1..=12).map(f64::from).collect::<Vec<_>>());
        assert_eq!(integer_ticks(0, 255, 9), vec![0.0, 50.0, 100.0, 150.0, 200.0, 250.0]);
    }

    #[test]
    fn equal_aspect_gives_both_axes_the_same_scale() {
        let (x, y) = equal_aspect(&[(0.0, 0.0), (10.0, 1.0)], (400, 200));
        let (sx, sy) = ((x.end - x.start) / 400.0, (y.end - y.start) / 200.0);
        assert!((sx - sy).abs() < 1e-12 && x.start < 0.0 && x.end > 10.0, "{x:?} {y:?}");
        assert!(y.start < 0.0 && y.end > 1.0);
    }

    #[test]
    fn nice_ticks_are_round_and_labelled_with_the_decimals_they_need() {
        assert_eq!(nice_ticks(&(-0.3..12.4), 6), (vec![0.0, 5.0, 10.0], 0));
        assert_eq!(nice_ticks(&(0.05..0.47), 5), (vec![0.1, 0.2, 0.3, 0.4], 1));
        assert_eq!(nice_ticks(&(0.362..0.397), 6).1, 2);
        assert_eq!(fixed(-1e-17, 1), "0.0");
        assert_eq!(fixed(-0.25, 2), "-0.25");
        assert_eq!(fixed(10.0, 0), "10");
    }

    #[test]
    fn bounds_ignore_non_finite_values() {
        let r = bounds([1.0, f64::NAN, 2.0, f64::INFINITY].into_iter());
        assert!(r.start < 1.0 && r.end > 2.0 && r.end < 3.0, "{r:?}");
        assert_eq!(bounds(std::iter::empty()), 0.0..1.0);
    }
}
