//! `bench report RUN_DIR`: figures like the seed's Fig. 6 (altitude and attitude; s1–s3 over
//! the mode bands, a marker at every fault) and Fig. 7 (rotor thrusts), a log-scale latency
//! histogram, an ESC figure for CAN runs, and a per-cycle CSV, all read back from the run's
//! MCAP recording. Every SVG gets a PNG beside it.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::Args;
use plotters::prelude::*;
use serde_json::Value;

use crate::exit::CliError;
use bench_plot::{Band, COLORS, FONT, Key, LEGEND_W, Mark, Series, legend, panel, series, svg_to_png};
use bench_record::record::{Recorded, embedded, read};

#[derive(Debug, Args)]
pub struct ReportArgs {
    /// A run folder written by `bench run` or `bench sim --out`.
    pub run_dir: PathBuf,
}

/// One cycle, joined from the plant sample and the verdict of that cycle.
#[derive(Debug, Clone, Default)]
struct Row {
    t: f64,
    altitude: f64,
    /// Roll, pitch and yaw, deg; yaw unwrapped (continuous through ±180°).
    euler_deg: [f64; 3],
    s: [f64; 3],
    mode: String,
    thrust: Vec<f64>,
    thrust_cmd: Vec<f64>,
    latency_us: Option<f64>,
}

/// One ESC telemetry message: rpm, current (A), temperature (K) per ESC.
#[derive(Debug, Clone)]
struct EscRow {
    t: f64,
    rpm: Vec<f64>,
    current: Vec<f64>,
    temperature: Vec<f64>,
}

#[derive(Debug, Default)]
struct RunData {
    rows: Vec<Row>,
    faults: Vec<Mark>,
    esc: Vec<EscRow>,
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

fn nums(v: &Value) -> Vec<f64> {
    v.as_array().map_or_else(Vec::new, |a| a.iter().map(num).collect())
}

fn euler_deg(q: &Value) -> [f64; 3] {
    let (w, x, y, z) = (num(&q[0]), num(&q[1]), num(&q[2]), num(&q[3]));
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll.to_degrees(), pitch.to_degrees(), yaw.to_degrees()]
}

/// Makes an angle sequence (deg) continuous: each step is taken as the shortest turn.
fn unwrap_deg(angles: &mut [f64]) {
    let mut offset = 0.0;
    let mut prev: Option<f64> = None;
    for a in angles.iter_mut().filter(|a| a.is_finite()) {
        if let Some(p) = prev {
            let step = *a + offset - p;
            offset -= 360.0 * (step / 360.0).round();
        }
        *a += offset;
        prev = Some(*a);
    }
}

fn run_data(msgs: Vec<Recorded>, start_ns: u64) -> RunData {
    let secs = |log_time: u64| log_time.saturating_sub(start_ns) as f64 * 1e-9;
    let mut data = RunData::default();
    // cycle → (plant sample, verdict), each with its publish time.
    type Timed = Option<(Value, u64)>;
    let mut by_cycle: BTreeMap<u64, (Timed, Timed)> = BTreeMap::new();
    for m in msgs {
        let cycle = m.body["header"]["cycle"].as_u64().unwrap_or(0);
        match m.topic.as_str() {
            "/plant" => by_cycle.entry(cycle).or_default().0 = Some((m.body, m.publish_time)),
            "/verdict" => by_cycle.entry(cycle).or_default().1 = Some((m.body, m.publish_time)),
            "/fault" if m.body["kind"] != "NONE" => {
                let label = m.body["text"].as_str().unwrap_or("fault").to_string();
                data.faults.push(Mark { t: secs(m.log_time), label });
            }
            "/esc/telemetry" => data.esc.push(EscRow {
                t: secs(m.log_time),
                rpm: nums(&m.body["rpm"]),
                current: nums(&m.body["current_a"]),
                temperature: nums(&m.body["temperature_k"]),
            }),
            _ => {}
        }
    }
    for (_, (p, v)) in by_cycle {
        let (Some((p, tp)), Some((v, tv))) = (p, v) else { continue };
        data.rows.push(Row {
            t: num(&p["header"]["t_sim_ns"]) * 1e-9,
            altitude: -num(&p["position_ned"][2]),
            euler_deg: euler_deg(&p["attitude"]),
            s: [num(&v["s"][0]), num(&v["s"][1]), num(&v["s"][2])],
            mode: p["mode"].as_str().unwrap_or("UNKNOWN").to_string(),
            thrust: nums(&p["f_actual"]),
            thrust_cmd: nums(&p["f_cmd"]),
            // bench sim runs in one process and has no publish clock.
            latency_us: (tp > 0 && tv >= tp).then(|| (tv - tp) as f64 / 1000.0),
        });
    }
    let mut yaw: Vec<f64> = data.rows.iter().map(|r| r.euler_deg[2]).collect();
    unwrap_deg(&mut yaw);
    for (r, y) in data.rows.iter_mut().zip(yaw) {
        r.euler_deg[2] = y;
    }
    data.faults.sort_by(|a, b| a.t.total_cmp(&b.t));
    data
}

