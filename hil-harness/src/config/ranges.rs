//! The physical range of every number in an airframe, scenario or campaign file, in one place
//! (the guide's table, `bench-rig/doc/configs.md`, is checked against [`TABLE`]). Outside its
//! range a value is refused: no multicopter has it, or the integrator cannot fly it. Inside
//! the range but outside the usual span of lab vehicles (a 20-g micro quad to a 50-kg
//! heavy lifter) it loads, with a warning that names the field.

use std::fmt;

use super::scenario::{MAX_CYCLES, fault_limits as lim};

/// A value's range: refused outside `lo..=hi`, a warning outside `usual`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    pub lo: f64,
    pub hi: f64,
    pub usual: (f64, f64),
    pub unit: &'static str,
}

impl Range {
    /// A range whose every value is usual.
    pub const fn new(lo: f64, hi: f64, unit: &'static str) -> Self {
        Range { lo, hi, usual: (lo, hi), unit }
    }

    pub const fn usual(self, lo: f64, hi: f64) -> Self {
        Range { usual: (lo, hi), ..self }
    }

    /// Err: refused, and why. Ok(Some): loads, with this warning.
    pub fn check(&self, v: f64) -> Result<Option<String>, String> {
        let u = if self.unit.is_empty() { String::new() } else { format!(" {}", self.unit) };
        if !v.is_finite() {
            return Err(format!("must be a finite number, got {v}"));
        }
        if !(self.lo..=self.hi).contains(&v) {
            return Err(format!("{}{u} is outside {}{u}, the range the bench accepts", num(v), span(self.lo, self.hi)));
        }
        let (a, b) = self.usual;
        if !(a..=b).contains(&v) {
            return Ok(Some(format!("{}{u} is outside the usual {}{u}; loaded as given", num(v), span(a, b))));
        }
        Ok(None)
    }
}

/// "lo to hi", as the guide's table writes it.
fn span(lo: f64, hi: f64) -> String {
    format!("{} to {}", num(lo), num(hi))
}

/// A number as a person would write it: 1e30 and 1e-300, not thirty digits.
pub fn num(v: f64) -> String {
    if v != 0.0 && (v.abs() >= 1e6 || v.abs() < 1e-4) { format!("{v:e}") } else { format!("{v}") }
}

/// The longest run, s: [`MAX_CYCLES`] at the lowest rate (250 Hz). Every time in a file
/// (a fault's `at_s`, an expectation's `after_s`) lies in [0, this].
pub const MAX_RUN_S: f64 = MAX_CYCLES as f64 / 250.0;
/// The usual longest run: a day's soak.
pub const USUAL_RUN_S: f64 = 24.0 * 3600.0;

// ---- airframe ----
/// A 27-g Crazyflie to a 25-kg octocopter are usual; up to a passenger drone loads.
pub const MASS_KG: Range = Range::new(1e-3, 1000.0, "kg").usual(0.02, 50.0);
/// Titan (1.35) to Jupiter (24.8); usual: the Earth's surface.
pub const GRAVITY_MPS2: Range = Range::new(0.5, 30.0, "m/s²").usual(9.7, 9.9);
pub const INERTIA_KGM2: Range = Range::new(1e-7, 1e4, "kg·m²").usual(5e-6, 20.0);
/// Beyond a turn either way is a typo, and far beyond it no angle is left (sin(1e300°)).
pub const ANGLE_DEG: Range = Range::new(-360.0, 360.0, "deg");
pub const ARM_M: Range = Range::new(1e-3, 20.0, "m").usual(0.02, 2.0);
pub const MAX_THRUST_N: Range = Range::new(1e-3, 1e5, "N").usual(0.05, 1000.0);
pub const TORQUE_RATIO_M: Range = Range::new(1e-5, 1.0, "m").usual(1e-3, 0.2);

