//! Kalman disturbance observer on the seed's model (3)/(4), with the lumped disturbance d
//! augmented as a random walk:
//!
//! ```text
//! x = [h, φ, θ, ψ, ḣ, p, q, r, d₁, d₂, d₃, d₄]      (h up, d in input space)
//! M ẍ = u − C ẋ − d,  M = diag(m, Jx, Jy, Jz),  C = diag(0, c_p, c_q, c_r),  ḋ = w
//! ```
//!
//! C is the airframe's known rotational damping. Without it, a vehicle spinning in M2
//! shows its aerodynamic yaw damping in d̂₄, where it cancels the lost rotor's yaw torque
//! and makes M1 look flyable again.
//!
//! Hover gives d = [m g, 0, 0, 0]. Inputs are the measured altitude and body rates
//! [h, p, q, r] and the commanded u = B_f f_cmd. Outputs are d̂ and its covariance P_dd.
//!
//! The Euler angles are not fused: in M2 the vehicle spins, the linear model's Θ̇ = ω no
//! longer holds (yaw rate couples into the roll and pitch angle rates), and that model
//! error would land in d̂. The gyro measures ω itself, which is all d_τ needs.

use crate::linalg::wrap_angle;
use nalgebra::{Matrix4, SMatrix, SVector, Vector4};

const NX: usize = 12;
type Mat = SMatrix<f64, NX, NX>;
type Vec12 = SVector<f64, NX>;

/// Tuning of the filter (all 1σ).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObserverTuning {
    pub dt: f64,
    pub mass_kg: f64,
    pub inertia_kgm2: [f64; 3],
    pub gravity_mps2: f64,
    /// Rotational damping per body axis, N·m per rad/s.
    pub rotational_damping: [f64; 3],
    /// Measurement noise: altitude (m), rates (rad/s).
    pub sigma_p: f64,
    pub sigma_rate: f64,
    /// Random-walk intensities of d (per √s): thrust N, torques N·m.
    pub q_thrust: f64,
    pub q_torque: f64,
    /// Acceleration process noise (per √s).
    pub q_accel: f64,
    /// Added to every published d̂ (the seed's estimation-bias study).
    pub bias: [f64; 4],
    /// Published estimates lag the filter by this many cycles (the seed's delay study).
    pub delay_cycles: usize,
}

impl ObserverTuning {
    /// The tuning a scenario configures: its airframe, plant damping, rate and `[observer]`.
    pub fn for_scenario(s: &hil_harness::Scenario) -> Self {
        let o = &s.observer;
        Self {
            dt: s.dt(),
            mass_kg: s.airframe.mass_kg,
            inertia_kgm2: s.airframe.inertia_kgm2,
            gravity_mps2: s.airframe.gravity_mps2,
            rotational_damping: s.plant.rotational_drag_nm_per_radps,
            sigma_p: o.sigma_p,
            sigma_rate: o.sigma_rate,
            q_thrust: o.q_thrust,
            q_torque: o.q_torque,
            q_accel: o.q_accel,
            bias: o.bias,
            delay_cycles: (o.delay_s * f64::from(s.rate_hz)).round() as usize,
        }
    }
}

/// One published estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Plant cycle of the measurement this estimate used.
    pub cycle: u64,
    pub d_hat: Vector4<f64>,
    pub p_dd: Matrix4<f64>,
}

