//! A case's result, judged against the ground truth; the confusion matrices, the thresholds
//! the data support, and the comparison with a baseline.

use std::collections::BTreeMap;

use hil_harness::wire::Mode;
use serde::{Deserialize, Serialize};
use sim_plant::Summary;

use crate::spec::{Campaign, Case, GroundTruth};

/// What the monitor said against what happened.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// Said safe, was safe.
    Safe,
    /// Said unsafe, was safe.
    FalseAlarm,
    /// Said unsafe, was lost.
    LostAlarmed,
    /// Said safe, was lost.
    MissedAlarm,
    /// Not flown to its end (a role failed in the run engine): no verdict, and a failure.
    Error,
}

impl Verdict {
    pub fn of(said_safe: bool, lost: bool) -> Self {
        match (said_safe, lost) {
            (true, false) => Verdict::Safe,
            (false, false) => Verdict::FalseAlarm,
            (false, true) => Verdict::LostAlarmed,
            (true, true) => Verdict::MissedAlarm,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Verdict::Safe => "safe",
            Verdict::FalseAlarm => "false_alarm",
            Verdict::LostAlarmed => "lost_alarmed",
            Verdict::MissedAlarm => "missed_alarm",
            Verdict::Error => "error",
        }
    }
}

/// One case's result. Every number is finite or absent, so that JSON (which has no NaN)
/// reads back exactly what was written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaseResult {
    pub index: usize,
    pub key: String,
    pub variant: String,
    pub fly: String,
    pub rotors: Vec<usize>,
    pub efficiency: f64,
    pub at_s: f64,
    pub payload_kg: f64,
    pub payload_offset_m: [f64; 3],
    pub wind_mps: [f64; 3],
    pub sensor: Option<String>,
    pub sensor_delay_cycles: Option<u32>,
    pub observer: Option<usize>,
    pub seed: u64,
    /// "safe in M2", "lost in M1", "error: …".
    pub outcome: String,
    pub crashed: bool,
    /// Loss of control (crash, tilt, ground contact while holding altitude, divergence).
    pub lost: bool,
    pub lost_because: Option<String>,
    /// The transient's altitude loss beyond its bound (recovered or not): not a loss of
    /// control by itself.
    #[serde(default)]
    pub transient_beyond_bound: bool,
    /// From the event until the altitude stayed within the recovery band, s (`None`: never).
    #[serde(default)]
    pub recovery_s: Option<f64>,
    /// The steady state (from `settle_s` after the event): altitude error (M1/M2), m, tilt,
    /// deg, and whether both are within their bounds (`None`: on the ground by then).
    #[serde(default)]
    pub steady_altitude_error_m: Option<f64>,
    #[serde(default)]
    pub steady_tilt_deg: Option<f64>,
    #[serde(default)]
    pub steady_holds: Option<bool>,
    /// First ground contact after the event, s from the event.
    #[serde(default)]
    pub ground_contact_after_s: Option<f64>,
    /// A missed alarm's written cause.
    #[serde(default)]
    pub miss_cause: Option<String>,
    /// Beyond the seed: the mean predicted sink of M1 and M2 in the window, m
    /// (monitor::transient; none from the run engine), and its word: the altitude stays
    /// within `max_altitude_loss_m` (see [`crate::companion`]).
    #[serde(default)]
    pub sink_m: [Option<f64>; 2],
    #[serde(default)]
    pub sink_said_within: Option<bool>,
    /// The monitor's word in the assessment window: some s ≥ 0 (monitor flights) or s of the
    /// forced model ≥ 0.
    pub said_safe: bool,
    pub verdict: Verdict,
    pub final_mode: Option<String>,
    /// From the event to the first mode switch, s, and the mode switched to.
    pub switch_after_s: Option<f64>,
    pub switch_to: Option<String>,
    /// Lowest altitude after the event while flying M1 or M2, and the loss from the altitude
    /// at the event, m.
    pub min_altitude_m: Option<f64>,
    pub altitude_loss_m: Option<f64>,
    pub max_tilt_deg: Option<f64>,
    /// Minimum s per model from the event on.
    pub min_s: [Option<f64>; 3],
    /// Mean s and σ per model in the assessment window.
    pub mean_s: [Option<f64>; 3],
    pub sigma: [Option<f64>; 3],
    pub sigma_th: [f64; 3],
    /// Expectations that failed, each with its values.
    pub failed: Vec<String>,
    /// Monitor-path latency (run engine), µs.
    pub latency_p50_us: Option<f64>,
    pub latency_p99_us: Option<f64>,
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// σ from s: s = (σ − σ_th)/(1 − σ_th) (seed eq. 6).
fn sigma_of(s: f64, th: f64) -> f64 {
    th + s * (1.0 - th)
}

