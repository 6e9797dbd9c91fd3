//! The simulated airframe: rigid body, rotors with motor lag and efficiency, payload,
//! battery, wind, ground contact and noisy, biased, delayed sensors.

use hil_harness::config::scenario::{FaultKind, PlantParams, SensorParams};
use hil_harness::{Airframe, MAX_ROTORS, Scenario};
use nalgebra::{Matrix3, SMatrix, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;

use crate::allocation::Thrusts;
use crate::controller::Sensed;
use crate::dynamics::{Loads, RigidBodyState, euler, rk4_step, tilt};

/// Ground contact so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Contact {
    #[default]
    Airborne,
    /// On the ground after a gentle touchdown.
    Landed,
    /// Hit the ground too fast or too tilted.
    Crashed,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Payload {
    mass_kg: f64,
    offset_m: Vector3<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Battery {
    start_s: f64,
    drain_per_s: f64,
    min_scale: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Wind {
    mean: Vector3<f64>,
    gust_sigma: f64,
    gust_tau: f64,
    gust: Vector3<f64>,
}

/// The plant's state and parameters.
#[derive(Debug, Clone)]
pub struct Plant {
    airframe: Airframe,
    /// B_f of the airframe, computed once: it is fixed for a run (faults act through η).
    effectiveness: SMatrix<f64, 4, MAX_ROTORS>,
    params: PlantParams,
    sensors: SensorParams,
    dt: f64,
    t: f64,
    pub body: RigidBodyState,
    /// Actual rotor thrusts (after lag, clamp and efficiency), N.
    thrust: Thrusts,
    /// Commanded thrust after motor lag, before efficiency and battery, N.
    motor: Thrusts,
    efficiency: [f64; MAX_ROTORS],
    payload: Option<Payload>,
    battery: Option<Battery>,
    wind: Option<Wind>,
    extra_force: Vector3<f64>,
    extra_torque: Vector3<f64>,
    sensor_bias: [f64; 4],
    sensor_noise_scale: [f64; 4],
    contact: Contact,
    /// Sensor delay line (allocated once).
    delay: Vec<Sensed>,
    delay_head: usize,
    noise_rng: Pcg64Mcg,
    wind_rng: Pcg64Mcg,
    /// Per-step constants: the motor lag's factor, and mass, inertia and its inverse (they
    /// change only with the payload).
    motor_alpha: f64,
    mass: MassProperties,
    /// Euler angles of `truth_of`: the sensors' truth, reused by the cycle's output.
    truth_euler: [f64; 3],
    truth_of: UnitQuaternion<f64>,
}

#[derive(Debug, Clone, Copy)]
struct MassProperties {
    mass_kg: f64,
    inertia: Matrix3<f64>,
    inertia_inv: Matrix3<f64>,
}

impl MassProperties {
    fn of(airframe: &Airframe, payload: Option<Payload>) -> Self {
        let j0 = Matrix3::from_diagonal(&Vector3::from(airframe.inertia_kgm2));
        let (mass_kg, inertia) = match payload {
            Some(p) => {
                let r = p.offset_m;
                (
                    airframe.mass_kg + p.mass_kg,
                    j0 + p.mass_kg * (Matrix3::identity() * r.norm_squared() - r * r.transpose()),
                )
            }
            None => (airframe.mass_kg, j0),
        };
        MassProperties { mass_kg, inertia, inertia_inv: inertia.try_inverse().unwrap_or(Matrix3::zeros()) }
    }
}

impl Plant {
    /// Hovering at the scenario's initial altitude, level, at its initial heading, with
    /// rotors at `hover_thrust`.
    pub fn new(s: &Scenario, hover_thrust: &Thrusts) -> Self {
        let (airframe, params, sensors, dt, seed) = (&s.airframe, s.plant, s.sensors, s.dt(), s.seed);
        let (altitude_m, yaw_rad) = (s.initial.altitude_m, s.initial.yaw_deg.to_radians());
        let body = RigidBodyState {
            position: Vector3::new(0.0, 0.0, -altitude_m),
            velocity: Vector3::zeros(),
            attitude: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad),
            rates: Vector3::zeros(),
        };
        let mut plant = Plant {
            airframe: airframe.clone(),
            effectiveness: airframe.effectiveness(),
            params,
            sensors,
            dt,
            t: 0.0,
            body,
            thrust: *hover_thrust,
            motor: *hover_thrust,
            efficiency: [1.0; MAX_ROTORS],
            payload: None,
            battery: None,
            wind: None,
            extra_force: Vector3::zeros(),
            extra_torque: Vector3::zeros(),
            sensor_bias: sensors.bias,
            sensor_noise_scale: [1.0; 4],
            contact: Contact::Airborne,
            delay: Vec::new(),
            delay_head: 0,
            // Independent streams: adding gusts does not change the sensor noise draws.
            noise_rng: Pcg64Mcg::seed_from_u64(seed),
            wind_rng: Pcg64Mcg::seed_from_u64(seed ^ 0x5749_4e44),
            motor_alpha: 1.0 - (-dt / params.motor_time_constant_s).exp(),
            mass: MassProperties::of(airframe, None),
            truth_euler: euler(&body.attitude),
            truth_of: body.attitude,
        };
        let first = plant.true_outputs();
        plant.delay = vec![first; sensors.delay_cycles as usize + 1];
        plant
    }

    pub fn time_s(&self) -> f64 {
        self.t
    }

    pub fn contact(&self) -> Contact {
        self.contact
    }

    pub fn thrust(&self) -> &Thrusts {
        &self.thrust
    }

    pub fn efficiency(&self) -> &[f64; MAX_ROTORS] {
        &self.efficiency
    }

    pub fn altitude_m(&self) -> f64 {
        -self.body.position.z
    }

    pub fn tilt_deg(&self) -> f64 {
        tilt(&self.body.attitude).to_degrees()
    }

    pub fn battery_scale(&self) -> f64 {
        self.battery.map_or(1.0, |b| (1.0 - b.drain_per_s * (self.t - b.start_s)).max(b.min_scale))
    }

    /// Apply a fault now. Values were validated with the scenario.
    pub fn apply_fault(&mut self, fault: &FaultKind) {
        match *fault {
            FaultKind::Rotor { rotor, efficiency } => {
                if (1..=self.airframe.n_rotors()).contains(&rotor) {
                    self.efficiency[rotor - 1] = efficiency;
                }
            }
            FaultKind::Payload { mass_kg, offset_m, attach } => {
                self.payload = attach.then_some(Payload { mass_kg, offset_m: Vector3::from(offset_m) });
                self.mass = MassProperties::of(&self.airframe, self.payload);
            }
            FaultKind::Battery { drain_per_s, min_scale } => {
                self.battery = Some(Battery { start_s: self.t, drain_per_s, min_scale });
            }
            FaultKind::Wind { velocity_mps, gust_mps, gust_tau_s } => {
                let gust = self.wind.map_or(Vector3::zeros(), |w| w.gust);
                self.wind =
                    Some(Wind { mean: Vector3::from(velocity_mps), gust_sigma: gust_mps, gust_tau: gust_tau_s, gust });
            }
            FaultKind::Sensor { channel, bias, noise_scale } => {
                self.sensor_bias[channel.index()] = self.sensors.bias[channel.index()] + bias;
                self.sensor_noise_scale[channel.index()] = noise_scale;
            }
            // The virtual ESCs' business (HIL); the simulated motors report no RPM.
            FaultKind::EscNoise { .. }
            | FaultKind::EscThermal { .. }
            | FaultKind::EscStall { .. }
            | FaultKind::EscWrong { .. }
            | FaultKind::EscStuck { .. } => {}
            FaultKind::Disturbance { force_n, torque_nm } => {
                self.extra_force = Vector3::from(force_n);
                self.extra_torque = Vector3::from(torque_nm);
            }
        }
    }

    /// Roll, pitch, yaw of the body now, rad.
    pub fn euler(&self) -> [f64; 3] {
        if self.truth_of == self.body.attitude { self.truth_euler } else { euler(&self.body.attitude) }
    }

    fn true_outputs(&mut self) -> Sensed {
        let e = euler(&self.body.attitude);
        (self.truth_euler, self.truth_of) = (e, self.body.attitude);
        Sensed {
            altitude_m: -self.body.position.z,
            climb_mps: -self.body.velocity.z,
            euler: e,
            rates: self.body.rates.into(),
        }
    }

    fn noise(&mut self, sigma: f64) -> f64 {
        let n: f64 = StandardNormal.sample(&mut self.noise_rng);
        sigma * n
    }

    /// One plant step of `dt` with commanded thrusts `f_cmd`; returns the measured outputs
    /// at the end of the step (after the sensor delay).
    pub fn step(&mut self, f_cmd: &Thrusts) -> Sensed {
        let scale = self.battery_scale();
        // First-order motor lag, exact for a step held over dt.
        let alpha = self.motor_alpha;
        let n = self.airframe.n_rotors();
        for i in 0..MAX_ROTORS {
            if i >= n {
                self.motor[i] = 0.0;
                self.thrust[i] = 0.0;
                continue;
            }
            let target = f_cmd[i].clamp(0.0, self.airframe.rotors[i].max_thrust_n);
            let target = if target.is_finite() { target } else { 0.0 };
            self.motor[i] += alpha * (target - self.motor[i]);
            // A sagging battery gives less thrust for the same command, up to a lower maximum:
            // to the controller it looks like added weight (seed §5.2).
            self.thrust[i] = self.motor[i] * self.efficiency[i] * scale;
        }
        self.integrate()
    }

    /// HIL: one step with rotor thrusts measured on real or virtual ESCs (RPM through the
    /// motor's curve). The motors' own lag is in the measurement, and propulsor faults
    /// reach the plant through it, so neither lag, efficiency nor battery is applied here.
    pub fn step_measured(&mut self, thrust: &Thrusts) -> Sensed {
        let n = self.airframe.n_rotors();
        for i in 0..MAX_ROTORS {
            let t = if i < n { thrust[i].clamp(0.0, self.airframe.rotors[i].max_thrust_n) } else { 0.0 };
            self.thrust[i] = if t.is_finite() { t } else { 0.0 };
            self.motor[i] = self.thrust[i];
        }
        self.integrate()
    }

    /// Rigid body, ground contact and sensors over one step, from `self.thrust`.
    fn integrate(&mut self) -> Sensed {
        let dt = self.dt;
        let u = self.effectiveness * self.thrust;
        let MassProperties { mass_kg: mass, inertia, inertia_inv } = self.mass;
        let payload_torque = match self.payload {
            Some(p) => {
                // The payload's weight acts at its offset: a torque about the CoG in the body frame.
                let w_body =
                    self.body.attitude.inverse() * Vector3::new(0.0, 0.0, p.mass_kg * self.airframe.gravity_mps2);
                p.offset_m.cross(&w_body)
            }
            None => Vector3::zeros(),
        };
        let wind = match self.wind.as_mut() {
            Some(w) => {
                // Gusts: first-order Gauss–Markov process with stationary 1σ = gust_sigma.
                let a = (-dt / w.gust_tau).exp();
                let s = w.gust_sigma * (1.0 - a * a).sqrt();
                for k in 0..3 {
                    let n: f64 = StandardNormal.sample(&mut self.wind_rng);
                    w.gust[k] = a * w.gust[k] + s * n;
                }
                w.mean + w.gust
            }
            None => Vector3::zeros(),
        };
        let loads = Loads {
            mass_kg: mass,
            inertia,
            inertia_inv,
            force_body: Vector3::new(0.0, 0.0, -u[0]) + self.extra_force,
            torque_body: Vector3::new(u[1], u[2], u[3]) + payload_torque + self.extra_torque,
            force_ned: Vector3::zeros(),
            gravity_mps2: self.airframe.gravity_mps2,
            wind_ned: wind,
            drag: self.params.drag_n_per_mps,
            rotational_drag: Vector3::from(self.params.rotational_drag_nm_per_radps),
        };
        if self.contact != Contact::Crashed {
            self.body = rk4_step(&self.body, &loads, dt);
            self.ground_contact();
        }
        self.t += dt;
        self.measure()
    }

    /// No fall through z = 0: classify the touchdown, then stop on the ground.
    fn ground_contact(&mut self) {
        if self.body.position.z < 0.0 {
            if self.contact == Contact::Landed && self.body.position.z < -0.05 {
                self.contact = Contact::Airborne;
            }
            return;
        }
        let sink = self.body.velocity.z;
        if self.contact == Contact::Airborne
            && (sink > self.params.crash_speed_mps || self.tilt_deg() > self.params.crash_tilt_deg)
        {
            self.contact = Contact::Crashed;
        } else if self.contact == Contact::Airborne {
            self.contact = Contact::Landed;
        }
        self.body.position.z = 0.0;
        self.body.velocity = Vector3::zeros();
        if self.contact == Contact::Crashed {
            self.body.rates = Vector3::zeros();
        } else {
            // Resting on its legs: no tumbling, yaw may still turn.
            let (_, _, yaw) = self.body.attitude.euler_angles();
            self.body.attitude = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
            self.body.rates = Vector3::new(0.0, 0.0, self.body.rates.z);
        }
    }

    /// Sensors: truth + bias + noise, through the delay line.
    fn measure(&mut self) -> Sensed {
        let truth = self.true_outputs();
        let s = self.sensors;
        let k = self.sensor_noise_scale;
        let mut m = truth;
        if s.noise_altitude_m != 0.0
            || s.noise_vertical_speed_mps != 0.0
            || s.noise_angle_rad != 0.0
            || s.noise_rate_radps != 0.0
        {
            m.altitude_m += self.sensor_bias[0] + self.noise(s.noise_altitude_m * k[0]);
            m.climb_mps += self.noise(s.noise_vertical_speed_mps * k[0]);
            for i in 0..3 {
                m.euler[i] += self.sensor_bias[1 + i] + self.noise(s.noise_angle_rad * k[1 + i]);
            }
            for i in 0..3 {
                m.rates[i] += self.noise(s.noise_rate_radps);
            }
        } else {
            // Exact sensors draw nothing (σ·n is zero for every n, and the stream is the
            // sensors' own): the biases only. Only the sign of a zero reading can differ from
            // adding ±0 (a −0.0 climb stays −0.0); no arithmetic downstream sees it.
            m.altitude_m += self.sensor_bias[0];
            for i in 0..3 {
                m.euler[i] += self.sensor_bias[1 + i];
            }
        }
        if self.contact == Contact::Landed && truth.altitude_m <= 0.0 {
            m.climb_mps = 0.0;
        }
        let n = self.delay.len();
        self.delay[self.delay_head] = m;
        self.delay_head = (self.delay_head + 1) % n;
        self.delay[self.delay_head % n]
    }
}
