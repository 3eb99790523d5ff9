//! Episode pictures: a static PNG, an animated GIF and a terminal sketch of
//! robots moving on grid maps.
//!
//! Everything is drawn into an indexed canvas with one fixed palette, so the
//! PNG and the GIF are pixel-identical in style, GIF frames need no colour
//! quantisation, and consecutive frames can be diffed cheaply to encode only
//! what changed. plotters is used only to rasterise caption and legend text,
//! whose anti-aliasing is mapped onto a few palette grey levels.
//!
//! A trace that does not fit its map, or a picture too large to draw, is
//! the caller's [`Error::Input`]; drawing text and writing the file fail as
//! [`Error::Failed`].

use std::borrow::Cow;
use std::io::Write;
use std::path::Path;

use plotters::prelude::*;

use crate::error::{Classify, Context, Error, Result};
use crate::out::atomic;
use crate::out::plot::{ensure_font, write_png_rgb};
use crate::{bail, ensure};

/// One episode on one map, cell coordinates with (0,0) the lower-left cell, +y up.
pub struct EpisodeTrace {
    pub width: u32,
    pub height: u32,
    /// free[y * width + x]: true when the cell is free.
    pub free: Vec<bool>,
    /// Robot cell at each step, starting with the start cell.
    pub path: Vec<(i32, i32)>,
    /// Target cell at each step (same length as path; it changes when a target is reached).
    pub targets: Vec<(i32, i32)>,
    /// A caption such as "episode 1: return 42.3, 7 targets, 3 collisions".
    pub caption: String,
}

// Palette indices. Gaps are left so ramps can grow without renumbering.
const PAGE: u8 = 0;
const FREE: u8 = 1;
const OBSTACLE: u8 = 2;
const GRID: u8 = 3;
const GRID_ON_OBSTACLE: u8 = 4;
const START: u8 = 5;
const REACHED: u8 = 6;
const GOAL: u8 = 7;
const ROBOT: u8 = 8;
const OUTLINE: u8 = 9;
const BORDER: u8 = 10;
const TEXT_BASE: u8 = 16;
const TEXT_LEVELS: u8 = 8;
const PATH_BASE: u8 = 32;
const PATH_LEVELS: u8 = 64;
/// Never drawn; marks "unchanged" pixels in delta GIF frames.
const TRANSPARENT: u8 = 255;

const FIXED_COLOURS: [(u8, [u8; 3]); 11] = [
    (PAGE, [255, 255, 255]),
    (FREE, [244, 241, 234]),
    (OBSTACLE, [55, 63, 81]),
    (GRID, [218, 213, 203]),
    (GRID_ON_OBSTACLE, [72, 81, 100]),
    (START, [47, 158, 68]),
    (REACHED, [250, 176, 5]),
    (GOAL, [224, 49, 49]),
    (ROBOT, [25, 25, 35]),
    (OUTLINE, [33, 37, 41]),
    (BORDER, [130, 130, 130]),
];
const TEXT_RGB: [u8; 3] = [30, 30, 30];
/// Early steps light blue, late steps violet-magenta: distinct from the
/// green start, amber/red targets and dark robot.
const PATH_STOPS: [[u8; 3]; 3] = [[77, 171, 247], [112, 72, 232], [190, 40, 170]];

const FONT: &str = "sans-serif";
const CAPTION_PX: u32 = 14;
const CAPTION_H: u32 = 24;
const PAD: u32 = 16;
const MIN_SLOT_W: u32 = 180;
const PANELS_PER_ROW: u32 = 4;
const LEGEND_ROW_H: u32 = 22;
const MAX_SIDE_PX: u64 = 16_384;
const FRAME_DELAY_CS: u16 = 4;
/// The last frame is held so the loop restart does not hide the outcome.
const LAST_FRAME_DELAY_CS: u16 = 150;

/// Static picture of every episode, panels side by side (4 per row).
/// `cell_px == 0` picks a size giving ~256-512 px panels. Returns (width, height).
pub fn render_png(path: &Path, traces: &[EpisodeTrace], cell_px: u32) -> Result<(u32, u32)> {
    let scene =
        Scene::new(traces, cell_px).with_context(|| format!("rendering {}", path.display()))?;
    let canvas = scene.last_picture()?;
    let rgb = canvas.to_rgb(&palette());
    write_png_rgb(path, canvas.w, canvas.h, &rgb)?;
    Ok((canvas.w, canvas.h))
}

/// The picture [`render_png`] writes, as `(width, height, rgb)` with rows
/// top first and three bytes a pixel (for frames handed to Python).
pub fn render_rgb(traces: &[EpisodeTrace], cell_px: u32) -> Result<(u32, u32, Vec<u8>)> {
    let scene = Scene::new(traces, cell_px)?;
    let canvas = scene.last_picture()?;
    Ok((canvas.w, canvas.h, canvas.to_rgb(&palette())))
}