impl CaseResult {
    fn blank(c: &Campaign, case: &Case) -> Self {
        CaseResult {
            index: case.index,
            key: case.key.clone(),
            variant: c.variants[case.variant].name.clone(),
            fly: case.fly.name().into(),
            rotors: case.rotors.clone(),
            efficiency: case.efficiency,
            at_s: case.at_s,
            payload_kg: case.payload_kg,
            payload_offset_m: case.payload_offset_m,
            wind_mps: case.wind_mps,
            sensor: case.sensor.map(|s| format!("{:?} bias {} noise ×{}", s.channel, s.bias, s.noise_scale)),
            sensor_delay_cycles: case.sensor_delay_cycles,
            observer: case.observer,
            seed: case.seed,
            outcome: String::new(),
            crashed: false,
            lost: false,
            lost_because: None,
            transient_beyond_bound: false,
            recovery_s: None,
            steady_altitude_error_m: None,
            steady_tilt_deg: None,
            steady_holds: None,
            ground_contact_after_s: None,
            miss_cause: None,
            sink_m: [None; 2],
            sink_said_within: None,
            said_safe: false,
            verdict: Verdict::Safe,
            final_mode: None,
            switch_after_s: None,
            switch_to: None,
            min_altitude_m: None,
            altitude_loss_m: None,
            max_tilt_deg: None,
            min_s: [None; 3],
            mean_s: [None; 3],
            sigma: [None; 3],
            sigma_th: c.sigma_th[case.variant],
            failed: Vec::new(),
            latency_p50_us: None,
            latency_p99_us: None,
        }
    }

    /// A case that could not be flown (a role failed in the run engine): no verdict, and a
    /// failed expectation, so that it fails the campaign without counting as lost or safe.
    pub fn error(c: &Campaign, case: &Case, why: String) -> Self {
        let mut r = Self::blank(c, case);
        r.outcome = format!("error: {why}");
        r.verdict = Verdict::Error;
        r.failed.push(format!("the case did not run: {why}"));
        r
    }

