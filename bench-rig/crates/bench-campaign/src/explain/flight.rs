//! One case flown again in this process (`bench sim`'s path, so the same flight bit for bit),
//! kept cycle by cycle, and what it shows: d̂ against the true lumped disturbance, ρ and σ per
//! model, the allocation's saturation per rotor, yaw rate, tilt, altitude and the modes.

use hil_harness::config::scenario::FaultKind;
use hil_harness::{MAX_ROTORS, Scenario};
use monitor::Mode;
use serde::Serialize;
use sim_plant::closed_loop::ModeSwitch;
use sim_plant::{CycleRecord, Summary};

use crate::results::CaseResult;

/// One cycle of the flight.
#[derive(Debug, Clone, Copy)]
pub struct Row {
    pub t: f64,
    pub altitude: f64,
    pub tilt_deg: f64,
    pub yaw_rate_degps: f64,
    pub mode: Mode,
    pub valid: bool,
    pub on_ground: bool,
    pub d_hat: [f64; 4],
    /// d = u − M ẍ − C ẋ from the plant's true state: the observer's own model (seed eq. 3
    /// with the rotational damping), which d̂ converges to.
    pub d_true: [f64; 4],
    pub rho: [f64; 3],
    pub sigma: [f64; 3],
    pub s: [f64; 3],
    pub sink_m: [f64; 2],
    /// Each rotor's command over its K (0 or 1: the allocation clipped it).
    pub load: [f64; MAX_ROTORS],
}

/// The flight: its rows, the summary `bench sim` prints, the faults.
#[derive(Debug, Clone)]
pub struct Flight {
    pub rows: Vec<Row>,
    pub summary: Summary,
    pub n_rotors: usize,
    pub faults: Vec<(f64, String)>,
}

/// A fault in a few words.
pub fn describe(f: &FaultKind) -> String {
    match f {
        FaultKind::Rotor { rotor, efficiency } => format!("rotor {rotor} at η {efficiency}"),
        FaultKind::Payload { mass_kg, attach: true, .. } => format!("payload {mass_kg} kg"),
        FaultKind::Payload { mass_kg, .. } => format!("payload {mass_kg} kg off"),
        FaultKind::Wind { velocity_mps: v, .. } => format!("wind [{}, {}, {}] m/s", v[0], v[1], v[2]),
        other => format!("{other:?}"),
    }
}

/// Flies the scenario and keeps every cycle.
pub fn fly(s: &Scenario) -> anyhow::Result<Flight> {
    let n = s.airframe.n_rotors();
    let (dt, m) = (s.dt(), s.airframe.mass_kg);
    let (j, c) = (s.airframe.inertia_kgm2, s.plant.rotational_drag_nm_per_radps);
    let k = s.airframe.max_thrust();
    let mut rows = Vec::with_capacity(s.cycles() as usize);
    let mut last: Option<([f64; 3], f64)> = None;
    let summary = sim_plant::run_scenario(s, |r: &CycleRecord| {
        let p = &r.plant;
        let (rates, climb) = (p.rates, -p.velocity_ned[2]);
        let (rate_dot, climb_dot) = last.map_or(([0.0; 3], 0.0), |(w, v)| {
            ([(rates[0] - w[0]) / dt, (rates[1] - w[1]) / dt, (rates[2] - w[2]) / dt], (climb - v) / dt)
        });
        last = Some((rates, climb));
        let u = p.command.u_cmd;
        let mut load = [0.0; MAX_ROTORS];
        for i in 0..n {
            load[i] = if k[i] > 0.0 { p.command.f_cmd[i] / k[i] } else { 0.0 };
        }
        rows.push(Row {
            t: p.t_s,
            altitude: -p.position_ned[2],
            tilt_deg: p.tilt_deg(),
            yaw_rate_degps: rates[2].to_degrees(),
            mode: p.mode,
            valid: r.verdict.validity == monitor::Validity::Valid,
            on_ground: p.contact != sim_plant::plant::Contact::Airborne,
            d_hat: r.estimate.d_hat.into(),
            d_true: [
                u[0] - m * climb_dot,
                u[1] - c[0] * rates[0] - j[0] * rate_dot[0],
                u[2] - c[1] * rates[1] - j[1] * rate_dot[1],
                u[3] - c[2] * rates[2] - j[2] * rate_dot[2],
            ],
            rho: r.verdict.models.map(|x| x.rho),
            sigma: r.verdict.models.map(|x| x.sigma),
            s: r.verdict.models.map(|x| x.s),
            sink_m: r.verdict.sink_m,
            load,
        });
    })?;
    let faults = s.faults.iter().map(|f| (f.at_s.0, describe(&f.kind))).collect();
    Ok(Flight { rows, summary, n_rotors: n, faults })
}

