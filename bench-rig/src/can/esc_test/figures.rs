//! The test's figures, read back from `esc-test.csv` (so they show what the file says): the
//! time series, RPM and current against command, thrust against RPM. SVG drawn by the
//! report's panels, a PNG beside each.

use std::io::BufRead;
use std::path::{Path, PathBuf};

use anyhow::Context;
use plotters::prelude::*;

use crate::can::esc_test::outputs::{CSV_FILE, StepRow};
use bench_plot::{COLORS, FONT, Series, panel, series, svg_to_png};

/// At most this many points per trace.
const MAX_POINTS: usize = 4000;

#[derive(Debug, Clone, Copy)]
struct Row {
    t: f64,
    esc: u8,
    command: f64,
    rpm: f64,
    current: f64,
    temp_c: f64,
    thrust: f64,
}

fn read(path: &Path) -> anyhow::Result<Vec<Row>> {
    let count = std::io::BufReader::new(std::fs::File::open(path)?).lines().count().saturating_sub(1);
    let step = count.div_ceil(MAX_POINTS).max(1);
    let f = std::io::BufReader::new(std::fs::File::open(path).with_context(|| format!("reading {}", path.display()))?);
    let mut out = Vec::new();
    for (i, line) in f.lines().skip(1).enumerate() {
        let line = line?;
        if i % step != 0 {
            continue;
        }
        let c: Vec<&str> = line.split(',').collect();
        let num = |k: usize| c.get(k).and_then(|v| v.parse::<f64>().ok()).unwrap_or(f64::NAN);
        out.push(Row {
            t: num(0),
            esc: c.get(1).and_then(|v| v.parse().ok()).unwrap_or(0),
            command: num(2),
            rpm: num(3),
            current: num(5),
            temp_c: num(7),
            thrust: num(8),
        });
    }
    Ok(out)
}

/// One ESC's (name, sample points, steady-step points).
type Scatter = (String, Vec<(f64, f64)>, Vec<(f64, f64)>);
/// A time panel: title, y label, the value of a row.
type Quantity = (&'static str, &'static str, fn(&Row) -> f64);

/// y against x, one colour per ESC: the samples as dots, the steady steps as crosses.
fn scatter(area: &bench_plot::Area<'_>, title: &str, (xd, yd): (&str, &str), traces: &[Scatter]) -> anyhow::Result<()> {
    let all = || traces.iter().flat_map(|t| t.1.iter().chain(&t.2)).filter(|p| p.0.is_finite() && p.1.is_finite());
    let (x1, y1) = all().fold((1e-3f64, 1e-3f64), |m, p| (m.0.max(p.0), m.1.max(p.1)));
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..x1 * 1.05, 0.0..y1 * 1.08)?;
    chart.configure_mesh().x_desc(xd).y_desc(yd).draw()?;
    for (i, (name, pts, steps)) in traces.iter().enumerate() {
        let c = COLORS[i % COLORS.len()];
        chart
            .draw_series(
                pts.iter()
                    .filter(|p| p.0.is_finite() && p.1.is_finite())
                    .map(|p| Circle::new(*p, 2, c.mix(0.5).filled())),
            )?
            .label(name.clone())
            .legend(move |(x, y)| Circle::new((x + 8, y), 4, c.filled()));
        chart.draw_series(steps.iter().map(|p| Cross::new(*p, 6, BLACK.stroke_width(2))))?;
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
    Ok(())
}

/// Writes the figures into `dir`; the files written.
pub fn draw(dir: &Path, steps: &[StepRow], thrust_source: &str) -> anyhow::Result<Vec<PathBuf>> {
    let rows = read(&dir.join(CSV_FILE))?;
    let mut escs: Vec<u8> = rows.iter().map(|r| r.esc).collect();
    escs.sort_unstable();
    escs.dedup();
    let mut svgs = Vec::new();

    let ts = dir.join("esc-test-timeseries.svg");
    {
        let root = SVGBackend::new(&ts, (1100, 1100)).into_drawing_area();
        root.fill(&WHITE)?;
        let areas = root.split_evenly((4, 1));
        let q: [Quantity; 4] = [
            ("Command", "fraction of full scale", |r| r.command),
            ("Speed", "rpm", |r| r.rpm),
            ("Current", "I / A", |r| r.current),
            ("Temperature", "T / °C", |r| r.temp_c),
        ];
        for (area, (title, y, get)) in areas.iter().zip(q) {
            let traces: Vec<Series> = escs
                .iter()
                .enumerate()
                .map(|(i, e)| {
                    let pts = rows.iter().filter(|r| r.esc == *e).map(|r| (r.t, get(r))).collect();
                    series(&format!("ESC {e}"), COLORS[i % COLORS.len()], pts)
                })
                .collect();
            panel(area, title, y, &traces, &[], &[], false, false)?;
        }
        root.present()?;
    }
    svgs.push(ts);

    let per_esc = |fx: fn(&Row) -> f64, fy: fn(&Row) -> f64, sx: fn(&StepRow) -> f64, sy: fn(&StepRow) -> f64| {
        escs.iter()
            .map(|e| {
                let pts = rows.iter().filter(|r| r.esc == *e).map(|r| (fx(r), fy(r))).collect();
                let st = steps.iter().filter(|s| s.esc == *e).map(|s| (sx(s), sy(s))).collect();
                (format!("ESC {e}"), pts, st)
            })
            .collect::<Vec<_>>()
    };
    let vc = dir.join("esc-test-vs-command.svg");
    {
        let root = SVGBackend::new(&vc, (1100, 800)).into_drawing_area();
        root.fill(&WHITE)?;
        let areas = root.split_evenly((2, 1));
        scatter(
            &areas[0],
            "RPM against command",
            ("command", "rpm"),
            &per_esc(|r| r.command, |r| r.rpm, |s| s.command, |s| s.rpm),
        )?;
        scatter(
            &areas[1],
            "Current against command",
            ("command", "I / A"),
            &per_esc(|r| r.command, |r| r.current, |s| s.command, |s| s.current_a),
        )?;
        root.present()?;
    }
    svgs.push(vc);

    let tr = dir.join("esc-test-thrust-vs-rpm.svg");
    {
        let root = SVGBackend::new(&tr, (1100, 500)).into_drawing_area();
        root.fill(&WHITE)?;
        let title = if thrust_source == "load-cell" {
            "Thrust against RPM (load cell)"
        } else {
            "Thrust against RPM (derived from rpm_to_thrust)"
        };
        scatter(&root, title, ("rpm", "thrust / N"), &per_esc(|r| r.rpm, |r| r.thrust, |s| s.rpm, |s| s.thrust_n))?;
        root.present()?;
    }
    svgs.push(tr);

    let mut written = Vec::new();
    for svg in svgs {
        let png = svg_to_png(&svg)?;
        written.extend([svg, png]);
    }
    Ok(written)
}