fn bands(rows: &[Row]) -> Vec<Band> {
    let mut out: Vec<Band> = Vec::new();
    for r in rows {
        match out.last_mut() {
            Some(b) if b.mode == r.mode => b.t1 = r.t,
            _ => out.push(Band { t0: r.t, t1: r.t, mode: r.mode.clone() }),
        }
    }
    // Each band reaches to where the next begins.
    for i in 1..out.len() {
        out[i - 1].t1 = out[i].t0;
    }
    out
}

/// True when two traces are equal at every cycle (NaN where the other is NaN).
fn coincide(a: &[(f64, f64)], b: &[(f64, f64)]) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .all(|(x, y)| (x.1 - y.1).abs() <= 1e-9 * x.1.abs().max(1.0) || (x.1.is_nan() && y.1.is_nan()))
}

fn fig6(path: &Path, d: &RunData) -> anyhow::Result<()> {
    let rows = &d.rows;
    let step = (rows.len() / 4000).max(1);
    let pts = |f: &dyn Fn(&Row) -> f64| rows.iter().step_by(step).map(|r| (r.t, f(r))).collect::<Vec<_>>();
    let root = SVGBackend::new(path, (1100, 1250)).into_drawing_area();
    root.fill(&WHITE)?;
    let areas = root.split_evenly((4, 1));
    let modes = bands(rows);
    panel(
        &areas[0],
        "Altitude",
        "h / m",
        &[series("h", COLORS[0], pts(&|r| r.altitude))],
        &modes,
        &d.faults,
        true,
        false,
    )?;
    let tilt =
        [series("roll", COLORS[0], pts(&|r| r.euler_deg[0])), series("pitch", COLORS[1], pts(&|r| r.euler_deg[1]))];
    panel(&areas[1], "Roll and pitch", "angle / deg", &tilt, &modes, &d.faults, false, false)?;
    // Its own panel: in M2 yaw is given up and the airframe spins, thousands of degrees.
    let yaw = [series("yaw", COLORS[2], pts(&|r| r.euler_deg[2]))];
    panel(
        &areas[2],
        "Yaw, unwrapped (continuous through ±180°)",
        "angle / deg",
        &yaw,
        &modes,
        &d.faults,
        false,
        false,
    )?;
    let (s1, s2, s3) = (pts(&|r| r.s[0]), pts(&|r| r.s[1]), pts(&|r| r.s[2]));
    // Over the whole run s2 and s3 can be one trace (their models agree): say so, not hide it.
    let measures = if coincide(&s2, &s3) {
        vec![series("s1", COLORS[0], s1), series("s2 = s3", COLORS[1], s2)]
    } else {
        vec![series("s1", COLORS[0], s1), series("s2", COLORS[1], s2), series("s3", COLORS[2], s3)]
    };
    panel(
        &areas[3],
        "Safety measures s (safe when s ≥ 0) over the mode flown",
        "s",
        &measures,
        &modes,
        &d.faults,
        true,
        true,
    )?;
    root.present()?;
    Ok(())
}