/// A rotor's time at its bounds after the event.
#[derive(Debug, Clone, Serialize)]
pub struct RotorSaturation {
    pub rotor: usize,
    /// Share of the airborne cycles after the event with the command at 0, and at K, %.
    pub at_zero_pct: f64,
    pub at_max_pct: f64,
    /// First time after the event at a bound, s.
    pub first_s: Option<f64>,
}

/// Means over the assessment window.
#[derive(Debug, Clone, Default, Serialize)]
pub struct WindowMeans {
    pub from_s: f64,
    pub to_s: f64,
    pub d_hat: [f64; 4],
    pub d_true: [f64; 4],
    pub rho: [f64; 3],
    pub sigma: [f64; 3],
    pub s: [f64; 3],
    pub sink_m: [f64; 2],
}

/// What the flight shows, in numbers (explain.json; explain.md says it in words).
#[derive(Debug, Clone, Serialize)]
pub struct Analysis {
    pub scenario: String,
    /// The campaign's result for the case, when known.
    pub case: Option<CaseResult>,
    pub faults: Vec<(f64, String)>,
    pub event_s: f64,
    pub mode_switches: Vec<ModeSwitch>,
    pub ground_contact_s: Option<f64>,
    pub crashed: bool,
    pub altitude_at_event_m: Option<f64>,
    /// Lowest altitude after the event while flying M1 or M2, when, and the loss.
    pub min_altitude_m: Option<f64>,
    pub min_altitude_s: Option<f64>,
    pub altitude_loss_m: Option<f64>,
    /// The transient's bound (`[monitor] sink_bound_m`), when the loss first passed it, when the
    /// predicted sink (either holding model's, the smaller) first did, and how much earlier.
    pub bound_m: f64,
    pub beyond_bound_s: Option<f64>,
    pub sink_beyond_bound_s: Option<f64>,
    pub warning_lead_s: Option<f64>,
    pub max_sink_m: [Option<f64>; 2],
    pub max_tilt_deg: Option<f64>,
    pub max_tilt_s: Option<f64>,
    pub max_yaw_rate_degps: Option<f64>,
    pub window: WindowMeans,
    pub saturation: Vec<RotorSaturation>,
    /// The rerun's summary disagrees with the campaign's result (what differs).
    pub rerun_differs: Option<String>,
}

fn max_at(it: impl Iterator<Item = (f64, f64)>) -> Option<(f64, f64)> {
    it.filter(|(_, v)| v.is_finite()).fold(None, |m, (t, v)| match m {
        Some((_, mv)) if mv >= v => m,
        _ => Some((t, v)),
    })
}

/// The numbers of one flight; `result` is the campaign's, checked against the rerun.
pub fn analyse(s: &Scenario, f: &Flight, result: Option<&CaseResult>) -> Analysis {
    let a = f.summary.assessment.as_ref();
    let event = s.assess.map(|a| a.from_s).or_else(|| f.faults.first().map(|x| x.0)).unwrap_or(0.0);
    let after: Vec<&Row> = f.rows.iter().filter(|r| r.t >= event - 1e-9).collect();
    let contact = a.and_then(|a| a.ground_contact_s);
    let airborne: Vec<&Row> = after.iter().copied().filter(|r| contact.is_none_or(|c| r.t < c)).collect();
    let holding = |r: &&&Row| matches!(r.mode, Mode::M1 | Mode::M2);
    let h0 = a.and_then(|a| a.altitude_at_from_m);
    let bound = s.monitor.sink_bound_m;
    // As the assessment: M1 and M2 after the event, ground contact included.
    let min = max_at(after.iter().filter(holding).map(|r| (r.t, -r.altitude)));
    let beyond = h0.and_then(|h0| after.iter().filter(holding).find(|r| h0 - r.altitude > bound).map(|r| r.t));
    let predicted = airborne.iter().find(|r| r.valid && r.sink_m[0].min(r.sink_m[1]) > bound).map(|r| r.t);
    let tilt = max_at(after.iter().map(|r| (r.t, r.tilt_deg)));
    let yaw = max_at(airborne.iter().map(|r| (r.t, r.yaw_rate_degps.abs())));
    let max_sink = [0, 1].map(|i| max_at(airborne.iter().filter(|r| r.valid).map(|r| (r.t, r.sink_m[i]))).map(|x| x.1));
    Analysis {
        scenario: s.path.display().to_string(),
        case: result.cloned(),
        faults: f.faults.clone(),
        event_s: event,
        mode_switches: f.summary.mode_switches.clone(),
        ground_contact_s: contact,
        crashed: f.summary.crashed,
        altitude_at_event_m: h0,
        min_altitude_m: min.map(|m| -m.1),
        min_altitude_s: min.map(|m| m.0),
        altitude_loss_m: a.and_then(|a| Some((a.altitude_at_from_m? - a.min_altitude_m?).max(0.0))),
        bound_m: bound,
        beyond_bound_s: beyond,
        sink_beyond_bound_s: predicted,
        warning_lead_s: beyond.zip(predicted).map(|(b, p)| b - p),
        max_sink_m: max_sink,
        max_tilt_deg: tilt.map(|x| x.1),
        max_tilt_s: tilt.map(|x| x.0),
        max_yaw_rate_degps: yaw.map(|x| x.1),
        window: window(s, f, event, contact),
        saturation: saturation(f, &airborne),
        rerun_differs: result.and_then(|r| differs(r, &f.summary)),
    }
}

