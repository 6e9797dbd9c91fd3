//! The `[[fault]]` timeline: what a fault does, and the bounds a fault must keep, in a file or
//! sent live.

use serde::Deserialize;

use super::{one, yes};
use crate::config::Finite;
use crate::config::ranges::{GUST_TAU_S, num};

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
        #[serde(default, deserialize_with = "crate::config::exact")]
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
        #[serde(deserialize_with = "crate::config::exact")]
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
        #[serde(default, deserialize_with = "crate::config::exact")]
        force_n: [f64; 3],
        #[serde(default, deserialize_with = "crate::config::exact")]
        torque_nm: [f64; 3],
    },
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

/// A fault's bad field and why.
type FieldError = (&'static str, String);

/// Check a fault's values; the error names the field.
pub fn validate_fault(kind: &FaultKind, n_rotors: usize) -> Result<(), (&'static str, String)> {
    use fault_limits as lim;
    match *kind {
        FaultKind::Rotor { rotor, efficiency } => {
            rotor_in(rotor, n_rotors)?;
            fraction("efficiency", efficiency)
        }
        FaultKind::Payload { mass_kg, offset_m, .. } => {
            nonneg("mass_kg", mass_kg)?;
            at_most("mass_kg", mass_kg, lim::MASS_KG)?;
            within3("offset_m", &offset_m, lim::OFFSET_M)
        }
        FaultKind::Battery { drain_per_s, min_scale } => {
            nonneg("drain_per_s", drain_per_s)?;
            at_most("drain_per_s", drain_per_s, lim::DRAIN_PER_S)?;
            fraction("min_scale", min_scale)
        }
        FaultKind::Wind { velocity_mps, gust_mps, gust_tau_s } => {
            within3("velocity_mps", &velocity_mps, lim::WIND_MPS)?;
            nonneg("gust_mps", gust_mps)?;
            at_most("gust_mps", gust_mps, lim::WIND_MPS)?;
            GUST_TAU_S.check(gust_tau_s).map(|_| ()).map_err(|m| ("gust_tau_s", m))
        }
        FaultKind::Sensor { bias, noise_scale, .. } => {
            if !bias.is_finite() {
                return Err(("bias", "must be finite".into()));
            }
            at_most("bias", bias.abs(), lim::SENSOR_BIAS)?;
            nonneg("noise_scale", noise_scale)?;
            at_most("noise_scale", noise_scale, lim::NOISE_SCALE)
        }
        FaultKind::EscNoise { rotor, rpm_sigma } => {
            rotor_in(rotor, n_rotors)?;
            nonneg("rpm_sigma", rpm_sigma)?;
            at_most("rpm_sigma", rpm_sigma, lim::RPM_SIGMA)
        }
        FaultKind::EscThermal { rotor, heat_w } => {
            rotor_in(rotor, n_rotors)?;
            nonneg("heat_w", heat_w)?;
            at_most("heat_w", heat_w, lim::HEAT_W)
        }
        FaultKind::EscStall { rotor, .. } | FaultKind::EscStuck { rotor, .. } => rotor_in(rotor, n_rotors),
        FaultKind::EscWrong { rotor, rpm_scale, rpm_bias, current_scale, current_bias } => {
            rotor_in(rotor, n_rotors)?;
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
            Ok(())
        }
        FaultKind::Disturbance { force_n, torque_nm } => {
            within3("force_n", &force_n, lim::FORCE_N)?;
            within3("torque_nm", &torque_nm, lim::TORQUE_NM)
        }
    }
}

/// Rotors are numbered from 1.
fn rotor_in(rotor: usize, n_rotors: usize) -> Result<(), FieldError> {
    if rotor == 0 || rotor > n_rotors {
        return Err(("rotor", format!("rotor {rotor} outside 1..={n_rotors}")));
    }
    Ok(())
}

fn nonneg(field: &'static str, v: f64) -> Result<(), FieldError> {
    if !(v.is_finite() && v >= 0.0) {
        return Err((field, format!("must be finite and ≥ 0, got {v}")));
    }
    Ok(())
}

/// In [0, 1]: an efficiency or a scale.
fn fraction(field: &'static str, v: f64) -> Result<(), FieldError> {
    if !(0.0..=1.0).contains(&v) {
        return Err((field, format!("{v} outside [0, 1]")));
    }
    Ok(())
}

fn at_most(field: &'static str, v: f64, max: f64) -> Result<(), FieldError> {
    if v > max { Err((field, format!("{} above the limit {max}", num(v)))) } else { Ok(()) }
}

/// Every component finite and within ±max.
fn within3(field: &'static str, v: &[f64; 3], max: f64) -> Result<(), FieldError> {
    if !v.iter().all(|x| x.is_finite()) {
        return Err((field, "must be finite".into()));
    }
    match v.iter().find(|x| x.abs() > max) {
        Some(x) => Err((field, format!("{} beyond ±{max}", num(*x)))),
        None => Ok(()),
    }
}
