//! What a run is checked against: the `[[expect]]` tables, and the `[assess]` table campaigns
//! measure the flight with.

use serde::Deserialize;

use super::one;
use crate::wire::{Mode, Model};

/// One `[[expect]]` table. The struct is there for the error positions: an error inside a
/// bare internally tagged enum points at the first `[[expect]]` table, inside a struct at its
/// own table (as `[[fault]]` does).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub(super) struct ExpectTable {
    #[serde(flatten)]
    pub(super) expect: Expect,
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

/// `[assess]`: the summary measures the flight from `from_s` on (altitude, tilt, switches),
/// and the monitor's mean s over [from_s + delay_s, from_s + delay_s + window_s], cut at the
/// first ground contact: what it said about the event before its outcome (on the ground the
/// estimate relaxes and s rises again, which says nothing of the flight). The transient is
/// the altitude's excursion and its return within `band_m`; the steady state is the flight
/// from `from_s + settle_s` on.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Assess {
    pub from_s: f64,
    #[serde(default = "default_assess_delay")]
    pub delay_s: f64,
    #[serde(default = "one")]
    pub window_s: f64,
    #[serde(default = "default_settle")]
    pub settle_s: f64,
    #[serde(default = "default_band")]
    pub band_m: f64,
}

fn default_settle() -> f64 {
    2.0
}

fn default_band() -> f64 {
    0.1
}

fn default_assess_delay() -> f64 {
    0.5
}
