//! Training-curve plots: mean episode return against episodes and against
//! environment steps, side by side, written as a PNG.
//!
//! Drawing goes through plotters into an in-memory RGB buffer (no system
//! fonts, no image crate); the buffer is encoded with `png` and written
//! atomically so a crash or a full disk never leaves a truncated file where
//! a previous good plot used to be. The DejaVu Sans font is embedded so the
//! output looks the same on every machine, including headless ones.
//!
//! `ensure_font` and `write_png_rgb` are shared with `render`. Errors are
//! [`Error::Failed`]: a plot is written while a run goes.

use std::ops::Range;
use std::path::Path;
use std::sync::OnceLock;

use crate::error::{Context, Error, Result};
use crate::out::atomic;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{register_font, FontStyle};

/// One labelled training curve.
pub struct Series {
    pub label: String,
    pub points: Vec<CurvePoint>,
}

/// One evaluation point of a training curve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CurvePoint {
    /// Cumulative episodes finished so far.
    pub episodes: f64,
    /// Cumulative environment steps so far.
    pub env_steps: f64,
    pub mean_return: f64,
}

const WIDTH: u32 = 1200;
const HEIGHT: u32 = 450;
const FONT: &str = "sans-serif";
static DEJAVU_SANS: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Colour-blind-friendly qualitative palette (Okabe–Ito, without yellow,
/// which vanishes on white).
const SERIES_COLOURS: [RGBColor; 7] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(86, 180, 233),
    RGBColor(230, 159, 0),
    RGBColor(0, 0, 0),
];

/// Registers the embedded font as "sans-serif" for plotters' ab_glyph text
/// path. plotters keeps fonts in a process-wide table, so once is enough.
pub(crate) fn ensure_font() -> Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok =
        *REGISTERED.get_or_init(|| register_font(FONT, FontStyle::Normal, DEJAVU_SANS).is_ok());
    if ok {
        Ok(())
    } else {
        crate::bail!(
            Failed,
            "embedded DejaVuSans.ttf could not be parsed as a font"
        )
    }
}

/// Writes the two-panel training curve to `path` as a ~1200x450 PNG.
pub fn curve_png(path: &Path, title: &str, series: &[Series]) -> Result<()> {
    ensure_font()?;
    let mut rgb = vec![255u8; (WIDTH * HEIGHT * 3) as usize];
    draw_curves(&mut rgb, title, series)
        .with_context(|| format!("drawing training curve for {}", path.display()))?;
    write_png_rgb(path, WIDTH, HEIGHT, &rgb)
}

/// plotters' errors borrow the backend, so only their message travels.
fn plot_err(e: impl std::fmt::Display) -> Error {
    Error::failed(format!("plotting failed: {e}"))
}

fn draw_curves(rgb: &mut [u8], title: &str, series: &[Series]) -> Result<()> {
    let root = BitMapBackend::with_buffer(rgb, (WIDTH, HEIGHT)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let body = if title.is_empty() {
        root.clone()
    } else {
        root.titled(title, (FONT, 24).into_font().color(&BLACK))
            .map_err(plot_err)?
    };
    let (left, right) = body.split_horizontally(WIDTH / 2);
    let legend = series.len() > 1;
    draw_panel(&left, series, |p| p.episodes, "episodes", legend)?;
    draw_panel(&right, series, |p| p.env_steps, "env steps", legend)?;
    root.present().map_err(plot_err)
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

fn draw_panel(
    area: &Area<'_>,
    series: &[Series],
    x_of: fn(&CurvePoint) -> f64,
    x_desc: &str,
    legend: bool,
) -> Result<()> {
    let curves: Vec<Vec<(f64, f64)>> = series.iter().map(|s| finite_points(s, x_of)).collect();
    let all = || curves.iter().flatten();
    let x_range = x_axis_range(all().map(|p| p.0));
    let y_range = y_axis_range(all().map(|p| p.1));
    let mut chart = axes(
        area,
        &x_range,
        &y_range,
        x_desc,
        curves.iter().all(Vec::is_empty),
    )?;

    for (i, (s, pts)) in series.iter().zip(&curves).enumerate() {
        let colour = SERIES_COLOURS[i % SERIES_COLOURS.len()];
        let style = colour.stroke_width(2);
        // Per-update returns of few envs are noisy (one episode per update in
        // the paper's setup): the raw curve stays, faint and thin, under a
        // moving average that shows the trend at a glance.
        let window = pts.len() / 40;
        let trend = if window >= 2 {
            chart
                .draw_series(LineSeries::new(
                    pts.iter().copied(),
                    colour.mix(0.3).stroke_width(1),
                ))
                .map_err(plot_err)?;
            moving_average(pts, window)
        } else {
            pts.clone()
        };
        let drawn = chart
            .draw_series(LineSeries::new(trend, style))
            .map_err(plot_err)?;
        if legend {
            drawn
                .label(s.label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], style));
        }
        // A lone point draws no line segment; a dot keeps it visible.
        if pts.len() == 1 {
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 4, colour.filled())))
                .map_err(plot_err)?;
        }
    }
    if legend {
        draw_legend(&mut chart)?;
    }
    Ok(())
}