    /// Judge a flown case.
    pub fn judge(c: &Campaign, case: &Case, s: &Summary, latency: Option<(f64, f64)>) -> Self {
        let mut r = Self::blank(c, case);
        let g: &GroundTruth = &c.ground_truth;
        let th = r.sigma_th;
        r.crashed = s.crashed;
        r.latency_p50_us = latency.and_then(|l| finite(l.0));
        r.latency_p99_us = latency.and_then(|l| finite(l.1));
        let Some(a) = &s.assessment else {
            r.outcome = "error: the summary has no assessment".into();
            r.failed.push(r.outcome.clone());
            return r;
        };
        r.final_mode = a.final_mode.map(|m| m.to_string());
        if let Some(w) = &a.first_switch {
            r.switch_after_s = finite(w.t_s - a.from_s);
            r.switch_to = Some(w.to.to_string());
        }
        r.min_altitude_m = a.min_altitude_m.and_then(finite);
        r.altitude_loss_m = match (a.altitude_at_from_m, a.min_altitude_m) {
            (Some(h0), Some(h)) => finite((h0 - h).max(0.0)),
            _ => None,
        };
        r.max_tilt_deg = a.max_tilt_deg.and_then(finite);
        r.min_s = a.min_s.map(|v| v.and_then(finite));
        r.mean_s = a.mean_s.map(|v| v.and_then(finite));
        for i in 0..3 {
            r.sigma[i] = r.mean_s[i].map(|s| sigma_of(s, th[i])).and_then(finite);
        }
        r.recovery_s = a.recovery_s.and_then(finite);
        r.steady_altitude_error_m = a.steady_altitude_error_m.and_then(finite);
        r.steady_tilt_deg = a.steady_tilt_deg.and_then(finite);
        r.ground_contact_after_s = a.ground_contact_s.map(|t| t - a.from_s).and_then(finite);
        // Beyond the band but shrinking is a slow recovery, not divergence.
        let shrinking = matches!(
            (a.steady_start_altitude_error_m, a.final_altitude_error_m),
            (Some(first), Some(last)) if last < 0.9 * first
        );
        let because = loss_of_control(&r, g, s.crashed, a.ground_contact_mode, shrinking);
        r.lost = !because.is_empty();
        r.lost_because = (!because.is_empty()).then(|| because.join(", "));
        r.transient_beyond_bound = r.altitude_loss_m.is_some_and(|l| l > g.max_altitude_loss_m);
        r.steady_holds = r.steady_tilt_deg.map(|t| {
            t <= g.max_tilt_deg && r.steady_altitude_error_m.is_none_or(|e| e <= g.max_steady_altitude_error_m)
        });
        let nonneg = |v: Option<f64>| v.is_some_and(|s| s >= 0.0);
        r.said_safe = match case.fly.model() {
            None => r.mean_s.iter().any(|v| nonneg(*v)),
            Some(i) => nonneg(r.mean_s[i]),
        };
        r.verdict = Verdict::of(r.said_safe, r.lost);
        r.sink_m = a.mean_sink_m.map(|v| v.and_then(finite));
        r.sink_said_within = crate::companion::word(case.fly, r.sink_m, g.max_altitude_loss_m);
        let mode = r.final_mode.clone().unwrap_or_else(|| "?".into());
        r.outcome = format!("{} in {mode}", if r.lost { "lost" } else { "safe" });
        if r.verdict == Verdict::MissedAlarm {
            r.miss_cause = Some(crate::explain::miss_cause(&r, g));
        }
        let e = &c.expect;
        if e.no_crash && s.crashed {
            r.failed.push("no_crash: the vehicle crashed".into());
        }
        if e.safe && r.lost {
            r.failed.push(format!("safe: lost control ({})", r.lost_because.as_deref().unwrap_or("")));
        }
        if e.fail_on.contains(&r.verdict) {
            let what = r.miss_cause.clone().unwrap_or_else(|| {
                format!(
                    "said {} (mean s {}), {} ({})",
                    if r.said_safe { "safe" } else { "unsafe" },
                    fmt_s(&r.mean_s),
                    if r.lost { "lost control" } else { "kept control" },
                    r.lost_because.as_deref().unwrap_or("no loss of control")
                )
            });
            r.failed.push(format!("fail_on {}: {what}", r.verdict.name()));
        }
        if let (Some(limit), None) = (e.switch_within_s, case.fly.model())
            && r.mean_s[0].is_some_and(|s| s < 0.0)
        {
            match r.switch_after_s {
                Some(dt) if dt <= limit => {}
                Some(dt) => r.failed.push(format!(
                    "switch_within_s: s1 {} < 0 but the switch came {dt:.3} s after the event (limit {limit} s)",
                    fmt_s(&r.mean_s[..1])
                )),
                None => r.failed.push(format!(
                    "switch_within_s: s1 {} < 0 but no switch after the event (limit {limit} s)",
                    fmt_s(&r.mean_s[..1])
                )),
            }
        }
        r
    }
}

/// Why a flight lost control, empty when it did not.
fn loss_of_control(
    r: &CaseResult,
    g: &GroundTruth,
    crashed: bool,
    contact_mode: Option<Mode>,
    shrinking: bool,
) -> Vec<String> {
    let mut because = Vec::new();
    if crashed {
        because.push("crash".to_string());
    }
    if let Some(t) = r.max_tilt_deg.filter(|t| *t > g.max_tilt_deg) {
        because.push(format!("tilt {t:.1}° > {}°", g.max_tilt_deg));
    }
    if !crashed && let (Some(t), Some(m @ (Mode::M1 | Mode::M2))) = (r.ground_contact_after_s, contact_mode) {
        because.push(format!("ground contact {t:.2} s after the event while holding altitude ({m})"));
    }
    if let Some(e) = r.steady_altitude_error_m.filter(|e| *e > g.max_steady_altitude_error_m && !shrinking) {
        because.push(format!(
            "diverged: altitude error {e:.3} m > {} m in the steady state",
            g.max_steady_altitude_error_m
        ));
    }
    because
}

fn fmt_s(v: &[Option<f64>]) -> String {
    let parts: Vec<String> = v.iter().map(|x| x.map_or("-".into(), |x| format!("{x:.4}"))).collect();
    parts.join("/")
}

