//! Scenario configs: the airframe, timing, plant, sensor, controller, observer and monitor
//! settings, a fault timeline and the expectations checked at the end of a run.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::config::airframe::{Airframe, AirframeError};
use crate::config::{Finite, Positive, TomlError, from_toml_str};
use crate::wire::{Mode, Model};

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct ScenarioToml {
    airframe: PathBuf,
    #[serde(default = "default_duration")]
    duration_s: Positive,
    #[serde(default = "default_rate")]
    rate_hz: u32,
    #[serde(default)]
    seed: u64,
    #[serde(default)]
    initial: Initial,
    #[serde(default)]
    plant: PlantParams,
    #[serde(default)]
    sensors: SensorParams,
    #[serde(default)]
    controller: ControllerParams,
    #[serde(default)]
    observer: ObserverParams,
    #[serde(default)]
    monitor: MonitorParams,
    #[serde(default)]
    fault: Vec<Fault>,
    #[serde(default)]
    expect: Vec<ExpectTable>,
    #[serde(default)]
    assess: Option<Assess>,
    /// HIL over DroneCAN (see [`crate::config::can`]); absent: a pure simulation.
    #[serde(default)]
    can: Option<crate::config::can::CanToml>,
}

fn default_duration() -> Positive {
    Positive(10.0)
}
fn default_rate() -> u32 {
    1000
}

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
#[serde(rename_all = "lowercase")]
pub enum Allocation {
    /// Pseudo-inverse with clipping (seed eq. 2).
    #[default]
    Pinv,
    /// Box-constrained weighted least squares solved with clarabel.
    Qp,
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
        }
    }
}

/// A channel of the measured outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SensorChannel {
    Altitude,
    Roll,
    Pitch,
    Yaw,
}

impl SensorChannel {
    pub fn index(self) -> usize {
        self as usize
    }
}

/// What a fault does. Scenario `[[fault]]` tables carry `at_s` and `kind` plus these fields.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum FaultKind {
    /// Rotor `rotor` (1-based) at efficiency η (1 healthy, 0 failed).
    Rotor { rotor: usize, efficiency: f64 },
    /// Attach (or detach) a point payload at `offset_m` from the CoG, body frame.
    Payload {
        mass_kg: f64,
        #[serde(default)]
        offset_m: [f64; 3],
        #[serde(default = "yes")]
        attach: bool,
    },
    /// Battery: maximum thrust scales down by `drain_per_s` (fraction per second) from now,
    /// never below `min_scale`.
    Battery {
        drain_per_s: f64,
        #[serde(default = "default_min_scale")]
        min_scale: f64,
    },
    /// Wind: mean velocity (NED, m/s) plus gusts of 1σ `gust_mps` with time constant `gust_tau_s`.
    Wind {
        velocity_mps: [f64; 3],
        #[serde(default)]
        gust_mps: f64,
        #[serde(default = "default_gust_tau")]
        gust_tau_s: f64,
    },
    /// Sensor: add `bias` and scale the noise of one channel.
    Sensor {
        channel: SensorChannel,
        #[serde(default)]
        bias: f64,
        #[serde(default = "one")]
        noise_scale: f64,
    },
    /// HIL: the ESC of rotor `rotor` (1-based) reports its RPM with 1σ noise `rpm_sigma`
    /// (0 ends it). Only virtual ESCs (`bench esc-sim`) act on it; a pure simulation ignores it.
    #[serde(rename = "esc_noise")]
    EscNoise { rotor: usize, rpm_sigma: f64 },
    /// HIL: a heat source of `heat_w` W inside the ESC of `rotor` (thermal runaway: with the
    /// default 20 J/K, 60 W climbs 3 K/s); 0 ends it. Like every `esc_*` fault, only virtual
    /// ESCs (`bench esc-sim`) act on it; a pure simulation (`bench sim`) ignores it.
    #[serde(rename = "esc_thermal")]
    EscThermal {
        rotor: usize,
        #[serde(default = "default_runaway_heat")]
        heat_w: f64,
    },
    /// HIL: the motor of `rotor` stalls (stops though commanded, the current jumps);
    /// `stalled = false` frees it. esc-sim only; `bench sim` ignores it.
    #[serde(rename = "esc_stall")]
    EscStall {
        rotor: usize,
        #[serde(default = "yes")]
        stalled: bool,
    },
    /// HIL: the ESC of `rotor` stays online but reports RPM · rpm_scale + rpm_bias and
    /// current · current_scale + current_bias (1, 0, 1, 0 ends it). esc-sim only; `bench sim`
    /// ignores it.
    #[serde(rename = "esc_wrong")]
    EscWrong {
        rotor: usize,
        #[serde(default = "one")]
        rpm_scale: f64,
        #[serde(default)]
        rpm_bias: f64,
        #[serde(default = "one")]
        current_scale: f64,
        #[serde(default)]
        current_bias: f64,
    },
    /// HIL: the telemetry of `rotor`'s ESC freezes at its last Status (`stuck = false`
    /// thaws it). esc-sim only; `bench sim` ignores it.
    #[serde(rename = "esc_stuck")]
    EscStuck {
        rotor: usize,
        #[serde(default = "yes")]
        stuck: bool,
    },
    /// A constant external wrench: force (body frame, N) and torque (body, N·m).
    Disturbance {
        #[serde(default)]
        force_n: [f64; 3],
        #[serde(default)]
        torque_nm: [f64; 3],
    },
}