/// One agent's curve in a population plot, with the sweep group it belongs to.
pub struct AgentCurve {
    /// Index into the group labels (one group per sweep combination).
    pub group: usize,
    pub points: Vec<CurvePoint>,
}

/// Writes a population's curves to `path`: on the left every agent's return
/// against its env steps (thin, coloured by group) under the population mean
/// and a mean ± one standard deviation band; on the right the same mean and
/// band for each group, so sweep values can be told apart at a glance.
pub fn population_curve_png(
    path: &Path,
    title: &str,
    agents: &[AgentCurve],
    groups: &[String],
) -> Result<()> {
    ensure_font()?;
    let mut rgb = vec![255u8; (WIDTH * HEIGHT * 3) as usize];
    draw_population(&mut rgb, title, agents, groups)
        .with_context(|| format!("drawing population curve for {}", path.display()))?;
    write_png_rgb(path, WIDTH, HEIGHT, &rgb)
}

/// (x, mean, std) at each x of the agents' curves.
type Band = Vec<(f64, f64, f64)>;

/// The [`Band`] over the agents at each x (an update's env steps per agent,
/// the same for every agent), whichever agents have a point there.
fn mean_band<'a>(curves: impl Iterator<Item = &'a Vec<(f64, f64)>>) -> Band {
    let mut all: Vec<(f64, f64)> = curves.flatten().copied().collect();
    all.sort_by(|a, b| a.0.total_cmp(&b.0));
    all.chunk_by(|a, b| a.0 == b.0)
        .map(|at| {
            let n = at.len() as f64;
            let mean = at.iter().map(|p| p.1).sum::<f64>() / n;
            let var = at.iter().map(|p| (p.1 - mean).powi(2)).sum::<f64>() / n;
            (at[0].0, mean, var.sqrt())
        })
        .collect()
}

fn draw_population(
    rgb: &mut [u8],
    title: &str,
    agents: &[AgentCurve],
    groups: &[String],
) -> Result<()> {
    let root = BitMapBackend::with_buffer(rgb, (WIDTH, HEIGHT)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let body = root
        .titled(title, (FONT, 24).into_font().color(&BLACK))
        .map_err(plot_err)?;
    let (left, right) = body.split_horizontally(WIDTH / 2);
    let pop = Population::new(agents, groups);
    let ranges = (pop.x_range(), pop.y_range());
    // Without sweep groups the right panel ranks the agents instead.
    if groups.len() <= 1 {
        draw_agent_levels(&right, &pop.raw, pop.window.max(1))?;
    }
    draw_population_panel(&left, &pop, &ranges, PopulationPanel::Agents)?;
    if groups.len() > 1 {
        draw_population_panel(&right, &pop, &ranges, PopulationPanel::Groups)?;
    }
    root.present().map_err(plot_err)
}

/// A population's curves as drawn, and their bands.
struct Population<'a> {
    agents: &'a [AgentCurve],
    groups: &'a [String],
    /// Each agent's finite (env steps, return) points.
    raw: Vec<Vec<(f64, f64)>>,
    /// The moving average's window; below 2, none.
    window: usize,
    /// Each agent's curve: `raw` averaged over `window`.
    curves: Vec<Vec<(f64, f64)>>,
    /// The band over all agents.
    all: Band,
    /// The band over each group's agents.
    by_group: Vec<Band>,
}

