//! Every shipped scenario runs in the closed loop and meets its own expectations.

use std::path::{Path, PathBuf};

use hil_harness::Scenario;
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

/// The seed's Figure 8(c): the switch to M2 comes later by the estimation delay.
#[test]
fn estimation_delay_delays_the_switch() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/fig8");
    let switch = |name: &str| {
        let s = Scenario::load(&dir.join(name)).expect("scenario");
        run_scenario(&s, |_| {}).expect("runs").mode_switches.first().expect("a switch").t_s
    };
    let t0 = switch("noise-0.0.toml");
    let t1 = switch("delay-0.1.toml");
    let t3 = switch("delay-0.3.toml");
    assert!(t1 > t0 - 0.2 && t3 > t1 + 0.1, "{t0} {t1} {t3}");
}
