//! The monitor step: estimate → verdict (ρ, σ, s per model with confidence bounds, and the
//! dwell-filtered mode). A non-finite or stale estimate gives an explicit invalid verdict.

use nalgebra::Matrix2;

use crate::authority::{Authority, Model, ModelAuthority, acai_lower_bound, doc_from_rho, safety_measure};
use crate::modes::{Mode, ModeFilter, select_mode};
use crate::observer::Estimate;
use crate::transient::{SinkModel, SinkPredictor, sink_margin};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MonitorSettings {
    pub sigma_th: [f64; 3],
    /// k in ρ(d̂) − k √λmax(P_dd).
    pub confidence_k: f64,
    pub min_dwell_cycles: u64,
    /// A downgrade must be asked for this many cycles in a row.
    pub confirm_cycles: u64,
    /// Switching back to a more capable mode needs its s above this margin.
    pub upgrade_margin: f64,
    /// An estimate older than this many cycles is stale.
    pub stale_after_cycles: u64,
    /// Before this cycle the monitor reports but does not switch (observer settling).
    pub arm_at_cycle: u64,
    /// Beyond the seed ([`crate::transient`]): the altitude loop the predicted sink is
    /// computed for, the sink bound, m, and whether Table 1 also needs each holding mode's
    /// sink within it (off by default, so the seed's framework flies as published).
    pub sink_model: SinkModel,
    pub sink_bound_m: f64,
    pub switch_on_sink: bool,
}

impl MonitorSettings {
    /// The settings a scenario configures: the airframe's σ_th and `[monitor]`, in cycles.
    pub fn for_scenario(s: &hil_harness::Scenario) -> Self {
        let m = &s.monitor;
        let cycles = |t: f64| (t * f64::from(s.rate_hz)).round() as u64;
        Self {
            sigma_th: s.airframe.sigma_th,
            confidence_k: m.confidence_k,
            min_dwell_cycles: cycles(m.min_dwell_s),
            confirm_cycles: cycles(m.confirm_s).max(1),
            upgrade_margin: m.upgrade_margin,
            stale_after_cycles: cycles(m.stale_after_s).max(1) + cycles(s.observer.delay_s),
            arm_at_cycle: cycles(m.arm_after_s),
            sink_model: SinkModel::for_scenario(s),
            sink_bound_m: m.sink_bound_m,
            switch_on_sink: m.switch_on_sink,
        }
    }
}

/// Why a verdict is invalid. Codes go on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Validity {
    Valid = 0,
    NonFinite = 1,
    Stale = 2,
}

impl Validity {
    pub fn code(self) -> u32 {
        self as u32
    }
}

/// The monitor's output for one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Verdict {
    pub cycle: u64,
    pub validity: Validity,
    /// ρ, ρ_max, σ, s of M1, M2, M3 at d̂ (NaN-free only when valid).
    pub models: [ModelAuthority; 3],
    /// Confidence lower bounds of ρ and s.
    pub rho_lower: [f64; 3],
    pub s_lower: [f64; 3],
    /// The predicted sink of M1 and M2 at d̂, m (beyond the seed; not on the wire).
    pub sink_m: [f64; 2],
    /// Table 1 on this cycle's s alone (and the sink, with `switch_on_sink`).
    pub wanted: Mode,
    /// The dwell-filtered mode the controller should fly. Invalid verdicts hold the last mode.
    pub mode: Mode,
}

#[derive(Debug, Clone)]
pub struct SafetyMonitor {
    authority: Authority,
    settings: MonitorSettings,
    sink: SinkPredictor,
    filter: ModeFilter,
    invalid: u64,
}

impl Verdict {
    /// The mode this verdict asks the plant to fly; an invalid verdict asks for nothing.
    pub fn requested_mode(&self) -> Option<Mode> {
        (self.validity == Validity::Valid).then_some(self.mode)
    }
}

impl SafetyMonitor {
    pub fn new(authority: Authority, settings: MonitorSettings) -> Self {
        let filter = ModeFilter::with_confirmation(Mode::M1, settings.min_dwell_cycles, settings.confirm_cycles);
        let sink = SinkPredictor::new(settings.sink_model, &authority);
        SafetyMonitor { authority, sink, settings, filter, invalid: 0 }
    }

