//! `bench report RUN_DIR`: figures like the seed's Fig. 6 (altitude and attitude; s1–s3 and
//! the mode) and Fig. 7 (rotor thrusts), a latency histogram, and a per-cycle CSV, all read
//! back from the run's MCAP recording.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::Args;
use plotters::prelude::*;
use hil_harness::wire::Mode;
use serde_json::Value;

use crate::cli::CliError;
use crate::run::record::read;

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
    euler_deg: [f64; 3],
    s: [f64; 3],
    mode: f64,
    thrust: Vec<f64>,
    latency_us: Option<f64>,
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

fn euler_deg(q: &Value) -> [f64; 3] {
    let (w, x, y, z) = (num(&q[0]), num(&q[1]), num(&q[2]), num(&q[3]));
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll.to_degrees(), pitch.to_degrees(), yaw.to_degrees()]
}

fn rows(dir: &Path) -> anyhow::Result<Vec<Row>> {
    let msgs = read(&dir.join("run.mcap"))?;
    // cycle → (plant sample, verdict), each with its publish time.
    type Timed = Option<(Value, u64)>;
    let mut by_cycle: BTreeMap<u64, (Timed, Timed)> = BTreeMap::new();
    for m in msgs {
        let cycle = m.body["header"]["cycle"].as_u64().unwrap_or(0);
        match m.topic.as_str() {
            "/plant" => by_cycle.entry(cycle).or_default().0 = Some((m.body, m.publish_time)),
            "/verdict" => by_cycle.entry(cycle).or_default().1 = Some((m.body, m.publish_time)),
            _ => {}
        }
    }
    let mut out = Vec::with_capacity(by_cycle.len());
    for (_, (p, v)) in by_cycle {
        let (Some((p, tp)), Some((v, tv))) = (p, v) else { continue };
        let n = p["n_rotors"].as_u64().unwrap_or(0) as usize;
        out.push(Row {
            t: num(&p["header"]["t_sim_ns"]) * 1e-9,
            altitude: -num(&p["position_ned"][2]),
            euler_deg: euler_deg(&p["attitude"]),
            s: [num(&v["s"][0]), num(&v["s"][1]), num(&v["s"][2])],
            mode: p["mode"].as_str().and_then(|m| m.parse::<Mode>().ok()).map_or(f64::NAN, |m| f64::from(m.code())),
            thrust: (0..n).map(|i| num(&p["f_actual"][i])).collect(),
            // bench sim runs in one process and has no publish clock.
            latency_us: (tp > 0 && tv >= tp).then(|| (tv - tp) as f64 / 1000.0),
        });
    }
    if out.is_empty() {
        bail!("{} holds no cycles", dir.join("run.mcap").display());
    }
    Ok(out)
}

type Series<'a> = (&'a str, RGBColor, Vec<(f64, f64)>);

fn panel(
    area: &DrawingArea<SVGBackend, plotters::coord::Shift>,
    title: &str,
    y: &str,
    series: &[Series],
) -> anyhow::Result<()> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut t_end: f64 = 0.0;
    for (_, _, pts) in series {
        for &(t, v) in pts {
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
    let pad = ((hi - lo) * 0.08).max(1e-3);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..t_end.max(1e-3), (lo - pad)..(hi + pad))?;
    chart.configure_mesh().x_desc("t / s").y_desc(y).draw()?;
    for (name, color, pts) in series {
        let c = *color;
        chart
            .draw_series(LineSeries::new(pts.iter().copied().filter(|p| p.1.is_finite()), c))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c));
    }
    chart.configure_series_labels().border_style(BLACK).background_style(WHITE.mix(0.8)).draw()?;
    Ok(())
}

const COLORS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