impl<'a> Population<'a> {
    fn new(agents: &'a [AgentCurve], groups: &'a [String]) -> Self {
        // Each agent's points against its own env steps. Long runs of few envs
        // are noisy per update (the paper's one env: one episode each), so each
        // agent's curve is its moving average, as the single-run plot's trend.
        let raw: Vec<Vec<(f64, f64)>> = agents
            .iter()
            .map(|a| {
                a.points
                    .iter()
                    .map(|p| (p.env_steps, p.mean_return))
                    .filter(|(x, y)| x.is_finite() && y.is_finite())
                    .collect()
            })
            .collect();
        let window = raw.iter().map(Vec::len).max().unwrap_or(0) / 40;
        let curves: Vec<Vec<(f64, f64)>> = raw
            .iter()
            .map(|pts| {
                if window >= 2 {
                    moving_average(pts, window)
                } else {
                    pts.clone()
                }
            })
            .collect();
        let all = mean_band(curves.iter());
        let by_group: Vec<Band> = (0..groups.len().max(1))
            .map(|g| {
                mean_band(
                    curves
                        .iter()
                        .zip(agents)
                        .filter(move |(_, a)| a.group == g)
                        .map(|(c, _)| c),
                )
            })
            .collect();
        Population {
            agents,
            groups,
            raw,
            window,
            curves,
            all,
            by_group,
        }
    }

    fn x_range(&self) -> Range<f64> {
        x_axis_range(self.curves.iter().flatten().map(|p| p.0))
    }

    /// Wide enough for the curves and every band's mean ± std.
    fn y_range(&self) -> Range<f64> {
        let bands = self.all.iter().chain(self.by_group.iter().flatten());
        y_axis_range(
            self.curves
                .iter()
                .flatten()
                .map(|p| p.1)
                .chain(bands.flat_map(|b| [b.1 - b.2, b.1 + b.2])),
        )
    }

    fn is_empty(&self) -> bool {
        self.curves.iter().all(Vec::is_empty)
    }

    fn mean_label(&self) -> String {
        let mut label = format!("mean of {} agents, ± 1 std", self.agents.len());
        if self.window >= 2 {
            label += &format!(" (each averaged over {} updates)", self.window);
        }
        label
    }

    /// Every agent's curve, thin, in its group's colour.
    fn draw_agents<'c, 'd: 'c>(&self, chart: &mut Chart<'c, 'd>) -> Result<()> {
        for (a, pts) in self.agents.iter().zip(&self.curves) {
            let colour = SERIES_COLOURS[a.group % SERIES_COLOURS.len()];
            chart
                .draw_series(LineSeries::new(
                    pts.iter().copied(),
                    colour.mix(0.35).stroke_width(1),
                ))
                .map_err(plot_err)?;
        }
        Ok(())
    }

    /// Each group's band in its colour, labelled with its sweep values.
    fn group_bands(&self) -> Vec<(RGBColor, String, &Band)> {
        self.by_group
            .iter()
            .enumerate()
            .map(|(g, b)| {
                let label = (self.groups.get(g).cloned()).unwrap_or_else(|| self.mean_label());
                (SERIES_COLOURS[g % SERIES_COLOURS.len()], label, b)
            })
            .collect()
    }
}

/// What a panel of the population plot shows.
#[derive(Clone, Copy, PartialEq)]
enum PopulationPanel {
    /// Every agent's curve under the population's band.
    Agents,
    /// Each sweep group's band.
    Groups,
}

fn draw_population_panel(
    area: &Area<'_>,
    pop: &Population<'_>,
    (x_range, y_range): &(Range<f64>, Range<f64>),
    panel: PopulationPanel,
) -> Result<()> {
    let empty = pop.is_empty();
    let mut chart = axes(area, x_range, y_range, "env steps per agent", empty)?;
    if empty {
        return Ok(());
    }
    let bands = match panel {
        PopulationPanel::Agents => {
            pop.draw_agents(&mut chart)?;
            vec![(BLACK, pop.mean_label(), &pop.all)]
        }
        PopulationPanel::Groups => pop.group_bands(),
    };
    for (colour, label, band) in bands {
        if band.is_empty() {
            continue;
        }
        let spread: Vec<(f64, f64, f64, f64)> = band
            .iter()
            .map(|b| (b.0, b.1 - b.2, b.1, b.1 + b.2))
            .collect();
        draw_band(&mut chart, &spread, colour, label)?;
    }
    draw_legend(&mut chart)
}

