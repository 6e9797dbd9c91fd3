//! The `[initial]`, `[plant]`, `[sensors]`, `[controller]`, `[observer]` and `[monitor]`
//! tables: each with defaults, so a scenario gives only what it changes.

use serde::Deserialize;

use crate::wire::Mode;

/// Initial condition: hover at `altitude_m`, level, heading `yaw_deg`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Initial {
    pub altitude_m: f64,
    pub yaw_deg: f64,
}

impl Default for Initial {
    fn default() -> Self {
        Initial { altitude_m: 1.0, yaw_deg: 0.0 }
    }
}

/// Physical parameters of the simulation beyond the airframe file.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantParams {
    /// First-order motor lag, s.
    pub motor_time_constant_s: f64,
    /// Linear translational drag on the air-relative velocity, N per m/s.
    pub drag_n_per_mps: f64,
    /// Rotational drag per body axis, N·m per rad/s. Yaw damping (rotor drag) bounds the
    /// spin of a vehicle that has given up yaw.
    #[serde(deserialize_with = "crate::config::exact")]
    pub rotational_drag_nm_per_radps: [f64; 3],
    /// Vertical speed at ground contact above which a touchdown counts as a crash, m/s.
    pub crash_speed_mps: f64,
    /// Tilt at ground contact above which a touchdown counts as a crash, degrees.
    pub crash_tilt_deg: f64,
}

impl Default for PlantParams {
    fn default() -> Self {
        PlantParams {
            motor_time_constant_s: 0.02,
            drag_n_per_mps: 0.25,
            rotational_drag_nm_per_radps: [0.002, 0.002, 0.03],
            crash_speed_mps: 2.0,
            crash_tilt_deg: 45.0,
        }
    }
}

/// Sensor noise (1σ), constant bias and delay of the measured outputs.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorParams {
    /// Altitude noise σ_p, m.
    pub noise_altitude_m: f64,
    /// Vertical speed noise, m/s.
    pub noise_vertical_speed_mps: f64,
    /// Attitude noise σ_a (roll, pitch, yaw), rad.
    pub noise_angle_rad: f64,
    /// Gyro noise, rad/s.
    pub noise_rate_radps: f64,
    /// Bias on [altitude m, roll rad, pitch rad, yaw rad].
    #[serde(deserialize_with = "crate::config::exact")]
    pub bias: [f64; 4],
    /// Delay of every measurement, in plant cycles.
    pub delay_cycles: u32,
}

impl Default for SensorParams {
    fn default() -> Self {
        SensorParams {
            noise_altitude_m: 0.01,
            noise_vertical_speed_mps: 0.02,
            noise_angle_rad: 0.002,
            noise_rate_radps: 0.01,
            bias: [0.0; 4],
            delay_cycles: 0,
        }
    }
}

/// Control allocation method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Allocation {
    /// Pseudo-inverse with clipping (seed eq. 2).
    #[default]
    Pinv,
    /// Box-constrained weighted least squares solved with clarabel.
    Qp,
    /// The pseudo-inverse, and the QP on the cycles where it saturates: clipping loses
    /// authority the attainable set (and so the measure) counts; the QP finds it.
    PinvQp,
}

impl Allocation {
    /// The `--allocation` value, as the scenario file spells it.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "pinv" => Some(Self::Pinv),
            "qp" => Some(Self::Qp),
            "pinv-qp" => Some(Self::PinvQp),
            _ => None,
        }
    }
}