/// Animated GIF, one frame every `stride` steps (the final step always gets
/// a frame), looping forever. Returns (width, height, frames).
pub fn render_gif(
    path: &Path,
    traces: &[EpisodeTrace],
    cell_px: u32,
    stride: u32,
) -> Result<(u32, u32, u32)> {
    let ctx = || format!("rendering {}", path.display());
    ensure!(
        stride >= 1,
        Input,
        "{}: stride must be at least 1",
        path.display()
    );
    let scene = Scene::new(traces, cell_px).with_context(ctx)?;
    let frames = u32::try_from(scene.longest().div_ceil(stride as usize) + 1)
        .ok()
        .or_input("too many frames")
        .with_context(ctx)?;
    let trail = scene.background()?;
    atomic::replace(path, |out| {
        scene.write_gif(out, trail, stride as usize, frames)
    })
    .with_context(|| format!("writing {}", path.display()))?;
    Ok((scene.layout.width, scene.layout.height, frames))
}

/// Terminal picture: top row is y = height-1; `#` obstacle, `.` free, `S`
/// start, `T` final target, `t` earlier targets reached, `*` visited,
/// `R` final robot position; then the caption line. An invalid trace yields
/// a one-line explanation instead of a grid.
pub fn render_ascii(trace: &EpisodeTrace) -> String {
    if let Err(e) = validate(trace) {
        return format!("<invalid episode trace: {e}>\n{}", trace.caption);
    }
    let (w, h) = (trace.width as usize, trace.height as usize);
    let mut grid: Vec<Vec<u8>> = (0..h)
        .map(|y| {
            (0..w)
                .map(|x| if trace.free[y * w + x] { b'.' } else { b'#' })
                .collect()
        })
        .collect();
    // Later writes win, so this order is lowest to highest priority.
    let mut put = |(x, y): (i32, i32), c: u8| grid[y as usize][x as usize] = c;
    trace.path.iter().for_each(|&p| put(p, b'*'));
    reached_targets(trace).for_each(|(_, p)| put(p, b't'));
    put(*trace.targets.last().unwrap_or(&trace.path[0]), b'T');
    put(trace.path[0], b'S');
    put(*trace.path.last().unwrap_or(&trace.path[0]), b'R');
    let mut out = String::with_capacity((w + 1) * h + trace.caption.len());
    for row in grid.iter().rev() {
        out.push_str(&String::from_utf8_lossy(row));
        out.push('\n');
    }
    out.push_str(&trace.caption);
    out
}

fn validate(t: &EpisodeTrace) -> Result<()> {
    ensure!(
        t.width > 0 && t.height > 0,
        Input,
        "map is {}x{}",
        t.width,
        t.height
    );
    let cells = (t.width as usize)
        .checked_mul(t.height as usize)
        .or_input(format!("map {}x{} is too large", t.width, t.height))?;
    ensure!(
        t.free.len() == cells,
        Input,
        "free has {} cells, map {}x{} needs {cells}",
        t.free.len(),
        t.width,
        t.height
    );
    ensure!(!t.path.is_empty(), Input, "path is empty");
    ensure!(
        t.targets.len() == t.path.len(),
        Input,
        "targets has {} entries but path has {}",
        t.targets.len(),
        t.path.len()
    );
    let in_map =
        |&(x, y): &(i32, i32)| x >= 0 && y >= 0 && (x as u32) < t.width && (y as u32) < t.height;
    if let Some(i) = t.path.iter().position(|p| !in_map(p)) {
        bail!(
            Input,
            "path[{i}] = {:?} is outside the {}x{} map",
            t.path[i],
            t.width,
            t.height
        );
    }
    if let Some(i) = t.targets.iter().position(|p| !in_map(p)) {
        bail!(
            Input,
            "targets[{i}] = {:?} is outside the {}x{} map",
            t.targets[i],
            t.width,
            t.height
        );
    }
    Ok(())
}

/// (step at which it was reached, cell) for each target the robot reached,
/// recognised by the target changing on the next step.
fn reached_targets(t: &EpisodeTrace) -> impl Iterator<Item = (usize, (i32, i32))> + '_ {
    t.targets
        .windows(2)
        .enumerate()
        .filter(|(_, w)| w[0] != w[1])
        .map(|(i, w)| (i + 1, w[0]))
}

fn palette() -> Vec<u8> {
    let mut pal = vec![0u8; 256 * 3];
    let mut set = |i: u8, c: [u8; 3]| pal[i as usize * 3..i as usize * 3 + 3].copy_from_slice(&c);
    for (i, c) in FIXED_COLOURS {
        set(i, c);
    }
    for k in 0..TEXT_LEVELS {
        let a = f64::from(k) / f64::from(TEXT_LEVELS - 1);
        set(TEXT_BASE + k, lerp([255, 255, 255], TEXT_RGB, a));
    }
    for k in 0..PATH_LEVELS {
        let a = f64::from(k) / f64::from(PATH_LEVELS - 1) * 2.0;
        let (lo, f) = if a < 1.0 { (0, a) } else { (1, a - 1.0) };
        set(PATH_BASE + k, lerp(PATH_STOPS[lo], PATH_STOPS[lo + 1], f));
    }
    set(TRANSPARENT, [255, 0, 255]);
    pal
}

