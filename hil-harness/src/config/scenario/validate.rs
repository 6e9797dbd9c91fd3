//! The checks of a loaded scenario beyond its schema: ranges, signs, run length, faults. The
//! first bad field is the error, in the order of the file's tables.

use super::{Scenario, ScenarioError, validate_fault};
use crate::wire::Mode;

impl Scenario {
    fn invalid(&self, field: &str, message: impl Into<String>) -> ScenarioError {
        ScenarioError::Invalid {
            path: self.path.clone(),
            at: self.path.display().to_string(),
            field: field.into(),
            message: message.into(),
        }
    }

    pub(super) fn validate(&self) -> Result<(), ScenarioError> {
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
}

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
