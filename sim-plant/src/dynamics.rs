//! Nonlinear 6-DoF rigid body: NED position and velocity, unit quaternion (body → NED) and
//! body rates, integrated with fixed-step RK4.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidBodyState {
    /// Position, NED (z down), m.
    pub position: Vector3<f64>,
    /// Velocity, NED, m/s.
    pub velocity: Vector3<f64>,
    /// Attitude, body → NED.
    pub attitude: UnitQuaternion<f64>,
    /// Body rates [p, q, r], rad/s.
    pub rates: Vector3<f64>,
}

/// What acts on the body during one step (held constant over the step).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Loads {
    pub mass_kg: f64,
    pub inertia: Matrix3<f64>,
    pub inertia_inv: Matrix3<f64>,
    /// Force in the body frame excluding gravity and drag, N.
    pub force_body: Vector3<f64>,
    /// Torque in the body frame excluding drag and gyroscopic terms, N·m.
    pub torque_body: Vector3<f64>,
    /// Extra force in NED (payload weight offset etc.), N.
    pub force_ned: Vector3<f64>,
    pub gravity_mps2: f64,
    /// Air velocity (NED), m/s, and linear drag N/(m/s).
    pub wind_ned: Vector3<f64>,
    pub drag: f64,
    pub rotational_drag: Vector3<f64>,
}

#[derive(Debug, Clone, Copy)]
struct Deriv {
    dp: Vector3<f64>,
    dv: Vector3<f64>,
    dq: Quaternion<f64>,
    dw: Vector3<f64>,
}

fn derivative(s: &RigidBodyState, q: &Quaternion<f64>, l: &Loads) -> Deriv {
    let att = UnitQuaternion::new_unchecked(*q);
    let f = att * l.force_body + l.force_ned + Vector3::new(0.0, 0.0, l.mass_kg * l.gravity_mps2)
        - l.drag * (s.velocity - l.wind_ned);
    let w = s.rates;
    let tau = l.torque_body - l.rotational_drag.component_mul(&w) - w.cross(&(l.inertia * w));
    let omega = Quaternion::new(0.0, w.x, w.y, w.z);
    Deriv { dp: s.velocity, dv: f / l.mass_kg, dq: q * omega * 0.5, dw: l.inertia_inv * tau }
}

/// One RK4 step of length `dt`.
pub fn rk4_step(s: &RigidBodyState, l: &Loads, dt: f64) -> RigidBodyState {
    let add = |s: &RigidBodyState, q: &Quaternion<f64>, d: &Deriv, h: f64| {
        (
            RigidBodyState {
                position: s.position + d.dp * h,
                velocity: s.velocity + d.dv * h,
                attitude: s.attitude,
                rates: s.rates + d.dw * h,
            },
            q + d.dq * h,
        )
    };
    let q0 = *s.attitude.quaternion();
    let k1 = derivative(s, &q0, l);
    let (s2, q2) = add(s, &q0, &k1, dt / 2.0);
    let k2 = derivative(&s2, &q2, l);
    let (s3, q3) = add(s, &q0, &k2, dt / 2.0);
    let k3 = derivative(&s3, &q3, l);
    let (s4, q4) = add(s, &q0, &k3, dt);
    let k4 = derivative(&s4, &q4, l);
    let w = dt / 6.0;
    let q = q0 + (k1.dq + k2.dq * 2.0 + k3.dq * 2.0 + k4.dq) * w;
    RigidBodyState {
        position: s.position + (k1.dp + k2.dp * 2.0 + k3.dp * 2.0 + k4.dp) * w,
        velocity: s.velocity + (k1.dv + k2.dv * 2.0 + k3.dv * 2.0 + k4.dv) * w,
        attitude: UnitQuaternion::from_quaternion(q),
        rates: s.rates + (k1.dw + k2.dw * 2.0 + k3.dw * 2.0 + k4.dw) * w,
    }
}

/// Roll, pitch, yaw (ZYX Euler angles), rad.
pub fn euler(q: &UnitQuaternion<f64>) -> [f64; 3] {
    let (r, p, y) = q.euler_angles();
    [r, p, y]
}

/// Angle between body z and NED z, rad.
pub fn tilt(q: &UnitQuaternion<f64>) -> f64 {
    tilt_of_cos(cos_tilt(q))
}

/// cos of [`tilt`]: the NED z component of body z. Cheap where acos is not (near 1).
pub fn cos_tilt(q: &UnitQuaternion<f64>) -> f64 {
    (q * Vector3::z()).z
}

/// [`tilt`] from its cosine, rad.
pub fn tilt_of_cos(c: f64) -> f64 {
    c.clamp(-1.0, 1.0).acos()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn loads(force_body: Vector3<f64>, torque: Vector3<f64>) -> Loads {
        let j = Matrix3::from_diagonal(&Vector3::new(0.04, 0.05, 0.06));
        Loads {
            mass_kg: 1.5,
            inertia: j,
            inertia_inv: j.try_inverse().expect("inertia"),
            force_body,
            torque_body: torque,
            force_ned: Vector3::zeros(),
            gravity_mps2: 9.8,
            wind_ned: Vector3::zeros(),
            drag: 0.0,
            rotational_drag: Vector3::zeros(),
        }
    }

    fn hover() -> RigidBodyState {
        RigidBodyState {
            position: Vector3::new(0.0, 0.0, -1.0),
            velocity: Vector3::zeros(),
            attitude: UnitQuaternion::identity(),
            rates: Vector3::zeros(),
        }
    }

    #[test]
    fn free_fall_matches_closed_form() {
        let mut s = hover();
        let l = loads(Vector3::zeros(), Vector3::zeros());
        for _ in 0..1000 {
            s = rk4_step(&s, &l, 0.001);
        }
        assert!((s.position.z - (-1.0 + 0.5 * 9.8)).abs() < 1e-9);
    }

    #[test]
    fn hover_thrust_balances_gravity() {
        let mut s = hover();
        let l = loads(Vector3::new(0.0, 0.0, -1.5 * 9.8), Vector3::zeros());
        for _ in 0..1000 {
            s = rk4_step(&s, &l, 0.001);
        }
        assert!((s.position.z + 1.0).abs() < 1e-12);
    }

    #[test]
    fn constant_roll_torque_spins_up() {
        let mut s = hover();
        let l = loads(Vector3::zeros(), Vector3::new(0.004, 0.0, 0.0));
        for _ in 0..100 {
            s = rk4_step(&s, &l, 0.001);
        }
        // α = τ/J = 0.1 rad/s², φ = α t²/2 at t = 0.1 s.
        assert!((s.rates.x - 0.01).abs() < 1e-12);
        assert!((euler(&s.attitude)[0] - 0.0005).abs() < 1e-9);
        assert!((s.attitude.norm() - 1.0).abs() < 1e-12);
    }
}
