//! `observer_step` (one Kalman predict + update) and `monitor_step` (estimate → verdict).

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use hil_harness::{Airframe, MAX_ROTORS};
use monitor::{Authority, DisturbanceObserver, Estimate, Measurement, MonitorSettings, ObserverTuning, SafetyMonitor};
use nalgebra::{Matrix4, Vector4};

fn bench(c: &mut Criterion) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/airframes/hexa-du2015-pnpnpn.toml");
    let a = Airframe::load(&path).expect("airframe");
    let tuning = ObserverTuning {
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

    let auth = Authority::new(&a, &[1.0; MAX_ROTORS]).expect("authority");
    let settings = MonitorSettings {
        sigma_th: a.sigma_th,
        confidence_k: 3.0,
        min_dwell_cycles: 500,
        confirm_cycles: 50,
        stale_after_cycles: 50,
        arm_at_cycle: 0,
        upgrade_margin: 0.1,
    };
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
}

criterion_group!(benches, bench);
criterion_main!(benches);
