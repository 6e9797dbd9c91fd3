//! Instruction counts (gungraun under callgrind) for the monitor's per-cycle math: the
//! deterministic regression signal, the same count on every run whatever the machine's
//! load. Hard limits come from `configs/budgets.toml` (`[instructions]`).

use std::hint::black_box;
use std::path::Path;

use gungraun::{Callgrind, EventKind, LibraryBenchmarkConfig, library_benchmark, library_benchmark_group, main};
use hil_harness::{Airframe, MAX_ROTORS};
use monitor::{
    Authority, DisturbanceObserver, Estimate, Measurement, ModelAuthority, MonitorSettings, ObserverTuning,
    SafetyMonitor, Verdict,
};
use nalgebra::{Matrix4, Vector4};

fn airframe() -> Airframe {
    Airframe::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/airframes/hexa-du2015-pnpnpn.toml"))
        .expect("airframe")
}

/// The hard instruction limit of `name` from configs/budgets.toml.
fn limit(name: &str) -> LibraryBenchmarkConfig {
    let text = include_str!("../../configs/budgets.toml");
    let v: toml::Table = toml::from_str(text).expect("budgets.toml");
    let n =
        v["instructions"][name].as_integer().unwrap_or_else(|| panic!("budgets.toml: [instructions] {name} missing"));
    LibraryBenchmarkConfig::default().tool(Callgrind::default().hard_limits([(EventKind::Ir, n as u64)])).clone()
}

fn setup_authority() -> (Authority, Vector4<f64>, [f64; 3]) {
    let a = airframe();
    let auth = Authority::new(&a, &[1.0; MAX_ROTORS]).expect("authority");
    (auth, Vector4::new(a.weight_n() * 1.1, 0.05, -0.03, 0.01), a.sigma_th)
}

#[library_benchmark(config = limit("authority"))]
#[bench::hexa(setup_authority())]
fn authority(input: (Authority, Vector4<f64>, [f64; 3])) -> [ModelAuthority; 3] {
    let (auth, d, th) = input;
    black_box(auth.evaluate_all(black_box(&d), black_box(&th)))
}

fn setup_observer() -> DisturbanceObserver {
    let a = airframe();
    let t = ObserverTuning {
        dt: 0.001,
        mass_kg: a.mass_kg,
        inertia_kgm2: a.inertia_kgm2,
        gravity_mps2: a.gravity_mps2,
        rotational_damping: [0.002, 0.002, 0.03],
        sigma_p: 0.1,
        sigma_rate: 0.02,
        q_thrust: 2.0,
        q_torque: 0.5,
        q_accel: 0.5,
        bias: [0.0; 4],
        delay_cycles: 0,
    };
    DisturbanceObserver::new(t, 1.0).expect("observer")
}

#[library_benchmark(config = limit("observer_step"))]
#[bench::hexa(setup_observer())]
fn observer_step(mut obs: DisturbanceObserver) -> Estimate {
    let m = Measurement { cycle: 1, y: [1.0, 0.0, 0.0, 0.0], rates: [0.01, -0.02, 0.0], u_cmd: [15.0, 0.0, 0.0, 0.0] };
    black_box(obs.step(black_box(&m)))
}

fn setup_monitor() -> SafetyMonitor {
    let a = airframe();
    let auth = Authority::new(&a, &[1.0; MAX_ROTORS]).expect("authority");
    SafetyMonitor::new(
        auth,
        MonitorSettings {
            sigma_th: a.sigma_th,
            confidence_k: 3.0,
            min_dwell_cycles: 500,
            confirm_cycles: 50,
            stale_after_cycles: 50,
            arm_at_cycle: 0,
            upgrade_margin: 0.1,
        },
    )
}

#[library_benchmark(config = limit("monitor_step"))]
#[bench::hexa(setup_monitor())]
fn monitor_step(mut mon: SafetyMonitor) -> Verdict {
    let e = Estimate { cycle: 1, d_hat: Vector4::new(20.0, -1.1, 0.65, -0.5), p_dd: Matrix4::identity() * 1e-3 };
    black_box(mon.step(1, black_box(&e)))
}

library_benchmark_group!(name = per_cycle, benchmarks = [authority, observer_step, monitor_step]);
main!(library_benchmark_groups = per_cycle);