fn yes() -> bool {
    true
}
fn one() -> f64 {
    1.0
}
fn default_min_scale() -> f64 {
    0.0
}
fn default_gust_tau() -> f64 {
    1.0
}
fn default_runaway_heat() -> f64 {
    60.0
}

impl FaultKind {
    /// Faults only virtual ESCs (`bench esc-sim`) act on: they need a `[can]` table, and a
    /// pure simulation (`bench sim`) ignores them.
    pub fn acts_on_escs(&self) -> bool {
        self.esc_kind().is_some()
    }

    /// The scenario `kind` of an ESC fault, as the file spells it.
    pub fn esc_kind(&self) -> Option<&'static str> {
        match self {
            FaultKind::EscNoise { .. } => Some("esc_noise"),
            FaultKind::EscThermal { .. } => Some("esc_thermal"),
            FaultKind::EscStall { .. } => Some("esc_stall"),
            FaultKind::EscWrong { .. } => Some("esc_wrong"),
            FaultKind::EscStuck { .. } => Some("esc_stuck"),
            _ => None,
        }
    }
}

/// A timed fault.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct Fault {
    pub at_s: Finite,
    #[serde(flatten)]
    pub kind: FaultKind,
}

/// One `[[expect]]` table. The struct is there for the error positions: an error inside a
/// bare internally tagged enum points at the first `[[expect]]` table, inside a struct at its
/// own table (as `[[fault]]` does).
#[derive(Debug, Clone, PartialEq, Deserialize)]
struct ExpectTable {
    #[serde(flatten)]
    expect: Expect,
}

/// Sign of s in an expectation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Sign {
    Positive,
    Negative,
}

/// Checked at the end of a run; any failure makes the command exit non-zero.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Expect {
    /// The (filtered) mode at time `t_s` is `mode` (M1, M2, M3, LAND).
    ModeAt { t_s: f64, mode: Mode },
    /// The first switch after `after_s` is to `mode`, within `within_s`, and no switch to
    /// `mode` came before `after_s`.
    SwitchWithin { mode: Mode, after_s: f64, within_s: f64 },
    /// No mode switch at all.
    NoSwitch {},
    /// The run ends on the ground after a gentle touchdown (motors stopped in LAND).
    Landed {},
    /// Altitude never drops below `value` after `after_s` (default 0); the run must reach
    /// `after_s`.
    MinAltitudeM {
        value: f64,
        #[serde(default)]
        after_s: f64,
    },
    /// Tilt never exceeds `value` degrees after `after_s`.
    MaxTiltDeg {
        value: f64,
        #[serde(default)]
        after_s: f64,
    },
    /// s of `model` has `sign` over [after_s, until_s] (until the end when absent),
    /// allowing a `settle_s` grace period after `after_s`.
    SSign { model: Model, sign: Sign, after_s: f64, until_s: Option<f64> },
    /// s of `model` at the end is below its value at `from_s` by at least `by`, and the
    /// 1-s averages never rise by more than `tolerance` (a steady fall).
    SFalls {
        model: Model,
        from_s: f64,
        by: f64,
        #[serde(default = "default_fall_tolerance")]
        tolerance: f64,
    },
    /// The vehicle does not crash.
    NoCrash {},
    /// The vehicle crashes (for scenarios that must end badly).
    Crash {},
}

fn default_fall_tolerance() -> f64 {
    0.01
}