fn lerp(a: [u8; 3], b: [u8; 3], t: f64) -> [u8; 3] {
    let mix = |x: u8, y: u8| (f64::from(x) + (f64::from(y) - f64::from(x)) * t).round() as u8;
    [mix(a[0], b[0]), mix(a[1], b[1]), mix(a[2], b[2])]
}

/// Indexed-colour pixels, row-major from the top-left.
#[derive(Clone)]
struct Canvas {
    w: u32,
    h: u32,
    px: Vec<u8>,
}

impl Canvas {
    fn new(w: u32, h: u32, fill: u8) -> Self {
        Self {
            w,
            h,
            px: vec![fill; w as usize * h as usize],
        }
    }

    fn to_rgb(&self, pal: &[u8]) -> Vec<u8> {
        self.px
            .iter()
            .flat_map(|&i| pal[i as usize * 3..i as usize * 3 + 3].iter().copied())
            .collect()
    }

    fn fill_rect(&mut self, x: i64, y: i64, w: i64, h: i64, c: u8) {
        let (x0, y0) = (x.max(0), y.max(0));
        let (x1, y1) = ((x + w).min(self.w as i64), (y + h).min(self.h as i64));
        for yy in y0..y1 {
            let row = yy as usize * self.w as usize;
            self.px[row + x0 as usize..row + x1.max(x0) as usize].fill(c);
        }
    }

    /// Sets every pixel whose centre lies within `r` of the segment a-b;
    /// a == b gives a disk. No anti-aliasing, so the palette stays exact.
    fn capsule(&mut self, a: (f64, f64), b: (f64, f64), r: f64, c: u8) {
        let r = r.max(0.71);
        let x0 = (a.0.min(b.0) - r).floor().max(0.0) as i64;
        let y0 = (a.1.min(b.1) - r).floor().max(0.0) as i64;
        let x1 = ((a.0.max(b.0) + r).ceil() as i64).min(self.w as i64);
        let y1 = ((a.1.max(b.1) + r).ceil() as i64).min(self.h as i64);
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let len2 = dx * dx + dy * dy;
        for y in y0..y1 {
            for x in x0..x1 {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let s = if len2 > 0.0 {
                    (((px - a.0) * dx + (py - a.1) * dy) / len2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let (ex, ey) = (px - a.0 - s * dx, py - a.1 - s * dy);
                if ex * ex + ey * ey <= r * r {
                    self.px[y as usize * self.w as usize + x as usize] = c;
                }
            }
        }
    }

    fn disk(&mut self, centre: (f64, f64), r: f64, c: u8) {
        self.capsule(centre, centre, r, c);
    }

    /// Copies text ink onto the canvas; only valid over the white page,
    /// which the grey ramp is blended against.
    fn blit_text(&mut self, m: &TextMask, x: i64, y: i64) {
        for my in 0..m.h as i64 {
            for mx in 0..m.w as i64 {
                let level = m.level[(my * m.w as i64 + mx) as usize];
                let (cx, cy) = (x + mx, y + my);
                let inside = cx >= 0 && cy >= 0 && cx < self.w as i64 && cy < self.h as i64;
                if level > 0 && inside {
                    self.px[cy as usize * self.w as usize + cx as usize] = TEXT_BASE + level;
                }
            }
        }
    }
}

/// Text coverage quantised to `0..TEXT_LEVELS` (0 = no ink).
struct TextMask {
    w: u32,
    h: u32,
    level: Vec<u8>,
}

fn text_style(size: u32) -> TextStyle<'static> {
    (FONT, size).into_font().color(&BLACK)
}

fn plot_err(e: impl std::fmt::Display) -> Error {
    Error::failed(format!("text rendering failed: {e}"))
}

fn text_width(text: &str, size: u32) -> Result<u32> {
    let mut one = [255u8; 3];
    let area = BitMapBackend::with_buffer(&mut one, (1, 1)).into_drawing_area();
    let (w, _) = area
        .estimate_text_size(text, &text_style(size))
        .map_err(plot_err)?;
    Ok(w)
}

/// Shortens `text` with an ellipsis until it fits in `max_w` pixels.
fn fit_text(text: &str, size: u32, max_w: u32) -> Result<String> {
    if text_width(text, size)? <= max_w {
        return Ok(text.to_string());
    }
    let mut chars: Vec<char> = text.chars().collect();
    while !chars.is_empty() {
        chars.pop();
        let candidate: String = chars.iter().collect::<String>() + "…";
        if text_width(&candidate, size)? <= max_w {
            return Ok(candidate);
        }
    }
    Ok(String::new())
}

fn text_mask(text: &str, size: u32, max_w: u32) -> Result<TextMask> {
    let text = fit_text(text, size, max_w)?;
    let w = (text_width(&text, size)? + 2).max(1);
    let h = size * 3 / 2;
    let mut rgb = vec![255u8; w as usize * h as usize * 3];
    {
        let area = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        // plotters' ab_glyph path puts cap tops ~0.25 em above the anchor.
        let y = (size as i32 * 3) / 10;
        area.draw_text(&text, &text_style(size), (0, y))
            .map_err(plot_err)?;
        area.present().map_err(plot_err)?;
    }
    let top = u32::from(TEXT_LEVELS - 1);
    let level = rgb
        .chunks_exact(3)
        .map(|p| ((255 - u32::from(p[0])) * top + 127) / 255)
        .map(|l| l.min(top) as u8)
        .collect();
    Ok(TextMask { w, h, level })
}

/// Pixel geometry shared by all frames.
struct Layout {
    cell: u32,
    slot_w: u32,
    slot_h: u32,
    width: u32,
    height: u32,
    legend_y: u32,
}

impl Layout {
    fn new(
        traces: &[EpisodeTrace],
        cell_px: u32,
        legend_rows: impl Fn(u32) -> u32,
    ) -> Result<Self> {
        let max_side = traces
            .iter()
            .map(|t| t.width.max(t.height))
            .max()
            .unwrap_or(1);
        let cell = if cell_px == 0 {
            (384 / max_side).clamp(8, 48)
        } else {
            cell_px
        };
        let map_px = |cells: u32| u64::from(cells) * u64::from(cell);
        let max_w = traces.iter().map(|t| map_px(t.width)).max().unwrap_or(0);
        let max_h = traces.iter().map(|t| map_px(t.height)).max().unwrap_or(0);
        let slot_w = max_w.max(u64::from(MIN_SLOT_W));
        let slot_h = max_h + u64::from(CAPTION_H);
        let n = traces.len() as u64;
        let cols = n.min(u64::from(PANELS_PER_ROW));
        let rows = n.div_ceil(u64::from(PANELS_PER_ROW));
        let width = u64::from(PAD) + cols * (slot_w + u64::from(PAD));
        let legend_y = u64::from(PAD) + rows * (slot_h + u64::from(PAD));
        ensure!(
            width <= MAX_SIDE_PX && legend_y <= MAX_SIDE_PX,
            Input,
            "image would be {width}x{legend_y}+ px at {cell} px per cell; pass a smaller cell_px"
        );
        let height = legend_y as u32 + legend_rows(width as u32) * LEGEND_ROW_H + PAD / 2;
        Ok(Self {
            cell,
            slot_w: slot_w as u32,
            slot_h: slot_h as u32,
            width: width as u32,
            height,
            legend_y: legend_y as u32,
        })
    }

