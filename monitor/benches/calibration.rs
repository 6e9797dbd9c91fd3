//! `calibration/reference`: the machine's speed for `bench budgets`. Fixed work that calls no
//! project code and no library but `std` (f64 arithmetic, sqrt and the trigonometry the plant
//! and controller use), so the absolute budgets follow the machine and never the code they
//! judge. 64 RK4 steps of a torque-free spinning rigid body, with its Euler angles.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};

/// q̇ = ½ q ⊗ (0, ω) and Euler's equations J ω̇ = (Jω) × ω for a diagonal J.
fn derivative(s: &[f64; 7]) -> [f64; 7] {
    const J: [f64; 3] = [0.04, 0.05, 0.06];
    let (q, w) = ([s[0], s[1], s[2], s[3]], [s[4], s[5], s[6]]);
    [
        -0.5 * (q[1] * w[0] + q[2] * w[1] + q[3] * w[2]),
        0.5 * (q[0] * w[0] + q[2] * w[2] - q[3] * w[1]),
        0.5 * (q[0] * w[1] - q[1] * w[2] + q[3] * w[0]),
        0.5 * (q[0] * w[2] + q[1] * w[1] - q[2] * w[0]),
        (J[1] - J[2]) * w[1] * w[2] / J[0],
        (J[2] - J[0]) * w[2] * w[0] / J[1],
        (J[0] - J[1]) * w[0] * w[1] / J[2],
    ]
}

fn axpy(s: &[f64; 7], k: &[f64; 7], h: f64) -> [f64; 7] {
    std::array::from_fn(|i| s[i] + h * k[i])
}

fn reference(s: &mut [f64; 7]) -> f64 {
    let h = 1e-3;
    let mut angles = 0.0;
    for _ in 0..64 {
        let k1 = derivative(s);
        let k2 = derivative(&axpy(s, &k1, h / 2.0));
        let k3 = derivative(&axpy(s, &k2, h / 2.0));
        let k4 = derivative(&axpy(s, &k3, h));
        *s = std::array::from_fn(|i| s[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
        let n = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2] + s[3] * s[3]).sqrt();
        for v in &mut s[..4] {
            *v /= n;
        }
        let [w, x, y, z] = [s[0], s[1], s[2], s[3]];
        let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
        let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
        let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
        let (sr, cr) = roll.sin_cos();
        angles += sr * pitch.cos() + cr * yaw;
    }
    angles
}

fn bench(c: &mut Criterion) {
    // Spinning about all three axes: the state keeps moving, the work per call is the same.
    let mut s = [1.0, 0.0, 0.0, 0.0, 0.3, -0.2, 0.1];
    let mut g = c.benchmark_group("calibration");
    g.bench_function("reference", |b| b.iter(|| black_box(reference(black_box(&mut s)))));
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