impl Expect {
    /// A short human name, e.g. `mode_at(t=6, M2)`.
    pub fn name(&self) -> String {
        match self {
            Expect::ModeAt { t_s, mode } => format!("mode_at(t={t_s}, {mode})"),
            Expect::SwitchWithin { mode, after_s, within_s } => {
                format!("switch_within({mode}, {within_s} s after t={after_s})")
            }
            Expect::NoSwitch {} => "no_switch".into(),
            Expect::Landed {} => "landed".into(),
            Expect::MinAltitudeM { value, after_s } => format!("min_altitude_m({value} after t={after_s})"),
            Expect::MaxTiltDeg { value, after_s } => format!("max_tilt_deg({value} after t={after_s})"),
            Expect::SSign { model, sign, after_s, until_s } => {
                let until = until_s.map_or("end".to_string(), |u| u.to_string());
                format!("s_sign({model:?} {sign:?} over [{after_s}, {until}])").to_lowercase()
            }
            Expect::SFalls { model, from_s, by, .. } => {
                format!("s_falls({model:?} by {by} from t={from_s})").to_lowercase()
            }
            Expect::NoCrash {} => "no_crash".into(),
            Expect::Crash {} => "crash".into(),
        }
    }
}

/// A loaded scenario, its airframe resolved.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub name: String,
    pub path: PathBuf,
    pub airframe_path: PathBuf,
    pub airframe: Airframe,
    pub duration_s: f64,
    pub rate_hz: u32,
    pub seed: u64,
    pub initial: Initial,
    pub plant: PlantParams,
    pub sensors: SensorParams,
    pub controller: ControllerParams,
    pub observer: ObserverParams,
    pub monitor: MonitorParams,
    pub faults: Vec<Fault>,
    pub expect: Vec<Expect>,
    /// `[can]`: rotor thrust comes from ESC telemetry over DroneCAN (HIL mode).
    pub can: Option<crate::config::can::CanConfig>,
    /// `[assess]`: what happened after an event, for campaigns (the summary's `assessment`).
    pub assess: Option<Assess>,
}

/// `[assess]`: the summary measures the flight from `from_s` on (altitude, tilt, switches),
/// and the monitor's mean s over [from_s + delay_s, from_s + delay_s + window_s]: what it
/// said about the event before its outcome.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Assess {
    pub from_s: f64,
    #[serde(default = "default_assess_delay")]
    pub delay_s: f64,
    #[serde(default = "one")]
    pub window_s: f64,
}

fn default_assess_delay() -> f64 {
    0.5
}

#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("cannot read scenario file {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("scenario {0}")]
    Toml(#[from] TomlError),
    #[error("scenario {path}: field `airframe` ({airframe}): {source}")]
    Airframe { path: PathBuf, airframe: PathBuf, source: Box<AirframeError> },
    /// `at` is "path:line:column" where the text has the field, else the path.
    #[error("scenario {at}: field `{field}`: {message}")]
    Invalid { path: PathBuf, at: String, field: String, message: String },
}

impl ScenarioError {
    /// Points a semantic error at its field's line and column in `text`.
    fn located(self, text: &str) -> Self {
        match self {
            ScenarioError::Invalid { path, field, message, .. } => {
                ScenarioError::Invalid { at: crate::config::locate(&path, text, &field), path, field, message }
            }
            e => e,
        }
    }
}