    /// Top-left pixel of panel `i`'s slot (caption strip included).
    fn slot_origin(&self, i: usize) -> (i64, i64) {
        let (col, row) = (i as u32 % PANELS_PER_ROW, i as u32 / PANELS_PER_ROW);
        let x = PAD + col * (self.slot_w + PAD);
        let y = PAD + row * (self.slot_h + PAD);
        (i64::from(x), i64::from(y))
    }

    /// Top-left pixel of panel `i`'s map, centred in its slot.
    fn map_origin(&self, i: usize, t: &EpisodeTrace) -> (i64, i64) {
        let (x, y) = self.slot_origin(i);
        let spare = i64::from(self.slot_w) - i64::from(t.width * self.cell);
        (x + spare / 2, y + i64::from(CAPTION_H))
    }
}

#[derive(Clone, Copy)]
enum Swatch {
    Start,
    Reached,
    Goal,
    Robot,
    Path,
}

const LEGEND: [(Swatch, &str); 5] = [
    (Swatch::Start, "start"),
    (Swatch::Reached, "target reached"),
    (Swatch::Goal, "current / final target"),
    (Swatch::Robot, "robot"),
    (Swatch::Path, "path, early → late"),
];
const LEGEND_TEXT_PX: u32 = 13;

impl Swatch {
    fn width(self) -> u32 {
        match self {
            Swatch::Path => 30,
            _ => 14,
        }
    }
}

/// Legend items placed left to right, wrapping to the image width.
fn legend_positions(width: u32, text_w: &[u32]) -> Vec<(u32, u32)> {
    let mut out = Vec::with_capacity(LEGEND.len());
    let (mut x, mut row) = (PAD, 0);
    for ((sw, _), tw) in LEGEND.iter().zip(text_w) {
        let item = sw.width() + 6 + tw;
        if x > PAD && x + item + PAD > width {
            x = PAD;
            row += 1;
        }
        out.push((x, row));
        x += item + 18;
    }
    out
}

struct Scene<'a> {
    traces: &'a [EpisodeTrace],
    layout: Layout,
    legend_text_w: Vec<u32>,
}

impl<'a> Scene<'a> {
    fn new(traces: &'a [EpisodeTrace], cell_px: u32) -> Result<Self> {
        ensure!(!traces.is_empty(), Input, "no episode traces to render");
        for (i, t) in traces.iter().enumerate() {
            validate(t).with_context(|| format!("episode trace {i}"))?;
        }
        ensure_font()?;
        let legend_text_w = LEGEND
            .iter()
            .map(|(_, label)| text_width(label, LEGEND_TEXT_PX))
            .collect::<Result<Vec<_>>>()?;
        let rows = |w: u32| {
            let pos = legend_positions(w, &legend_text_w);
            pos.last().map_or(1, |p| p.1 + 1)
        };
        let layout = Layout::new(traces, cell_px, rows)?;
        Ok(Self {
            traces,
            layout,
            legend_text_w,
        })
    }

