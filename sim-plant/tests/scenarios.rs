//! Every shipped scenario runs in the closed loop and meets its own expectations.

use std::path::{Path, PathBuf};

use hil_harness::Scenario;
use monitor::Mode;
use sim_plant::run_scenario;

fn scenario_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).expect("scenarios dir") {
        let p = e.expect("entry").path();
        if p.is_dir() {
            scenario_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "toml") {
            out.push(p);
        }
    }
}

#[test]
fn every_shipped_scenario_meets_its_expectations() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios");
    let mut files = Vec::new();
    scenario_files(&dir, &mut files);
    files.sort();
    assert!(files.len() >= 14, "{files:?}");
    let mut failures = Vec::new();
    for f in &files {
        let s = Scenario::load(f).unwrap_or_else(|e| panic!("{e}"));
        assert!(!s.expect.is_empty(), "{} has no expectations", f.display());
        let summary = run_scenario(&s, |_| {}).expect("runs");
        for e in summary.expectations.iter().filter(|e| !e.passed) {
            failures.push(format!("{}: {} ({})", f.display(), e.name, e.detail));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn same_seed_same_run_other_seed_other_noise() {
    let f = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/hexa-rotor2-fail.toml");
    let s = Scenario::load(&f).expect("scenario");
    let collect = |s: &Scenario| {
        let mut v = Vec::new();
        run_scenario(s, |r| v.push((r.plant.position_ned, r.estimate.d_hat, r.verdict.models[0].s))).expect("runs");
        v
    };
    let a = collect(&s);
    let b = collect(&s);
    assert!(a.iter().zip(&b).all(|(x, y)| x.0.map(f64::to_bits) == y.0.map(f64::to_bits)
        && x.1.map(f64::to_bits) == y.1.map(f64::to_bits)
        && x.2.to_bits() == y.2.to_bits()));
    let mut other = s.clone();
    other.seed = 99;
    let c = collect(&other);
    assert_ne!(a.last().map(|x| x.0), c.last().map(|x| x.0));
}

/// The seed's Figure 8(c) and its finding iii ("the delay term t_τ will delay the recovery
/// action"): the switch to M2 after rotor 2 fails comes later by exactly the estimation
/// delay. Each configs/scenarios/fig8/delay-*.toml (t_τ = 0.1, 0.2, 0.3 s) is compared with
/// itself at t_τ = 0. Until the switch the plant flies M1 in both runs and the estimate does
/// not reach it, so both plants and both filters are the same cycle for cycle; the monitor
/// (min_dwell 0.5 s, confirm 0.05 s, the defaults, counted in cycles of 1/rate_hz = 1 ms)
/// sees the same estimates t_τ later. So the shift is t_τ to within one cycle, the dwell
/// filter's step.
#[test]
fn estimation_delay_delays_the_switch() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/fig8");
    let switch = |s: &Scenario| {
        let summary = run_scenario(s, |_| {}).expect("runs");
        let w = summary.mode_switches.first().expect("a switch").clone();
        assert!(w.to == Mode::M2 && w.t_s > 5.0, "{}: {w:?}", s.name);
        w.t_s
    };
    for (name, delay) in [("delay-0.1.toml", 0.1), ("delay-0.2.toml", 0.2), ("delay-0.3.toml", 0.3)] {
        let delayed = Scenario::load(&dir.join(name)).expect("scenario");
        assert_eq!(delayed.observer.delay_s, delay, "{name}");
        let cycle = 1.0 / f64::from(delayed.rate_hz);
        assert_eq!(cycle, 0.001, "{name}");
        let mut prompt = delayed.clone();
        prompt.observer.delay_s = 0.0;
        let (t0, t1) = (switch(&prompt), switch(&delayed));
        let shift = t1 - t0;
        assert!(
            (shift - delay).abs() <= cycle + 1e-9,
            "{name}: switch at {t0} s without delay, {t1} s with: shift {shift}"
        );
    }
}