impl Scenario {
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| ScenarioError::Read { path: path.to_path_buf(), source })?;
        Self::from_toml(path, &text)
    }

    /// Parse a scenario; its `airframe` path is relative to the scenario file.
    pub fn from_toml(path: &Path, text: &str) -> Result<Self, ScenarioError> {
        Self::parse(path, text, |raw| {
            let p = path.parent().unwrap_or(Path::new(".")).join(raw);
            let a = Airframe::load(&p)?;
            Ok((p, a))
        })
    }

    /// Parse a scenario whose airframe is given, not read from its `airframe` path (another
    /// host's run: both texts came over the network and are kept at these paths).
    pub fn from_toml_with_airframe(
        path: &Path,
        text: &str,
        airframe_path: &Path,
        airframe_text: &str,
    ) -> Result<Self, ScenarioError> {
        Self::parse(path, text, |_| {
            Ok((airframe_path.to_path_buf(), Airframe::from_toml(airframe_path, airframe_text)?))
        })
    }

    fn parse(
        path: &Path,
        text: &str,
        airframe: impl FnOnce(&Path) -> Result<(PathBuf, Airframe), AirframeError>,
    ) -> Result<Self, ScenarioError> {
        let raw: ScenarioToml = from_toml_str(path, text)?;
        let (airframe_path, airframe) = airframe(&raw.airframe).map_err(|e| ScenarioError::Airframe {
            path: path.to_path_buf(),
            airframe: raw.airframe.clone(),
            source: Box::new(e),
        })?;
        let can = match raw.can {
            Some(c) => Some(c.resolve(&airframe).map_err(|(field, message)| {
                let field = format!("can.{}", field.trim_start_matches("can."));
                ScenarioError::Invalid { path: path.to_path_buf(), at: String::new(), field, message }.located(text)
            })?),
            None => None,
        };
        let name = path.file_stem().map_or_else(|| "scenario".into(), |s| s.to_string_lossy().into_owned());
        let s = Scenario {
            name,
            path: path.to_path_buf(),
            airframe_path,
            airframe,
            duration_s: raw.duration_s.0,
            rate_hz: raw.rate_hz,
            seed: raw.seed,
            initial: raw.initial,
            plant: raw.plant,
            sensors: raw.sensors,
            controller: raw.controller,
            observer: raw.observer,
            monitor: raw.monitor,
            faults: raw.fault,
            expect: raw.expect.into_iter().map(|t| t.expect).collect(),
            can,
            assess: raw.assess,
        };
        s.validate().map_err(|e| e.located(text))?;
        Ok(s)
    }

    fn invalid(&self, field: &str, message: impl Into<String>) -> ScenarioError {
        ScenarioError::Invalid {
            path: self.path.clone(),
            at: self.path.display().to_string(),
            field: field.into(),
            message: message.into(),
        }
    }

    fn validate(&self) -> Result<(), ScenarioError> {
        if !(250..=10_000).contains(&self.rate_hz) {
            return Err(self.invalid("rate_hz", format!("{} Hz outside 250..=10000", self.rate_hz)));
        }
        if let Err(msg) = check_length(self.duration_s, self.rate_hz) {
            return Err(self.invalid("duration_s", msg));
        }
        let nonneg = |field: &str, v: f64| -> Result<(), ScenarioError> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(self.invalid(field, format!("must be finite and ≥ 0, got {v}")))
            }
        };
        let pos = |field: &str, v: f64| -> Result<(), ScenarioError> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(self.invalid(field, format!("must be finite and > 0, got {v}")))
            }
        };
        pos("initial.altitude_m", self.initial.altitude_m)?;
        nonneg("initial.yaw_deg", self.initial.yaw_deg.abs())?;
        pos("plant.motor_time_constant_s", self.plant.motor_time_constant_s)?;
        nonneg("plant.drag_n_per_mps", self.plant.drag_n_per_mps)?;
        for v in self.plant.rotational_drag_nm_per_radps {
            nonneg("plant.rotational_drag_nm_per_radps", v)?;
        }
        pos("plant.crash_speed_mps", self.plant.crash_speed_mps)?;
        pos("plant.crash_tilt_deg", self.plant.crash_tilt_deg)?;
        let s = &self.sensors;
        for (f, v) in [
            ("sensors.noise_altitude_m", s.noise_altitude_m),
            ("sensors.noise_vertical_speed_mps", s.noise_vertical_speed_mps),
            ("sensors.noise_angle_rad", s.noise_angle_rad),
            ("sensors.noise_rate_radps", s.noise_rate_radps),
        ] {
            nonneg(f, v)?;
        }
        for v in s.bias {
            nonneg("sensors.bias", v.abs())?;
        }
        if s.delay_cycles > 4096 {
            return Err(self.invalid("sensors.delay_cycles", format!("{} > 4096", s.delay_cycles)));
        }
        let c = &self.controller;
        for (f, v) in [
            ("controller.altitude_kp", c.altitude_kp),
            ("controller.altitude_ki", c.altitude_ki),
            ("controller.altitude_kd", c.altitude_kd),
            ("controller.angle_kp", c.angle_kp),
            ("controller.rate_kp", c.rate_kp),
            ("controller.rate_ki", c.rate_ki),
            ("controller.rate_kd", c.rate_kd),
            ("controller.yaw_kp", c.yaw_kp),
            ("controller.yaw_rate_kp", c.yaw_rate_kp),
            ("controller.yaw_rate_ki", c.yaw_rate_ki),
            ("controller.altitude_i_limit", c.altitude_i_limit),
            ("controller.rate_i_limit", c.rate_i_limit),
        ] {
            nonneg(f, v)?;
        }
        pos("controller.max_rate_radps", c.max_rate_radps)?;
        pos("controller.descent_rate_mps", c.descent_rate_mps)?;
        if let Some(h) = c.altitude_ref_m {
            pos("controller.altitude_ref_m", h)?;
        }
        let o = &self.observer;
        pos("observer.sigma_p", o.sigma_p)?;
        pos("observer.sigma_rate", o.sigma_rate)?;
        pos("observer.q_thrust", o.q_thrust)?;
        pos("observer.q_torque", o.q_torque)?;
        pos("observer.q_accel", o.q_accel)?;
        for v in o.bias {
            nonneg("observer.bias", v.abs())?;
        }
        nonneg("observer.delay_s", o.delay_s)?;
        if o.delay_s * f64::from(self.rate_hz) > 4096.0 {
            return Err(self.invalid("observer.delay_s", "more than 4096 cycles"));
        }
        let m = &self.monitor;
        nonneg("monitor.min_dwell_s", m.min_dwell_s)?;
        nonneg("monitor.confirm_s", m.confirm_s)?;
        nonneg("monitor.confidence_k", m.confidence_k)?;
        pos("monitor.stale_after_s", m.stale_after_s)?;
        nonneg("monitor.arm_after_s", m.arm_after_s)?;
        nonneg("monitor.upgrade_margin", m.upgrade_margin)?;
        if self.controller.initial_mode == Mode::Land {
            return Err(self.invalid("controller.initial_mode", "LAND is not a mode to start in: use M1, M2 or M3"));
        }
        if let Some(a) = &self.assess {
            nonneg("assess.from_s", a.from_s)?;
            nonneg("assess.delay_s", a.delay_s)?;
            pos("assess.window_s", a.window_s)?;
        }
        for (i, f) in self.faults.iter().enumerate() {
            let field = format!("fault[{i}]");
            if f.at_s.0 < 0.0 {
                return Err(self.invalid(&format!("{field}.at_s"), format!("{} < 0", f.at_s.0)));
            }
            validate_fault(&f.kind, self.airframe.n_rotors())
                .map_err(|(k, msg)| self.invalid(&format!("{field}.{k}"), msg))?;
            if let (Some(kind), None) = (f.kind.esc_kind(), &self.can) {
                return Err(
                    self.invalid(&format!("{field}.kind"), format!("{kind} acts on the ESCs: it needs a [can] table"))
                );
            }
        }
        Ok(())
    }

    /// Plant cycles in the run.
    pub fn cycles(&self) -> u64 {
        (self.duration_s * f64::from(self.rate_hz)).round() as u64
    }

    pub fn dt(&self) -> f64 {
        1.0 / f64::from(self.rate_hz)
    }

    /// The step in whole ns: `SampleHeader::t_sim_ns` of cycle k is (k + 1) · dt_ns.
    pub fn dt_ns(&self) -> u64 {
        (1e9 / f64::from(self.rate_hz)).round() as u64
    }

    /// The fault timeline as (cycle, fault), sorted by cycle (stable: file order within a
    /// cycle). The fault injector publishes exactly these.
    pub fn fault_schedule(&self) -> Vec<(u64, FaultKind)> {
        let mut v: Vec<(u64, FaultKind)> = self.faults.iter().map(|f| (self.cycle_at(f.at_s.0), f.kind)).collect();
        v.sort_by_key(|(c, _)| *c);
        v
    }

    /// The cycle at which a time falls: faults land on exactly this cycle in every run.
    pub fn cycle_at(&self, t_s: f64) -> u64 {
        (t_s * f64::from(self.rate_hz)).round() as u64
    }
}

