//! The checks of a loaded scenario beyond its schema: each value against its physical range
//! (`config::ranges`: refused outside it, a warning outside the usual span), signs, run
//! length, what the integrator can follow, faults and expectations. The first bad field is
//! the error, in the order of the file's tables.

use super::{Expect, Scenario, ScenarioError, validate_fault};
use crate::config::ranges::{self as r, Checks, MAX_FAULTS, Range};
use crate::wire::Mode;

/// A bad field and why.
type FieldError = (String, String);
/// An expectation's values with their ranges.
type Values<'a> = &'a [(&'a str, f64, Range)];

fn bad<T>(field: &str, message: impl Into<String>) -> Result<T, FieldError> {
    Err((field.to_string(), message.into()))
}

impl Scenario {
    /// Every check, table by table in the order of the file: the first bad field is the
    /// error; the warnings go to `c` (unlocated).
    pub(super) fn validate(&self, c: &mut Checks) -> Result<(), ScenarioError> {
        self.validate_timing(c)
            .and_then(|()| self.validate_plant(c))
            .and_then(|()| self.validate_sensors(c))
            .and_then(|()| self.validate_controller(c))
            .and_then(|()| self.validate_observer(c))
            .and_then(|()| self.validate_modes(c))
            .and_then(|()| self.validate_assess(c))
            .and_then(|()| self.validate_faults(c))
            .and_then(|()| self.validate_expects(c))
            .map_err(|(field, message)| ScenarioError::Invalid {
                path: self.path.clone(),
                at: self.path.display().to_string(),
                field,
                message,
            })
    }

    /// A time in the run: in range, and a warning when the run ends before it.
    fn time(&self, c: &mut Checks, field: &str, t: f64, what: &str) -> Result<(), FieldError> {
        c.check(field, t, r::TIME_S)?;
        if t >= self.duration_s {
            c.warn(field, format!("{t} s is at or after the run's end ({} s): {what}", self.duration_s));
        }
        Ok(())
    }

    /// The rate and the run length.
    fn validate_timing(&self, c: &mut Checks) -> Result<(), FieldError> {
        if !(250..=10_000).contains(&self.rate_hz) {
            return bad("rate_hz", format!("{} Hz outside 250..=10000", self.rate_hz));
        }
        check_length(self.duration_s, self.rate_hz).or_else(|msg| bad("duration_s", msg))?;
        if self.duration_s > r::USUAL_RUN_S {
            c.warn(
                "duration_s",
                format!("{} h is longer than a day's soak; loaded as given", self.duration_s / 3600.0),
            );
        }
        Ok(())
    }

    /// `[initial]` and `[plant]`, and what the RK4 step can follow.
    fn validate_plant(&self, c: &mut Checks) -> Result<(), FieldError> {
        c.check("initial.altitude_m", self.initial.altitude_m, r::ALTITUDE_M)?;
        c.check("initial.yaw_deg", self.initial.yaw_deg, r::YAW_DEG)?;
        let p = &self.plant;
        c.check("plant.motor_time_constant_s", p.motor_time_constant_s, r::MOTOR_TIME_CONSTANT_S)?;
        c.check("plant.drag_n_per_mps", p.drag_n_per_mps, r::DRAG_N_PER_MPS)?;
        c.check_each("plant.rotational_drag_nm_per_radps", &p.rotational_drag_nm_per_radps, |_| r::ROTATIONAL_DRAG)?;
        c.check("plant.crash_speed_mps", p.crash_speed_mps, r::CRASH_SPEED_MPS)?;
        c.check("plant.crash_tilt_deg", p.crash_tilt_deg, r::TILT_DEG)?;
        // Drag over mass (inertia) is a decay rate the step must follow.
        let a = &self.airframe;
        let mut decays =
            vec![("plant.drag_n_per_mps".to_string(), p.drag_n_per_mps, "N/(m/s)", a.mass_kg, "mass", "kg")];
        for (i, (d, j)) in p.rotational_drag_nm_per_radps.iter().zip(a.inertia_kgm2).enumerate() {
            let f = format!("plant.rotational_drag_nm_per_radps[{i}]");
            decays.push((f, *d, "N·m/(rad/s)", j, "moment of inertia", "kg·m²"));
        }
        for (field, drag, unit, over, what, per) in decays {
            let k_dt = drag / over * self.dt();
            if k_dt > r::RK4_MAX_K_DT {
                let m = format!(
                    "{drag} {unit} over the airframe's {what} {} {per} damps at {:.0} 1/s, faster than a {} Hz step can follow (k·dt {k_dt:.2} > {}): raise rate_hz or lower the drag",
                    r::num(over),
                    drag / over,
                    self.rate_hz,
                    r::RK4_MAX_K_DT
                );
                return bad(&field, m);
            }
        }
        Ok(())
    }

    fn validate_sensors(&self, c: &mut Checks) -> Result<(), FieldError> {
        let s = &self.sensors;
        c.check("sensors.noise_altitude_m", s.noise_altitude_m, r::NOISE_ALTITUDE_M)?;
        c.check("sensors.noise_vertical_speed_mps", s.noise_vertical_speed_mps, r::NOISE_SPEED_MPS)?;
        c.check("sensors.noise_angle_rad", s.noise_angle_rad, r::NOISE_ANGLE_RAD)?;
        c.check("sensors.noise_rate_radps", s.noise_rate_radps, r::NOISE_RATE_RADPS)?;
        c.check_each("sensors.bias", &s.bias, |i| if i == 0 { r::BIAS_ALTITUDE_M } else { r::BIAS_ANGLE_RAD })?;
        c.check("sensors.delay_cycles", f64::from(s.delay_cycles), r::DELAY_CYCLES)
    }

    /// The controller's gains and limits (its start mode goes with the monitor's settings).
    fn validate_controller(&self, c: &mut Checks) -> Result<(), FieldError> {
        let k = &self.controller;
        for (f, v) in [
            ("controller.altitude_kp", k.altitude_kp),
            ("controller.altitude_ki", k.altitude_ki),
            ("controller.altitude_kd", k.altitude_kd),
            ("controller.angle_kp", k.angle_kp),
            ("controller.rate_kp", k.rate_kp),
            ("controller.rate_ki", k.rate_ki),
            ("controller.rate_kd", k.rate_kd),
            ("controller.yaw_kp", k.yaw_kp),
            ("controller.yaw_rate_kp", k.yaw_rate_kp),
            ("controller.yaw_rate_ki", k.yaw_rate_ki),
        ] {
            c.check(f, v, r::GAIN)?;
        }
        c.check("controller.altitude_i_limit", k.altitude_i_limit, r::ALTITUDE_I_LIMIT)?;
        c.check("controller.rate_i_limit", k.rate_i_limit, r::RATE_I_LIMIT)?;
        c.check("controller.max_rate_radps", k.max_rate_radps, r::MAX_RATE_RADPS)?;
        c.check("controller.descent_rate_mps", k.descent_rate_mps, r::DESCENT_RATE_MPS)?;
        if let Some(h) = k.altitude_ref_m {
            c.check("controller.altitude_ref_m", h, r::ALTITUDE_M)?;
        }
        if let Some(t) = k.forced_from_s {
            self.time(c, "controller.forced_from_s", t, "the model is never forced")?;
            if k.switching {
                return bad("controller.forced_from_s", "needs switching = false (a forced model)");
            }
        }
        Ok(())
    }

    fn validate_observer(&self, c: &mut Checks) -> Result<(), FieldError> {
        let o = &self.observer;
        c.check("observer.sigma_p", o.sigma_p, r::SIGMA_P_M)?;
        c.check("observer.sigma_rate", o.sigma_rate, r::SIGMA_RATE_RADPS)?;
        c.check("observer.q_thrust", o.q_thrust, r::PROCESS_NOISE)?;
        c.check("observer.q_torque", o.q_torque, r::PROCESS_NOISE)?;
        c.check("observer.q_accel", o.q_accel, r::PROCESS_NOISE)?;
        c.check_each("observer.bias", &o.bias, |i| if i == 0 { r::ESTIMATE_BIAS_N } else { r::ESTIMATE_BIAS_NM })?;
        c.check("observer.delay_s", o.delay_s, r::OBSERVER_DELAY_S)?;
        if o.delay_s * f64::from(self.rate_hz) > 4096.0 {
            return bad("observer.delay_s", "more than 4096 cycles");
        }
        Ok(())
    }

    /// What decides the modes: the monitor's settings, and the mode the controller starts in.
    fn validate_modes(&self, c: &mut Checks) -> Result<(), FieldError> {
        let m = &self.monitor;
        c.check("monitor.min_dwell_s", m.min_dwell_s, r::DWELL_S)?;
        c.check("monitor.confirm_s", m.confirm_s, r::CONFIRM_S)?;
        c.check("monitor.confidence_k", m.confidence_k, r::CONFIDENCE_K)?;
        c.check("monitor.stale_after_s", m.stale_after_s, r::STALE_AFTER_S)?;
        // Past the run's end is no warning: a short run of a default monitor arms after it.
        c.check("monitor.arm_after_s", m.arm_after_s, r::TIME_S)?;
        c.check("monitor.upgrade_margin", m.upgrade_margin, r::UPGRADE_MARGIN)?;
        c.check("monitor.sink_bound_m", m.sink_bound_m, r::ALTITUDE_ERROR_M)?;
        if self.controller.initial_mode == Mode::Land {
            return bad("controller.initial_mode", "LAND is not a mode to start in: use M1, M2 or M3");
        }
        Ok(())
    }

    fn validate_assess(&self, c: &mut Checks) -> Result<(), FieldError> {
        if let Some(a) = &self.assess {
            self.time(c, "assess.from_s", a.from_s, "nothing is assessed")?;
            c.check("assess.delay_s", a.delay_s, r::TIME_S)?;
            c.check("assess.window_s", a.window_s, r::SPAN_S)?;
            c.check("assess.settle_s", a.settle_s, r::TIME_S)?;
            c.check("assess.band_m", a.band_m, r::BAND_M)?;
        }
        Ok(())
    }

    /// The fault timeline: its length, times, values (the bounds live faults share), and a
    /// `[can]` table for the faults only virtual ESCs act on.
    fn validate_faults(&self, c: &mut Checks) -> Result<(), FieldError> {
        if self.faults.len() > MAX_FAULTS {
            let m = format!("{} [[fault]] tables, more than the limit of {MAX_FAULTS}", self.faults.len());
            return bad(&format!("fault[{MAX_FAULTS}]"), m);
        }
        for (i, f) in self.faults.iter().enumerate() {
            let field = format!("fault[{i}]");
            self.time(c, &format!("{field}.at_s"), f.at_s.0, "it never applies")?;
            validate_fault(&f.kind, self.airframe.n_rotors()).or_else(|(k, msg)| bad(&format!("{field}.{k}"), msg))?;
            if let (Some(kind), None) = (f.kind.esc_kind(), &self.can) {
                return bad(&format!("{field}.kind"), format!("{kind} acts on the ESCs: it needs a [can] table"));
            }
        }
        Ok(())
    }

    /// The `[[expect]]` tables: their times in the run, their values in range.
    fn validate_expects(&self, c: &mut Checks) -> Result<(), FieldError> {
        for (i, e) in self.expect.iter().enumerate() {
            let f = |k: &str| format!("expect[{i}].{k}");
            let (times, values): (&[(&str, f64)], Values) = match *e {
                Expect::ModeAt { t_s, .. } => (&[("t_s", t_s)], &[]),
                Expect::SwitchWithin { after_s, within_s, .. } => {
                    (&[("after_s", after_s)], &[("within_s", within_s, r::SPAN_S)])
                }
                Expect::MinAltitudeM { value, after_s } => (&[("after_s", after_s)], &[("value", value, r::FLOOR_M)]),
                Expect::MaxTiltDeg { value, after_s } => (&[("after_s", after_s)], &[("value", value, r::TILT_DEG)]),
                Expect::SSign { after_s, until_s, .. } => {
                    if let Some(u) = until_s {
                        c.check(&f("until_s"), u, r::TIME_S)?;
                        if u < after_s {
                            return bad(&f("until_s"), format!("{u} s is before after_s {after_s} s"));
                        }
                    }
                    (&[("after_s", after_s)], &[])
                }
                Expect::SFalls { from_s, by, tolerance, .. } => {
                    (&[("from_s", from_s)], &[("by", by, r::S_CHANGE), ("tolerance", tolerance, r::S_CHANGE)])
                }
                Expect::NoSwitch {} | Expect::Landed {} | Expect::NoCrash {} | Expect::Crash {} => (&[], &[]),
            };
            for (k, t) in times {
                self.time(c, &f(k), *t, "the check cannot pass")?;
            }
            for (k, v, range) in values {
                c.check(&f(k), *v, *range)?;
            }
        }
        Ok(())
    }
}

/// The longest run, 11.6 days at 1 kHz. Memory does not grow with a run (the summary is
/// streamed); the limit catches a mistyped duration (`1e12`) at load instead of a bench that
/// never ends.
pub const MAX_CYCLES: u64 = 1_000_000_000;

/// `duration_s` at `rate_hz` is a finite run of at least one cycle and at most
/// [`MAX_CYCLES`] cycles.
pub fn check_length(duration_s: f64, rate_hz: u32) -> Result<(), String> {
    if !(duration_s.is_finite() && duration_s > 0.0) {
        return Err(format!("{duration_s} s: must be finite and > 0"));
    }
    let cycles = duration_s * f64::from(rate_hz);
    // Rounded as `Scenario::cycles` rounds: below half a cycle a run has none.
    if cycles.round() < 1.0 {
        return Err(format!(
            "{} s at {rate_hz} Hz is less than one cycle ({} s)",
            r::num(duration_s),
            1.0 / f64::from(rate_hz)
        ));
    }
    if cycles > MAX_CYCLES as f64 {
        return Err(format!(
            "{duration_s} s at {rate_hz} Hz is {cycles:.3e} cycles, more than the limit of {MAX_CYCLES} ({:.1} h at this rate)",
            MAX_CYCLES as f64 / f64::from(rate_hz) / 3600.0
        ));
    }
    Ok(())
}
