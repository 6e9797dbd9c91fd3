//! `observer_step` (one Kalman predict + update), `monitor_step` (estimate → verdict) and
//! `monitor_step_clamped` (the same where Ω clamps the altitude loop, so the predicted sink
//! is simulated: the step's slowest path).

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use hil_harness::{MAX_ROTORS, Scenario};
use monitor::{Authority, DisturbanceObserver, Estimate, Measurement, MonitorSettings, ObserverTuning, SafetyMonitor};
use nalgebra::{Matrix4, Vector4};

fn bench(c: &mut Criterion) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/hexa-rotor2-fail.toml");
    let s = Scenario::load(&path).expect("scenario");
    let tuning = ObserverTuning::for_scenario(&s);
    let mut obs = DisturbanceObserver::new(tuning, 1.0).expect("observer");
    let mut k = 0u64;
    c.bench_function("observer_step", |b| {
        b.iter(|| {
            k += 1;
            let m = Measurement {
                cycle: k,
                y: [1.0, 0.0, 0.0, 0.0],
                rates: [0.01, -0.02, 0.0],
                u_cmd: [15.0, 0.0, 0.0, 0.0],
            };
            black_box(obs.step(black_box(&m)))
        })
    });

    let auth = Authority::new(&s.airframe, &[1.0; MAX_ROTORS]).expect("authority");
    // Armed from cycle 0, so the measured step runs the mode filter too.
    let settings = MonitorSettings { arm_at_cycle: 0, ..MonitorSettings::for_scenario(&s) };
    let mut mon = SafetyMonitor::new(auth, settings);
    let est = Estimate { cycle: 0, d_hat: Vector4::new(20.0, -1.1, 0.65, -0.5), p_dd: Matrix4::identity() * 1e-3 };
    let mut k = 0u64;
    c.bench_function("monitor_step", |b| {
        b.iter(|| {
            k += 1;
            let e = Estimate { cycle: k, ..est };
            black_box(mon.step(k, black_box(&e)))
        })
    });
    // Two opposite rotors' d̂₁ = 1.5 m g at τz = 1.325 N·m: M1 has 23.5 N left, the loop
    // asks for 24.6 N.
    let clamped = Estimate { d_hat: Vector4::new(1.5 * s.airframe.weight_n(), 0.0, 0.0, 1.325), ..est };
    c.bench_function("monitor_step_clamped", |b| {
        b.iter(|| {
            k += 1;
            let e = Estimate { cycle: k, ..clamped };
            black_box(mon.step(k, black_box(&e)))
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