/// One configuration's curve over its seeds: at each x (env steps per
/// agent), the lower quartile, median and upper quartile of the seeds' values.
pub struct QuartileBand {
    pub label: String,
    /// (x, q1, median, q3), x ascending.
    pub points: Vec<(f64, f64, f64, f64)>,
}

/// Writes one panel to `path`: for each configuration its median curve over
/// an interquartile band, so configurations whose bands part are told apart
/// from ones whose difference is inside the seeds' spread.
pub fn quartile_bands_png(path: &Path, title: &str, bands: &[QuartileBand]) -> Result<()> {
    ensure_font()?;
    let mut rgb = vec![255u8; (WIDTH * HEIGHT * 3) as usize];
    draw_quartile_bands(&mut rgb, title, bands)
        .with_context(|| format!("drawing learning curves for {}", path.display()))?;
    write_png_rgb(path, WIDTH, HEIGHT, &rgb)
}

fn draw_quartile_bands(rgb: &mut [u8], title: &str, bands: &[QuartileBand]) -> Result<()> {
    let root = BitMapBackend::with_buffer(rgb, (WIDTH, HEIGHT)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let body = root
        .titled(title, (FONT, 22).into_font().color(&BLACK))
        .map_err(plot_err)?;
    let finite = |b: &QuartileBand| -> Vec<(f64, f64, f64, f64)> {
        b.points
            .iter()
            .copied()
            .filter(|p| p.0.is_finite() && p.1.is_finite() && p.2.is_finite() && p.3.is_finite())
            .collect()
    };
    let pts: Vec<Vec<(f64, f64, f64, f64)>> = bands.iter().map(finite).collect();
    let x_range = x_axis_range(pts.iter().flatten().map(|p| p.0));
    let y_range = y_axis_range(pts.iter().flatten().flat_map(|p| [p.1, p.3]));
    let empty = pts.iter().all(Vec::is_empty);
    let mut chart = axes(&body, &x_range, &y_range, "env steps per agent", empty)?;
    for (i, (band, p)) in bands.iter().zip(&pts).enumerate() {
        if p.is_empty() {
            continue;
        }
        let colour = SERIES_COLOURS[i % SERIES_COLOURS.len()];
        draw_band(&mut chart, p, colour, band.label.as_str())?;
    }
    if !empty {
        // Learning curves rise to the right: the upper left stays clear.
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .margin(12)
            .label_font((FONT, 14))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(170, 170, 170))
            .draw()
            .map_err(plot_err)?;
    }
    root.present().map_err(plot_err)
}

type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A shaded band from `low` to `high` and its `centre` line with a legend
/// entry, from points `(x, low, centre, high)`: the population's mean ± std
/// and the learning benchmark's quartiles alike.
fn draw_band<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    pts: &[(f64, f64, f64, f64)],
    colour: RGBColor,
    label: impl Into<String>,
) -> Result<()> {
    let outline: Vec<(f64, f64)> = pts
        .iter()
        .map(|q| (q.0, q.3))
        .chain(pts.iter().rev().map(|q| (q.0, q.1)))
        .collect();
    chart
        .draw_series(std::iter::once(Polygon::new(
            outline,
            colour.mix(0.15).filled(),
        )))
        .map_err(plot_err)?;
    let style = colour.stroke_width(2);
    chart
        .draw_series(LineSeries::new(pts.iter().map(|q| (q.0, q.2)), style))
        .map_err(plot_err)?
        .label(label)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], style));
    Ok(())
}

