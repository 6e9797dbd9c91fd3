//! The flight controller under test: cascaded PID (altitude; attitude angle → rate →
//! torque), the degraded M2 (yaw given up) and M3 (level only, controlled descent) laws,
//! and control allocation.

use hil_harness::Airframe;
use hil_harness::config::scenario::{Allocation, ControllerParams};
use monitor::Mode;
use monitor::linalg::wrap_angle;
use nalgebra::{Vector3, Vector4};

use crate::allocation::{AllocationError, Allocator, Thrusts};

/// What the controller sees of the vehicle: the measured outputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sensed {
    /// Altitude, m (up).
    pub altitude_m: f64,
    /// Vertical speed, m/s (up).
    pub climb_mps: f64,
    /// Roll, pitch, yaw, rad.
    pub euler: [f64; 3],
    /// Body rates, rad/s.
    pub rates: [f64; 3],
}

/// The controller's output for one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// Demanded [thrust, τx, τy, τz] before allocation.
    pub u_demand: Vector4<f64>,
    /// Commanded thrusts after allocation and clipping.
    pub f_cmd: Thrusts,
    /// u = B_f f_cmd: what the allocation actually commands (the observer's input).
    pub u_cmd: Vector4<f64>,
    pub saturated: bool,
}

#[derive(Debug, Clone)]
pub struct FlightController {
    p: ControllerParams,
    dt: f64,
    mass_kg: f64,
    gravity: f64,
    inertia: Vector3<f64>,
    max_collective: f64,
    allocator: Allocator,
    altitude_ref: f64,
    yaw_ref: f64,
    mode: Mode,
    i_altitude: f64,
    i_rate: Vector3<f64>,
    last_rates: Option<Vector3<f64>>,
    /// The collective demand was out of reach last cycle.
    collective_saturated: bool,
}

