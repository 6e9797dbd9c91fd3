//! The plot kit of the bench's figures (`bench report`, campaigns, esc-test): time panels with
//! a legend strip, mode bands and fault markers over plotters' SVG backend, and PNG export
//! with a vendored font, so figures have text on any machine. [`envelope`] thins a long trace
//! as it streams in without losing its extremes.

use std::path::{Path, PathBuf};

use anyhow::Context;
use plotters::coord::Shift;
use plotters::prelude::*;

pub mod envelope;
pub use envelope::Envelope;

/// A fault at its apply time, with its description.
#[derive(Debug, Clone)]
pub struct Mark {
    pub t: f64,
    pub label: String,
}

pub type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;

/// How a legend entry is drawn.
#[derive(Debug, Clone, Copy)]
pub enum Key {
    Line(RGBColor),
    Band(RGBColor),
    Marker,
}

/// A trace of a panel.
#[derive(Debug)]
pub struct Series {
    pub name: String,
    pub color: RGBColor,
    pub pts: Vec<(f64, f64)>,
}

pub fn series(name: &str, color: RGBColor, pts: Vec<(f64, f64)>) -> Series {
    Series { name: name.to_string(), color, pts }
}

/// One contiguous stretch of a mode, [t0, t1).
#[derive(Debug, Clone, PartialEq)]
pub struct Band {
    pub t0: f64,
    pub t1: f64,
    pub mode: String,
}

pub fn band_color(mode: &str) -> RGBColor {
    match mode {
        "M1" => RGBColor(223, 240, 216),
        "M2" => RGBColor(252, 240, 200),
        "M3" => RGBColor(253, 220, 190),
        "LAND" => RGBColor(245, 200, 200),
        _ => RGBColor(225, 225, 225),
    }
}

pub const MARKER: RGBColor = RGBColor(200, 0, 0);
/// Width of the legend strip right of every panel, px.
pub const LEGEND_W: u32 = 150;
pub const FONT: &str = "sans-serif";

/// A legend strip: one entry per key, top down.
pub fn legend(area: &Area, entries: &[(String, Key)]) -> anyhow::Result<()> {
    for (i, (name, key)) in entries.iter().enumerate() {
        let y = 40 + 20 * i as i32;
        match *key {
            Key::Line(c) => area.draw(&PathElement::new(vec![(6, y), (28, y)], c.stroke_width(2)))?,
            Key::Band(c) => area.draw(&Rectangle::new([(6, y - 6), (28, y + 6)], c.filled()))?,
            Key::Marker => area.draw(&PathElement::new(vec![(17, y - 8), (17, y + 8)], MARKER.stroke_width(2)))?,
        }
        area.draw(&Text::new(name.clone(), (34, y - 7), (FONT, 14)))?;
    }
    Ok(())
}

/// A time panel with its legend strip on the right: the mode bands behind (if given), the
/// traces, a dashed marker at every fault (labelled when `label_faults`), and s = 0 if asked.
#[allow(clippy::too_many_arguments)]
pub fn panel(
    area: &Area,
    title: &str,
    y: &str,
    traces: &[Series],
    mode_bands: &[Band],
    faults: &[Mark],
    label_faults: bool,
    zero_line: bool,
) -> anyhow::Result<()> {
    let (w, _) = area.dim_in_pixel();
    let (plot, strip) = area.split_horizontally(w.saturating_sub(LEGEND_W));
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut t_end: f64 = 0.0;
    for s in traces {
        for &(t, v) in &s.pts {
            if v.is_finite() {
                lo = lo.min(v);
                hi = hi.max(v);
            }
            t_end = t_end.max(t);
        }
    }
    if !lo.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    if zero_line {
        (lo, hi) = (lo.min(0.0), hi.max(0.0));
    }
    let pad = ((hi - lo) * 0.08).max(1e-3);
    let (y0, y1) = (lo - pad, hi + pad);
    let t_end = t_end.max(1e-3);
    let mut chart = ChartBuilder::on(&plot)
        .caption(title, (FONT, 18))
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..t_end, y0..y1)?;
    chart.configure_mesh().x_desc("t / s").y_desc(y).light_line_style(WHITE.mix(0.0)).draw()?;
    chart.draw_series(
        mode_bands.iter().map(|b| Rectangle::new([(b.t0, y0), (b.t1.max(b.t0), y1)], band_color(&b.mode).filled())),
    )?;
    if zero_line {
        chart.draw_series(LineSeries::new([(0.0, 0.0), (t_end, 0.0)], BLACK.mix(0.6)))?;
    }
    for (i, f) in faults.iter().enumerate() {
        chart.draw_series(DashedLineSeries::new([(f.t, y0), (f.t, y1)], 6, 4, MARKER.stroke_width(2)))?;
        if label_faults {
            // Staggered, so faults close together stay readable.
            let at = y1 - (y1 - y0) * (0.08 + 0.09 * (i % 4) as f64);
            chart.draw_series([Text::new(
                format!(" {}", f.label),
                (f.t, at),
                (FONT, 13).into_font().color(&MARKER),
            )])?;
        }
    }
    // Earlier traces wider, so one that a later one covers still shows at its edges.
    for (i, s) in traces.iter().enumerate() {
        let width = 2 + (traces.len() - 1 - i) as u32;
        chart.draw_series(LineSeries::new(
            s.pts.iter().copied().filter(|p| p.1.is_finite()),
            s.color.stroke_width(width),
        ))?;
    }
    let mut keys: Vec<(String, Key)> = traces.iter().map(|s| (s.name.clone(), Key::Line(s.color))).collect();
    let mut seen: Vec<&str> = Vec::new();
    for b in mode_bands {
        if !seen.contains(&b.mode.as_str()) {
            seen.push(&b.mode);
            keys.push((format!("mode {}", b.mode), Key::Band(band_color(&b.mode))));
        }
    }
    if !faults.is_empty() {
        keys.push(("fault".into(), Key::Marker));
    }
    legend(&strip, &keys)
}

pub const COLORS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

/// The font every PNG is drawn with, vendored so that figures have text on any machine
/// (DejaVu Sans; licence in DejaVuSans.LICENSE beside this crate).
const FONT_TTF: &[u8] = include_bytes!("../DejaVuSans.ttf");

/// Renders an SVG file to a PNG file beside it (same name, `.png`).
pub fn svg_to_png(svg: &Path) -> anyhow::Result<PathBuf> {
    use resvg::{tiny_skia, usvg};
    let text = std::fs::read_to_string(svg).with_context(|| format!("reading {}", svg.display()))?;
    let mut opt = usvg::Options { font_family: "DejaVu Sans".into(), ..Default::default() };
    let db = opt.fontdb_mut();
    db.load_font_data(FONT_TTF.to_vec());
    db.set_sans_serif_family("DejaVu Sans");
    let tree = usvg::Tree::from_str(&text, &opt).with_context(|| format!("parsing {}", svg.display()))?;
    let size = tree.size().to_int_size();
    let mut pixmap = tiny_skia::Pixmap::new(size.width(), size.height())
        .with_context(|| format!("{}: empty image {}×{}", svg.display(), size.width(), size.height()))?;
    pixmap.fill(tiny_skia::Color::WHITE);
    resvg::render(&tree, tiny_skia::Transform::identity(), &mut pixmap.as_mut());
    let png = svg.with_extension("png");
    pixmap.save_png(&png).with_context(|| format!("writing {}", png.display()))?;
    Ok(png)
}
