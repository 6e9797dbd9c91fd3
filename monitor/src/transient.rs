//! Beyond the seed: the predicted sink, a companion of the safety measure s kept apart from it.
//!
//! The seed's s speaks of the authority left at the trim d (Theorem 1, σ). It says nothing of
//! the transient before the altitude loop has won the lost thrust back: two opposite rotors of
//! the PNPNPN hexacopter lost in hover leave s1 ≈ 0.9 and a sink of 0.59 m. This module
//! predicts that sink from d̂, each cycle.
//!
//! The model (its assumptions, named in bench-rig/doc/thresholds.md, "The predicted sink"):
//! - the lumped thrust disturbance stepped from hover (m g) to d̂₁ at once, with the vehicle
//!   level and its altitude loop at rest (integrator 0);
//! - what is lost scales with the command, so the vehicle flies as one of mass d̂₁/g: the
//!   seed's vertical model (1) reads (d̂₁/g) ḧ = u − d̂₁. A rotor at efficiency η loses its
//!   share of every command; a payload adds mass. Both give this form;
//! - u is the flight controller's altitude law (sim-plant's controller: PID on the error, the
//!   derivative on the climb rate, the integrator clamped and frozen while the collective is
//!   out of reach), clamped to the largest thrust Ω gives at d̂'s torques
//!   ([`ThrustReach::max_thrust_at`]);
//! - no tilt, motor lag or noise; the peak is the first minimum.
//!
//! The controller does not use d̂, so the observer's detection and convergence time does not
//! change the sink; it decides only when the prediction is known.

use hil_harness::Scenario;
use hil_harness::wire::Model;
use nalgebra::Vector4;

use crate::authority::{Authority, ThrustReach, select_entries};

/// What the prediction needs of the vehicle and of its altitude loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SinkModel {
    pub mass_kg: f64,
    pub gravity_mps2: f64,
    /// The altitude PID: m/s² per m, per m·s and per m/s; the integrator's limit, m/s².
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    pub i_limit: f64,
    /// ΣK: beyond this collective the controller clamps and freezes its integrator, N.
    pub max_collective_n: f64,
}

impl SinkModel {
    /// The scenario's airframe and `[controller]` altitude gains.
    pub fn for_scenario(s: &Scenario) -> Self {
        let c = &s.controller;
        SinkModel {
            mass_kg: s.airframe.mass_kg,
            gravity_mps2: s.airframe.gravity_mps2,
            kp: c.altitude_kp,
            ki: c.altitude_ki,
            kd: c.altitude_kd,
            i_limit: c.altitude_i_limit,
            max_collective_n: s.airframe.max_thrust().iter().sum(),
        }
    }

    fn weight_n(&self) -> f64 {
        self.mass_kg * self.gravity_mps2
    }
}

/// The prediction's step and horizon, s (10 ms: within 0.4 % of 1 ms for the shipped loop),
/// and the sink it stops at (the vehicle cannot hold altitude at all), m.
pub const SINK_STEP_S: f64 = 0.01;
pub const SINK_HORIZON_S: f64 = 10.0;
pub const SINK_CAP_M: f64 = 10.0;

/// A predicted transient: the peak sink, m, and the largest collective the loop asked for on
/// the way down, N.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sink {
    pub sink_m: f64,
    pub peak_command_n: f64,
}