    /// The monitor a scenario configures: nominal Ω (the fault is unknown to it).
    pub fn for_scenario(s: &hil_harness::Scenario) -> Result<Self, crate::AuthorityError> {
        Ok(Self::new(Authority::new(&s.airframe, &[1.0; hil_harness::MAX_ROTORS])?, MonitorSettings::for_scenario(s)))
    }

    /// Replace Ω, e.g. after an operator declares a known rotor fault.
    pub fn set_authority(&mut self, authority: Authority) {
        self.sink = SinkPredictor::new(self.settings.sink_model, &authority);
        self.authority = authority;
    }

    pub fn mode(&self) -> Mode {
        self.filter.mode()
    }

    /// Invalid verdicts so far.
    pub fn invalid_count(&self) -> u64 {
        self.invalid
    }

    /// Evaluate the estimate that arrived at plant cycle `now`.
    pub fn step(&mut self, now: u64, est: &Estimate) -> Verdict {
        self.step_aged(now, 0, est)
    }

    /// As [`SafetyMonitor::step`], for an estimate whose plant sample of cycle `now` is
    /// already `age_cycles` old when it arrives (real time: an observer catching up on a
    /// backlog). The age counts towards staleness; the verdict is still for cycle `now`.
    pub fn step_aged(&mut self, now: u64, age_cycles: u64, est: &Estimate) -> Verdict {
        let finite = est.d_hat.iter().chain(est.p_dd.iter()).all(|v| v.is_finite());
        let stale = (now + age_cycles).saturating_sub(est.cycle) > self.settings.stale_after_cycles;
        let validity = if !finite {
            Validity::NonFinite
        } else if stale {
            Validity::Stale
        } else {
            Validity::Valid
        };
        let nan = ModelAuthority { rho: f64::NAN, rho_max: f64::NAN, sigma: f64::NAN, s: f64::NAN };
        if validity != Validity::Valid {
            self.invalid += 1;
            return Verdict {
                cycle: now,
                validity,
                models: [nan; 3],
                rho_lower: [f64::NAN; 3],
                s_lower: [f64::NAN; 3],
                sink_m: [f64::NAN; 2],
                wanted: self.filter.mode(),
                mode: self.filter.mode(),
            };
        }
        let models = self.authority.evaluate_all(&est.d_hat, &self.settings.sigma_th);
        let p = &est.p_dd;
        let k = self.settings.confidence_k;
        let rho_lower = [
            acai_lower_bound(models[0].rho, p, k),
            acai_lower_bound(models[1].rho, &p.fixed_view::<3, 3>(0, 0).into_owned(), k),
            acai_lower_bound(models[2].rho, &Matrix2::new(p[(1, 1)], p[(1, 2)], p[(2, 1)], p[(2, 2)]), k),
        ];
        let s_lower = Model::ALL.map(|m| {
            let i = m.index();
            safety_measure(doc_from_rho(rho_lower[i], models[i].rho_max), self.settings.sigma_th[i])
        });
        let sink_m = self.sink.predict(&est.d_hat, models[0].rho);
        let mut s = [models[0].s, models[1].s, models[2].s];
        if self.settings.switch_on_sink {
            for (s, sink) in s.iter_mut().zip(sink_m) {
                *s = s.min(sink_margin(sink, self.settings.sink_bound_m));
            }
        }
        let wanted = select_mode(s);
        let upgrade = select_mode(s.map(|v| v - self.settings.upgrade_margin));
        let mode = if now >= self.settings.arm_at_cycle {
            self.filter.update_with_margin(wanted, upgrade)
        } else {
            self.filter.mode()
        };
        Verdict { cycle: now, validity, models, rho_lower, s_lower, sink_m, wanted, mode }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix4, Vector4};

    /// The PNPNPN hexacopter of the seed.
    fn hexa() -> Authority {
        crate::transient::tests::hexa().0
    }

    fn settings() -> MonitorSettings {
        MonitorSettings {
            sigma_th: [0.4; 3],
            confidence_k: 3.0,
            min_dwell_cycles: 3,
            confirm_cycles: 1,
            upgrade_margin: 0.0,
            stale_after_cycles: 5,
            arm_at_cycle: 0,
            sink_model: crate::transient::tests::hexa().1,
            sink_bound_m: 0.5,
            switch_on_sink: false,
        }
    }