    fn cell_centre(&self, i: usize, t: &EpisodeTrace, (x, y): (i32, i32)) -> (f64, f64) {
        let (ox, oy) = self.layout.map_origin(i, t);
        let c = f64::from(self.layout.cell);
        let row = f64::from(t.height) - 1.0 - f64::from(y);
        (
            ox as f64 + (f64::from(x) + 0.5) * c,
            oy as f64 + (row + 0.5) * c,
        )
    }

    /// Everything that never changes during an episode: maps, captions,
    /// start cells and the legend.
    fn background(&self) -> Result<Canvas> {
        let mut canvas = Canvas::new(self.layout.width, self.layout.height, PAGE);
        for (i, t) in self.traces.iter().enumerate() {
            self.draw_map(&mut canvas, i, t);
            self.draw_start(&mut canvas, i, t);
            let mask = text_mask(&t.caption, CAPTION_PX, self.layout.slot_w)?;
            let (sx, sy) = self.layout.slot_origin(i);
            let dx = (i64::from(self.layout.slot_w) - i64::from(mask.w)) / 2;
            canvas.blit_text(&mask, sx + dx, sy);
        }
        self.draw_legend(&mut canvas)?;
        Ok(canvas)
    }

    /// Every episode's whole trail and its markers at its last step.
    fn last_picture(&self) -> Result<Canvas> {
        let mut canvas = self.background()?;
        for (i, t) in self.traces.iter().enumerate() {
            self.draw_trail(&mut canvas, i, t, 0, t.path.len() - 1);
            self.draw_markers(&mut canvas, i, t, t.path.len() - 1);
        }
        Ok(canvas)
    }

    /// The last step of the longest episode.
    fn longest(&self) -> usize {
        self.traces
            .iter()
            .map(|t| t.path.len() - 1)
            .max()
            .unwrap_or(0)
    }

    /// Encodes `frames` frames to `out`, one every `stride` steps and the
    /// last at the longest episode's end, drawing onto `trail` (the
    /// background at first) as the episodes go.
    fn write_gif(
        &self,
        out: &mut dyn Write,
        mut trail: Canvas,
        stride: usize,
        frames: u32,
    ) -> Result<()> {
        let (w, h) = (self.layout.width, self.layout.height);
        let pal = palette();
        let mut enc = gif::Encoder::new(out, w as u16, h as u16, &pal).map_err(Error::failed)?;
        enc.set_repeat(gif::Repeat::Infinite)
            .map_err(Error::failed)?;
        let mut prev: Vec<u8> = Vec::new();
        let mut drawn_to = 0usize;
        for k in 0..frames {
            let step = (k as usize * stride).min(self.longest());
            let frame = self.frame_at(&mut trail, drawn_to, step);
            drawn_to = step;
            let delay = if k + 1 == frames {
                LAST_FRAME_DELAY_CS
            } else {
                FRAME_DELAY_CS
            };
            write_frame(&mut enc, &frame, &prev, delay)?;
            prev = frame.px;
        }
        enc.into_inner().map_err(Error::failed)?;
        Ok(())
    }

    /// Draws the trails on from step `from` to step `step` and returns them
    /// with each episode's markers at `step` (its last, once it is over).
    fn frame_at(&self, trail: &mut Canvas, from: usize, step: usize) -> Canvas {
        for (i, t) in self.traces.iter().enumerate() {
            let last = t.path.len() - 1;
            self.draw_trail(trail, i, t, from.min(last), step.min(last));
        }
        let mut frame = trail.clone();
        for (i, t) in self.traces.iter().enumerate() {
            self.draw_markers(&mut frame, i, t, step.min(t.path.len() - 1));
        }
        frame
    }

    fn draw_map(&self, canvas: &mut Canvas, i: usize, t: &EpisodeTrace) {
        let (ox, oy) = self.layout.map_origin(i, t);
        let c = i64::from(self.layout.cell);
        let (w, h) = (i64::from(t.width), i64::from(t.height));
        canvas.fill_rect(ox - 1, oy - 1, w * c + 2, h * c + 2, BORDER);
        // Grid lines would swallow cells smaller than this.
        let grid = c >= 6;
        for y in 0..h {
            for x in 0..w {
                let free = t.free[(y * w + x) as usize];
                let (px, py) = (ox + x * c, oy + (h - 1 - y) * c);
                canvas.fill_rect(px, py, c, c, if free { FREE } else { OBSTACLE });
                if grid {
                    let line = if free { GRID } else { GRID_ON_OBSTACLE };
                    canvas.fill_rect(px, py, c, 1, line);
                    canvas.fill_rect(px, py, 1, c, line);
                }
            }
        }
    }

    fn draw_start(&self, canvas: &mut Canvas, i: usize, t: &EpisodeTrace) {
        let (cx, cy) = self.cell_centre(i, t, t.path[0]);
        let c = f64::from(self.layout.cell);
        let half = (c * 0.36).max(1.0);
        let side = (2.0 * half).round() as i64;
        canvas.fill_rect(
            (cx - half).round() as i64,
            (cy - half).round() as i64,
            side,
            side,
            START,
        );
    }