/// A panel's axes and grid, "no data yet" on them when `empty`.
fn axes<'a, 'b>(
    area: &'a Area<'b>,
    x_range: &Range<f64>,
    y_range: &Range<f64>,
    x_desc: &str,
    empty: bool,
) -> Result<Chart<'a, 'b>> {
    let x_step = nice_step(x_range.end - x_range.start, 6);
    let y_step = nice_step(y_range.end - y_range.start, 6);
    let x_fmt = move |v: &f64| compact(*v, x_step);
    let y_fmt = move |v: &f64| compact(*v, y_step);
    let mut chart = ChartBuilder::on(area)
        .margin(14)
        .margin_right(28)
        .x_label_area_size(50)
        .y_label_area_size(70)
        .build_cartesian_2d(x_range.clone(), y_range.clone())
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc("mean episode return")
        .x_labels(7)
        .y_labels(7)
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 16))
        .bold_line_style(RGBColor(215, 215, 215))
        .light_line_style(RGBColor(242, 242, 242))
        .max_light_lines(1)
        .draw()
        .map_err(plot_err)?;
    if empty {
        draw_no_data(&chart, x_range, y_range)?;
    }
    Ok(chart)
}

/// Each agent's final level (the mean of its last `last` points), ranked
/// best first, as bars.
fn draw_agent_levels(area: &Area<'_>, curves: &[Vec<(f64, f64)>], last: usize) -> Result<()> {
    let mut levels: Vec<f64> = curves
        .iter()
        .filter(|c| !c.is_empty())
        .map(|c| {
            let tail = &c[c.len().saturating_sub(last)..];
            tail.iter().map(|p| p.1).sum::<f64>() / tail.len() as f64
        })
        .collect();
    levels.sort_by(|a, b| b.total_cmp(a));
    let n = levels.len().max(1) as f64;
    let x_range = 0.5..n + 0.5;
    let y_range = y_axis_range(levels.iter().copied().chain([0.0]));
    let desc = format!("agents ranked by mean return of their last {last} updates");
    let mut chart = axes(area, &x_range, &y_range, &desc, levels.is_empty())?;
    let colour = SERIES_COLOURS[0];
    chart
        .draw_series(levels.iter().enumerate().map(|(i, &v)| {
            let x = i as f64 + 1.0;
            Rectangle::new([(x - 0.4, 0.0), (x + 0.4, v)], colour.mix(0.7).filled())
        }))
        .map_err(plot_err)?;
    Ok(())
}

/// The series' labels, boxed in the lower right.
fn draw_legend<'a, 'b: 'a>(chart: &mut Chart<'a, 'b>) -> Result<()> {
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .margin(12)
        .label_font((FONT, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(170, 170, 170))
        .draw()
        .map_err(plot_err)
}

/// Empty axes alone look like a rendering bug; say why they are empty.
fn draw_no_data(
    chart: &ChartContext<'_, BitMapBackend<'_>, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    x: &Range<f64>,
    y: &Range<f64>,
) -> Result<()> {
    let centre = ((x.start + x.end) / 2.0, (y.start + y.end) / 2.0);
    let style = (FONT, 18)
        .into_font()
        .color(&RGBColor(130, 130, 130))
        .pos(Pos::new(HPos::Center, VPos::Center));
    chart
        .plotting_area()
        .draw(&Text::new("no data yet", centre, style))
        .map_err(plot_err)
}

/// Centred moving average over `window` points (shorter at the ends).
fn moving_average(pts: &[(f64, f64)], window: usize) -> Vec<(f64, f64)> {
    let half = window / 2;
    let mut prefix = vec![0.0; pts.len() + 1];
    for (i, p) in pts.iter().enumerate() {
        prefix[i + 1] = prefix[i] + p.1;
    }
    (0..pts.len())
        .map(|i| {
            let (lo, hi) = (i.saturating_sub(half), (i + half + 1).min(pts.len()));
            (pts[i].0, (prefix[hi] - prefix[lo]) / (hi - lo) as f64)
        })
        .collect()
}

fn finite_points(s: &Series, x_of: fn(&CurvePoint) -> f64) -> Vec<(f64, f64)> {
    s.points
        .iter()
        .map(|p| (x_of(p), p.mean_return))
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect()
}

/// Counts start at zero, so the x axis does too unless data goes negative.
fn x_axis_range(xs: impl Iterator<Item = f64>) -> Range<f64> {
    let (lo, hi) = min_max(xs).unwrap_or((0.0, 1.0));
    let lo = lo.min(0.0);
    if hi - lo > 0.0 {
        lo..hi
    } else {
        lo..lo + 1.0
    }
}