/// Measured outputs of one plant cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    pub cycle: u64,
    /// [h, φ, θ, ψ]: altitude (m, up) and Euler angles (rad).
    pub y: [f64; 4],
    /// Body rates [p, q, r], rad/s.
    pub rates: [f64; 3],
    /// Commanded u = B_f f_cmd: [thrust N, τx, τy, τz N·m].
    pub u_cmd: [f64; 4],
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ObserverError {
    #[error("observer tuning `{0}` must be finite and > 0")]
    Tuning(&'static str),
}

/// The filter plus the delay line of published estimates.
#[derive(Debug, Clone)]
pub struct DisturbanceObserver {
    tuning: ObserverTuning,
    f: Mat,
    /// u enters as x += G u, with G = F · [0; M⁻¹ dt] to second order.
    g: SMatrix<f64, NX, 4>,
    q: Mat,
    r: [f64; 4],
    x: Vec12,
    p: Mat,
    history: Vec<Estimate>,
    head: usize,
    filled: usize,
    rejected: u64,
}

impl DisturbanceObserver {
    /// The observer a scenario configures, initialised at its hover.
    pub fn for_scenario(s: &hil_harness::Scenario) -> Result<Self, ObserverError> {
        Self::new(ObserverTuning::for_scenario(s), s.initial.altitude_m)
    }

    /// A filter initialised at hover at `altitude_m` with d = [m g, 0, 0, 0].
    pub fn new(tuning: ObserverTuning, altitude_m: f64) -> Result<Self, ObserverError> {
        let t = &tuning;
        for (name, v) in [
            ("dt", t.dt),
            ("mass_kg", t.mass_kg),
            ("jx", t.inertia_kgm2[0]),
            ("jy", t.inertia_kgm2[1]),
            ("jz", t.inertia_kgm2[2]),
            ("sigma_p", t.sigma_p),
            ("sigma_rate", t.sigma_rate),
            ("q_thrust", t.q_thrust),
            ("q_torque", t.q_torque),
            ("q_accel", t.q_accel),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ObserverError::Tuning(name));
            }
        }
        for v in t.rotational_damping {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ObserverError::Tuning("rotational_damping"));
            }
        }
        for (name, v) in [("dt", t.dt)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ObserverError::Tuning(name));
            }
        }
        let dt = t.dt;
        let minv = [1.0 / t.mass_kg, 1.0 / t.inertia_kgm2[0], 1.0 / t.inertia_kgm2[1], 1.0 / t.inertia_kgm2[2]];
        // F = I + A dt + A² dt²/2 and G = (I dt + A dt²/2) B: second order in dt. Without
        // damping A³ = 0 and this is exact; the damping terms c dt / J are ≲ 1e-3.
        let mut a = Mat::zeros();
        let mut b = SMatrix::<f64, NX, 4>::zeros();
        for i in 0..4 {
            a[(i, 4 + i)] = 1.0;
            a[(4 + i, 8 + i)] = -minv[i];
            if i > 0 {
                a[(4 + i, 4 + i)] = -t.rotational_damping[i - 1] * minv[i];
            }
            b[(4 + i, i)] = minv[i];
        }
        let f = Mat::identity() + a * dt + a * a * (dt * dt / 2.0);
        let g = (Mat::identity() * dt + a * (dt * dt / 2.0)) * b;
        let mut q = Mat::zeros();
        for i in 0..4 {
            let qa = t.q_accel * if i == 0 { 1.0 } else { 10.0 };
            q[(4 + i, 4 + i)] = qa * qa * dt;
            let qd = if i == 0 { t.q_thrust } else { t.q_torque };
            q[(8 + i, 8 + i)] = qd * qd * dt;
        }
        let r = [
            t.sigma_p * t.sigma_p,
            t.sigma_rate * t.sigma_rate,
            t.sigma_rate * t.sigma_rate,
            t.sigma_rate * t.sigma_rate,
        ];
        let mut x = Vec12::zeros();
        x[0] = altitude_m;
        x[8] = t.mass_kg * t.gravity_mps2;
        let mut p = Mat::zeros();
        p[(0, 0)] = r[0];
        for i in 0..4 {
            p[(4 + i, 4 + i)] = 0.01;
        }
        p[(8, 8)] = (0.05 * t.mass_kg * t.gravity_mps2).powi(2);
        for i in 9..12 {
            p[(i, i)] = 0.01;
        }
        let history = vec![Estimate { cycle: 0, d_hat: Vector4::zeros(), p_dd: Matrix4::zeros() }; t.delay_cycles + 1];
        Ok(DisturbanceObserver { tuning, f, g, q, r, x, p, history, head: 0, filled: 0, rejected: 0 })
    }

    /// Measurements dropped because they were not finite.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// The filter state [h, φ, θ, ψ, ḣ, p, q, r, d].
    pub fn state(&self) -> &Vec12 {
        &self.x
    }

    /// One predict–update cycle. A non-finite measurement or input skips the update (the
    /// prediction still runs, so P grows and the estimate's confidence falls) and is counted.
    pub fn step(&mut self, m: &Measurement) -> Estimate {
        let u_ok = m.u_cmd.iter().all(|v| v.is_finite());
        let u = if u_ok { Vector4::from(m.u_cmd) } else { Vector4::zeros() };
        self.x = self.f * self.x + self.g * u;
        self.p = self.f * self.p * self.f.transpose() + self.q;

        let y = [m.y[0], m.rates[0], m.rates[1], m.rates[2]];
        if u_ok && y.iter().all(|v| v.is_finite()) {
            // Sequential scalar updates: R is diagonal and each row of H picks one state
            // (h, p, q, r).
            for (i, (&yi, &ri)) in y.iter().zip(&self.r).enumerate() {
                let j = if i == 0 { 0 } else { 4 + i };
                let innovation = yi - self.x[j];
                let s = self.p[(j, j)] + ri;
                let k: Vec12 = self.p.column(j) / s;
                self.x += k * innovation;
                let pj = self.p.row(j).into_owned();
                self.p -= k * pj;
            }
            self.x[3] = wrap_angle(self.x[3]);
            self.p = (self.p + self.p.transpose()) * 0.5;
        } else {
            self.rejected += 1;
        }

        let d: Vector4<f64> = self.x.fixed_rows::<4>(8).into_owned() + Vector4::from(self.tuning.bias);
        let now = Estimate { cycle: m.cycle, d_hat: d, p_dd: self.p.fixed_view::<4, 4>(8, 8).into_owned() };
        self.publish_delayed(now)
    }

    /// Push `now` into the delay line and return the estimate `delay_cycles` old (the oldest
    /// available until the line has filled).
    fn publish_delayed(&mut self, now: Estimate) -> Estimate {
        let n = self.history.len();
        self.history[self.head] = now;
        self.head = (self.head + 1) % n;
        self.filled = (self.filled + 1).min(n);
        let oldest = if self.filled < n { 0 } else { self.head };
        let mut out = self.history[oldest];
        // A delayed estimate still speaks for the measurement it used.
        out.cycle = out.cycle.min(now.cycle);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tuning() -> ObserverTuning {
        ObserverTuning {
            dt: 0.001,
            mass_kg: 1.5,
            inertia_kgm2: [0.04, 0.05, 0.06],
            gravity_mps2: 9.8,
            rotational_damping: [0.0; 3],
            sigma_p: 0.01,
            sigma_rate: 0.01,
            q_thrust: 20.0,
            q_torque: 2.0,
            q_accel: 0.5,
            bias: [0.0; 4],
            delay_cycles: 0,
        }
    }

    /// Simulate the linear model exactly with a constant d: the estimate converges to the
    /// true d (within 10 % on every axis: the torques 0.05, −0.03, 0.02 N·m are this test's
    /// own choice, to 0.005, 0.003, 0.002) and P_dd shrinks from its initial value
    /// ((0.05 m g)², 0.01, 0.01, 0.01 in `new`) on every axis. The process noise is lower
    /// than in `tuning()`, where the steady-state P_dd lies above the initial one (thrust
    /// about 28 N² at q_thrust = 20 N/√s; torques about 0.04 N²m² at q_accel = 0.5), so P
    /// would grow whatever the update did; here it settles near [0.18, 0.004, 0.005, 0.006],
    /// at most 0.6 of its start.
    #[test]
    fn converges_to_a_constant_disturbance() {
        let t = ObserverTuning { q_thrust: 1.0, q_torque: 0.2, q_accel: 0.05, ..tuning() };
        let mut obs = DisturbanceObserver::new(t, 1.0).expect("observer");
        let d_true = Vector4::new(1.5 * 9.8 + 2.0, 0.05, -0.03, 0.02);
        let u = Vector4::new(1.5 * 9.8 + 1.0, 0.0, 0.0, 0.0);
        let m = [t.mass_kg, t.inertia_kgm2[0], t.inertia_kgm2[1], t.inertia_kgm2[2]];
        let (mut pos, mut vel) = ([1.0, 0.0, 0.0, 0.0], [0.0; 4]);
        let (mut first, mut est) = (None, None);
        for k in 0..3000 {
            for i in 0..4 {
                let a = (u[i] - d_true[i]) / m[i];
                pos[i] += vel[i] * t.dt + a * t.dt * t.dt / 2.0;
                vel[i] += a * t.dt;
            }
            let meas = Measurement { cycle: k, y: pos, rates: [vel[1], vel[2], vel[3]], u_cmd: u.into() };
            let e = obs.step(&meas);
            first.get_or_insert(e);
            est = Some(e);
        }
        let (first, est) = (first.expect("ran"), est.expect("ran"));
        for i in 0..4 {
            let err = (est.d_hat[i] - d_true[i]).abs();
            assert!(err < 0.1 * d_true[i].abs(), "axis {i}: d̂ = {} vs {} ({err})", est.d_hat[i], d_true[i]);
            let (p0, p1) = (first.p_dd[(i, i)], est.p_dd[(i, i)]);
            assert!(p1.is_finite() && p1 > 0.0 && p1 < 0.7 * p0, "axis {i}: P_dd {p0} → {p1}");
        }
        assert!(est.p_dd.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn nan_measurement_is_skipped_and_counted() {
        let mut obs = DisturbanceObserver::new(tuning(), 1.0).expect("observer");
        let good = Measurement { cycle: 0, y: [1.0, 0.0, 0.0, 0.0], rates: [0.0; 3], u_cmd: [14.7, 0.0, 0.0, 0.0] };
        let e0 = obs.step(&good);
        let bad = Measurement { y: [f64::NAN, 0.0, 0.0, 0.0], cycle: 1, ..good };
        let e1 = obs.step(&bad);
        assert_eq!(obs.rejected(), 1);
        assert!(e1.d_hat.iter().all(|v| v.is_finite()));
        assert!(e1.p_dd[(0, 0)] > e0.p_dd[(0, 0)], "confidence falls without an update");
    }

    #[test]
    fn delay_and_bias_shift_the_published_estimate() {
        let mut t = tuning();
        t.delay_cycles = 10;
        t.bias = [1.0, 0.0, 0.0, 0.0];
        let mut obs = DisturbanceObserver::new(t, 1.0).expect("observer");
        let mut seen = Vec::new();
        for k in 0..30 {
            let m = Measurement { cycle: k, y: [1.0, 0.0, 0.0, 0.0], rates: [0.0; 3], u_cmd: [14.7, 0.0, 0.0, 0.0] };
            seen.push(obs.step(&m));
        }
        assert_eq!(seen[29].cycle, 19);
        assert_eq!(seen[5].cycle, 0);
        assert!((seen[0].d_hat[0] - (1.5 * 9.8 + 1.0)).abs() < 0.5);
    }

    #[test]
    fn yaw_innovation_wraps() {
        assert!(
            (wrap_angle(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12
                || (wrap_angle(3.0 * std::f64::consts::PI) + std::f64::consts::PI).abs() < 1e-12
        );
        assert!((wrap_angle(0.1 - std::f64::consts::TAU) - 0.1).abs() < 1e-12);
    }

    #[test]
    fn bad_tuning_is_rejected() {
        let mut t = tuning();
        t.sigma_p = 0.0;
        assert_eq!(DisturbanceObserver::new(t, 1.0).err(), Some(ObserverError::Tuning("sigma_p")));
    }
}