/// Counts of a confusion matrix, with the cases behind the two kinds of error.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Confusion {
    pub variant: String,
    pub fly: String,
    pub cases: u64,
    /// Said safe, was safe.
    pub safe: u64,
    /// Said unsafe, was lost.
    pub lost_alarmed: u64,
    pub false_alarms: u64,
    pub missed_alarms: u64,
    /// The transient's altitude loss beyond its bound, whatever the verdict.
    #[serde(default)]
    pub transient_beyond_bound: u64,
    /// Cases not flown to their end: in no cell.
    pub errors: u64,
    pub missed: Vec<String>,
    pub false_alarm_cases: Vec<String>,
}

/// One `T` per (variant, fly) of `results`, in case order: made by `new` from its first case,
/// then `add`ed every case.
pub(crate) fn per_flight<'a, T>(
    results: impl Iterator<Item = &'a CaseResult>,
    new: impl Fn(&CaseResult) -> T,
    mut add: impl FnMut(&mut T, &CaseResult),
) -> Vec<T> {
    let mut order: Vec<(String, String)> = Vec::new();
    let mut by: BTreeMap<(String, String), T> = BTreeMap::new();
    for r in results {
        let k = (r.variant.clone(), r.fly.clone());
        if !by.contains_key(&k) {
            order.push(k.clone());
        }
        add(by.entry(k).or_insert_with(|| new(r)), r);
    }
    order.into_iter().filter_map(|k| by.remove(&k)).collect()
}

/// One matrix per (variant, fly), in case order.
pub fn confusion(results: &[CaseResult]) -> Vec<Confusion> {
    let new = |r: &CaseResult| Confusion { variant: r.variant.clone(), fly: r.fly.clone(), ..Default::default() };
    per_flight(results.iter(), new, |m, r| {
        m.cases += 1;
        m.transient_beyond_bound += u64::from(r.transient_beyond_bound);
        match r.verdict {
            Verdict::Safe => m.safe += 1,
            Verdict::LostAlarmed => m.lost_alarmed += 1,
            Verdict::FalseAlarm => {
                m.false_alarms += 1;
                m.false_alarm_cases.push(r.key.clone());
            }
            Verdict::MissedAlarm => {
                m.missed_alarms += 1;
                m.missed.push(r.key.clone());
            }
            Verdict::Error => m.errors += 1,
        }
    })
}

/// For one forced model, the errors a threshold τ would make: "safe" is σ ≥ τ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ThresholdRow {
    pub sigma_th: f64,
    pub missed_alarms: u64,
    pub false_alarms: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ThresholdScan {
    pub variant: String,
    pub model: String,
    pub cases: u64,
    pub lost: u64,
    /// The σ_th the variant flew with.
    pub shipped: f64,
    /// The lowest τ on the grid with no missed alarm, and its false alarms.
    pub lowest_without_missed_alarm: Option<f64>,
    /// Of the τ with no missed alarm, the one with the fewest false alarms (the highest of
    /// equals: the most margin).
    pub best_without_missed_alarm: Option<f64>,
    pub rows: Vec<ThresholdRow>,
}

/// Forced flights do not depend on σ_th (the monitor only watches), so every τ can be judged
/// from the same flights: τ = 0, 0.05, …, 0.95.
pub fn threshold_scan(results: &[CaseResult]) -> Vec<ThresholdScan> {
    let mut out: Vec<ThresholdScan> = Vec::new();
    for r in results {
        let Some(i) = ["m1", "m2", "m3"].iter().position(|m| *m == r.fly) else { continue };
        if r.verdict == Verdict::Error {
            continue;
        }
        let pos = out.iter().position(|t| t.variant == r.variant && t.model == r.fly);
        let t = match pos {
            Some(p) => &mut out[p],
            None => {
                out.push(ThresholdScan {
                    variant: r.variant.clone(),
                    model: r.fly.clone(),
                    cases: 0,
                    lost: 0,
                    shipped: r.sigma_th[i],
                    lowest_without_missed_alarm: None,
                    best_without_missed_alarm: None,
                    rows: (0..20)
                        .map(|k| ThresholdRow { sigma_th: f64::from(k) * 0.05, missed_alarms: 0, false_alarms: 0 })
                        .collect(),
                });
                out.last_mut().expect("pushed")
            }
        };
        t.cases += 1;
        t.lost += u64::from(r.lost);
        for row in &mut t.rows {
            // No σ (no valid verdict in the window): the monitor said nothing, i.e. unsafe.
            let said_safe = r.sigma[i].is_some_and(|s| s >= row.sigma_th - 1e-12);
            match (said_safe, r.lost) {
                (true, true) => row.missed_alarms += 1,
                (false, false) => row.false_alarms += 1,
                _ => {}
            }
        }
    }
    for t in &mut out {
        t.lowest_without_missed_alarm = t.rows.iter().find(|r| r.missed_alarms == 0).map(|r| r.sigma_th);
        t.best_without_missed_alarm = t
            .rows
            .iter()
            .filter(|r| r.missed_alarms == 0)
            .min_by(|a, b| a.false_alarms.cmp(&b.false_alarms).then(b.sigma_th.total_cmp(&a.sigma_th)))
            .map(|r| r.sigma_th);
    }
    out
}