/// Check a fault's values; the error names the field.
/// The longest run, 11.6 days at 1 kHz. Memory does not grow with a run (the summary is
/// streamed); the limit catches a mistyped duration (`1e12`) at load instead of a bench that
/// never ends.
pub const MAX_CYCLES: u64 = 1_000_000_000;

/// `duration_s` at `rate_hz` is a positive, finite run of at most [`MAX_CYCLES`] cycles.
pub fn check_length(duration_s: f64, rate_hz: u32) -> Result<(), String> {
    if !(duration_s.is_finite() && duration_s > 0.0) {
        return Err(format!("{duration_s} s: must be finite and > 0"));
    }
    let cycles = duration_s * f64::from(rate_hz);
    if cycles > MAX_CYCLES as f64 {
        return Err(format!(
            "{duration_s} s at {rate_hz} Hz is {cycles:.3e} cycles, more than the limit of {MAX_CYCLES} ({:.1} h at this rate)",
            MAX_CYCLES as f64 / f64::from(rate_hz) / 3600.0
        ));
    }
    Ok(())
}

/// Largest magnitudes a fault may ask for, in a file or live: beyond these no lab vehicle
/// flies, and the integrator only diverges (a 1e30-kg payload reached 1e270 m).
pub mod fault_limits {
    pub const MASS_KG: f64 = 100.0;
    pub const OFFSET_M: f64 = 10.0;
    pub const WIND_MPS: f64 = 100.0;
    pub const FORCE_N: f64 = 10_000.0;
    pub const TORQUE_NM: f64 = 1_000.0;
    pub const SENSOR_BIAS: f64 = 1_000.0;
    pub const NOISE_SCALE: f64 = 1_000.0;
    pub const DRAIN_PER_S: f64 = 1.0;
    pub const RPM_SIGMA: f64 = 100_000.0;
    /// Extra heat in an ESC, W.
    pub const HEAT_W: f64 = 10_000.0;
    /// |scale| of wrong telemetry.
    pub const TELEMETRY_SCALE: f64 = 100.0;
    /// |bias| of wrong RPM, rpm, and of wrong current, A.
    pub const RPM_BIAS: f64 = 131_071.0;
    pub const CURRENT_BIAS_A: f64 = 1000.0;
}

