//! The checks of a loaded scenario beyond its schema: ranges, signs, run length, faults. The
//! first bad field is the error, in the order of the file's tables.

use super::{Scenario, ScenarioError, validate_fault};
use crate::wire::Mode;

impl Scenario {
    /// Every check, table by table in the order of the file: the first bad field is the error.
    pub(super) fn validate(&self) -> Result<(), ScenarioError> {
        self.validate_timing()?;
        self.validate_plant()?;
        self.validate_sensors()?;
        self.validate_controller()?;
        self.validate_observer()?;
        self.validate_modes()?;
        self.validate_assess()?;
        self.validate_faults()
    }

    fn invalid(&self, field: &str, message: impl Into<String>) -> ScenarioError {
        ScenarioError::Invalid {
            path: self.path.clone(),
            at: self.path.display().to_string(),
            field: field.into(),
            message: message.into(),
        }
    }

    fn nonneg(&self, field: &str, v: f64) -> Result<(), ScenarioError> {
        if v.is_finite() && v >= 0.0 {
            Ok(())
        } else {
            Err(self.invalid(field, format!("must be finite and ≥ 0, got {v}")))
        }
    }

    fn pos(&self, field: &str, v: f64) -> Result<(), ScenarioError> {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(self.invalid(field, format!("must be finite and > 0, got {v}")))
        }
    }

    /// The rate and the run length.
    fn validate_timing(&self) -> Result<(), ScenarioError> {
        if !(250..=10_000).contains(&self.rate_hz) {
            return Err(self.invalid("rate_hz", format!("{} Hz outside 250..=10000", self.rate_hz)));
        }
        if let Err(msg) = check_length(self.duration_s, self.rate_hz) {
            return Err(self.invalid("duration_s", msg));
        }
        Ok(())
    }

    /// `[initial]` and `[plant]`.
    fn validate_plant(&self) -> Result<(), ScenarioError> {
        self.pos("initial.altitude_m", self.initial.altitude_m)?;
        self.nonneg("initial.yaw_deg", self.initial.yaw_deg.abs())?;
        let p = &self.plant;
        self.pos("plant.motor_time_constant_s", p.motor_time_constant_s)?;
        self.nonneg("plant.drag_n_per_mps", p.drag_n_per_mps)?;
        for v in p.rotational_drag_nm_per_radps {
            self.nonneg("plant.rotational_drag_nm_per_radps", v)?;
        }
        self.pos("plant.crash_speed_mps", p.crash_speed_mps)?;
        self.pos("plant.crash_tilt_deg", p.crash_tilt_deg)
    }

    fn validate_sensors(&self) -> Result<(), ScenarioError> {
        let s = &self.sensors;
        for (f, v) in [
            ("sensors.noise_altitude_m", s.noise_altitude_m),
            ("sensors.noise_vertical_speed_mps", s.noise_vertical_speed_mps),
            ("sensors.noise_angle_rad", s.noise_angle_rad),
            ("sensors.noise_rate_radps", s.noise_rate_radps),
        ] {
            self.nonneg(f, v)?;
        }
        for v in s.bias {
            self.nonneg("sensors.bias", v.abs())?;
        }
        if s.delay_cycles > 4096 {
            return Err(self.invalid("sensors.delay_cycles", format!("{} > 4096", s.delay_cycles)));
        }
        Ok(())
    }

    /// The controller's gains and limits (its start mode goes with the monitor's settings).
    fn validate_controller(&self) -> Result<(), ScenarioError> {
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
            self.nonneg(f, v)?;
        }
        self.pos("controller.max_rate_radps", c.max_rate_radps)?;
        self.pos("controller.descent_rate_mps", c.descent_rate_mps)?;
        if let Some(h) = c.altitude_ref_m {
            self.pos("controller.altitude_ref_m", h)?;
        }
        if let Some(t) = c.forced_from_s {
            self.nonneg("controller.forced_from_s", t)?;
            if c.switching {
                return Err(self.invalid("controller.forced_from_s", "needs switching = false (a forced model)"));
            }
        }
        Ok(())
    }

    fn validate_observer(&self) -> Result<(), ScenarioError> {
        let o = &self.observer;
        self.pos("observer.sigma_p", o.sigma_p)?;
        self.pos("observer.sigma_rate", o.sigma_rate)?;
        self.pos("observer.q_thrust", o.q_thrust)?;
        self.pos("observer.q_torque", o.q_torque)?;
        self.pos("observer.q_accel", o.q_accel)?;
        for v in o.bias {
            self.nonneg("observer.bias", v.abs())?;
        }
        self.nonneg("observer.delay_s", o.delay_s)?;
        if o.delay_s * f64::from(self.rate_hz) > 4096.0 {
            return Err(self.invalid("observer.delay_s", "more than 4096 cycles"));
        }
        Ok(())
    }

    /// What decides the modes: the monitor's settings, and the mode the controller starts in.
    fn validate_modes(&self) -> Result<(), ScenarioError> {
        let m = &self.monitor;
        self.nonneg("monitor.min_dwell_s", m.min_dwell_s)?;
        self.nonneg("monitor.confirm_s", m.confirm_s)?;
        self.nonneg("monitor.confidence_k", m.confidence_k)?;
        self.pos("monitor.stale_after_s", m.stale_after_s)?;
        self.nonneg("monitor.arm_after_s", m.arm_after_s)?;
        self.nonneg("monitor.upgrade_margin", m.upgrade_margin)?;
        if self.controller.initial_mode == Mode::Land {
            return Err(self.invalid("controller.initial_mode", "LAND is not a mode to start in: use M1, M2 or M3"));
        }
        Ok(())
    }

    fn validate_assess(&self) -> Result<(), ScenarioError> {
        if let Some(a) = &self.assess {
            self.nonneg("assess.from_s", a.from_s)?;
            self.nonneg("assess.delay_s", a.delay_s)?;
            self.pos("assess.window_s", a.window_s)?;
            self.nonneg("assess.settle_s", a.settle_s)?;
            self.pos("assess.band_m", a.band_m)?;
        }
        Ok(())
    }

    /// The fault timeline: times, values (the bounds live faults share), and a `[can]` table
    /// for the faults only virtual ESCs act on.
    fn validate_faults(&self) -> Result<(), ScenarioError> {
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