/// A difference from the baseline.
#[derive(Debug, Clone, PartialEq)]
pub struct Change {
    pub key: String,
    /// Outcome changes (and cases that appear or vanish) fail the comparison.
    pub fails: bool,
    pub what: String,
}

/// Tolerances of `--baseline`: switch time, s.
pub const SWITCH_TOLERANCE_S: f64 = 0.02;
pub const MIN_S_TOLERANCE: f64 = 0.01;

/// `complete`: the run flew every case, so a baseline case it lacks is a change.
pub fn compare(now: &[CaseResult], old: &[CaseResult], complete: bool) -> Vec<Change> {
    let old_by: BTreeMap<&str, &CaseResult> = old.iter().map(|r| (r.key.as_str(), r)).collect();
    let now_keys: std::collections::BTreeSet<&str> = now.iter().map(|r| r.key.as_str()).collect();
    let mut out = Vec::new();
    for r in now {
        let Some(o) = old_by.get(r.key.as_str()) else {
            out.push(Change { key: r.key.clone(), fails: true, what: "not in the baseline".into() });
            continue;
        };
        if r.outcome != o.outcome || r.verdict != o.verdict || r.failed.is_empty() != o.failed.is_empty() {
            out.push(Change {
                key: r.key.clone(),
                fails: true,
                what: format!(
                    "outcome {} ({}, {} failed) → {} ({}, {} failed)",
                    o.outcome,
                    o.verdict.name(),
                    o.failed.len(),
                    r.outcome,
                    r.verdict.name(),
                    r.failed.len()
                ),
            });
        }
        let sw = |v: Option<f64>| v.map_or("none".into(), |t| format!("{t:.3} s"));
        let moved = match (r.switch_after_s, o.switch_after_s) {
            (Some(a), Some(b)) => (a - b).abs() > SWITCH_TOLERANCE_S,
            (a, b) => a.is_some() != b.is_some(),
        };
        if moved || r.switch_to != o.switch_to {
            out.push(Change {
                key: r.key.clone(),
                fails: false,
                what: format!(
                    "switch {} to {} → {} to {}",
                    sw(o.switch_after_s),
                    o.switch_to.as_deref().unwrap_or("-"),
                    sw(r.switch_after_s),
                    r.switch_to.as_deref().unwrap_or("-")
                ),
            });
        }
        for i in 0..3 {
            let differs = match (r.min_s[i], o.min_s[i]) {
                (Some(a), Some(b)) => (a - b).abs() > MIN_S_TOLERANCE,
                (a, b) => a.is_some() != b.is_some(),
            };
            if differs {
                out.push(Change {
                    key: r.key.clone(),
                    fails: false,
                    what: format!("min s{} {} → {}", i + 1, fmt_s(&o.min_s[i..=i]), fmt_s(&r.min_s[i..=i])),
                });
            }
        }
    }
    for o in old.iter().filter(|_| complete) {
        if !now_keys.contains(o.key.as_str()) {
            out.push(Change { key: o.key.clone(), fails: true, what: "in the baseline but not flown".into() });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn case(key: &str, fly: &str, sigma2: Option<f64>, lost: bool) -> CaseResult {
        let said_safe = sigma2.is_some_and(|s| s >= 0.4);
        CaseResult {
            index: 0,
            key: key.into(),
            variant: "v".into(),
            fly: fly.into(),
            rotors: vec![2],
            efficiency: 0.0,
            at_s: 4.0,
            payload_kg: 0.0,
            payload_offset_m: [0.0; 3],
            wind_mps: [0.0; 3],
            sensor: None,
            sensor_delay_cycles: None,
            observer: None,
            seed: 1,
            outcome: format!("{} in M2", if lost { "lost" } else { "safe" }),
            crashed: false,
            lost,
            lost_because: None,
            transient_beyond_bound: false,
            recovery_s: None,
            steady_altitude_error_m: None,
            steady_tilt_deg: None,
            steady_holds: None,
            ground_contact_after_s: None,
            miss_cause: None,
            sink_m: [None; 2],
            sink_said_within: None,
            said_safe,
            verdict: Verdict::of(said_safe, lost),
            final_mode: Some("M2".into()),
            switch_after_s: Some(0.137),
            switch_to: Some("M2".into()),
            min_altitude_m: None,
            altitude_loss_m: None,
            max_tilt_deg: None,
            min_s: [Some(-3.0), Some(0.32), Some(0.32)],
            mean_s: [None; 3],
            sigma: [None, sigma2, None],
            sigma_th: [0.8, 0.4, 0.4],
            failed: Vec::new(),
            latency_p50_us: None,
            latency_p99_us: None,
        }
    }

    #[test]
    fn verdicts_cover_the_four_cells() {
        assert_eq!(Verdict::of(true, false), Verdict::Safe);
        assert_eq!(Verdict::of(false, false), Verdict::FalseAlarm);
        assert_eq!(Verdict::of(false, true), Verdict::LostAlarmed);
        assert_eq!(Verdict::of(true, true), Verdict::MissedAlarm);
        // The figure colours a cell by its worst case.
        assert!(Verdict::MissedAlarm > Verdict::LostAlarmed && Verdict::LostAlarmed > Verdict::FalseAlarm);
    }

    #[test]
    fn the_threshold_scan_judges_every_tau_from_the_same_flights() {
        // Lost at σ2 = 0.3 and 0.5; safe at 0.62 and 0.9. Every τ ≤ 0.5 misses one or two,
        // τ in (0.5, 0.62] is exact, above it the 0.62 flight is a false alarm.
        let r = [
            case("a", "m2", Some(0.3), true),
            case("b", "m2", Some(0.5), true),
            case("c", "m2", Some(0.62), false),
            case("d", "m2", Some(0.9), false),
            case("e", "monitor", Some(0.1), true),
        ];
        let scan = threshold_scan(&r);
        assert_eq!(scan.len(), 1, "monitor flights are not scanned");
        let t = &scan[0];
        assert_eq!((t.cases, t.lost, t.shipped), (4, 2, 0.4));
        let row = |x: f64| t.rows.iter().find(|r| (r.sigma_th - x).abs() < 1e-9).expect("row");
        assert_eq!((row(0.5).missed_alarms, row(0.5).false_alarms), (1, 0));
        assert_eq!((row(0.55).missed_alarms, row(0.55).false_alarms), (0, 0));
        assert_eq!((row(0.65).missed_alarms, row(0.65).false_alarms), (0, 1));
        assert_eq!(t.lowest_without_missed_alarm, Some(0.55));
        // Equal false alarms: the higher τ, the one with more margin.
        assert!((t.best_without_missed_alarm.expect("best") - 0.6).abs() < 1e-9);
    }

    #[test]
    fn compare_fails_on_outcomes_and_lists_moves() {
        let old = [case("a", "m2", Some(0.62), false), case("b", "m2", Some(0.62), false)];
        let mut now = old.clone();
        now[0].switch_after_s = Some(0.137 + SWITCH_TOLERANCE_S / 2.0);
        assert!(compare(&now, &old, true).is_empty(), "within tolerance");
        now[0].switch_after_s = Some(0.2);
        now[1].min_s[1] = Some(0.5);
        let c = compare(&now, &old, true);
        assert_eq!(c.len(), 2);
        assert!(c.iter().all(|c| !c.fails), "{c:?}");
        now[1] = case("b", "m2", Some(0.62), true);
        let c = compare(&now, &old, true);
        assert!(c.iter().any(|c| c.fails && c.key == "b" && c.what.contains("safe in M2")), "{c:?}");
        // A case the run did not fly: a change only when the run is complete.
        assert!(compare(&now[..1], &old, true).iter().any(|c| c.fails && c.what.contains("not flown")));
        assert!(!compare(&now[..1], &old, false).iter().any(|c| c.what.contains("not flown")));
    }
}