/// A number as a person would write it: 1e30, not thirty-one digits.
fn num(v: f64) -> String {
    if v.abs() >= 1e6 { format!("{v:e}") } else { format!("{v}") }
}

pub fn validate_fault(kind: &FaultKind, n_rotors: usize) -> Result<(), (&'static str, String)> {
    use fault_limits as lim;
    let finite3 = |v: &[f64; 3]| v.iter().all(|x| x.is_finite());
    let within3 = |field: &'static str, v: &[f64; 3], max: f64| -> Result<(), (&'static str, String)> {
        if !finite3(v) {
            return Err((field, "must be finite".into()));
        }
        match v.iter().find(|x| x.abs() > max) {
            Some(x) => Err((field, format!("{} beyond ±{max}", num(*x)))),
            None => Ok(()),
        }
    };
    let at_most = |field: &'static str, v: f64, max: f64| -> Result<(), (&'static str, String)> {
        if v > max { Err((field, format!("{} above the limit {max}", num(v)))) } else { Ok(()) }
    };
    let esc_rotor = |rotor: usize| -> Result<(), (&'static str, String)> {
        if rotor == 0 || rotor > n_rotors {
            return Err(("rotor", format!("rotor {rotor} outside 1..={n_rotors}")));
        }
        Ok(())
    };
    match *kind {
        FaultKind::Rotor { rotor, efficiency } => {
            if rotor == 0 || rotor > n_rotors {
                return Err(("rotor", format!("rotor {rotor} outside 1..={n_rotors}")));
            }
            if !(0.0..=1.0).contains(&efficiency) {
                return Err(("efficiency", format!("{efficiency} outside [0, 1]")));
            }
        }
        FaultKind::Payload { mass_kg, offset_m, .. } => {
            if !(mass_kg.is_finite() && mass_kg >= 0.0) {
                return Err(("mass_kg", format!("must be finite and ≥ 0, got {mass_kg}")));
            }
            at_most("mass_kg", mass_kg, lim::MASS_KG)?;
            within3("offset_m", &offset_m, lim::OFFSET_M)?;
        }
        FaultKind::Battery { drain_per_s, min_scale } => {
            if !(drain_per_s.is_finite() && drain_per_s >= 0.0) {
                return Err(("drain_per_s", format!("must be finite and ≥ 0, got {drain_per_s}")));
            }
            at_most("drain_per_s", drain_per_s, lim::DRAIN_PER_S)?;
            if !(0.0..=1.0).contains(&min_scale) {
                return Err(("min_scale", format!("{min_scale} outside [0, 1]")));
            }
        }
        FaultKind::Wind { velocity_mps, gust_mps, gust_tau_s } => {
            within3("velocity_mps", &velocity_mps, lim::WIND_MPS)?;
            if !(gust_mps.is_finite() && gust_mps >= 0.0) {
                return Err(("gust_mps", format!("must be finite and ≥ 0, got {gust_mps}")));
            }
            at_most("gust_mps", gust_mps, lim::WIND_MPS)?;
            if !(gust_tau_s.is_finite() && gust_tau_s > 0.0) {
                return Err(("gust_tau_s", format!("must be finite and > 0, got {gust_tau_s}")));
            }
        }
        FaultKind::Sensor { bias, noise_scale, .. } => {
            if !bias.is_finite() {
                return Err(("bias", "must be finite".into()));
            }
            at_most("bias", bias.abs(), lim::SENSOR_BIAS)?;
            if !(noise_scale.is_finite() && noise_scale >= 0.0) {
                return Err(("noise_scale", format!("must be finite and ≥ 0, got {noise_scale}")));
            }
            at_most("noise_scale", noise_scale, lim::NOISE_SCALE)?;
        }
        FaultKind::EscNoise { rotor, rpm_sigma } => {
            if rotor == 0 || rotor > n_rotors {
                return Err(("rotor", format!("rotor {rotor} outside 1..={n_rotors}")));
            }
            if !(rpm_sigma.is_finite() && rpm_sigma >= 0.0) {
                return Err(("rpm_sigma", format!("must be finite and ≥ 0, got {rpm_sigma}")));
            }
            at_most("rpm_sigma", rpm_sigma, lim::RPM_SIGMA)?;
        }
        FaultKind::EscThermal { rotor, heat_w } => {
            esc_rotor(rotor)?;
            if !(heat_w.is_finite() && heat_w >= 0.0) {
                return Err(("heat_w", format!("must be finite and ≥ 0, got {heat_w}")));
            }
            at_most("heat_w", heat_w, lim::HEAT_W)?;
        }
        FaultKind::EscStall { rotor, .. } | FaultKind::EscStuck { rotor, .. } => esc_rotor(rotor)?,
        FaultKind::EscWrong { rotor, rpm_scale, rpm_bias, current_scale, current_bias } => {
            esc_rotor(rotor)?;
            for (f, v, max) in [
                ("rpm_scale", rpm_scale, lim::TELEMETRY_SCALE),
                ("rpm_bias", rpm_bias, lim::RPM_BIAS),
                ("current_scale", current_scale, lim::TELEMETRY_SCALE),
                ("current_bias", current_bias, lim::CURRENT_BIAS_A),
            ] {
                if !v.is_finite() {
                    return Err((f, format!("must be finite, got {v}")));
                }
                at_most(f, v.abs(), max)?;
            }
        }
        FaultKind::Disturbance { force_n, torque_nm } => {
            within3("force_n", &force_n, lim::FORCE_N)?;
            within3("torque_nm", &torque_nm, lim::TORQUE_NM)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios")
    }

    fn parse(text: &str) -> Result<Scenario, ScenarioError> {
        Scenario::from_toml(&dir().join("test.toml"), text)
    }

    const OK: &str = r#"
airframe = "../airframes/hexa-du2015-pnpnpn.toml"
duration_s = 2.0
[[fault]]
at_s = 1.0
kind = "rotor"
rotor = 2
efficiency = 0.0
[[expect]]
kind = "mode_at"
t_s = 1.5
mode = "M2"
"#;

    #[test]
    fn minimal_scenario_loads_with_defaults() {
        let s = parse(OK).expect("valid");
        assert_eq!(s.rate_hz, 1000);
        assert_eq!(s.cycles(), 2000);
        assert_eq!(s.cycle_at(1.0), 1000);
        assert_eq!(s.faults[0].kind, FaultKind::Rotor { rotor: 2, efficiency: 0.0 });
        assert_eq!(s.initial.altitude_m, 1.0);
    }

    #[test]
    fn esc_faults_parse_with_defaults_and_need_a_can_table() {
        let faults = "[[fault]]\nat_s = 1.0\nkind = \"esc_wrong\"\nrotor = 3\nrpm_scale = 0.8\n\
                      [[fault]]\nat_s = 1.0\nkind = \"esc_thermal\"\nrotor = 1\n\
                      [[fault]]\nat_s = 1.0\nkind = \"esc_stuck\"\nrotor = 2\nstuck = false\n";
        let s = parse(&format!("{OK}\n{faults}[can]\niface = \"vcan0\"\n[can.esc_sim]\npack_voltage_v = 25.2\n"))
            .expect("valid");
        let kinds: Vec<FaultKind> = s.faults.iter().map(|f| f.kind).collect();
        assert!(kinds.contains(&FaultKind::EscWrong {
            rotor: 3,
            rpm_scale: 0.8,
            rpm_bias: 0.0,
            current_scale: 1.0,
            current_bias: 0.0
        }));
        assert!(kinds.contains(&FaultKind::EscThermal { rotor: 1, heat_w: 60.0 }));
        assert!(kinds.contains(&FaultKind::EscStuck { rotor: 2, stuck: false }));
        assert_eq!(s.can.and_then(|c| c.esc_sim).map(|p| p.pack_voltage_v), Some(25.2));
        let e = parse(&format!("{OK}\n{faults}")).expect_err("no [can]").to_string();
        assert!(e.contains("fault[1].kind") && e.contains("[can]"), "{e}");
        let bad = faults.replace("rpm_scale = 0.8", "rpm_scale = 1e9");
        let e = parse(&format!("{OK}\n{bad}[can]\niface = \"vcan0\"\n")).expect_err("huge").to_string();
        assert!(e.contains("rpm_scale"), "{e}");
        let e = parse(&format!("{OK}\n[can]\niface = \"vcan0\"\n[can.esc_sim]\nambient_k = -3\n"))
            .expect_err("ambient")
            .to_string();
        assert!(e.contains("can.esc_sim.ambient_k"), "{e}");
    }

    #[test]
    fn can_table_resolves_defaults_per_rotor() {
        let s = parse(&format!("{OK}\n[can]\niface = \"vcan0\"\n[can.esc_sim]\n")).expect("valid");
        let c = s.can.expect("[can]");
        assert_eq!(c.motors.len(), 6);
        assert_eq!((c.motors[2].esc_index, c.motors[2].node_id), (2, 22));
        assert_eq!(c.command_rate_hz, 400.0);
        assert_eq!(c.node_timeout_s, 3.0);
        assert!(c.esc_sim.is_some());
        // Default curves: thrust ∝ RPM², command ∝ RPM, consistent with each other.
        let k = s.airframe.rotors[0].max_thrust_n;
        assert!((c.thrust_from_rpm(0, c.max_rpm, k) - k).abs() < 1e-12);
        assert!((c.thrust_from_rpm(0, c.max_rpm / 2.0, k) - k / 4.0).abs() < 1e-9);
        assert!((c.motors[0].thrust_to_command.eval(k / 4.0) - 0.5).abs() < 1e-9);
        assert!(parse(OK).expect("valid").can.is_none());
    }

    #[test]
    fn errors_name_file_line_and_field() {
        let e = parse(&OK.replace("duration_s = 2.0", "duration_s = 2.0\nduraton = 1")).expect_err("typo").to_string();
        assert!(e.contains("test.toml:4:1") && e.contains("duraton"), "{e}");
        let e = parse(&OK.replace("kind = \"rotor\"", "kind = \"propeller\"")).expect_err("kind").to_string();
        assert!(e.contains("test.toml:") && e.contains("propeller"), "{e}");
        let e = parse(&OK.replace("rotor = 2", "rotor = 7")).expect_err("rotor").to_string();
        assert!(e.contains("fault[0].rotor") && e.contains("rotor 7"), "{e}");
        // Semantic errors point at the value too.
        assert!(e.contains("test.toml:7:9:"), "{e}");
        // Live and scripted faults share the bounds: a 1e30-kg payload is refused.
        let e = validate_fault(&FaultKind::Payload { mass_kg: 1e30, offset_m: [0.0; 3], attach: true }, 6)
            .expect_err("mass");
        assert_eq!(e.0, "mass_kg");
        let d = FaultKind::Disturbance { force_n: [1e300, 0.0, 0.0], torque_nm: [0.0; 3] };
        assert_eq!(validate_fault(&d, 6).expect_err("force").0, "force_n");
        let e = parse(&OK.replace(
            "kind = \"rotor\"\nrotor = 2\nefficiency = 0.0",
            "kind = \"esc_noise\"\nrotor = 2\nrpm_sigma = 100.0",
        ))
        .expect_err("esc_noise without [can]")
        .to_string();
        assert!(e.contains("fault[0].kind") && e.contains("[can]"), "{e}");
        // An unknown mode fails at load, at its line and column (its [[expect]] table).
        let e = parse(&OK.replace("mode = \"M2\"", "mode = \"M5\"")).expect_err("mode").to_string();
        assert!(e.contains("test.toml:9:1") && e.contains("unknown mode `M5`"), "{e}");
        let e =
            parse(&OK.replace("duration_s = 2.0", "duration_s = 2.0\nrate_hz = 100")).expect_err("rate").to_string();
        assert!(e.contains("rate_hz") && e.contains("test.toml:4:11:"), "{e}");
        let e = parse(&format!("{OK}\n[can]\niface = \"vcan0\"\nbitrate = 1\n")).expect_err("key").to_string();
        assert!(e.contains("test.toml:") && e.contains("bitrate"), "{e}");
        let e = parse(&format!("{OK}\n[can]\niface = \"vcan0\"\nzero_hold_s = 9.0\n")).expect_err("hold").to_string();
        assert!(e.contains("can.zero_hold_s"), "{e}");
        let e = parse(&format!("{OK}\n[can]\niface = \"can/0\"\n")).expect_err("iface").to_string();
        assert!(e.contains("can.iface"), "{e}");
        let motors = "[[can.motor]]\nesc_index = 0\n".repeat(6);
        let e = parse(&format!("{OK}\n[can]\niface = \"vcan0\"\n{motors}")).expect_err("dup").to_string();
        assert!(e.contains("can.motor[1].esc_index") && e.contains("two rotors"), "{e}");
        let e = parse(&format!(
            "{OK}\n[can]\niface = \"vcan0\"\n[[can.motor]]\nesc_index = 0\nrpm_to_thrust = [[0.0, 1.0], [1.0, 0.5]]\n"
        ))
        .expect_err("curve")
        .to_string();
        assert!(e.contains("test.toml:") && e.contains("y must not decrease"), "{e}");
        let e =
            parse(&OK.replace("../airframes/hexa-du2015-pnpnpn.toml", "nope.toml")).expect_err("airframe").to_string();
        assert!(e.contains("nope.toml"), "{e}");
        let e = parse(&OK.replace("efficiency = 0.0", "efficiency = 0.0\nmass_kg = 1")).expect_err("field").to_string();
        assert!(e.contains("mass_kg"), "{e}");
    }
}
