//! Why a case went as it did.
//! - [`miss_cause`]: the written cause of a missed alarm (said safe, lost control), which
//!   class of miss it is, read from the case's numbers, so that every miss in the outputs
//!   says why;
//! - [`write`]: one case flown again and analysed (`bench explain`, and `bench campaign`
//!   for each missed alarm): explain.md, explain.json and the figure.

mod figure;
pub mod flight;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use hil_harness::Scenario;

pub use flight::{Analysis, Flight, analyse, fly};

use crate::results::CaseResult;
use crate::spec::GroundTruth;

/// A missed alarm in one sentence: what the word rested on, what was lost, and the class.
pub fn miss_cause(r: &CaseResult, g: &GroundTruth) -> String {
    let why = r.lost_because.as_deref().unwrap_or("?");
    let flown = model_of(r.final_mode.as_deref());
    let s = |i: usize| r.mean_s[i].map_or("-".to_string(), |v| format!("{v:+.3}"));
    let word = match r.fly.as_str() {
        "monitor" => format!("mean s {}/{}/{}", s(0), s(1), s(2)),
        f => format!("forced {f}, mean s {}", model_of(Some(f)).map_or("-".into(), s)),
    };
    let class = if r.sigma_th.iter().all(|t| *t <= 0.0) {
        "σ_th 0: s = σ ≥ 0 says safe whatever the authority left (the threshold, not the measure)".to_string()
    } else if let Some(i) = flown.filter(|i| r.mean_s[*i].is_some_and(|v| v >= 0.0)) {
        let margin = r.mean_s[i].unwrap_or(0.0);
        if margin < 0.2 {
            format!(
                "the flown M{}'s s {margin:+.3} is just above 0: its σ_th {} is too low for this controller (raise it)",
                i + 1,
                r.sigma_th[i]
            )
        } else {
            format!(
                "the flown M{} had authority by the measure (s {margin:+.3}) and still lost control: a limit of the measure for this transient, or of the controller",
                i + 1
            )
        }
    } else {
        "the word rested on a model the monitor did not fly (some s ≥ 0, not the flown mode's)".to_string()
    };
    format!("said safe ({word}), lost control ({why}, tilt bound {}°): {class}", g.max_tilt_deg)
}

/// The model index of a mode name (M1..M3), `None` for LAND or none.
fn model_of(mode: Option<&str>) -> Option<usize> {
    match mode? {
        "M1" | "m1" => Some(0),
        "M2" | "m2" => Some(1),
        "M3" | "m3" => Some(2),
        _ => None,
    }
}

/// Flies the case again and writes `explain.md`, `explain.json`, `explain.svg` and
/// `explain.png` into `out`. `result`: the campaign's, for the verdict and the written cause.
pub fn write(s: &Scenario, result: Option<&CaseResult>, out: &Path) -> anyhow::Result<(Analysis, Vec<PathBuf>)> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let f = fly(s).with_context(|| format!("flying {}", s.path.display()))?;
    let a = analyse(s, &f, result);
    let md = out.join("explain.md");
    std::fs::write(&md, markdown(&a)).with_context(|| format!("cannot write {}", md.display()))?;
    let json = out.join("explain.json");
    let mut text = serde_json::to_string_pretty(&a).context("explain.json")?;
    text.push('\n');
    std::fs::write(&json, text).with_context(|| format!("cannot write {}", json.display()))?;
    let svg = out.join("explain.svg");
    figure::draw(&svg, &f, &a)?;
    let png = bench_plot::svg_to_png(&svg)?;
    Ok((a, vec![md, json, svg, png]))
}

fn num(v: Option<f64>, digits: usize) -> String {
    v.filter(|x| x.is_finite()).map_or("–".into(), |x| format!("{x:.digits$}"))
}