// ---- scenario ----
pub const ALTITUDE_M: Range = Range::new(0.01, 20_000.0, "m").usual(0.1, 500.0);
pub const YAW_DEG: Range = Range::new(-360.0, 360.0, "deg");
pub const MOTOR_TIME_CONSTANT_S: Range = Range::new(1e-4, 10.0, "s").usual(0.005, 0.5);
pub const DRAG_N_PER_MPS: Range = Range::new(0.0, 1e4, "N/(m/s)").usual(0.0, 50.0);
pub const ROTATIONAL_DRAG: Range = Range::new(0.0, 100.0, "N·m/(rad/s)").usual(0.0, 1.0);
pub const CRASH_SPEED_MPS: Range = Range::new(0.01, 100.0, "m/s").usual(0.3, 10.0);
/// A tilt: 180° is upside down.
pub const TILT_DEG: Range = Range::new(0.1, 180.0, "deg").usual(5.0, 90.0);
pub const NOISE_ALTITUDE_M: Range = Range::new(0.0, 100.0, "m").usual(0.0, 2.0);
pub const NOISE_SPEED_MPS: Range = Range::new(0.0, 100.0, "m/s").usual(0.0, 2.0);
/// Angles: up to half a turn (just above π).
pub const NOISE_ANGLE_RAD: Range = Range::new(0.0, 3.15, "rad").usual(0.0, 0.1);
pub const NOISE_RATE_RADPS: Range = Range::new(0.0, 100.0, "rad/s").usual(0.0, 1.0);
pub const BIAS_ALTITUDE_M: Range = Range::new(-1000.0, 1000.0, "m").usual(-10.0, 10.0);
pub const BIAS_ANGLE_RAD: Range = Range::new(-3.15, 3.15, "rad").usual(-0.2, 0.2);
pub const DELAY_CYCLES: Range = Range::new(0.0, 4096.0, "cycles");
/// Every PID gain (the defaults scale them by the airframe's mass and inertia).
pub const GAIN: Range = Range::new(0.0, 1e5, "").usual(0.0, 1000.0);
pub const MAX_RATE_RADPS: Range = Range::new(0.01, 100.0, "rad/s").usual(0.5, 40.0);
pub const ALTITUDE_I_LIMIT: Range = Range::new(0.0, 1e4, "m/s²").usual(0.0, 50.0);
pub const RATE_I_LIMIT: Range = Range::new(0.0, 1e5, "rad/s²").usual(0.0, 2000.0);
pub const DESCENT_RATE_MPS: Range = Range::new(0.01, 50.0, "m/s").usual(0.1, 5.0);
pub const SIGMA_P_M: Range = Range::new(1e-6, 100.0, "m").usual(1e-4, 2.0);
pub const SIGMA_RATE_RADPS: Range = Range::new(1e-6, 100.0, "rad/s").usual(1e-4, 1.0);
/// q_thrust, q_torque, q_accel: a random walk's intensity.
pub const PROCESS_NOISE: Range = Range::new(1e-6, 1e4, "").usual(1e-3, 100.0);
pub const ESTIMATE_BIAS_N: Range = Range::new(-1e5, 1e5, "N").usual(-100.0, 100.0);
pub const ESTIMATE_BIAS_NM: Range = Range::new(-1e4, 1e4, "N·m").usual(-10.0, 10.0);
/// And at most 4096 cycles (the observer's delay line).
pub const OBSERVER_DELAY_S: Range = Range::new(0.0, 20.0, "s").usual(0.0, 1.0);
pub const DWELL_S: Range = Range::new(0.0, 3600.0, "s").usual(0.0, 10.0);
pub const CONFIRM_S: Range = Range::new(0.0, 3600.0, "s").usual(0.0, 1.0);
pub const CONFIDENCE_K: Range = Range::new(0.0, 100.0, "").usual(0.0, 10.0);
pub const STALE_AFTER_S: Range = Range::new(1e-4, 3600.0, "s").usual(1e-3, 1.0);
/// s is at most 1: a margin above 1 never lets a mode back.
pub const UPGRADE_MARGIN: Range = Range::new(0.0, 10.0, "").usual(0.0, 0.5);
/// A time in a run (a fault, an expectation, `arm_after_s`); past the run's end is a warning.
pub const TIME_S: Range = Range::new(0.0, MAX_RUN_S, "s");
/// A span of time that must not be empty.
pub const SPAN_S: Range = Range::new(1e-4, MAX_RUN_S, "s");
pub const BAND_M: Range = Range::new(1e-3, 1000.0, "m").usual(0.01, 10.0);
/// The floor of `min_altitude_m`.
pub const FLOOR_M: Range = Range::new(-1000.0, 20_000.0, "m");
/// An altitude loss or error a campaign judges by.
pub const ALTITUDE_ERROR_M: Range = Range::new(1e-3, 20_000.0, "m");
/// A change of s (`s_falls`: by, tolerance).
pub const S_CHANGE: Range = Range::new(0.0, 1000.0, "");
pub const GUST_TAU_S: Range = Range::new(1e-3, 3600.0, "s");
/// The `[can]` time-outs.
pub const TIMEOUT_S: Range = Range::new(1e-3, 3600.0, "s");
pub const RAMP_PER_S: Range = Range::new(1e-3, 1e6, "1/s");

