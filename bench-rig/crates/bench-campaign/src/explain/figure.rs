//! explain.svg: one case's flight in ten panels over its mode bands, its faults marked.

use std::path::Path;

use bench_plot::{Band, COLORS, Mark, Series, panel, series};
use plotters::prelude::*;

use super::flight::{Analysis, Flight, Row};

/// Every 4th cycle: 250 points a second keep a 1-kHz flight's figure small.
const EVERY: usize = 4;
const PANEL_H: u32 = 230;
const WIDTH: u32 = 1200;

/// The mode flown, as contiguous bands.
fn bands(rows: &[&Row]) -> Vec<Band> {
    let mut out: Vec<Band> = Vec::new();
    for r in rows {
        let mode = r.mode.to_string();
        match out.last_mut() {
            Some(b) if b.mode == mode => b.t1 = r.t,
            _ => out.push(Band { t0: r.t, t1: r.t, mode }),
        }
    }
    for i in 1..out.len() {
        out[i - 1].t1 = out[i].t0;
    }
    out
}

pub fn draw(svg: &Path, f: &Flight, a: &Analysis) -> anyhow::Result<()> {
    let rows: Vec<&Row> = f.rows.iter().step_by(EVERY).collect();
    let pts = |g: &dyn Fn(&Row) -> f64| rows.iter().map(|r| (r.t, g(r))).collect::<Vec<_>>();
    let valid = |g: &dyn Fn(&Row) -> f64| pts(&|r| if r.valid { g(r) } else { f64::NAN });
    let mode_bands = bands(&rows);
    let marks: Vec<Mark> = a.faults.iter().map(|(t, l)| Mark { t: *t, label: l.clone() }).collect();
    let h0 = a.altitude_at_event_m.unwrap_or(f64::NAN);
    let after = |t: f64| t >= a.event_s - 1e-9;
    let m = |i: usize, what: &str| format!("{what}{}", i + 1);
    let axes = ["τx", "τy", "τz"];
    let panels: Vec<(&str, &str, Vec<Series>, bool)> = vec![
        (
            "thrust: d̂₁ against the true lumped d₁",
            "N",
            vec![series("d̂₁", COLORS[0], pts(&|r| r.d_hat[0])), series("d₁ true", COLORS[3], pts(&|r| r.d_true[0]))],
            false,
        ),
        (
            "torques: d̂ against the true lumped d",
            "N·m",
            (0..3)
                .map(|i| series(&format!("d̂ {}", axes[i]), COLORS[i], pts(&|r| r.d_hat[i + 1])))
                .chain((0..3).map(|i| series(&format!("d {} true", axes[i]), COLORS[i + 3], pts(&|r| r.d_true[i + 1]))))
                .collect(),
            true,
        ),
        ("ACAI ρ per model", "ρ", (0..3).map(|i| series(&m(i, "ρ"), COLORS[i], valid(&|r| r.rho[i]))).collect(), true),
        (
            "degree of controllability σ per model",
            "σ",
            (0..3).map(|i| series(&m(i, "σ"), COLORS[i], valid(&|r| r.sigma[i]))).collect(),
            false,
        ),
        (
            "safety measure s per model",
            "s",
            (0..3).map(|i| series(&m(i, "s"), COLORS[i], valid(&|r| r.s[i]))).collect(),
            true,
        ),
        (
            "allocation: each rotor's command / K (0 or 1: clipped)",
            "f/K",
            (0..f.n_rotors).map(|i| series(&format!("rotor {}", i + 1), COLORS[i % 8], pts(&|r| r.load[i]))).collect(),
            false,
        ),
        (
            "altitude, and the bound below the event's",
            "m",
            vec![
                series("altitude", COLORS[0], pts(&|r| r.altitude)),
                series("bound", COLORS[3], pts(&|r| if after(r.t) { h0 - a.bound_m } else { f64::NAN })),
            ],
            false,
        ),
        (
            "predicted sink (beyond the seed) against the altitude lost since the event",
            "m",
            vec![
                series("lost", COLORS[0], pts(&|r| if after(r.t) { h0 - r.altitude } else { f64::NAN })),
                series("predicted M1", COLORS[1], valid(&|r| r.sink_m[0])),
                series("predicted M2", COLORS[2], valid(&|r| r.sink_m[1])),
                series("bound", COLORS[3], pts(&|r| if after(r.t) { a.bound_m } else { f64::NAN })),
            ],
            true,
        ),
        ("tilt", "deg", vec![series("tilt", COLORS[0], pts(&|r| r.tilt_deg))], false),
        ("yaw rate", "deg/s", vec![series("r", COLORS[0], pts(&|r| r.yaw_rate_degps))], true),
    ];
    let root = SVGBackend::new(svg, (WIDTH, PANEL_H * panels.len() as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    for (i, (area, (title, y, traces, zero))) in root.split_evenly((panels.len(), 1)).iter().zip(&panels).enumerate() {
        panel(area, title, y, traces, &mode_bands, &marks, i == 0, *zero)?;
    }
    root.present()?;
    Ok(())
}
