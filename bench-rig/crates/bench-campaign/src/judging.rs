//! How a campaign judges its cases: the ground truth in three parts, and what fails a case.

use serde::{Deserialize, Serialize};

use crate::results::Verdict;

/// What happened, in three parts, and when the monitor's word is read.
/// - Loss of control: a crash, tilt beyond `max_tilt_deg`, ground contact while holding
///   altitude (M1/M2), or divergence (the steady state's altitude error beyond
///   `max_steady_altitude_error_m`).
/// - Transient: the altitude loss while flying M1 or M2 (beyond `max_altitude_loss_m` is
///   counted apart) and the time until it is back within `recovery_band_m`.
/// - Steady state: from `settle_s` after the event on.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct GroundTruth {
    /// Altitude below the event's altitude while flying M1 or M2, m: the transient's bound.
    pub max_altitude_loss_m: f64,
    /// Tilt at any time after the event, deg.
    pub max_tilt_deg: f64,
    /// The monitor's word is its mean s over [event + delay, event + delay + window], cut at
    /// the first ground contact.
    pub assess_delay_s: f64,
    pub assess_window_s: f64,
    /// The steady state starts this long after the event, s (default: 70 % of `after_s`,
    /// the flight's last 30 %: an altitude integrator takes seconds to win back a sink).
    pub settle_s: Option<f64>,
    /// Altitude error allowed in the steady state (M1/M2), m.
    pub max_steady_altitude_error_m: f64,
    /// The transient has recovered once the altitude stays within this of the event's, m.
    pub recovery_band_m: f64,
}

impl Default for GroundTruth {
    fn default() -> Self {
        GroundTruth {
            max_altitude_loss_m: 0.5,
            max_tilt_deg: 45.0,
            assess_delay_s: 0.5,
            assess_window_s: 1.0,
            settle_s: None,
            max_steady_altitude_error_m: 0.25,
            recovery_band_m: 0.1,
        }
    }
}

/// What every case must do (each becomes a JUnit failure when it does not).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct CaseExpect {
    pub no_crash: bool,
    /// No loss of control by the ground truth.
    pub safe: bool,
    /// Monitor flights: when s of M1 is negative in the assessment window, the first switch
    /// comes within this many seconds of the event.
    pub switch_within_s: Option<f64>,
    /// Verdicts that fail their case (JUnit and the exit code): by default a missed alarm,
    /// "safe" said of a flight that lost control.
    pub fail_on: Vec<Verdict>,
    /// The older spelling of `fail_on = ["missed_alarm"]` (read in campaign files and old
    /// baselines, never written).
    #[serde(skip_serializing)]
    pub no_missed_alarm: bool,
}

impl Default for CaseExpect {
    fn default() -> Self {
        CaseExpect {
            no_crash: false,
            safe: false,
            switch_within_s: None,
            fail_on: vec![Verdict::MissedAlarm],
            no_missed_alarm: false,
        }
    }
}
