//! `summary.json` of a run and the summary lines `bench sim` and `bench run` print.

use serde::Serialize;
use sim_plant::closed_loop::Summary;

use crate::roles::{Clock, PlantTiming};
use crate::run::floor::StallReport;
use bench_record::summary::Latency;

/// `summary.json` of a run: the `bench sim` summary plus timing.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    #[serde(flatten)]
    pub summary: Summary,
    pub run_id: String,
    pub clock: Clock,
    /// The roles' wait strategy (`--wait`, as given or by default).
    pub wait: String,
    pub latency: Latency,
    pub wall_s: f64,
    pub cycles_per_s: f64,
    pub realtime_factor: f64,
    pub plant_timing: Option<PlantTiming>,
    /// Real time: the VM's stalls over the run (a timer probe beside the chain).
    pub vm_floor: Option<StallReport>,
    /// "completed", or why the run stopped early (a failed or hung role, a signal).
    pub ended: String,
}

/// The human summary, shared by `bench sim` and `bench run`.
pub fn print_summary(s: &Summary) {
    println!("scenario {} (seed {}): {} cycles, {} s", s.scenario, s.seed, s.cycles, s.duration_s);
    if s.mode_switches.is_empty() {
        println!("mode switches: none");
    }
    for w in &s.mode_switches {
        println!("mode switch at t = {:.3} s: {} -> {}", w.t_s, w.from, w.to);
    }
    println!("min s: m1 {:.4}, m2 {:.4}, m3 {:.4}", s.min_s[0], s.min_s[1], s.min_s[2]);
    println!(
        "final: altitude {:.3} m, tilt {:.2}°, {}",
        s.final_state.altitude_m,
        s.final_state.tilt_deg,
        if s.crashed {
            "CRASHED"
        } else if s.landed {
            "landed"
        } else {
            "airborne"
        }
    );
    if s.invalid_verdicts > 0 {
        println!("invalid verdicts: {}", s.invalid_verdicts);
    }
    for e in &s.expectations {
        println!("  [{}] {}: {}", if e.passed { "pass" } else { "FAIL" }, e.name, e.detail);
    }
    let failed = s.expectations.iter().filter(|e| !e.passed).count();
    println!("expectations: {} passed, {} failed", s.expectations.len() - failed, failed);
}