// ---- [can.esc_sim] ----
pub const STATUS_RATE_HZ: Range = Range::new(0.1, 2000.0, "Hz");
pub const RPM_NOISE: Range = Range::new(0.0, 1e5, "rpm");
pub const CURRENT_A: Range = Range::new(0.0, 1000.0, "A");
pub const PACK_VOLTAGE_V: Range = Range::new(0.1, 1000.0, "V").usual(3.0, 100.0);
pub const RESISTANCE_OHM: Range = Range::new(0.0, 100.0, "Ω");
pub const THERMAL_RESISTANCE: Range = Range::new(1e-3, 1e4, "K/W");
pub const THERMAL_CAPACITANCE: Range = Range::new(1e-3, 1e7, "J/K");
/// −40 °C to 70 °C are usual.
pub const AMBIENT_K: Range = Range::new(1.0, 1000.0, "K").usual(233.0, 343.0);

/// At most this many `[[fault]]` tables: a fault every 0.36 s for an hour. More is a
/// generated file gone wrong (100,000 of them made a 270-MB file).
pub const MAX_FAULTS: usize = 10_000;
/// At most this many points in a `[can]` curve: each is looked up every cycle for every rotor.
pub const MAX_CURVE_POINTS: usize = 256;

/// RK4 follows a decay e^(−k t) only while k·dt stays inside its stability region (2.78 on
/// the real axis); past this the plant's state grows without bound.
pub const RK4_MAX_K_DT: f64 = 2.5;

