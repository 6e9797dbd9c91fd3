//! `bench report RUN_DIR`: figures like the seed's Fig. 6 (altitude and attitude; s1–s3 over
//! the mode bands, a marker at every fault) and Fig. 7 (rotor thrusts), a log-scale latency
//! histogram, an ESC figure for CAN runs, and a per-cycle CSV, all read back from the run's
//! MCAP recording in one streaming pass ([`stream`]): memory stays bounded for a flight of any
//! length. Every SVG gets a PNG beside it.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::Args;
use plotters::prelude::*;

use crate::exit::CliError;
use bench_plot::{COLORS, FONT, Key, LEGEND_W, Series, legend, panel, series, svg_to_png};
use bench_record::record::embedded;
use stream::{Latency, RunData};

mod stream;

#[derive(Debug, Args)]
pub struct ReportArgs {
    /// A run folder written by `bench run` or `bench sim --out`.
    pub run_dir: PathBuf,
}

fn fig6(path: &Path, d: &RunData) -> anyhow::Result<()> {
    let pts = |i: usize| d.states[i].points();
    let root = SVGBackend::new(path, (1100, 1250)).into_drawing_area();
    root.fill(&WHITE)?;
    let areas = root.split_evenly((4, 1));
    let modes = &d.modes;
    panel(&areas[0], "Altitude", "h / m", &[series("h", COLORS[0], pts(0))], modes, &d.faults, true, false)?;
    let tilt = [series("roll", COLORS[0], pts(1)), series("pitch", COLORS[1], pts(2))];
    panel(&areas[1], "Roll and pitch", "angle / deg", &tilt, modes, &d.faults, false, false)?;
    // Its own panel: in M2 yaw is given up and the airframe spins, thousands of degrees.
    let yaw = [series("yaw", COLORS[2], pts(3))];
    panel(&areas[2], "Yaw, unwrapped (continuous through ±180°)", "angle / deg", &yaw, modes, &d.faults, false, false)?;
    // Over the whole run s2 and s3 can be one trace (their models agree): say so, not hide it.
    let measures = if d.s2_is_s3 {
        vec![series("s1", COLORS[0], pts(4)), series("s2 = s3", COLORS[1], pts(5))]
    } else {
        vec![series("s1", COLORS[0], pts(4)), series("s2", COLORS[1], pts(5)), series("s3", COLORS[2], pts(6))]
    };
    panel(
        &areas[3],
        "Safety measures s (safe when s ≥ 0) over the mode flown",
        "s",
        &measures,
        modes,
        &d.faults,
        true,
        true,
    )?;
    root.present()?;
    Ok(())
}