impl FlightController {
    pub fn new(
        airframe: &Airframe,
        params: ControllerParams,
        dt: f64,
        altitude_ref: f64,
        yaw_ref: f64,
    ) -> Result<Self, AllocationError> {
        let allocator = Allocator::new(&airframe.effectiveness(), &airframe.max_thrust(), airframe.n_rotors())?;
        Ok(FlightController {
            p: params,
            dt,
            mass_kg: airframe.mass_kg,
            gravity: airframe.gravity_mps2,
            inertia: Vector3::from(airframe.inertia_kgm2),
            max_collective: airframe.max_thrust().iter().sum(),
            allocator,
            altitude_ref,
            yaw_ref,
            mode: Mode::M1,
            i_altitude: 0.0,
            i_rate: Vector3::zeros(),
            last_rates: None,
            collective_saturated: false,
        })
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn allocator(&self) -> &Allocator {
        &self.allocator
    }

    /// Switch the control law. Entering M1 again holds the current heading instead of
    /// turning back to the old one.
    pub fn set_mode(&mut self, mode: Mode, yaw_now: f64) {
        if mode == self.mode {
            return;
        }
        if mode == Mode::M1 {
            self.yaw_ref = yaw_now;
        } else {
            self.i_rate.z = 0.0;
        }
        self.mode = mode;
    }

    /// The thrusts that hold a level hover with the nominal airframe (the initial condition).
    pub fn hover_command(&self) -> Command {
        let u = Vector4::new(self.mass_kg * self.gravity, 0.0, 0.0, 0.0);
        let a = self.allocator.pseudo_inverse(Mode::M1, &u);
        Command { u_demand: u, f_cmd: a.f, u_cmd: self.allocator.wrench(&a.f), saturated: a.saturated }
    }

    /// One control cycle.
    pub fn update(&mut self, s: &Sensed) -> Command {
        let p = &self.p;
        let dt = self.dt;
        // Anti-windup: integrators are clamped to their limits, and freeze while the
        // collective itself is out of reach. A single clipped rotor does not freeze them:
        // a dead rotor clips for good and the trim must still be found.
        let integrate = !self.collective_saturated;

        // Altitude: PID on height in M1/M2; a climb-rate loop for the descent in M3/landing.
        let a_cmd = match self.mode {
            Mode::M1 | Mode::M2 => {
                let e = self.altitude_ref - s.altitude_m;
                if integrate {
                    self.i_altitude =
                        (self.i_altitude + p.altitude_ki * e * dt).clamp(-p.altitude_i_limit, p.altitude_i_limit);
                }
                // Derivative on the measured climb rate, not on the error.
                p.altitude_kp * e + self.i_altitude - p.altitude_kd * s.climb_mps
            }
            Mode::M3 | Mode::Land => self.i_altitude + p.altitude_kd * (-p.descent_rate_mps - s.climb_mps),
        };
        let (sr, cr) = s.euler[0].sin_cos();
        let (sp, cp) = s.euler[1].sin_cos();
        let tilt_cos = (cr * cp).max(0.5);
        let raw_thrust = self.mass_kg * (self.gravity + a_cmd) / tilt_cos;
        let thrust = raw_thrust.clamp(0.0, self.max_collective);
        self.collective_saturated = thrust != raw_thrust;

        // Reduced attitude: g_b, the down direction in body axes, evolves as ġ = −ω × g, so
        // a spinning vehicle (M2) needs the yaw-rate terms to make ġ_xy = −k g_xy. At r = 0
        // this is the usual rate setpoint −k·(φ, θ) for small angles.
        let rates = Vector3::from(s.rates);
        let lim = p.max_rate_radps;
        let (gx, gy) = (-sp, sr * cp);
        let r = s.rates[2];
        let mut rate_sp = Vector3::new(
            (-p.angle_kp * gy + r * gx).clamp(-lim, lim),
            (p.angle_kp * gx + r * gy).clamp(-lim, lim),
            0.0,
        );
        if self.mode == Mode::M1 {
            rate_sp.z = (p.yaw_kp * wrap_angle(self.yaw_ref - s.euler[2])).clamp(-lim, lim);
        }
        let e_rate = rate_sp - rates;
        // Derivative on the measurement, not on the error: no kick on setpoint steps.
        let d_rate = self.last_rates.map_or(Vector3::zeros(), |last| (rates - last) / dt);
        self.last_rates = Some(rates);
        if integrate {
            let l = p.rate_i_limit;
            self.i_rate.x = (self.i_rate.x + p.rate_ki * e_rate.x * dt).clamp(-l, l);
            self.i_rate.y = (self.i_rate.y + p.rate_ki * e_rate.y * dt).clamp(-l, l);
            if self.mode == Mode::M1 {
                self.i_rate.z = (self.i_rate.z + p.yaw_rate_ki * e_rate.z * dt).clamp(-l, l);
            }
        }
        let alpha = Vector3::new(
            p.rate_kp * e_rate.x + self.i_rate.x - p.rate_kd * d_rate.x,
            p.rate_kp * e_rate.y + self.i_rate.y - p.rate_kd * d_rate.y,
            if self.mode == Mode::M1 { p.yaw_rate_kp * e_rate.z + self.i_rate.z } else { 0.0 },
        );
        // Gyroscopic feed-forward ω × Jω: large once the vehicle spins.
        let torque = self.inertia.component_mul(&alpha) + rates.cross(&self.inertia.component_mul(&rates));
        let u = Vector4::new(thrust, torque.x, torque.y, torque.z);

        let a = match p.allocation {
            Allocation::Pinv => self.allocator.pseudo_inverse(self.mode, &u),
            Allocation::Qp => self.allocator.qp(self.mode, &u),
            Allocation::PinvQp => {
                let a = self.allocator.pseudo_inverse(self.mode, &u);
                if a.saturated { self.allocator.qp(self.mode, &u) } else { a }
            }
        };
        Command { u_demand: u, f_cmd: a.f, u_cmd: self.allocator.wrench(&a.f), saturated: a.saturated }
    }
}