    /// Path segments from step `from` to step `to` (exclusive of later ones),
    /// coloured by how far into the episode each segment is.
    fn draw_trail(&self, canvas: &mut Canvas, i: usize, t: &EpisodeTrace, from: usize, to: usize) {
        let r = (f64::from(self.layout.cell) * 0.1).max(1.0);
        let segments = (t.path.len() - 1).max(1);
        for s in from..to {
            let shade = s * usize::from(PATH_LEVELS - 1) / segments.saturating_sub(1).max(1);
            let colour = PATH_BASE + shade.min(usize::from(PATH_LEVELS - 1)) as u8;
            let a = self.cell_centre(i, t, t.path[s]);
            let b = self.cell_centre(i, t, t.path[s + 1]);
            canvas.capsule(a, b, r, colour);
        }
    }

    /// Targets reached up to `step`, the target at `step` and the robot.
    fn draw_markers(&self, canvas: &mut Canvas, i: usize, t: &EpisodeTrace, step: usize) {
        let c = f64::from(self.layout.cell);
        for (_, cell) in reached_targets(t).filter(|(at, _)| *at <= step) {
            draw_reached(canvas, self.cell_centre(i, t, cell), c);
        }
        draw_goal(canvas, self.cell_centre(i, t, t.targets[step]), c);
        draw_robot(canvas, self.cell_centre(i, t, t.path[step]), c);
    }

    fn draw_legend(&self, canvas: &mut Canvas) -> Result<()> {
        let pos = legend_positions(self.layout.width, &self.legend_text_w);
        for (((swatch, label), (x, row)), tw) in LEGEND.iter().zip(pos).zip(&self.legend_text_w) {
            let y = self.layout.legend_y + row * LEGEND_ROW_H;
            let mid = f64::from(y) + f64::from(LEGEND_ROW_H) / 2.0;
            draw_swatch(canvas, *swatch, f64::from(x), mid);
            let mask = text_mask(label, LEGEND_TEXT_PX, tw + 4)?;
            let ty = mid as i64 - i64::from(mask.h) / 2;
            canvas.blit_text(&mask, i64::from(x + swatch.width() + 6), ty);
        }
        Ok(())
    }
}

fn draw_reached(canvas: &mut Canvas, p: (f64, f64), c: f64) {
    canvas.disk(p, c * 0.3 + 1.0, OUTLINE);
    canvas.disk(p, c * 0.3, REACHED);
}

fn draw_goal(canvas: &mut Canvas, p: (f64, f64), c: f64) {
    canvas.disk(p, c * 0.42, GOAL);
    canvas.disk(p, c * 0.28, PAGE);
    canvas.disk(p, c * 0.15, GOAL);
}

fn draw_robot(canvas: &mut Canvas, p: (f64, f64), c: f64) {
    canvas.disk(p, c * 0.34 + 1.0, PAGE);
    canvas.disk(p, c * 0.34, ROBOT);
}

/// Legend swatches use the marker shapes at a fixed 16 px cell size.
fn draw_swatch(canvas: &mut Canvas, s: Swatch, x: f64, mid: f64) {
    let centre = (x + 7.0, mid);
    match s {
        Swatch::Start => canvas.fill_rect(x as i64 + 1, mid as i64 - 6, 12, 12, START),
        Swatch::Reached => draw_reached(canvas, centre, 16.0),
        Swatch::Goal => draw_goal(canvas, centre, 16.0),
        Swatch::Robot => draw_robot(canvas, centre, 16.0),
        Swatch::Path => {
            for k in 0..30u32 {
                let colour = PATH_BASE + (k * u32::from(PATH_LEVELS - 1) / 29) as u8;
                canvas.fill_rect(x as i64 + i64::from(k), mid as i64 - 2, 1, 5, colour);
            }
        }
    }
}

/// Encodes only the bounding box of pixels that changed since `prev`, with
/// unchanged pixels inside it transparent, which keeps long GIFs small.
fn write_frame<W: Write>(
    enc: &mut gif::Encoder<W>,
    cur: &Canvas,
    prev: &[u8],
    delay: u16,
) -> Result<()> {
    if prev.len() != cur.px.len() {
        let full = gif::Frame {
            width: cur.w as u16,
            height: cur.h as u16,
            buffer: Cow::Borrowed(&cur.px),
            delay,
            ..gif::Frame::default()
        };
        return enc.write_frame(&full).map_err(Error::failed);
    }
    let (left, top, right, bottom) = changed_box(cur, prev);
    let w = cur.w as usize;
    let mut buf = Vec::with_capacity((right - left) * (bottom - top));
    for y in top..bottom {
        let row = y * w;
        buf.extend((left..right).map(|x| {
            let p = cur.px[row + x];
            if p == prev[row + x] {
                TRANSPARENT
            } else {
                p
            }
        }));
    }
    let frame = gif::Frame {
        left: left as u16,
        top: top as u16,
        width: (right - left) as u16,
        height: (bottom - top) as u16,
        buffer: Cow::Owned(buf),
        transparent: Some(TRANSPARENT),
        dispose: gif::DisposalMethod::Keep,
        delay,
        ..gif::Frame::default()
    };
    enc.write_frame(&frame).map_err(Error::failed)
}