fn fig7(path: &Path, d: &RunData) -> anyhow::Result<()> {
    let n = d.thrust.len().max(1);
    let root = SVGBackend::new(path, (1100, 240 * n.div_ceil(2) as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    let areas = root.split_evenly((n.div_ceil(2), 2));
    for (i, [cmd, actual]) in d.thrust.iter().enumerate() {
        let traces = [
            // Light: the command carries the sensor noise, the actual thrust is what flies.
            series("commanded", RGBColor(200, 200, 200), cmd.points()),
            series("actual", COLORS[i % 8], actual.points()),
        ];
        panel(&areas[i], &format!("Rotor {}", i + 1), "f / N", &traces, &[], &d.faults, false, false)?;
    }
    root.present()?;
    Ok(())
}

/// Log-spaced bins on a log-log plot, so the tail's few cycles show as well as the bulk;
/// p50, p99, p99.9 and the maximum marked.
fn latency(path: &Path, lat: &Latency) -> anyhow::Result<()> {
    if lat.n == 0 {
        bail!("no finite latency");
    }
    let lo = lat.min().max(0.1) * 0.9;
    let hi = lat.max().max(lo * 2.0) * 1.1;
    let bins = 80usize;
    let ratio = (hi / lo).ln() / bins as f64;
    let mut counts = vec![0u64; bins];
    for (v, c) in lat.values() {
        let i = ((v.max(lo) / lo).ln() / ratio) as usize;
        counts[i.min(bins - 1)] += c;
    }
    let top = counts.iter().copied().max().unwrap_or(1) as f64;
    let root = SVGBackend::new(path, (1100, 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let (plot, strip) = root.split_horizontally(1100 - LEGEND_W - 20);
    let mut chart = ChartBuilder::on(&plot)
        .caption(format!("Monitor path latency t_pub(verdict k) − t_pub(plant k), {} cycles", lat.n), (FONT, 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d((lo..hi).log_scale(), (0.5..top * 3.0).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("latency / µs (log)")
        .y_desc("cycles per bin (log)")
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    chart.draw_series(counts.iter().enumerate().filter(|(_, c)| **c > 0).map(|(i, &c)| {
        let x0 = lo * (ratio * i as f64).exp();
        let x1 = lo * (ratio * (i + 1) as f64).exp();
        Rectangle::new([(x0, 0.5), (x1, c as f64)], COLORS[0].filled())
    }))?;
    let marks =
        [("p50", lat.quantile(0.5)), ("p99", lat.quantile(0.99)), ("p99.9", lat.quantile(0.999)), ("max", lat.max())];
    let mut keys = vec![("cycles".to_string(), Key::Band(COLORS[0]))];
    for (i, (name, v)) in marks.iter().enumerate() {
        let c = [COLORS[2], COLORS[1], COLORS[3], BLACK][i];
        chart.draw_series(DashedLineSeries::new([(*v, 0.5), (*v, top * 3.0)], 6, 4, c.stroke_width(2)))?;
        keys.push((format!("{name} {v:.1} µs"), Key::Line(c)));
    }
    legend(&strip, &keys)?;
    root.present()?;
    Ok(())
}

/// RPM, current and temperature of every ESC over time (CAN runs).
fn esc(path: &Path, d: &RunData) -> anyhow::Result<()> {
    let root = SVGBackend::new(path, (1100, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let areas = root.split_evenly((3, 1));
    let titles = [("ESC speed", "rpm"), ("ESC current", "I / A"), ("ESC temperature", "T / K")];
    for ((area, (title, y)), traces) in areas.iter().zip(titles).zip(&d.esc.quantities) {
        let traces: Vec<Series> = traces
            .iter()
            .enumerate()
            .map(|(i, e)| series(&format!("rotor {}", i + 1), COLORS[i % 8], e.points()))
            .collect();
        panel(area, title, y, &traces, &[], &d.faults, false, false)?;
    }
    root.present()?;
    Ok(())
}

fn figures(dir: &Path, d: &RunData) -> anyhow::Result<Vec<PathBuf>> {
    let mut svgs = Vec::new();
    let f6 = dir.join("fig6-states-and-measures.svg");
    fig6(&f6, d)?;
    svgs.push(f6);
    let f7 = dir.join("fig7-rotor-thrusts.svg");
    fig7(&f7, d)?;
    svgs.push(f7);
    if d.latency.n > 0 {
        let f = dir.join("latency-histogram.svg");
        latency(&f, &d.latency)?;
        svgs.push(f);
    }
    if d.esc.messages > 0 {
        let f = dir.join("esc-telemetry.svg");
        esc(&f, d)?;
        svgs.push(f);
    }
    let mut written = Vec::new();
    for svg in svgs {
        let png = svg_to_png(&svg)?;
        written.extend([svg, png]);
    }
    Ok(written)
}

pub fn run(args: &ReportArgs) -> Result<ExitCode, CliError> {
    let mcap = args.run_dir.join("run.mcap");
    if !mcap.exists() {
        return Err(CliError::usage(anyhow::anyhow!(
            "{} is not a run folder: it has no run.mcap (write one with `bench run --out` or `bench sim --out`)",
            args.run_dir.display()
        )));
    }
    let start = embedded(&mcap)?.run_start_ns().unwrap_or(0);
    let csv = args.run_dir.join("cycles.csv");
    let (d, partial) = stream::run_data(&mcap, start, &csv)?;
    let Some(partial) = partial.filter(|_| d.rows > 0) else {
        return Err(anyhow::anyhow!("{} holds no cycles", mcap.display()).into());
    };
    if d.latency.shift > 0 {
        eprintln!(
            "note: over {} distinct latencies, so the latency histogram counts them in bins of {} ns",
            1u64 << 20,
            1u64 << d.latency.shift
        );
    }
    let written = figures(&args.run_dir, &d).and_then(|mut written| {
        std::fs::rename(&partial, &csv).with_context(|| format!("cannot write {}", csv.display()))?;
        written.push(csv);
        Ok(written)
    });
    let written = written.inspect_err(|_| {
        let _ = std::fs::remove_file(&partial);
    })?;
    for f in written {
        println!("wrote {}", f.display());
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The vendored font draws text: a PNG of a lone label is not blank.
    #[test]
    fn png_text_renders() {
        let dir = std::env::temp_dir().join(format!("hil-png-text-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let svg = dir.join("t.svg");
        let text = r#"<svg xmlns="http://www.w3.org/2000/svg" width="120" height="40"><text x="5" y="28" font-family="sans-serif" font-size="20">s2 = s3 µs</text></svg>"#;
        std::fs::write(&svg, text).expect("svg");
        let png = svg_to_png(&svg).expect("png");
        let img = resvg::tiny_skia::Pixmap::load_png(&png).expect("decodes");
        let dark = img.pixels().iter().filter(|p| p.red() < 128).count();
        std::fs::remove_dir_all(&dir).ok();
        assert!(dark > 50, "{dark} dark pixels: the text was not drawn");
    }
}