/// Cascaded PID gains. Angular gains are in (rad/s²) per unit error and get multiplied by
/// the airframe's inertia, altitude gains in (m/s²) per unit error times the mass, so the
/// defaults suit any airframe.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerParams {
    pub allocation: Allocation,
    pub altitude_kp: f64,
    pub altitude_ki: f64,
    pub altitude_kd: f64,
    /// Angle error → rate setpoint, 1/s (roll, pitch).
    pub angle_kp: f64,
    pub rate_kp: f64,
    pub rate_ki: f64,
    pub rate_kd: f64,
    pub yaw_kp: f64,
    pub yaw_rate_kp: f64,
    pub yaw_rate_ki: f64,
    /// Limits: tilt setpoint and body-rate setpoint.
    pub max_rate_radps: f64,
    /// Integrator limits, as accelerations: m/s² (altitude) and rad/s² (attitude).
    pub altitude_i_limit: f64,
    pub rate_i_limit: f64,
    /// Descent rate in M3 and in landing, m/s.
    pub descent_rate_mps: f64,
    /// Altitude reference, m (the initial altitude when absent).
    pub altitude_ref_m: Option<f64>,
    /// Whether the monitor's verdict switches the controller's mode.
    pub switching: bool,
    /// The controller's mode at the start. With `switching = false` it flies this mode
    /// throughout, whatever the monitor says (as Algorithm 1 forces a model).
    pub initial_mode: Mode,
    /// With `switching = false`: fly M1 until this time, s, then `initial_mode` (a model
    /// forced at a failure, as a perfect detector would switch; M3 forced from the start
    /// descends and lands before any failure).
    pub forced_from_s: Option<f64>,
}

impl Default for ControllerParams {
    fn default() -> Self {
        ControllerParams {
            allocation: Allocation::Pinv,
            altitude_kp: 6.0,
            altitude_ki: 5.0,
            altitude_kd: 5.0,
            angle_kp: 6.0,
            rate_kp: 25.0,
            rate_ki: 15.0,
            rate_kd: 0.0,
            yaw_kp: 3.0,
            yaw_rate_kp: 10.0,
            yaw_rate_ki: 2.0,
            max_rate_radps: 4.0,
            altitude_i_limit: 6.0,
            rate_i_limit: 40.0,
            descent_rate_mps: 0.5,
            altitude_ref_m: None,
            switching: true,
            initial_mode: Mode::M1,
            forced_from_s: None,
        }
    }
}

/// The Kalman disturbance observer's tuning and the study's estimation errors.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObserverParams {
    /// Design measurement noise: altitude χ_p (m), seed §5.1.2.
    pub sigma_p: f64,
    /// Design gyro noise, rad/s (the observer fuses body rates, not Euler angles).
    pub sigma_rate: f64,
    /// Random-walk intensity of d: thrust (N/√s) and torques (N·m/√s).
    pub q_thrust: f64,
    pub q_torque: f64,
    /// Process noise on the accelerations (model error), m/s²/√s and rad/s²/√s.
    pub q_accel: f64,
    /// Bias added to the estimate d̂ (the Figure 8a study), input-space units.
    #[serde(deserialize_with = "crate::config::exact")]
    pub bias: [f64; 4],
    /// Delay of the published estimate, s (Figure 8c).
    pub delay_s: f64,
}

impl Default for ObserverParams {
    fn default() -> Self {
        ObserverParams {
            sigma_p: 0.1,
            sigma_rate: 0.02,
            q_thrust: 2.0,
            q_torque: 0.5,
            q_accel: 0.5,
            bias: [0.0; 4],
            delay_s: 0.0,
        }
    }
}

/// Safety monitor settings.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MonitorParams {
    /// Minimum dwell time of a mode, s.
    pub min_dwell_s: f64,
    /// A downgrade must be asked for continuously this long, s (one noisy sample cannot
    /// drop the mode).
    pub confirm_s: f64,
    /// k of the confidence bound ρ(d̂) − k √λmax(P_dd).
    pub confidence_k: f64,
    /// An estimate older than this is stale, s.
    pub stale_after_s: f64,
    /// Settling time before the monitor may switch, s (the observer converges first).
    pub arm_after_s: f64,
    /// Switching back to a more capable mode needs its s above this margin.
    pub upgrade_margin: f64,
    /// Beyond the seed: the altitude bound the predicted sink is judged against, m
    /// (monitor::transient; campaigns write their ground truth's `max_altitude_loss_m`).
    pub sink_bound_m: f64,
    /// Table 1 also needs a holding mode's predicted sink within `sink_bound_m`. Off by
    /// default, so the seed's framework flies as published.
    pub switch_on_sink: bool,
}

impl Default for MonitorParams {
    fn default() -> Self {
        MonitorParams {
            min_dwell_s: 0.5,
            confirm_s: 0.05,
            confidence_k: 3.0,
            stale_after_s: 0.05,
            arm_after_s: 1.0,
            upgrade_margin: 0.1,
            sink_bound_m: 0.5,
            switch_on_sink: false,
        }
    }
}