/// Data range plus a margin so curves never sit on the frame; a flat curve
/// gets a symmetric band so it is drawn mid-panel instead of on an edge.
fn y_axis_range(ys: impl Iterator<Item = f64>) -> Range<f64> {
    let Some((lo, hi)) = min_max(ys) else {
        return 0.0..1.0;
    };
    let span = hi - lo;
    if span <= 1e-12 * hi.abs().max(1.0) {
        let pad = (hi.abs() * 0.1).max(0.5);
        return lo - pad..hi + pad;
    }
    lo - 0.06 * span..hi + 0.06 * span
}

fn min_max(vals: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    vals.fold(None, |acc, v| match acc {
        None => Some((v, v)),
        Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
    })
}

/// Approximates the 1-2-5 tick spacing plotters picks, which is all the label
/// formatter needs to choose a number of decimals.
fn nice_step(span: f64, ticks: u32) -> f64 {
    if !(span.is_finite() && span > 0.0) {
        return 1.0;
    }
    let raw = span / f64::from(ticks);
    let mag = 10f64.powf(raw.log10().floor());
    let norm = raw / mag;
    let nice = if norm < 1.5 {
        1.0
    } else if norm < 3.5 {
        2.0
    } else if norm < 7.5 {
        5.0
    } else {
        10.0
    };
    nice * mag
}

/// Short tick label such as `350k`, `1.25M`, `-0.5` or `12`.
pub(crate) fn compact(v: f64, step: f64) -> String {
    let a = v.abs();
    let (scale, suffix) = if a >= 1e9 {
        (1e9, "G")
    } else if a >= 1e6 {
        (1e6, "M")
    } else if a >= 1e3 {
        (1e3, "k")
    } else {
        (1.0, "")
    };
    let rel = step.abs() / scale;
    // One decimal beyond the tick spacing keeps 2.5-style steps exact;
    // trailing zeros are trimmed below.
    let decimals = if rel.is_finite() && rel > 0.0 {
        ((-rel.log10()).ceil() + 1.0).clamp(0.0, 6.0) as usize
    } else {
        2
    };
    let mut s = format!("{:.*}", decimals, v / scale);
    if s.contains('.') {
        s.truncate(s.trim_end_matches('0').trim_end_matches('.').len());
    }
    if s == "-0" {
        s = "0".to_string();
    }
    s + suffix
}