/// The guide's table: the fields and their range (the checks name the same constants).
pub const TABLE: &[(&str, Range)] = &[
    ("`mass_kg`", MASS_KG),
    ("`gravity_mps2`", GRAVITY_MPS2),
    ("`inertia_kgm2` (each)", INERTIA_KGM2),
    ("`rotor.angle_deg`", ANGLE_DEG),
    ("`rotor.arm_m`", ARM_M),
    ("`rotor.max_thrust_n`", MAX_THRUST_N),
    ("`rotor.torque_ratio_m`", TORQUE_RATIO_M),
    ("`initial.altitude_m`, `controller.altitude_ref_m`", ALTITUDE_M),
    ("`initial.yaw_deg`", YAW_DEG),
    ("`plant.motor_time_constant_s`, `can.esc_sim.time_constant_s`", MOTOR_TIME_CONSTANT_S),
    ("`plant.drag_n_per_mps`", DRAG_N_PER_MPS),
    ("`plant.rotational_drag_nm_per_radps` (each)", ROTATIONAL_DRAG),
    ("`plant.crash_speed_mps`", CRASH_SPEED_MPS),
    ("`plant.crash_tilt_deg`, `ground_truth.max_tilt_deg`, `max_tilt_deg` value", TILT_DEG),
    ("`sensors.noise_altitude_m`", NOISE_ALTITUDE_M),
    ("`sensors.noise_vertical_speed_mps`", NOISE_SPEED_MPS),
    ("`sensors.noise_angle_rad`", NOISE_ANGLE_RAD),
    ("`sensors.noise_rate_radps`", NOISE_RATE_RADPS),
    ("`sensors.bias[0]` (altitude)", BIAS_ALTITUDE_M),
    ("`sensors.bias[1..3]` (roll, pitch, yaw)", BIAS_ANGLE_RAD),
    ("`sensors.delay_cycles`", DELAY_CYCLES),
    ("`controller.*_kp`, `*_ki`, `*_kd`", GAIN),
    ("`controller.max_rate_radps`", MAX_RATE_RADPS),
    ("`controller.altitude_i_limit`", ALTITUDE_I_LIMIT),
    ("`controller.rate_i_limit`", RATE_I_LIMIT),
    ("`controller.descent_rate_mps`", DESCENT_RATE_MPS),
    ("`observer.sigma_p`", SIGMA_P_M),
    ("`observer.sigma_rate`", SIGMA_RATE_RADPS),
    ("`observer.q_thrust`, `q_torque`, `q_accel`", PROCESS_NOISE),
    ("`observer.bias[0]` (thrust)", ESTIMATE_BIAS_N),
    ("`observer.bias[1..3]` (torques)", ESTIMATE_BIAS_NM),
    ("`observer.delay_s` (and at most 4096 cycles)", OBSERVER_DELAY_S),
    ("`monitor.min_dwell_s`", DWELL_S),
    ("`monitor.confirm_s`", CONFIRM_S),
    ("`monitor.confidence_k`", CONFIDENCE_K),
    ("`monitor.stale_after_s`", STALE_AFTER_S),
    ("`monitor.upgrade_margin`", UPGRADE_MARGIN),
    (
        "every time in a run: `at_s`, `after_s`, `t_s`, `from_s`, `until_s`, `settle_s`, `arm_after_s`, `forced_from_s`, delays",
        TIME_S,
    ),
    ("every span: `within_s`, `window_s`, `after_s` (campaign)", SPAN_S),
    ("`assess.band_m`, `ground_truth.recovery_band_m`", BAND_M),
    ("`min_altitude_m` value", FLOOR_M),
    ("`ground_truth.max_altitude_loss_m`, `max_steady_altitude_error_m`, `monitor.sink_bound_m`", ALTITUDE_ERROR_M),
    ("`s_falls` by, tolerance", S_CHANGE),
    ("wind `gust_tau_s`", GUST_TAU_S),
    ("`can.*_timeout_s`", TIMEOUT_S),
    ("`can.ramp_per_s`", RAMP_PER_S),
    ("`can.esc_sim.status_rate_hz`", STATUS_RATE_HZ),
    ("`can.esc_sim.rpm_noise`", RPM_NOISE),
    ("`can.esc_sim.*_current_a`", CURRENT_A),
    ("`can.esc_sim.pack_voltage_v`", PACK_VOLTAGE_V),
    ("`can.esc_sim.*_resistance_ohm`", RESISTANCE_OHM),
    ("`can.esc_sim.thermal_resistance_k_per_w`", THERMAL_RESISTANCE),
    ("`can.esc_sim.thermal_capacitance_j_per_k`", THERMAL_CAPACITANCE),
    ("`can.esc_sim.ambient_k`", AMBIENT_K),
    // The bounds a fault keeps in a file or sent live (`validate_fault`).
    ("fault `efficiency`, battery `min_scale`", Range::new(0.0, 1.0, "")),
    ("payload `mass_kg`", Range::new(0.0, lim::MASS_KG, "kg")),
    ("payload `offset_m` (each)", Range::new(-lim::OFFSET_M, lim::OFFSET_M, "m")),
    ("battery `drain_per_s`", Range::new(0.0, lim::DRAIN_PER_S, "1/s")),
    ("wind `velocity_mps` (each)", Range::new(-lim::WIND_MPS, lim::WIND_MPS, "m/s")),
    ("wind `gust_mps`", Range::new(0.0, lim::WIND_MPS, "m/s")),
    ("sensor `bias`", Range::new(-lim::SENSOR_BIAS, lim::SENSOR_BIAS, "")),
    ("sensor `noise_scale`", Range::new(0.0, lim::NOISE_SCALE, "")),
    ("disturbance `force_n` (each)", Range::new(-lim::FORCE_N, lim::FORCE_N, "N")),
    ("disturbance `torque_nm` (each)", Range::new(-lim::TORQUE_NM, lim::TORQUE_NM, "N·m")),
    ("esc_noise `rpm_sigma`", Range::new(0.0, lim::RPM_SIGMA, "rpm")),
    ("esc_thermal `heat_w`", Range::new(0.0, lim::HEAT_W, "W")),
    ("esc_wrong `rpm_scale`, `current_scale`", Range::new(-lim::TELEMETRY_SCALE, lim::TELEMETRY_SCALE, "")),
    ("esc_wrong `rpm_bias`", Range::new(-lim::RPM_BIAS, lim::RPM_BIAS, "rpm")),
    ("esc_wrong `current_bias`", Range::new(-lim::CURRENT_BIAS_A, lim::CURRENT_BIAS_A, "A")),
];

