//! Instruction counts (gungraun under callgrind) for the monitor's per-cycle math: the
//! deterministic regression signal, the same count on every run whatever the machine's
//! load. Each counts the work of the criterion bench of the same name; hard limits come from
//! `configs/budgets.toml` (`[instructions]`).

use std::hint::black_box;
use std::path::Path;

use gungraun::{Callgrind, EventKind, LibraryBenchmarkConfig, library_benchmark, library_benchmark_group, main};
use hil_harness::config::budgets;
use hil_harness::{Airframe, MAX_ROTORS, Scenario};
use monitor::{
    Authority, DisturbanceObserver, Estimate, Measurement, ModelAuthority, MonitorSettings, ObserverTuning,
    SafetyMonitor, Verdict,
};
use nalgebra::{Matrix4, Vector4};

/// The hard instruction limit of `name` from configs/budgets.toml.
fn limit(name: &str) -> LibraryBenchmarkConfig {
    let text = include_str!("../../configs/budgets.toml");
    let n = budgets::instruction_limit(text, name).unwrap_or_else(|e| panic!("{e}"));
    LibraryBenchmarkConfig::default().tool(Callgrind::default().hard_limits([(EventKind::Ir, n)])).clone()
}

fn setup_authority(airframe: &str) -> (Authority, Vector4<f64>, [f64; 3]) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../configs/airframes/{airframe}.toml"));
    let a = Airframe::load(&path).expect("airframe");
    let auth = Authority::new(&a, &[1.0; MAX_ROTORS]).expect("authority");
    (auth, Vector4::new(a.weight_n() * 1.1, 0.05, -0.03, 0.01), a.sigma_th)
}

#[library_benchmark]
#[bench::hexa(args = (setup_authority("hexa-du2015-pnpnpn")), config = limit("authority/hexa-du2015-pnpnpn"))]
#[bench::octo(args = (setup_authority("octo-flat-1000")), config = limit("authority/octo-flat-1000"))]
fn authority(input: (Authority, Vector4<f64>, [f64; 3])) -> [ModelAuthority; 3] {
    let (auth, d, th) = input;
    black_box(auth.evaluate_all(black_box(&d), black_box(&th)))
}

fn scenario() -> Scenario {
    Scenario::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/hexa-rotor2-fail.toml"))
        .expect("scenario")
}

fn setup_observer() -> DisturbanceObserver {
    let s = scenario();
    DisturbanceObserver::new(ObserverTuning::for_scenario(&s), s.initial.altitude_m).expect("observer")
}

#[library_benchmark(config = limit("observer_step"))]
#[bench::hexa(setup_observer())]
fn observer_step(mut obs: DisturbanceObserver) -> Estimate {
    let m = Measurement { cycle: 1, y: [1.0, 0.0, 0.0, 0.0], rates: [0.01, -0.02, 0.0], u_cmd: [15.0, 0.0, 0.0, 0.0] };
    black_box(obs.step(black_box(&m)))
}

/// Leaked, so the measured call is `step()` alone, without dropping the monitor (and its
/// predicted sink's tables) after it.
fn setup_monitor() -> &'static mut SafetyMonitor {
    let s = scenario();
    let auth = Authority::new(&s.airframe, &[1.0; MAX_ROTORS]).expect("authority");
    // Armed from cycle 0, so the measured step runs the mode filter too.
    Box::leak(Box::new(SafetyMonitor::new(
        auth,
        MonitorSettings { arm_at_cycle: 0, ..MonitorSettings::for_scenario(&s) },
    )))
}

#[library_benchmark(config = limit("monitor_step"))]
#[bench::hexa(setup_monitor())]
fn monitor_step(mon: &'static mut SafetyMonitor) -> Verdict {
    let e = Estimate { cycle: 1, d_hat: Vector4::new(20.0, -1.1, 0.65, -0.5), p_dd: Matrix4::identity() * 1e-3 };
    black_box(mon.step(1, black_box(&e)))
}

// As the criterion bench: Ω clamps the altitude loop's thrust, so the predicted sink is
// simulated (the step's slowest path).
#[library_benchmark(config = limit("monitor_step_clamped"))]
#[bench::hexa(setup_monitor())]
fn monitor_step_clamped(mon: &'static mut SafetyMonitor) -> Verdict {
    let d = Vector4::new(1.5 * 1.535 * 9.8, 0.0, 0.0, 1.325);
    let e = Estimate { cycle: 1, d_hat: d, p_dd: Matrix4::identity() * 1e-3 };
    black_box(mon.step(1, black_box(&e)))
}

library_benchmark_group!(name = per_cycle, benchmarks = [authority, observer_step, monitor_step, monitor_step_clamped]);
main!(library_benchmark_groups = per_cycle);