/// Encodes an 8-bit RGB buffer as PNG at `path`, atomically.
pub(crate) fn write_png_rgb(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<()> {
    atomic::replace(path, |w| {
        let mut enc = png::Encoder::new(w, width, height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header().map_err(Error::failed)?;
        writer.write_image_data(rgb).map_err(Error::failed)?;
        writer.finish().map_err(Error::failed)
    })
    .with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use std::fs::{self, File};
    use std::path::PathBuf;
    use std::sync::atomic::{AtomicU64, Ordering};

    fn temp_path(tag: &str) -> PathBuf {
        static N: AtomicU64 = AtomicU64::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        std::env::temp_dir().join(format!(
            "gridnav-plot-test-{}-{tag}-{n}.png",
            std::process::id()
        ))
    }

    /// Decodes an RGB PNG and returns (width, height, rgb bytes); the render tests use it too.
    pub(crate) fn decode_png(path: &Path) -> (u32, u32, Vec<u8>) {
        let file = std::io::BufReader::new(File::open(path).expect("open png"));
        let mut reader = png::Decoder::new(file).read_info().expect("png header");
        let mut buf = vec![0; reader.output_buffer_size().expect("buffer size")];
        let info = reader.next_frame(&mut buf).expect("png data");
        assert_eq!(info.color_type, png::ColorType::Rgb);
        buf.truncate(info.buffer_size());
        (info.width, info.height, buf)
    }

    fn pt(episodes: f64, env_steps: f64, mean_return: f64) -> CurvePoint {
        CurvePoint {
            episodes,
            env_steps,
            mean_return,
        }
    }

    fn rising(label: &str, n: usize, scale: f64) -> Series {
        let points = (0..n)
            .map(|i| {
                let t = i as f64;
                pt(t * 64.0, t * 25_000.0, scale * (1.0 - (-t / 10.0).exp()))
            })
            .collect();
        Series {
            label: label.to_string(),
            points,
        }
    }

    /// Counts pixels that are clearly a given series colour, i.e. the curve
    /// really was drawn and not just the axes.
    fn count_colour(rgb: &[u8], c: RGBColor) -> usize {
        rgb.chunks_exact(3)
            .filter(|p| p[0] == c.0 && p[1] == c.1 && p[2] == c.2)
            .count()
    }

    #[test]
    fn curve_png_has_expected_size_and_draws_lines() {
        let path = temp_path("two");
        let series = [rising("run A", 60, 40.0), rising("run B", 40, 25.0)];
        curve_png(&path, "Grid navigation: mean return", &series).expect("curve");
        let (w, h, rgb) = decode_png(&path);
        assert_eq!((w, h), (WIDTH, HEIGHT));
        assert!(count_colour(&rgb, SERIES_COLOURS[0]) > 500);
        assert!(count_colour(&rgb, SERIES_COLOURS[1]) > 500);
        // Text and axes are dark; a blank picture would have none.
        let dark = rgb
            .chunks_exact(3)
            .filter(|p| p.iter().all(|&c| c < 60))
            .count();
        assert!(dark > 2000, "only {dark} dark pixels");
        fs::remove_file(&path).ok();
    }

    #[test]
    fn population_curve_png_draws_agents_mean_and_band() {
        let path = temp_path("population");
        let agents: Vec<AgentCurve> = (0..6)
            .map(|k| AgentCurve {
                group: k % 2,
                points: rising("a", 30 - k, 100.0 + 40.0 * k as f64).points,
            })
            .collect();
        let groups = vec!["train.lr=0.001".to_string(), "train.lr=0.01".to_string()];
        population_curve_png(&path, "population", &agents, &groups).expect("plot");
        let (w, h, rgb) = decode_png(&path);
        assert_eq!((w, h), (WIDTH, HEIGHT));
        // The black population mean and both groups' colours are drawn.
        for colour in [BLACK, SERIES_COLOURS[0], SERIES_COLOURS[1]] {
            let c = [colour.0, colour.1, colour.2];
            assert!(rgb.chunks(3).any(|p| p == c), "{c:?} missing");
        }
        // Without sweep groups the right half ranks the agents as bars.
        population_curve_png(&path, "seeds", &agents, &[]).expect("plot");
        let (_, _, rgb) = decode_png(&path);
        let c = SERIES_COLOURS[0];
        let bar = [c.0, c.1, c.2].map(|v| 0.7 * v as f64 + 0.3 * 255.0);
        let bar_pixels = rgb
            .chunks(3)
            .enumerate()
            .filter(|(i, p)| {
                (*i as u32 % WIDTH) > WIDTH / 2
                    && p.iter().zip(bar).all(|(&v, b)| (v as f64 - b).abs() <= 2.0)
            })
            .count();
        assert!(bar_pixels > 5000, "{bar_pixels} bar pixels");
        // Degenerate inputs still give a picture.
        population_curve_png(&path, "empty", &[], &[]).expect("empty plot");
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn population_bands_average_agents_at_the_same_env_steps() {
        // Agent b's first episode ends one update later than agent a's.
        let a = vec![(1.0, 0.0), (2.0, 0.0), (3.0, 4.0)];
        let b = vec![(2.0, 10.0), (3.0, 8.0)];
        let band = mean_band([&a, &b].into_iter());
        assert_eq!(
            band,
            vec![(1.0, 0.0, 0.0), (2.0, 5.0, 5.0), (3.0, 6.0, 2.0)]
        );
    }

    #[test]
    fn curve_png_handles_degenerate_series() {
        let cases: Vec<(&str, Vec<Series>)> = vec![
            ("none", vec![]),
            (
                "empty",
                vec![Series {
                    label: "empty".into(),
                    points: vec![],
                }],
            ),
            (
                "one",
                vec![Series {
                    label: "one".into(),
                    points: vec![pt(10.0, 1000.0, 3.5)],
                }],
            ),
            (
                "flat",
                vec![Series {
                    label: "flat".into(),
                    points: (0..5).map(|i| pt(i as f64, i as f64 * 9.0, 7.0)).collect(),
                }],
            ),
            (
                "nan",
                vec![Series {
                    label: "nan".into(),
                    points: vec![
                        pt(0.0, 0.0, f64::NAN),
                        pt(1.0, f64::NAN, 2.0),
                        pt(2.0, 200.0, f64::INFINITY),
                        pt(3.0, 300.0, 4.0),
                    ],
                }],
            ),
            (
                "all-nan",
                vec![Series {
                    label: "all-nan".into(),
                    points: vec![pt(f64::NAN, f64::NAN, f64::NAN)],
                }],
            ),
        ];
        for (tag, series) in cases {
            let path = temp_path(tag);
            curve_png(&path, tag, &series).unwrap_or_else(|e| panic!("{tag}: {e:#}"));
            assert_eq!(decode_png(&path).0, WIDTH, "{tag}");
            fs::remove_file(&path).ok();
        }
    }

    #[test]
    fn single_point_is_visible() {
        let path = temp_path("dot");
        let series = [Series {
            label: "dot".into(),
            points: vec![pt(5.0, 500.0, 1.0)],
        }];
        curve_png(&path, "", &series).expect("curve");
        let (_, _, rgb) = decode_png(&path);
        assert!(count_colour(&rgb, SERIES_COLOURS[0]) > 20);
        fs::remove_file(&path).ok();
    }

    #[test]
    fn unwritable_path_names_the_path() {
        let path = std::env::temp_dir()
            .join("gridnav-no-such-dir-for-plot-test")
            .join("x.png");
        let err = curve_png(&path, "t", &[]).expect_err("must fail");
        assert!(format!("{err:#}").contains("gridnav-no-such-dir-for-plot-test"));
    }

    #[test]
    fn failed_write_leaves_no_temp_file() {
        // A directory where the file should go makes the final rename fail.
        let dir = temp_path("isdir-parent");
        let path = dir.join("curve.png");
        fs::create_dir_all(path.join("occupied")).expect("mkdir");
        let err = curve_png(&path, "t", &[]).expect_err("must fail");
        assert!(matches!(err, Error::Failed(_)), "{err:?}");
        assert!(err
            .to_string()
            .starts_with(&format!("writing {}: ", path.display())));
        let left: Vec<_> = fs::read_dir(&dir)
            .expect("read dir")
            .map(|e| e.expect("entry").file_name())
            .collect();
        assert_eq!(left, ["curve.png"], "temp file left behind");
        fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn moving_average_is_centred_and_shorter_at_the_ends() {
        let pts: Vec<(f64, f64)> = (0..5).map(|i| (i as f64, (i * i) as f64)).collect();
        let avg = moving_average(&pts, 3);
        let ys: Vec<f64> = avg.iter().map(|p| p.1).collect();
        assert_eq!(ys, vec![0.5, 5.0 / 3.0, 14.0 / 3.0, 29.0 / 3.0, 12.5]);
        assert_eq!(avg[3].0, 3.0);
    }

    #[test]
    fn compact_labels() {
        assert_eq!(compact(1_200_000.0, 200_000.0), "1.2M");
        assert_eq!(compact(1_250_000.0, 250_000.0), "1.25M");
        assert_eq!(compact(350_000.0, 50_000.0), "350k");
        assert_eq!(compact(0.0, 50_000.0), "0");
        assert_eq!(compact(12.0, 2.0), "12");
        assert_eq!(compact(2.5, 2.5), "2.5");
        assert_eq!(compact(-0.25, 0.05), "-0.25");
        assert_eq!(compact(3_000_000_000.0, 1e9), "3G");
    }

    #[test]
    fn ranges_are_never_empty() {
        assert_eq!(y_axis_range(std::iter::empty()), 0.0..1.0);
        let flat = y_axis_range([5.0, 5.0].into_iter());
        assert!(flat.start < 5.0 && flat.end > 5.0);
        let x = x_axis_range([0.0].into_iter());
        assert!(x.end > x.start);
    }
}