/// Means over [event + delay, event + delay + window] (cut at ground contact, as the word is).
fn window(s: &Scenario, f: &Flight, event: f64, contact: Option<f64>) -> WindowMeans {
    let (delay, len) = s.assess.map_or((0.5, 1.0), |a| (a.delay_s, a.window_s));
    let from = event + delay;
    let mut to = from + len;
    if let Some(c) = contact.filter(|c| *c < to) {
        to = c;
    }
    let rows: Vec<&Row> = f.rows.iter().filter(|r| r.valid && r.t >= from - 1e-9 && r.t < to - 1e-9).collect();
    let mean = |g: &dyn Fn(&Row) -> f64| {
        let v: Vec<f64> = rows.iter().map(|r| g(r)).filter(|x| x.is_finite()).collect();
        if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 }
    };
    WindowMeans {
        from_s: from,
        to_s: to,
        d_hat: [0, 1, 2, 3].map(|i| mean(&|r| r.d_hat[i])),
        d_true: [0, 1, 2, 3].map(|i| mean(&|r| r.d_true[i])),
        rho: [0, 1, 2].map(|i| mean(&|r| r.rho[i])),
        sigma: [0, 1, 2].map(|i| mean(&|r| r.sigma[i])),
        s: [0, 1, 2].map(|i| mean(&|r| r.s[i])),
        sink_m: [0, 1].map(|i| mean(&|r| r.sink_m[i])),
    }
}

fn saturation(f: &Flight, airborne: &[&Row]) -> Vec<RotorSaturation> {
    let n = airborne.len().max(1) as f64;
    (0..f.n_rotors)
        .map(|i| {
            let zero = airborne.iter().filter(|r| r.load[i] <= 1e-9).count() as f64;
            let full = airborne.iter().filter(|r| r.load[i] >= 1.0 - 1e-9).count() as f64;
            let first = airborne.iter().find(|r| r.load[i] <= 1e-9 || r.load[i] >= 1.0 - 1e-9).map(|r| r.t);
            RotorSaturation {
                rotor: i + 1,
                at_zero_pct: 100.0 * zero / n,
                at_max_pct: 100.0 * full / n,
                first_s: first,
            }
        })
        .collect()
}

/// What of the campaign's result the rerun does not reproduce (JSON keeps every f64 exactly).
fn differs(r: &CaseResult, s: &Summary) -> Option<String> {
    let a = s.assessment.as_ref()?;
    let rerun = (a.min_altitude_m, a.max_tilt_deg, a.final_mode.map(|m| m.to_string()));
    let campaign = (r.min_altitude_m, r.max_tilt_deg, r.final_mode.clone());
    (rerun != campaign && r.verdict != crate::results::Verdict::Error).then(|| {
        format!(
            "the rerun gives min altitude {:?} m, max tilt {:?}°, final mode {:?}; the campaign had {:?}, {:?}, {:?}: the scenario or the bench changed since",
            rerun.0, rerun.1, rerun.2, campaign.0, campaign.1, campaign.2
        )
    })
}
