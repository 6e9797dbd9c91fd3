//! Mode selection (seed Table 1) and a dwell-time filter against chattering.

pub use hil_harness::wire::Mode;

/// Table 1: the most capable model whose measure is positive. Where Table 1 lists no row
/// (e.g. s1 > 0 but s3 ≤ 0) the priority order decides, as DESIGN §2 states. NaN is never
/// positive, so a NaN measure can only lower the mode.
pub fn select_mode(s: [f64; 3]) -> Mode {
    if s[0] > 0.0 {
        Mode::M1
    } else if s[1] > 0.0 {
        Mode::M2
    } else if s[2] > 0.0 {
        Mode::M3
    } else {
        Mode::Land
    }
}

/// Minimum dwell time between switches. A switch to a less capable mode happens as soon
/// as the current mode has been held for `min_dwell` cycles: losing authority is urgent.
/// A switch back to a more capable mode also needs it to have been asked for continuously
/// for `min_dwell` cycles, with s above an upgrade margin (the caller applies Table 1 to
/// s − margin), so a noisy or marginal s cannot chatter back and forth.
/// A downgrade also needs Table 1 to have asked for a lower mode for `confirm` cycles in a
/// row: one noisy sample cannot drop the mode, at a cost of `confirm` cycles of latency.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ModeFilter {
    min_dwell: u64,
    confirm: u64,
    mode: Mode,
    held: u64,
    upgrade_for: u64,
    downgrade_for: u64,
}

impl ModeFilter {
    pub fn new(initial: Mode, min_dwell_cycles: u64) -> Self {
        Self::with_confirmation(initial, min_dwell_cycles, 1)
    }

    pub fn with_confirmation(initial: Mode, min_dwell_cycles: u64, confirm_cycles: u64) -> Self {
        ModeFilter {
            min_dwell: min_dwell_cycles,
            confirm: confirm_cycles.max(1),
            mode: initial,
            held: min_dwell_cycles,
            upgrade_for: 0,
            downgrade_for: 0,
        }
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Feed one cycle's Table 1 decision; returns the filtered mode.
    pub fn update(&mut self, wanted: Mode) -> Mode {
        self.update_with_margin(wanted, wanted)
    }

    /// `wanted`: Table 1 on s; `upgrade`: Table 1 on s − margin, which alone may raise the mode.
    pub fn update_with_margin(&mut self, wanted: Mode, upgrade: Mode) -> Mode {
        self.held = self.held.saturating_add(1);
        let wanted = if wanted < self.mode { upgrade.max(wanted).min(self.mode) } else { wanted };
        if wanted < self.mode {
            self.upgrade_for = self.upgrade_for.saturating_add(1);
        } else {
            self.upgrade_for = 0;
        }
        if wanted > self.mode {
            self.downgrade_for = self.downgrade_for.saturating_add(1);
        } else {
            self.downgrade_for = 0;
        }
        let dwelt = self.held >= self.min_dwell;
        let switch = if wanted > self.mode {
            dwelt && self.downgrade_for >= self.confirm
        } else if wanted < self.mode {
            dwelt && self.upgrade_for >= self.min_dwell
        } else {
            false
        };
        if switch {
            self.mode = wanted;
            self.held = 0;
            self.upgrade_for = 0;
            self.downgrade_for = 0;
        }
        self.mode
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_one() {
        assert_eq!(select_mode([0.1, 0.2, 0.3]), Mode::M1);
        assert_eq!(select_mode([0.0, 0.2, 0.3]), Mode::M2);
        assert_eq!(select_mode([-0.5, 0.0, 0.3]), Mode::M3);
        assert_eq!(select_mode([-0.5, -0.1, 0.0]), Mode::Land);
        assert_eq!(select_mode([f64::NAN, 0.2, 0.3]), Mode::M2);
        assert_eq!(select_mode([f64::NAN; 3]), Mode::Land);
    }

    #[test]
    fn downgrade_is_immediate_after_dwell() {
        let mut f = ModeFilter::new(Mode::M1, 5);
        assert_eq!(f.update(Mode::M2), Mode::M2);
        // Held for less than the dwell: a further loss waits.
        for _ in 0..3 {
            assert_eq!(f.update(Mode::M3), Mode::M2);
        }
        assert_eq!(f.update(Mode::M3), Mode::M2);
        assert_eq!(f.update(Mode::M3), Mode::M3);
    }

    #[test]
    fn noisy_measure_cannot_chatter() {
        let mut f = ModeFilter::new(Mode::M1, 10);
        let mut switches = 0;
        let mut last = f.mode();
        for k in 0..1000 {
            let wanted = if k % 2 == 0 { Mode::M1 } else { Mode::M2 };
            let m = f.update(wanted);
            if m != last {
                switches += 1;
                last = m;
            }
        }
        // One downgrade, never an upgrade: M1 is never asked for 10 cycles in a row.
        assert_eq!(switches, 1);
        assert_eq!(f.mode(), Mode::M2);
    }

    #[test]
    fn upgrade_needs_a_steady_request() {
        let mut f = ModeFilter::new(Mode::M2, 3);
        assert_eq!(f.update(Mode::M1), Mode::M2);
        assert_eq!(f.update(Mode::M1), Mode::M2);
        assert_eq!(f.update(Mode::M1), Mode::M1);
    }

    #[test]
    fn one_noisy_sample_does_not_downgrade() {
        let mut f = ModeFilter::with_confirmation(Mode::M1, 0, 3);
        assert_eq!(f.update(Mode::M2), Mode::M1);
        assert_eq!(f.update(Mode::M1), Mode::M1);
        assert_eq!(f.update(Mode::M2), Mode::M1);
        assert_eq!(f.update(Mode::M2), Mode::M1);
        assert_eq!(f.update(Mode::M2), Mode::M2);
    }

    #[test]
    fn marginal_measure_does_not_upgrade() {
        let mut f = ModeFilter::new(Mode::M2, 2);
        for _ in 0..10 {
            // s1 is positive but below the margin: Table 1 says M1, the margin says M2.
            assert_eq!(f.update_with_margin(Mode::M1, Mode::M2), Mode::M2);
        }
        f.update_with_margin(Mode::M1, Mode::M1);
        assert_eq!(f.update_with_margin(Mode::M1, Mode::M1), Mode::M1);
    }

    #[test]
    fn codes_round_trip() {
        for m in [Mode::M1, Mode::M2, Mode::M3, Mode::Land] {
            assert_eq!(Mode::from_code(m.code()), Some(m));
            assert_eq!(m.name().parse::<Mode>(), Ok(m));
        }
        assert_eq!(Mode::from_code(0), None);
    }
}
