//! Real-time HIL with ESCs that report slower than the plant steps (Sapog: 10 Hz): between two
//! Status messages of a rotor, its RPM is carried forward with the motor model (first order
//! towards the RPM the commanded thrust needs, `[can] rpm_time_constant_s`), not held. A
//! rotor whose report disagrees with the model (a failed, stalled or lying ESC) is held at
//! what it reported until a report agrees again; the plant never believes the model over the
//! ESC. Telemetry older than three of its periods is named once as stale.

use hil_harness::MAX_ROTORS;
use hil_harness::config::can::CanConfig;

/// A report this far (fraction of `max_rpm`) off the model: the ESC is not doing what it was
/// told, and its report is held rather than carried forward.
const DISAGREE: f64 = 0.15;

#[derive(Debug, Clone)]
pub struct RpmEstimate {
    /// The model from the last report on, whether flown or not: the next report is checked
    /// against it.
    model: [f64; MAX_ROTORS],
    reported: [f64; MAX_ROTORS],
    /// ns of the last Status, and the smoothed period between two.
    last_ns: [Option<u64>; MAX_ROTORS],
    period_ns: [u64; MAX_ROTORS],
    following: [bool; MAX_ROTORS],
    stale_named: u32,
    pub stale_cycles: u64,
}

impl Default for RpmEstimate {
    fn default() -> Self {
        Self {
            model: [0.0; MAX_ROTORS],
            reported: [0.0; MAX_ROTORS],
            last_ns: [None; MAX_ROTORS],
            period_ns: [0; MAX_ROTORS],
            following: [true; MAX_ROTORS],
            stale_named: 0,
            stale_cycles: 0,
        }
    }
}

impl RpmEstimate {
    /// Rotor `i` one plant cycle on: `reported` is its last reported RPM, `fresh` whether a
    /// Status came since the last cycle, `target_rpm` the RPM its commanded thrust needs,
    /// `dt_s` the cycle. Returns the RPM to fly.
    #[allow(clippy::too_many_arguments)] // one rotor's whole state, named
    pub fn step(
        &mut self,
        can: &CanConfig,
        i: usize,
        fresh: bool,
        reported: f64,
        target_rpm: f64,
        dt_s: f64,
        now_ns: u64,
    ) -> f64 {
        if fresh {
            if let Some(l) = self.last_ns[i] {
                let p = now_ns.saturating_sub(l);
                self.period_ns[i] = if self.period_ns[i] == 0 { p } else { (self.period_ns[i] * 7 + p) / 8 };
            }
            let first = self.last_ns[i].replace(now_ns).is_none();
            self.following[i] = first || (reported - self.model[i]).abs() <= DISAGREE * can.max_rpm;
            (self.model[i], self.reported[i]) = (reported, reported);
            self.stale_named &= !(1 << i);
            return reported;
        }
        let a = 1.0 - (-dt_s / can.rpm_time_constant_s).exp();
        self.model[i] += (target_rpm - self.model[i]) * a;
        if let Some(l) = self.last_ns[i]
            && self.period_ns[i] > 0
            && now_ns.saturating_sub(l) > 3 * self.period_ns[i].max(1_000_000)
        {
            self.stale_cycles += 1;
            if self.stale_named & (1 << i) == 0 {
                self.stale_named |= 1 << i;
                tracing::warn!(
                    rotor = i + 1,
                    age_ms = now_ns.saturating_sub(l) / 1_000_000,
                    period_ms = self.period_ns[i] / 1_000_000,
                    "ESC telemetry stale: the plant holds its last RPM"
                );
            }
            return self.reported[i];
        }
        if self.following[i] { self.model[i] } else { self.reported[i] }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hil_harness::Scenario;

    fn can() -> CanConfig {
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/hexa-rotor2-fail-can.toml");
        let mut c = Scenario::load(&p).expect("scenario").can.expect("[can]");
        c.rpm_time_constant_s = 0.02;
        c
    }

    const MS: u64 = 1_000_000;

    #[test]
    fn between_reports_the_rpm_follows_the_model_and_a_disagreeing_rotor_is_held() {
        let c = can();
        let mut e = RpmEstimate::default();
        assert_eq!(e.step(&c, 0, true, 5000.0, 5000.0, 0.001, 0), 5000.0);
        // Commanded up: after 100 ms (5 time constants) it is near the new target.
        let mut r = 0.0;
        for k in 1..=100 {
            r = e.step(&c, 0, false, 5000.0, 6000.0, 0.001, k * MS);
        }
        assert!((r - 6000.0).abs() < 10.0, "{r}");
        // The next report agrees: it is believed, and the model goes on.
        assert_eq!(e.step(&c, 0, true, 5990.0, 6000.0, 0.001, 100 * MS), 5990.0);
        // A failed rotor reports 0: held there, not spun up again by the model, report
        // after report.
        for r in 0..3 {
            assert_eq!(e.step(&c, 0, true, 0.0, 6000.0, 0.001, (200 + 100 * r) * MS), 0.0);
            for k in 1..=99 {
                assert_eq!(e.step(&c, 0, false, 0.0, 6000.0, 0.001, (200 + 100 * r + k) * MS), 0.0);
            }
        }
    }

    #[test]
    fn telemetry_older_than_three_periods_is_stale_and_held() {
        let c = can();
        let mut e = RpmEstimate::default();
        for k in 0..5 {
            e.step(&c, 0, true, 5000.0, 5000.0, 0.001, k * 100 * MS);
        }
        assert!(e.step(&c, 0, false, 5000.0, 7000.0, 0.001, 450 * MS) > 5000.0, "carried forward");
        assert_eq!(e.step(&c, 0, false, 5000.0, 7000.0, 0.001, 800 * MS), 5000.0, "stale: held at the report");
        assert_eq!(e.stale_cycles, 1);
    }
}