/// explain.md: the case, its timeline, the monitor's word, d̂ against d, the flight, the
/// allocation, the figure.
pub fn markdown(a: &Analysis) -> String {
    let mut o = String::new();
    let w = &a.window;
    match &a.case {
        Some(r) => {
            let _ = writeln!(o, "# Case {}: {}\n", r.index, r.key);
            let why = r.lost_because.as_deref().map_or(String::new(), |b| format!(" ({b})"));
            let said = if r.said_safe { "said safe" } else { "said unsafe" };
            let _ = writeln!(o, "Verdict **{}**: {}{why}; {said}.", r.verdict.name(), r.outcome);
            if let Some(c) = &r.miss_cause {
                let _ = writeln!(o, "\nMiss cause: {c}");
            }
        }
        None => {
            let _ = writeln!(o, "# {}\n", a.scenario);
        }
    }
    if let Some(d) = &a.rerun_differs {
        let _ = writeln!(o, "\n**Warning:** {d}.");
    }
    let _ = writeln!(o, "\nScenario: `{}` (flown again with `bench sim`'s path).\n\n## Timeline\n", a.scenario);
    let mut events: Vec<(f64, String)> = a.faults.clone();
    events.extend(a.mode_switches.iter().map(|m| (m.t_s, format!("{} → {}", m.from, m.to))));
    if let Some(t) = a.ground_contact_s {
        events.push((t, format!("ground contact{}", if a.crashed { " (crash)" } else { "" })));
    }
    events.sort_by(|x, y| x.0.total_cmp(&y.0));
    for (t, what) in &events {
        let _ = writeln!(o, "- {t:.3} s: {what}");
    }
    let cut = if a.ground_contact_s.is_some_and(|c| c <= w.to_s + 1e-9) { ", cut at ground contact" } else { "" };
    let _ = writeln!(o, "\n## The monitor's word: means over {:.3}–{:.3} s{cut}\n", w.from_s, w.to_s);
    let _ = writeln!(o, "| model | ρ | σ | s | predicted sink, m |\n|---|---|---|---|---|");
    for i in 0..3 {
        let sink = if i < 2 { num(Some(w.sink_m[i]), 3) } else { "– (descends)".into() };
        let (rho, sigma, s) = (num(Some(w.rho[i]), 4), num(Some(w.sigma[i]), 4), num(Some(w.s[i]), 4));
        let _ = writeln!(o, "| M{} | {rho} | {sigma} | {s} | {sink} |", i + 1);
    }
    let _ = writeln!(o, "\n## Lumped disturbance: d̂ against the true d (window means)\n");
    let _ = writeln!(o, "| axis | d̂ | d | d̂ − d |\n|---|---|---|---|");
    for (i, axis) in ["thrust, N", "τx, N·m", "τy, N·m", "τz, N·m"].iter().enumerate() {
        let (e, t) = (w.d_hat[i], w.d_true[i]);
        let _ = writeln!(o, "| {axis} | {} | {} | {} |", num(Some(e), 4), num(Some(t), 4), num(Some(e - t), 4));
    }
    flight_part(&mut o, a);
    o
}

/// The flight's extremes, the predicted sink against the bound, the allocation, the figure.
fn flight_part(o: &mut String, a: &Analysis) {
    let _ = writeln!(o, "\n## Flight after the event at {:.3} s\n", a.event_s);
    let _ = writeln!(
        o,
        "- Altitude: {} m at the event, lowest {} m at {} s while holding altitude (M1/M2): a loss of {} m against the {} m bound{}.",
        num(a.altitude_at_event_m, 3),
        num(a.min_altitude_m, 3),
        num(a.min_altitude_s, 3),
        num(a.altitude_loss_m, 3),
        a.bound_m,
        a.beyond_bound_s.map_or(String::new(), |t| format!(", passed at {t:.3} s"))
    );
    let lead = match (a.sink_beyond_bound_s, a.warning_lead_s) {
        (Some(t), Some(l)) => format!("; it passed the bound at {t:.3} s, {l:.3} s before the flight did"),
        (Some(t), None) => format!("; it passed the bound at {t:.3} s (the flight did not)"),
        (None, _) => "; it stayed within the bound".into(),
    };
    let _ = writeln!(
        o,
        "- Predicted sink (beyond the seed): up to {} m (M1), {} m (M2){lead}.",
        num(a.max_sink_m[0], 3),
        num(a.max_sink_m[1], 3)
    );
    let _ = writeln!(
        o,
        "- Tilt up to {}° at {} s; yaw rate up to {} °/s.",
        num(a.max_tilt_deg, 1),
        num(a.max_tilt_s, 3),
        num(a.max_yaw_rate_degps, 0)
    );
    let _ = writeln!(o, "\n## Allocation: share of the airborne cycles after the event at a bound\n");
    let _ = writeln!(o, "| rotor | command 0 | command K | first at a bound |\n|---|---|---|---|");
    for r in &a.saturation {
        let first = r.first_s.map_or("never".into(), |t| format!("{t:.3} s"));
        let _ = writeln!(o, "| {} | {:.1} % | {:.1} % | {first} |", r.rotor, r.at_zero_pct, r.at_max_pct);
    }
    let _ = writeln!(o, "\n![The case's flight](explain.png)");
}