/// The peak altitude sink after the lumped thrust disturbance steps from m g to `d_thrust`
/// (N), with the thrust clamped to `max_thrust` (N). When that is below d₁ (or `None`: d's
/// torques are out of Ω) the vehicle cannot hold altitude and the sink is [`SINK_CAP_M`]. No
/// deficit (d₁ ≤ m g) is no sink; NaN in, NaN out.
pub fn predicted_sink(m: &SinkModel, d_thrust: f64, max_thrust: Option<f64>) -> Sink {
    let w = m.weight_n();
    if d_thrust.is_nan() {
        return Sink { sink_m: f64::NAN, peak_command_n: f64::NAN };
    }
    if d_thrust <= w {
        return Sink { sink_m: 0.0, peak_command_n: w };
    }
    // No thrust at d's torques, or less than d₁ at the trim: it cannot hold altitude at all.
    let Some(top) = max_thrust.map(|t| t.min(m.max_collective_n)).filter(|t| *t >= d_thrust) else {
        return Sink { sink_m: SINK_CAP_M, peak_command_n: f64::INFINITY };
    };
    let (dt, g) = (SINK_STEP_S, m.gravity_mps2);
    // (d₁/g) ḧ = u − d₁: the acceleration per newton of thrust beyond d₁.
    let per_newton = g / d_thrust;
    let (mut h, mut v, mut i, mut peak, mut v_min) = (0.0, 0.0, 0.0, w, 0.0_f64);
    let mut frozen = false;
    for _ in 0..(SINK_HORIZON_S / dt) as usize {
        let e = -h;
        let i_dot = if frozen { 0.0 } else { m.ki * e };
        i = (i + i_dot * dt).clamp(-m.i_limit, m.i_limit);
        let raw = m.mass_kg * (g + m.kp * e + i - m.kd * v);
        frozen = !(0.0..=m.max_collective_n).contains(&raw);
        peak = peak.max(raw);
        let a = per_newton * (raw.clamp(0.0, top) - d_thrust);
        v += a * dt;
        h += v * dt;
        v_min = v_min.min(v);
        // Stopped, or within 0.1 % of it (an integrator at its limit creeps to an offset).
        if v >= 0.0 || v > 1e-3 * v_min {
            break;
        }
        // At the clamp and still asking for more, the command stays there until the vehicle
        // stops: the rest of the sink is v²/2a (a slow, saturated recovery in one step).
        if raw >= top && a > 0.0 && m.kp * -v + i_dot >= m.kd * a {
            h -= v * v / (2.0 * a);
            break;
        }
        if -h >= SINK_CAP_M {
            break;
        }
    }
    Sink { sink_m: (-h).min(SINK_CAP_M), peak_command_n: peak }
}

/// The companion's margin: 1 − sink/bound, safe when ≥ 0 (as s is).
pub fn sink_margin(sink_m: f64, bound_m: f64) -> f64 {
    1.0 - sink_m / bound_m
}

/// Points of the table: d̂₁/(m g) − 1 from 0 to 1 by 0.01 (up to twice the weight).
const TABLE_N: usize = 101;
const TABLE_STEP: f64 = 0.01;

/// [`predicted_sink`] per cycle. Unclamped by Ω, the sink depends on d̂₁ alone, so it is
/// tabulated once (with the peak collective) and interpolated; the simulation runs only when
/// Ω clamps the thrust the loop asks for, or beyond the table. Built once (it allocates), for
/// one Ω.
#[derive(Debug, Clone)]
pub struct SinkPredictor {
    model: SinkModel,
    /// (sink, peak collective) at d̂₁ = m g (1 + k · TABLE_STEP).
    table: Vec<(f64, f64)>,
    reach1: ThrustReach<4>,
    reach2: ThrustReach<3>,
}

impl SinkPredictor {
    pub fn new(model: SinkModel, auth: &Authority) -> Self {
        let table = (0..TABLE_N)
            .map(|k| {
                let p = predicted_sink(&model, model.weight_n() * (1.0 + k as f64 * TABLE_STEP), Some(f64::INFINITY));
                (p.sink_m, p.peak_command_n)
            })
            .collect();
        SinkPredictor { model, table, reach1: auth.m1.thrust_reach(), reach2: auth.m2.thrust_reach() }
    }

    pub fn model(&self) -> &SinkModel {
        &self.model
    }

    /// Unclamped by Ω: interpolated sink, and the larger peak of the two neighbours.
    fn unclamped(&self, d_thrust: f64) -> Option<Sink> {
        let x = (d_thrust / self.model.weight_n() - 1.0) / TABLE_STEP;
        if !(x >= 0.0 && x < (TABLE_N - 1) as f64) {
            return None;
        }
        let (k, f) = (x as usize, x.fract());
        let ((s0, p0), (s1, p1)) = (self.table[k], self.table[k + 1]);
        Some(Sink { sink_m: s0 + f * (s1 - s0), peak_command_n: p0.max(p1) })
    }

