//! The closed loop a grid point is simulated on (Algorithm 1, step 8): the base scenario,
//! the model's controller forced, and the plant, nonlinear or the seed's linear model (3).

use hil_harness::config::scenario::SensorParams;
use hil_harness::{Airframe, MAX_ROTORS, Scenario};
use monitor::Model;
use nalgebra::{SMatrix, Vector4};

use super::error::ThresholdError;
use super::grid::disturbance_fault;
use super::stability::{Judge, Observed, Outcome, StabilityCriterion};
use crate::allocation::Thrusts;
use crate::closed_loop::{PlantLoop, SimError};
use crate::controller::{FlightController, Sensed};
use crate::plant::Contact;

/// Which plant the closed loop runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PlantModel {
    /// The bench's plant: nonlinear 6-DoF rigid body, motor lag, drag (as `bench sim`).
    #[default]
    Nonlinear,
    /// The seed's linear model (3): double integrators ẍ = M⁻¹(u − d), u = B_f f, no lag.
    Linear,
}

/// Everything a threshold run needs besides the grid.
#[derive(Debug, Clone)]
pub struct ThresholdSetup {
    /// Airframe, rate, plant, sensor and controller settings (faults and expectations are
    /// ignored). The controller's mode is forced to the model's.
    pub base: Scenario,
    pub model: Model,
    pub plant_model: PlantModel,
    pub criterion: StabilityCriterion,
}

/// The sensors of a threshold run when no scenario gives them: exact, so that each point
/// is a pure function of d.
pub fn exact_sensors() -> SensorParams {
    SensorParams {
        noise_altitude_m: 0.0,
        noise_vertical_speed_mps: 0.0,
        noise_angle_rad: 0.0,
        noise_rate_radps: 0.0,
        bias: [0.0; 4],
        delay_cycles: 0,
    }
}

/// A base scenario for an airframe: bench defaults, hover at 1 m (the seed's h_c), exact
/// sensors, at `rate_hz`.
pub fn default_base(airframe: Airframe, airframe_path: std::path::PathBuf, rate_hz: u32) -> Scenario {
    Scenario {
        name: format!("threshold-{}", airframe.name),
        path: airframe_path.clone(),
        airframe_path,
        airframe,
        duration_s: 3.0,
        rate_hz,
        seed: 0,
        initial: Default::default(),
        plant: Default::default(),
        sensors: exact_sensors(),
        controller: Default::default(),
        observer: Default::default(),
        monitor: Default::default(),
        faults: Vec::new(),
        expect: Vec::new(),
        can: None,
        assess: None,
        warnings: Vec::new(),
    }
}

impl ThresholdSetup {
    pub fn new(
        mut base: Scenario,
        model: Model,
        plant_model: PlantModel,
        criterion: StabilityCriterion,
    ) -> Result<Self, ThresholdError> {
        if !(250..=10_000).contains(&base.rate_hz) {
            return Err(ThresholdError::Rate(base.rate_hz));
        }
        if !(criterion.horizon_s.is_finite() && criterion.horizon_s > 0.0 && criterion.horizon_s <= 600.0) {
            return Err(ThresholdError::Horizon(criterion.horizon_s));
        }
        base.faults.clear();
        base.expect.clear();
        base.duration_s = criterion.horizon_s;
        // The monitor never switches: the run forces the model's mode every cycle.
        base.controller.switching = true;
        base.controller.altitude_ref_m = None;
        if model == Model::M3 {
            // High enough that the descent stays airborne over the horizon even at the
            // largest sink rate that is not yet divergence.
            base.initial.altitude_m +=
                (base.controller.descent_rate_mps + criterion.max_climb_error_mps) * criterion.horizon_s + 1.0;
        }
        // Fails early (e.g. a singular allocation) rather than at every point.
        PlantLoop::new(&base)?;
        Ok(ThresholdSetup { base, model, plant_model, criterion })
    }