fn figures(dir: &Path, rows: &[Row]) -> anyhow::Result<Vec<PathBuf>> {
    let step = (rows.len() / 4000).max(1);
    let pts = |f: &dyn Fn(&Row) -> f64| rows.iter().step_by(step).map(|r| (r.t, f(r))).collect::<Vec<_>>();
    let mut written = Vec::new();

    let f6 = dir.join("fig6-states-and-measures.svg");
    {
        let root = SVGBackend::new(&f6, (1000, 1000)).into_drawing_area();
        root.fill(&WHITE)?;
        let areas = root.split_evenly((3, 1));
        panel(&areas[0], "Altitude", "h / m", &[("h", COLORS[0], pts(&|r| r.altitude))])?;
        panel(
            &areas[1],
            "Attitude",
            "angle / deg",
            &[
                ("roll", COLORS[0], pts(&|r| r.euler_deg[0])),
                ("pitch", COLORS[1], pts(&|r| r.euler_deg[1])),
                ("yaw", COLORS[2], pts(&|r| r.euler_deg[2])),
            ],
        )?;
        panel(
            &areas[2],
            "Safety measures and mode (1 = M1, 2 = M2, 3 = M3, 4 = land)",
            "s",
            &[
                ("s1", COLORS[0], pts(&|r| r.s[0])),
                ("s2", COLORS[1], pts(&|r| r.s[1])),
                ("s3", COLORS[2], pts(&|r| r.s[2])),
                ("mode / 4", COLORS[3], pts(&|r| r.mode / 4.0)),
            ],
        )?;
        root.present()?;
    }
    written.push(f6);

    let f7 = dir.join("fig7-rotor-thrusts.svg");
    {
        let n = rows[0].thrust.len().max(1);
        let root = SVGBackend::new(&f7, (1000, 250 * n.div_ceil(2) as u32)).into_drawing_area();
        root.fill(&WHITE)?;
        let areas = root.split_evenly((n.div_ceil(2), 2));
        for i in 0..rows[0].thrust.len() {
            let name = format!("f{}", i + 1);
            panel(&areas[i], &format!("Rotor {}", i + 1), "f / N", &[(&name, COLORS[i % 8], pts(&|r| r.thrust[i]))])?;
        }
        root.present()?;
    }
    written.push(f7);

    let lat: Vec<f64> = rows.iter().filter_map(|r| r.latency_us).collect();
    if !lat.is_empty() {
        let f = dir.join("latency-histogram.svg");
        let mut sorted = lat.clone();
        sorted.sort_by(f64::total_cmp);
        let hi = sorted[((sorted.len() as f64 * 0.999) as usize).min(sorted.len() - 1)].max(1.0);
        let bins = 60usize;
        let w = hi / bins as f64;
        let mut counts = vec![0u32; bins + 1];
        for v in &lat {
            counts[((v / w) as usize).min(bins)] += 1;
        }
        {
            let root = SVGBackend::new(&f, (900, 500)).into_drawing_area();
            root.fill(&WHITE)?;
            let top = counts.iter().copied().max().unwrap_or(1);
            let mut chart = ChartBuilder::on(&root)
                .caption(
                    "Monitor path latency t_pub(verdict k) − t_pub(plant k); last bin: above p99.9",
                    ("sans-serif", 18),
                )
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(60)
                .build_cartesian_2d(0.0..(hi + w), 0u32..top + top / 10 + 1)?;
            chart.configure_mesh().x_desc("latency / µs").y_desc("cycles").draw()?;
            chart.draw_series(counts.iter().enumerate().map(|(i, &c)| {
                let x0 = i as f64 * w;
                Rectangle::new([(x0, 0), (x0 + w, c)], COLORS[0].filled())
            }))?;
            root.present()?;
        }
        written.push(f);
    }

    let csv = dir.join("cycles.csv");
    let mut out =
        std::io::BufWriter::new(std::fs::File::create(&csv).with_context(|| format!("creating {}", csv.display()))?);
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
    written.push(csv);
    Ok(written)
}

pub fn run(args: &ReportArgs) -> Result<ExitCode, CliError> {
    if !args.run_dir.join("run.mcap").exists() {
        return Err(CliError::usage(anyhow::anyhow!(
            "{} is not a run folder: it has no run.mcap (write one with `bench run --out` or `bench sim --out`)",
            args.run_dir.display()
        )));
    }
    let rows = rows(&args.run_dir)?;
    for f in figures(&args.run_dir, &rows)? {
        println!("wrote {}", f.display());
    }
    Ok(ExitCode::SUCCESS)
}
