//! `authority`: ACAI + σ + s for M1–M3 at one disturbance, the monitor's per-cycle math.

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use hil_harness::{Airframe, MAX_ROTORS};
use monitor::Authority;
use nalgebra::Vector4;

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("authority");
    for name in ["hexa-du2015-pnpnpn", "octo-flat-1000"] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../configs/airframes/{name}.toml"));
        let a = Airframe::load(&path).expect("airframe");
        let auth = Authority::new(&a, &[1.0; MAX_ROTORS]).expect("authority");
        let d = Vector4::new(a.weight_n() * 1.1, 0.05, -0.03, 0.01);
        let th = a.sigma_th;
        group.bench_function(name, |b| b.iter(|| auth.evaluate_all(black_box(&d), black_box(&th))));
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