    fn cycles(&self) -> u64 {
        (self.criterion.horizon_s * f64::from(self.base.rate_hz)).round().max(1.0) as u64
    }

    fn judge(&self) -> Judge {
        let s = &self.base;
        Judge::new(
            self.criterion,
            self.model.mode(),
            s.initial.altitude_m,
            s.controller.descent_rate_mps,
            s.initial.yaw_deg.to_radians(),
            s.rate_hz,
        )
    }

    /// Simulate the closed loop at one disturbance: the verdict and the cycles it took.
    pub fn simulate(&self, d: &Vector4<f64>) -> Result<(Outcome, u32), SimError> {
        match self.plant_model {
            PlantModel::Nonlinear => self.simulate_nonlinear(d),
            PlantModel::Linear => self.simulate_linear(d),
        }
    }

    fn simulate_nonlinear(&self, d: &Vector4<f64>) -> Result<(Outcome, u32), SimError> {
        let fault = disturbance_fault(d, &self.base.airframe);
        let mode = self.model.mode();
        let mut plant = PlantLoop::new(&self.base)?;
        let mut judge = self.judge();
        let n = self.cycles();
        for k in 0..n {
            let faults = if k == 0 { std::slice::from_ref(&fault) } else { &[] };
            let out = plant.cycle(k, faults, Some(mode));
            let o = Observed {
                altitude_m: -out.position_ned[2],
                climb_mps: -out.velocity_ned[2],
                euler: out.euler,
                rates: out.rates,
                cos_tilt: out.cos_tilt(),
                grounded: out.contact != Contact::Airborne,
            };
            if let Some(v) = judge.step(out.t_s, &o) {
                return Ok((v, (k + 1) as u32));
            }
        }
        Ok((judge.at_horizon(), n as u32))
    }

    /// Model (3): x = [h, φ, θ, ψ] with ẍ = M⁻¹(u − d) (altitude up), M = diag(m, J), and
    /// u = B_f f from the same controller and allocation. Exact for inputs held over dt.
    fn simulate_linear(&self, d: &Vector4<f64>) -> Result<(Outcome, u32), SimError> {
        let s = &self.base;
        let a = &s.airframe;
        let dt = s.dt();
        let yaw0 = s.initial.yaw_deg.to_radians();
        let mut ctl = FlightController::new(a, s.controller, dt, s.initial.altitude_m, yaw0)?;
        ctl.set_mode(self.model.mode(), yaw0);
        let b: SMatrix<f64, 4, MAX_ROTORS> = a.effectiveness();
        let mass = [a.mass_kg, a.inertia_kgm2[0], a.inertia_kgm2[1], a.inertia_kgm2[2]];
        let mut x = [s.initial.altitude_m, 0.0, 0.0, yaw0];
        let mut v = [0.0; 4];
        let mut judge = self.judge();
        let n = self.cycles();
        for k in 0..n {
            let sensed =
                Sensed { altitude_m: x[0], climb_mps: v[0], euler: [x[1], x[2], x[3]], rates: [v[1], v[2], v[3]] };
            let f: Thrusts = ctl.update(&sensed).f_cmd;
            let u = b * f;
            for i in 0..4 {
                let acc = (u[i] - d[i]) / mass[i];
                x[i] += v[i] * dt + 0.5 * acc * dt * dt;
                v[i] += acc * dt;
            }
            let o = Observed {
                altitude_m: x[0],
                climb_mps: v[0],
                euler: [x[1], x[2], x[3]],
                rates: [v[1], v[2], v[3]],
                cos_tilt: x[1].cos() * x[2].cos(),
                grounded: x[0] <= 0.0,
            };
            if let Some(verdict) = judge.step((k + 1) as f64 * dt, &o) {
                return Ok((verdict, (k + 1) as u32));
            }
        }
        Ok((judge.at_horizon(), n as u32))
    }
}