/// (left, top, right, bottom), right and bottom exclusive, of the pixels of
/// `cur` that differ from `prev`; one pixel at the top left when none does.
fn changed_box(cur: &Canvas, prev: &[u8]) -> (usize, usize, usize, usize) {
    let w = cur.w as usize;
    let changed = |y: usize| cur.px[y * w..(y + 1) * w] != prev[y * w..(y + 1) * w];
    let rows: Vec<usize> = (0..cur.h as usize).filter(|&y| changed(y)).collect();
    let (top, bottom) = match (rows.first(), rows.last()) {
        (Some(&a), Some(&b)) => (a, b + 1),
        _ => (0, 1),
    };
    let (mut left, mut right) = (w, 0);
    for y in top..bottom {
        let row = y * w;
        if let Some(x) = (0..w).find(|&x| cur.px[row + x] != prev[row + x]) {
            left = left.min(x);
            right = right.max(
                (x..w)
                    .rfind(|&x| cur.px[row + x] != prev[row + x])
                    .unwrap_or(x)
                    + 1,
            );
        }
    }
    if left >= right {
        (left, right) = (0, 1);
    }
    (left, top, right, bottom)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::out::plot::tests::decode_png;
    use std::fs::{self, File};
    use std::io::BufReader;
    use std::path::PathBuf;
    use std::sync::atomic::{AtomicU64, Ordering};

    fn temp_path(tag: &str, ext: &str) -> PathBuf {
        static N: AtomicU64 = AtomicU64::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        std::env::temp_dir().join(format!(
            "gridnav-render-test-{}-{tag}-{n}.{ext}",
            std::process::id()
        ))
    }

    /// 5x4 map with an obstacle column at x = 2 (except the top row).
    /// The robot goes from (0,0) up and over to (4,0), reaching target
    /// (0,3) and then heading for (4,0), finishing one cell short at (4,1).
    fn sample() -> EpisodeTrace {
        let (w, h) = (5, 4);
        let free = (0..w * h).map(|i| !(i % w == 2 && i / w < 3)).collect();
        let path = vec![
            (0, 0),
            (0, 1),
            (0, 2),
            (0, 3),
            (1, 3),
            (2, 3),
            (3, 3),
            (4, 3),
            (4, 2),
            (4, 1),
        ];
        let mut targets = vec![(0, 3); 4];
        targets.extend(vec![(4, 0); 6]);
        EpisodeTrace {
            width: w,
            height: h,
            free,
            path,
            targets,
            caption: "episode 1: return 4.5, 1 target, 0 collisions".into(),
        }
    }

    fn rgb_of(index: u8) -> [u8; 3] {
        let pal = palette();
        [
            pal[index as usize * 3],
            pal[index as usize * 3 + 1],
            pal[index as usize * 3 + 2],
        ]
    }

    #[test]
    fn ascii_marks_cells_in_place() {
        let s = render_ascii(&sample());
        let lines: Vec<&str> = s.lines().collect();
        assert_eq!(lines.len(), 4 + 1);
        assert!(lines[..4].iter().all(|l| l.len() == 5), "{s}");
        // Top line is y = 3, bottom grid line is y = 0.
        assert_eq!(lines[0], "t****");
        assert_eq!(lines[1], "*.#.*");
        assert_eq!(lines[2], "*.#.R");
        assert_eq!(lines[3], "S.#.T");
        assert_eq!(lines[4], "episode 1: return 4.5, 1 target, 0 collisions");
    }

    #[test]
    fn ascii_reports_invalid_trace() {
        let mut t = sample();
        t.targets.pop();
        assert!(render_ascii(&t).starts_with("<invalid episode trace"));
    }

    #[test]
    fn png_has_returned_size_and_marks() {
        let path = temp_path("png", "png");
        let traces = [sample(), sample()];
        let (w, h) = render_png(&path, &traces, 20).expect("render");
        let (dw, dh, rgb) = decode_png(&path);
        assert_eq!((dw, dh), (w, h));
        // Two panels side by side: the slots are at least MIN_SLOT_W wide.
        assert!(w >= PAD + 2 * (MIN_SLOT_W + PAD));
        let pixel = |x: i64, y: i64| {
            let i = (y as usize * w as usize + x as usize) * 3;
            [rgb[i], rgb[i + 1], rgb[i + 2]]
        };
        let scene = Scene::new(&traces, 20).expect("scene");
        let t = &traces[0];
        let centre = |cell| {
            let (x, y) = scene.cell_centre(0, t, cell);
            (x as i64, y as i64)
        };
        let (rx, ry) = centre((4, 1));
        assert_eq!(pixel(rx, ry), rgb_of(ROBOT), "robot at the last cell");
        let (gx, gy) = centre((4, 0));
        assert_eq!(pixel(gx, gy), rgb_of(GOAL), "final target");
        let (tx, ty) = centre((0, 3));
        assert_eq!(pixel(tx, ty), rgb_of(REACHED), "reached target");
        let (ox, oy) = scene.layout.map_origin(0, t);
        // Cell (2,0) is an obstacle; sample inside it, away from grid lines.
        assert_eq!(pixel(ox + 2 * 20 + 10, oy + 3 * 20 + 15), rgb_of(OBSTACLE));
        // Start cell (0,0): the green square's corner region, off the path.
        assert_eq!(pixel(ox + 5, oy + 3 * 20 + 15), rgb_of(START));
        fs::remove_file(&path).ok();
    }

    #[test]
    fn png_auto_cell_size_gives_reasonable_panels() {
        let path = temp_path("auto", "png");
        let (w, h) = render_png(&path, &[sample()], 0).expect("render");
        assert_eq!(decode_png(&path).0, w);
        // 5 cells wide at the 48 px cap = 240 px of map plus padding.
        assert!((256..=600).contains(&w), "{w}x{h}");
        fs::remove_file(&path).ok();
    }

    #[test]
    fn gif_decodes_with_returned_frames_and_size() {
        let path = temp_path("gif", "gif");
        let mut short = sample();
        short.path.truncate(4);
        short.targets.truncate(4);
        let traces = [sample(), short];
        // 10 steps with stride 4: steps 0, 4, 8, 9.
        let (w, h, frames) = render_gif(&path, &traces, 16, 4).expect("render");
        assert_eq!(frames, 4);
        let mut opts = gif::DecodeOptions::new();
        opts.set_color_output(gif::ColorOutput::Indexed);
        let mut dec = opts
            .read_info(BufReader::new(File::open(&path).expect("open")))
            .expect("info");
        assert_eq!((u32::from(dec.width()), u32::from(dec.height())), (w, h));
        let mut n = 0;
        while let Some(f) = dec.read_next_frame().expect("frame") {
            assert!(u32::from(f.left) + u32::from(f.width) <= w);
            assert!(u32::from(f.top) + u32::from(f.height) <= h);
            n += 1;
        }
        assert_eq!(n, frames);
        fs::remove_file(&path).ok();
    }

    #[test]
    fn gif_stride_one_covers_every_step() {
        let path = temp_path("gif1", "gif");
        let (_, _, frames) = render_gif(&path, &[sample()], 8, 1).expect("render");
        assert_eq!(frames, 10);
        let (_, _, frames) = render_gif(&path, &[sample()], 8, 100).expect("render");
        assert_eq!(frames, 2, "first and final step");
        fs::remove_file(&path).ok();
    }

    #[test]
    fn invalid_inputs_are_errors_naming_the_path() {
        let path = temp_path("bad", "png");
        let mut t = sample();
        t.path[3] = (9, 9);
        let err = render_png(&path, &[t], 8).expect_err("out of range");
        let msg = format!("{err:#}");
        assert!(
            msg.contains("outside") && msg.contains(&*path.to_string_lossy()),
            "{msg}"
        );
        assert!(matches!(err, Error::Input(_)), "{err:?}");
        let mut t = sample();
        t.free.pop();
        assert!(render_gif(&path, &[t], 8, 1).is_err());
        let mut t = sample();
        t.path.clear();
        t.targets.clear();
        assert!(render_png(&path, &[t], 8).is_err());
        assert!(render_png(&path, &[], 8).is_err());
        assert!(render_gif(&path, &[sample()], 8, 0).is_err());
        assert!(!path.exists());
    }

    #[test]
    fn unwritable_path_is_reported() {
        let path = std::env::temp_dir()
            .join("gridnav-no-such-dir-render")
            .join("a.gif");
        let err = render_gif(&path, &[sample()], 8, 1).expect_err("must fail");
        assert!(format!("{err:#}").contains("gridnav-no-such-dir-render"));
        assert!(matches!(err, Error::Failed(_)), "{err:?}");
    }

    #[test]
    fn gif_last_frame_composites_to_the_static_picture() {
        let (gif_path, png_path) = (temp_path("cmp", "gif"), temp_path("cmp", "png"));
        let mut short = sample();
        short.path.truncate(6);
        short.targets.truncate(6);
        let traces = [sample(), short];
        let (w, h, _) = render_gif(&gif_path, &traces, 12, 3).expect("gif");
        render_png(&png_path, &traces, 12).expect("png");
        let mut opts = gif::DecodeOptions::new();
        opts.set_color_output(gif::ColorOutput::Indexed);
        let file = BufReader::new(File::open(&gif_path).expect("open"));
        let mut dec = opts.read_info(file).expect("info");
        let mut screen = vec![TRANSPARENT; (w * h) as usize];
        while let Some(f) = dec.read_next_frame().expect("frame") {
            for fy in 0..usize::from(f.height) {
                for fx in 0..usize::from(f.width) {
                    let p = f.buffer[fy * usize::from(f.width) + fx];
                    if Some(p) != f.transparent {
                        let (x, y) = (usize::from(f.left) + fx, usize::from(f.top) + fy);
                        screen[y * w as usize + x] = p;
                    }
                }
            }
        }
        let composed: Vec<u8> = screen.iter().flat_map(|&i| rgb_of(i)).collect();
        assert!(
            composed == decode_png(&png_path).2,
            "GIF end state differs from PNG"
        );
        fs::remove_file(&gif_path).ok();
        fs::remove_file(&png_path).ok();
    }
}