    fn est(cycle: u64, d: Vector4<f64>) -> Estimate {
        Estimate { cycle, d_hat: d, p_dd: Matrix4::identity() * 1e-4 }
    }

    #[test]
    fn hover_is_m1_and_seed_d0_is_m2() {
        let mut m = SafetyMonitor::new(hexa(), settings());
        let v = m.step(0, &est(0, Vector4::new(15.043, 0.0, 0.0, 0.0)));
        assert_eq!(v.validity, Validity::Valid);
        assert_eq!(v.mode, Mode::M1);
        assert!(v.s_lower[0] < v.models[0].s);
        // The seed's post-failure disturbance d0 ≈ [21, −1.4, 0.9, 0.6].
        let d0 = Vector4::new(21.168, -1.4587, 0.8422, -0.6125);
        let v = m.step(1, &est(1, d0));
        assert!(v.models[0].s < 0.0 && v.models[1].s > 0.0);
        assert_eq!(v.wanted, Mode::M2);
        assert_eq!(v.mode, Mode::M2);
    }

    #[test]
    fn nan_and_stale_estimates_are_invalid_and_hold_the_mode() {
        let mut m = SafetyMonitor::new(hexa(), settings());
        let mut e = est(10, Vector4::new(15.0, 0.0, 0.0, 0.0));
        e.d_hat[2] = f64::NAN;
        let v = m.step(10, &e);
        assert_eq!(v.validity, Validity::NonFinite);
        assert_eq!(v.mode, Mode::M1);
        let v = m.step(20, &est(10, Vector4::new(15.0, 0.0, 0.0, 0.0)));
        assert_eq!(v.validity, Validity::Stale);
        let mut e = est(21, Vector4::new(15.0, 0.0, 0.0, 0.0));
        e.p_dd[(0, 3)] = f64::INFINITY;
        assert_eq!(m.step(21, &e).validity, Validity::NonFinite);
        assert_eq!(m.invalid_count(), 3);
        // A fresh estimate whose plant sample arrived 6 cycles late (stale after 5): stale,
        // and still the verdict of its own cycle.
        let v = m.step_aged(30, 6, &est(30, Vector4::new(15.0, 0.0, 0.0, 0.0)));
        assert_eq!((v.validity, v.cycle), (Validity::Stale, 30));
        assert_eq!(m.step_aged(31, 5, &est(31, Vector4::new(15.0, 0.0, 0.0, 0.0))).validity, Validity::Valid);
    }

    /// Two opposite rotors lost in hover: d̂₁ = 1.5 m g, no torque. s1 says M1 can hold
    /// (σ1 0.6); the predicted sink is 0.60 m, beyond a 0.5-m bound. Only with the flag
    /// does Table 1 hear of it, and then neither M1 nor M2 keeps the bound: M3.
    #[test]
    fn the_predicted_sink_switches_only_behind_its_flag() {
        let d = est(0, Vector4::new(1.5 * 1.535 * 9.8, 0.0, 0.0, 0.0));
        let v = SafetyMonitor::new(hexa(), settings()).step(0, &d);
        assert!(v.models[0].s > 0.0 && (v.sink_m[0] - 0.596).abs() < 0.01 && v.sink_m[0] == v.sink_m[1], "{v:?}");
        assert_eq!((v.wanted, v.mode), (Mode::M1, Mode::M1));
        let on = MonitorSettings { switch_on_sink: true, ..settings() };
        let v = SafetyMonitor::new(hexa(), on).step(0, &d);
        assert_eq!((v.wanted, v.mode), (Mode::M3, Mode::M3));
        assert!(v.models[0].s > 0.0, "the seed's s is reported as it is: {v:?}");
        let v = SafetyMonitor::new(hexa(), MonitorSettings { sink_bound_m: 1.0, ..on }).step(0, &d);
        assert_eq!(v.wanted, Mode::M1, "within a 1-m bound");
        // An invalid estimate has no sink either.
        let mut bad = d;
        bad.d_hat[0] = f64::NAN;
        assert!(SafetyMonitor::new(hexa(), on).step(0, &bad).sink_m.iter().all(|s| s.is_nan()));
    }
}