fn fig7(path: &Path, d: &RunData) -> anyhow::Result<()> {
    let rows = &d.rows;
    let n = rows[0].thrust.len().max(1);
    let step = (rows.len() / 4000).max(1);
    let root = SVGBackend::new(path, (1100, 240 * n.div_ceil(2) as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    let areas = root.split_evenly((n.div_ceil(2), 2));
    for i in 0..rows[0].thrust.len() {
        let pick = |f: &dyn Fn(&Row) -> Option<f64>| {
            rows.iter().step_by(step).map(|r| (r.t, f(r).unwrap_or(f64::NAN))).collect::<Vec<_>>()
        };
        let traces = [
            // Light: the command carries the sensor noise, the actual thrust is what flies.
            series("commanded", RGBColor(200, 200, 200), pick(&|r| r.thrust_cmd.get(i).copied())),
            series("actual", COLORS[i % 8], pick(&|r| r.thrust.get(i).copied())),
        ];
        panel(&areas[i], &format!("Rotor {}", i + 1), "f / N", &traces, &[], &d.faults, false, false)?;
    }
    root.present()?;
    Ok(())
}

/// The value at quantile `q` of sorted `v`.
fn quantile(v: &[f64], q: f64) -> f64 {
    v[((v.len() as f64 * q) as usize).min(v.len() - 1)]
}

/// Log-spaced bins on a log-log plot, so the tail's few cycles show as well as the bulk;
/// p50, p99, p99.9 and the maximum marked.
fn latency(path: &Path, lat: &[f64]) -> anyhow::Result<()> {
    let mut sorted: Vec<f64> = lat.iter().copied().filter(|v| v.is_finite()).collect();
    if sorted.is_empty() {
        bail!("no finite latency");
    }
    sorted.sort_by(f64::total_cmp);
    let lo = sorted[0].max(0.1) * 0.9;
    let hi = sorted[sorted.len() - 1].max(lo * 2.0) * 1.1;
    let bins = 80usize;
    let ratio = (hi / lo).ln() / bins as f64;
    let mut counts = vec![0u64; bins];
    for v in &sorted {
        let i = ((v.max(lo) / lo).ln() / ratio) as usize;
        counts[i.min(bins - 1)] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(1) as f64;
    let root = SVGBackend::new(path, (1100, 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let (plot, strip) = root.split_horizontally(1100 - LEGEND_W - 20);
    let mut chart = ChartBuilder::on(&plot)
        .caption(format!("Monitor path latency t_pub(verdict k) − t_pub(plant k), {} cycles", sorted.len()), (FONT, 18))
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
    let marks = [
        ("p50", quantile(&sorted, 0.5)),
        ("p99", quantile(&sorted, 0.99)),
        ("p99.9", quantile(&sorted, 0.999)),
        ("max", sorted[sorted.len() - 1]),
    ];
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

/// A panel of the ESC figure: title, y label, and the per-ESC values of a message.
type Quantity = (&'static str, &'static str, fn(&EscRow) -> &Vec<f64>);

/// RPM, current and temperature of every ESC over time (CAN runs).
fn esc(path: &Path, d: &RunData) -> anyhow::Result<()> {
    let n = d.esc.iter().map(|e| e.rpm.len()).max().unwrap_or(0);
    let step = (d.esc.len() / 4000).max(1);
    let root = SVGBackend::new(path, (1100, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let areas = root.split_evenly((3, 1));
    let quantities: [Quantity; 3] = [
        ("ESC speed", "rpm", |e| &e.rpm),
        ("ESC current", "I / A", |e| &e.current),
        ("ESC temperature", "T / K", |e| &e.temperature),
    ];
    for (area, (title, y, get)) in areas.iter().zip(quantities) {
        let traces: Vec<Series> = (0..n)
            .map(|i| {
                let pts = d.esc.iter().step_by(step).map(|e| (e.t, get(e).get(i).copied().unwrap_or(f64::NAN)));
                series(&format!("rotor {}", i + 1), COLORS[i % 8], pts.collect())
            })
            .collect();
        panel(area, title, y, &traces, &[], &d.faults, false, false)?;
    }
    root.present()?;
    Ok(())
}

fn cycles_csv(path: &Path, rows: &[Row]) -> anyhow::Result<()> {
    let mut out =
        std::io::BufWriter::new(std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?);
    let n = rows[0].thrust.len();
    let thrust_cols: Vec<String> = (1..=n).map(|i| format!("f{i}_n")).collect();
    writeln!(out, "t_s,altitude_m,roll_deg,pitch_deg,yaw_deg,s1,s2,s3,mode,{},latency_us", thrust_cols.join(","))?;
    for r in rows {
        let th: Vec<String> = r.thrust.iter().map(f64::to_string).collect();
        writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{}",
            r.t,
            r.altitude,
            r.euler_deg[0],
            r.euler_deg[1],
            r.euler_deg[2],
            r.s[0],
            r.s[1],
            r.s[2],
            r.mode,
            th.join(","),
            r.latency_us.map_or(String::new(), |l| l.to_string())
        )?;
    }
    out.flush()?;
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
    let lat: Vec<f64> = d.rows.iter().filter_map(|r| r.latency_us).collect();
    if !lat.is_empty() {
        let f = dir.join("latency-histogram.svg");
        latency(&f, &lat)?;
        svgs.push(f);
    }
    if !d.esc.is_empty() {
        let f = dir.join("esc-telemetry.svg");
        esc(&f, d)?;
        svgs.push(f);
    }
    let mut written = Vec::new();
    for svg in svgs {
        let png = svg_to_png(&svg)?;
        written.extend([svg, png]);
    }
    let csv = dir.join("cycles.csv");
    cycles_csv(&csv, &d.rows)?;
    written.push(csv);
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
    let d = run_data(read(&mcap)?, start);
    if d.rows.is_empty() {
        return Err(anyhow::anyhow!("{} holds no cycles", mcap.display()).into());
    }
    for f in figures(&args.run_dir, &d)? {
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

    #[test]
    fn yaw_unwraps_through_180() {
        let mut a = vec![170.0, 179.0, -179.0, -170.0, 179.0, f64::NAN, -178.0];
        unwrap_deg(&mut a);
        assert_eq!(&a[..5], &[170.0, 179.0, 181.0, 190.0, 179.0]);
        assert_eq!(a[6], 182.0);
    }

    #[test]
    fn mode_bands_are_contiguous() {
        let row = |t: f64, m: &str| Row { t, mode: m.into(), ..Default::default() };
        let b = bands(&[row(0.0, "M1"), row(1.0, "M1"), row(2.0, "M2"), row(3.0, "M2")]);
        assert_eq!(b, [Band { t0: 0.0, t1: 2.0, mode: "M1".into() }, Band { t0: 2.0, t1: 3.0, mode: "M2".into() }]);
    }
}