/// The guide's row of a [`TABLE`] entry.
pub fn table_row(fields: &str, r: &Range) -> String {
    let u = if r.unit.is_empty() { String::new() } else { format!(" {}", r.unit) };
    let usual =
        if r.usual == (r.lo, r.hi) { "(all)".to_string() } else { format!("{}{u}", span(r.usual.0, r.usual.1)) };
    format!("| {fields} | {}{u} | {usual} |", span(r.lo, r.hi))
}

/// A value that loads but is odd for a lab vehicle, and where it is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Warning {
    /// "airframe", "scenario" or "campaign".
    pub file: &'static str,
    /// "path:line:column" where the text has the field, else the path.
    pub at: String,
    pub field: String,
    pub message: String,
}

impl fmt::Display for Warning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {}: field `{}`: {}", self.file, self.at, self.field, self.message)
    }
}

/// The range checks of one file: refusals are the caller's error, warnings kept as (field,
/// message) until the text is at hand to locate them.
#[derive(Debug, Default)]
pub struct Checks {
    pub warnings: Vec<(String, String)>,
}

impl Checks {
    /// `v` against `r`: Err((field, why)) when refused.
    pub fn check(&mut self, field: &str, v: f64, r: Range) -> Result<(), (String, String)> {
        match r.check(v) {
            Ok(None) => Ok(()),
            Ok(Some(w)) => {
                self.warn(field, w);
                Ok(())
            }
            Err(e) => Err((field.to_string(), e)),
        }
    }

    /// Each item of the array `field` against its range (`range(i)`), named `field[i]`.
    pub fn check_each(
        &mut self,
        field: &str,
        v: &[f64],
        range: impl Fn(usize) -> Range,
    ) -> Result<(), (String, String)> {
        v.iter().enumerate().try_for_each(|(i, x)| self.check(&format!("{field}[{i}]"), *x, range(i)))
    }

    pub fn warn(&mut self, field: &str, message: impl Into<String>) {
        self.warnings.push((field.to_string(), message.into()));
    }

    /// The warnings, located in `text` (read from `path`).
    pub fn located(self, file: &'static str, path: &std::path::Path, text: &str) -> Vec<Warning> {
        self.warnings
            .into_iter()
            .map(|(field, message)| Warning { file, at: super::locate(path, text, &field), field, message })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_value_is_refused_warned_or_taken() {
        assert_eq!(MASS_KG.check(1.5), Ok(None));
        let w = MASS_KG.check(200.0).expect("loads").expect("a warning");
        assert_eq!(w, "200 kg is outside the usual 0.02 to 50 kg; loaded as given");
        let e = MASS_KG.check(1e-300).expect_err("refused");
        assert_eq!(e, "1e-300 kg is outside 0.001 to 1000 kg, the range the bench accepts");
        assert!(MASS_KG.check(f64::NAN).expect_err("NaN").contains("finite"));
        assert!(GAIN.check(f64::INFINITY).is_err());
    }

    #[test]
    fn every_range_is_ordered_and_its_usual_span_inside() {
        for (f, r) in TABLE {
            assert!(r.lo <= r.usual.0 && r.usual.0 <= r.usual.1 && r.usual.1 <= r.hi, "{f}: {r:?}");
        }
    }

    /// The guide lists every range as the code has it.
    #[test]
    fn the_guide_has_every_range() {
        let guide = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../bench-rig/doc/configs.md"))
            .expect("configs.md");
        let missing: Vec<String> =
            TABLE.iter().map(|(f, r)| table_row(f, r)).filter(|row| !guide.contains(row)).collect();
        assert!(missing.is_empty(), "bench-rig/doc/configs.md lacks the rows\n{}", missing.join("\n"));
    }
}