    /// The predicted sink of M1 and M2 at d̂, with ρ1(d̂) (a ball of radius ρ1 around d̂ is
    /// in Ω1, so a peak within it needs no facet walk). M2 gives up yaw and may have more
    /// thrust left.
    pub fn predict(&self, d: &Vector4<f64>, rho1: f64) -> [f64; 2] {
        if d[0].is_nan() {
            return [f64::NAN; 2];
        }
        if d[0] <= self.model.weight_n() {
            return [0.0; 2];
        }
        let free = self.unclamped(d[0]);
        if let Some(s) = free
            && rho1 > 0.0
            && s.peak_command_n <= d[0] + rho1
        {
            return [s.sink_m; 2];
        }
        let with = |t: Option<f64>| match (free, t) {
            (Some(s), Some(t)) if s.peak_command_n <= t => s.sink_m,
            _ => predicted_sink(&self.model, d[0], t).sink_m,
        };
        let t1 = self.reach1.max_thrust_at(d);
        // Ω2 is Ω1 with τz free: its thrust reaches at least as far.
        if let (Some(s), Some(t)) = (free, t1)
            && s.peak_command_n <= t
        {
            return [s.sink_m; 2];
        }
        [with(t1), with(self.reach2.max_thrust_at(&select_entries(d, Model::M2.rows())))]
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use hil_harness::MAX_ROTORS;
    use nalgebra::{SMatrix, Vector3};

    /// The PNPNPN hexacopter of the seed (m 1.535 kg, K 6.125 N, k_μ 0.1 m) and the default
    /// altitude loop (kp 6, ki 5, kd 5, integrator limit 6 m/s²); the monitor's tests fly it too.
    pub(crate) fn hexa() -> (Authority, SinkModel) {
        let mut b = SMatrix::<f64, 4, MAX_ROTORS>::zeros();
        for j in 0..6 {
            let phi = (60.0 * j as f64).to_radians();
            let w = if j % 2 == 0 { 0.1 } else { -0.1 };
            b.set_column(j, &Vector4::new(1.0, -0.275 * phi.sin(), 0.275 * phi.cos(), w));
        }
        let mut k = [0.0; MAX_ROTORS];
        k[..6].fill(6.125);
        let auth = Authority::from_matrix(&b, &k, &[1.0; MAX_ROTORS], 6).expect("authority");
        let m = SinkModel {
            mass_kg: 1.535,
            gravity_mps2: 9.8,
            kp: 6.0,
            ki: 5.0,
            kd: 5.0,
            i_limit: 6.0,
            max_collective_n: 36.75,
        };
        (auth, m)
    }

    /// A sink known by hand. d₁ = 1.5 m g (two of six rotors gone: λ = 1 − m g/d₁ = 1/3), a
    /// PD loop (ki 0) with kp 6, kd 3. The model is ḧ = (1 − λ)(g + a) − g with
    /// a = −kp h − kd ḣ, i.e. ḧ + 2 ḣ + 4 h = −λ g: ω_n = √((1 − λ) kp) = 2 rad/s,
    /// ζ = (1 − λ) kd / (2 ω_n) = 0.5. Its step response settles at
    /// h_ss = λ g / ((1 − λ) kp) = 9.8/12 = 0.8167 m below, and overshoots by
    /// exp(−ζπ/√(1 − ζ²)) = exp(−1.8138) = 0.1630, first at t = π/(ω_n √(1 − ζ²)) = 1.814 s:
    /// the peak sink is 0.8167 × 1.1630 = 0.9498 m. With kd 0 (ζ = 0) it is 2 h_ss = 1.633 m.
    #[test]
    fn a_second_order_loop_sinks_as_its_step_response_says() {
        let (_, hexa) = hexa();
        let m = SinkModel { ki: 0.0, kd: 3.0, ..hexa };
        let d = 1.5 * m.mass_kg * m.gravity_mps2;
        let p = predicted_sink(&m, d, Some(f64::INFINITY));
        assert!((p.sink_m - 0.9498).abs() < 0.005, "{p:?}");
        let p = predicted_sink(&SinkModel { kd: 0.0, ..m }, d, Some(f64::INFINITY));
        assert!((p.sink_m - 1.6333).abs() < 0.01, "{p:?}");
        // No deficit, no sink; NaN stays NaN; torques out of Ω: the cap.
        assert_eq!(predicted_sink(&m, 0.9 * d / 1.5, Some(30.0)).sink_m, 0.0);
        assert!(predicted_sink(&m, f64::NAN, Some(30.0)).sink_m.is_nan());
        assert_eq!(predicted_sink(&m, d, None).sink_m, SINK_CAP_M);
    }

    /// The shipped loop on the two measured cases of hexa-double-failures: a pair at η 0
    /// (d₁ = 1.5 m g) flew a 0.590-m sink in M1, a pair at η 0.5 (d₁ = 1.2 m g) 0.230 m.
    #[test]
    fn the_shipped_loop_predicts_the_measured_sinks() {
        let (auth, m) = hexa();
        let w = m.mass_kg * m.gravity_mps2;
        let p = SinkPredictor::new(m, &auth);
        let at =
            |x: f64| p.predict(&Vector4::new(x * w, 0.0, 0.0, 0.0), auth.m1.acai(&Vector4::new(x * w, 0.0, 0.0, 0.0)));
        let [s1, s2] = at(1.5);
        assert!((s1 - 0.596).abs() < 0.01 && s1 == s2, "{s1} {s2}");
        assert!((at(1.2)[0] - 0.231).abs() < 0.01, "{:?}", at(1.2));
        // The table agrees with the simulation it was built from, between its points too.
        for x in [1.013, 1.2345, 1.5, 1.987] {
            let direct = predicted_sink(&m, x * w, Some(f64::INFINITY)).sink_m;
            assert!((at(x)[0] - direct).abs() < 1e-3, "{x}: {:?} against {direct}", at(x));
        }
    }

    /// A thrust Ω cannot give clamps the loop: more sink, and M2 (yaw free) keeps more thrust.
    /// At τz = 0.5 N·m, M1 must slow the cw rotors by 10 τz in all (k_μ 0.1): 36.75 − 5 =
    /// 31.75 N is left; M2 ignores yaw and keeps 36.75 N.
    #[test]
    fn omega_clamps_the_thrust_and_m2_keeps_more() {
        let (auth, m) = hexa();
        let w = m.mass_kg * m.gravity_mps2;
        let d = Vector4::new(20.0, 0.0, 0.0, 0.5);
        assert!((auth.m1.thrust_reach().max_thrust_at(&d).expect("reachable") - 31.75).abs() < 1e-9);
        assert!(
            (auth.m2.thrust_reach().max_thrust_at(&Vector3::new(20.0, 0.0, 0.0)).expect("reachable") - 36.75).abs()
                < 1e-9
        );
        // A roll torque beyond what the rotors can make: no thrust reaches it.
        assert_eq!(auth.m1.thrust_reach().max_thrust_at(&Vector4::new(20.0, 5.0, 0.0, 0.0)), None);
        // d₁ = 1.5 m g asks for a 24.6-N peak; at τz = 1.325 N·m M1 has 23.5 N: it recovers
        // later and deeper (0.81 m), while M2 flies the unclamped 0.60 m.
        let p = SinkPredictor::new(m, &auth);
        let d = Vector4::new(1.5 * w, 0.0, 0.0, 1.325);
        let [s1, s2] = p.predict(&d, auth.m1.acai(&d));
        assert!((s1 - 0.81).abs() < 0.01 && (s2 - 0.596).abs() < 0.01, "{s1} {s2}");
        // Less thrust than d₁ at the trim (τz = 2: 16.75 N): no hold at all, the cap.
        let d = Vector4::new(1.5 * w, 0.0, 0.0, 2.0);
        assert_eq!(p.predict(&d, auth.m1.acai(&d))[0], SINK_CAP_M);
        // Beyond the table (d₁ = 2.2 m g) the simulation runs: M2 at ΣK as the table would.
        let d = Vector4::new(2.2 * w, 0.0, 0.0, 0.0);
        let free = predicted_sink(&m, d[0], Some(f64::INFINITY)).sink_m;
        let [s1, s2] = p.predict(&d, auth.m1.acai(&d));
        assert!((s1 - free).abs() < 1e-9 && (s2 - free).abs() < 1e-9, "{s1} {s2} against {free}");
    }

    /// The facet walk's thrust is Ω's edge along the thrust axis: ρ is 0 there and positive
    /// just below, for torques all round.
    #[test]
    fn the_thrust_left_is_on_omegas_boundary() {
        let (auth, _) = hexa();
        for k in 0..12 {
            let a = f64::from(k) * 0.5;
            let d = Vector4::new(15.0, 0.8 * a.cos(), 0.8 * a.sin(), 0.3 * (2.0 * a).sin());
            let t = auth.m1.thrust_reach().max_thrust_at(&d).expect("reachable");
            let at = |u: f64| auth.m1.acai(&Vector4::new(u, d[1], d[2], d[3]));
            assert!(at(t).abs() < 1e-9 && at(t - 0.01) > 0.0 && at(t + 0.01) < 0.0, "{d:?}: {t}");
        }
    }
}
