//! The campaign's reading of a flight after its event (`[assess]`): the monitor's word until
//! ground contact, the transient and the steady state.

use hil_harness::config::scenario::Assess;
use hil_harness::wire::Mode;
use serde::{Deserialize, Serialize};

use crate::closed_loop::{ModeSwitch, TracePoint};

/// The flight from the scenario's `[assess] from_s` on (campaigns).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Assessment {
    pub from_s: f64,
    /// Altitude of the first sample at or after `from_s`, m.
    pub altitude_at_from_m: Option<f64>,
    /// Lowest altitude from `from_s` on while flying M1 or M2 (M3 and LAND descend on
    /// purpose), m.
    pub min_altitude_m: Option<f64>,
    /// Largest tilt from `from_s` on, any mode, deg.
    pub max_tilt_deg: Option<f64>,
    /// The first mode switch at or after `from_s`.
    pub first_switch: Option<ModeSwitch>,
    /// Minimum s per model over valid verdicts from `from_s` on.
    pub min_s: [Option<f64>; 3],
    /// Mean s per model over the valid verdicts of the assessment window.
    pub mean_s: [Option<f64>; 3],
    /// Valid verdicts in the window.
    pub window_samples: u64,
    /// The mode flown at the end.
    pub final_mode: Option<Mode>,
    /// First ground contact (crash or touch-down) at or after `from_s`, s, and the mode then.
    #[serde(default)]
    pub ground_contact_s: Option<f64>,
    #[serde(default)]
    pub ground_contact_mode: Option<Mode>,
    /// The transient: from the event until the altitude was back within `band_m` of the
    /// event's altitude for good (M1/M2 airborne), s; `None` when it never came back.
    #[serde(default)]
    pub recovery_s: Option<f64>,
    /// The steady state, from `from_s + settle_s` on while airborne: the largest altitude
    /// error (M1/M2 only: M3 and LAND descend on purpose), m, and the largest tilt, deg.
    #[serde(default)]
    pub steady_altitude_error_m: Option<f64>,
    #[serde(default)]
    pub steady_tilt_deg: Option<f64>,
    /// The altitude error (M1/M2 airborne) at the steady state's start and at the end, m:
    /// an error that shrinks is a slow recovery, one that does not is divergence.
    #[serde(default)]
    pub steady_start_altitude_error_m: Option<f64>,
    #[serde(default)]
    pub final_altitude_error_m: Option<f64>,
    /// Beyond the seed: the mean predicted sink of M1 and M2 over the window (valid verdicts
    /// with a prediction; none from `bench run`, whose verdict samples do not carry it), m.
    #[serde(default)]
    pub mean_sink_m: [Option<f64>; 2],
}

/// What the assessment has seen so far.
#[derive(Debug, Clone, Default)]
pub(crate) struct Assessing {
    altitude_at_from: Option<f64>,
    min_altitude: Option<f64>,
    max_tilt: Option<f64>,
    min_s: [Option<f64>; 3],
    sum_s: [f64; 3],
    window_n: u64,
    /// s summed from `from_s` to the ground contact: the word when contact came before the window.
    pre_sum_s: [f64; 3],
    pre_n: u64,
    contact: Option<(f64, Mode)>,
    /// Last M1/M2 airborne sample out of the band, and whether the last one was out.
    last_out_s: Option<f64>,
    out_now: bool,
    steady_alt_err: Option<f64>,
    steady_tilt: Option<f64>,
    steady_start_err: Option<f64>,
    last_err: Option<f64>,
    /// The predicted sink summed as s is (window, and from the event to contact).
    sum_sink: [f64; 2],
    sink_n: [u64; 2],
    pre_sum_sink: [f64; 2],
    pre_sink_n: [u64; 2],
}

fn lower(a: Option<f64>, b: f64) -> Option<f64> {
    Some(a.map_or(b, |a| a.min(b)))
}

impl Assessing {
    /// A sample at or after `from_s`.
    pub(crate) fn push(&mut self, a: &Assess, p: &TracePoint) {
        let h0 = *self.altitude_at_from.get_or_insert(p.altitude_m);
        if p.on_ground && self.contact.is_none() {
            self.contact = Some((p.t_s, p.mode));
        }
        let holding = matches!(p.mode, Mode::M1 | Mode::M2);
        if holding {
            self.min_altitude = lower(self.min_altitude, p.altitude_m);
        }
        self.max_tilt = Some(self.max_tilt.map_or(p.tilt_deg, |m: f64| m.max(p.tilt_deg)));
        if holding && !p.on_ground {
            self.out_now = (p.altitude_m - h0).abs() > a.band_m;
            if self.out_now {
                self.last_out_s = Some(p.t_s);
            }
        }
        if p.t_s >= a.from_s + a.settle_s - 1e-9 && !p.on_ground {
            if holding {
                let e = (p.altitude_m - h0).abs();
                self.steady_alt_err = higher(self.steady_alt_err, e);
                self.steady_start_err.get_or_insert(e);
                self.last_err = Some(e);
            }
            self.steady_tilt = higher(self.steady_tilt, p.tilt_deg);
        }
        if p.valid {
            for i in 0..3 {
                self.min_s[i] = lower(self.min_s[i], p.s[i]);
            }
            if self.contact.is_none() {
                self.add_word(a, p);
            }
        }
    }

    /// What the monitor said: s in the window, and from the event on (until ground contact).
    fn add_word(&mut self, a: &Assess, p: &TracePoint) {
        let w0 = a.from_s + a.delay_s;
        let in_window = p.t_s >= w0 - 1e-9 && p.t_s < w0 + a.window_s - 1e-9;
        if in_window {
            for i in 0..3 {
                self.sum_s[i] += p.s[i];
            }
            self.window_n += 1;
        }
        for i in 0..3 {
            self.pre_sum_s[i] += p.s[i];
        }
        self.pre_n += 1;
        for (i, sink) in p.sink_m.iter().enumerate().filter(|(_, v)| v.is_finite()) {
            if in_window {
                self.sum_sink[i] += sink;
                self.sink_n[i] += 1;
            }
            self.pre_sum_sink[i] += sink;
            self.pre_sink_n[i] += 1;
        }
    }

    pub(crate) fn assessment(self, a: &Assess, switches: &[ModeSwitch], final_mode: Option<Mode>) -> Assessment {
        // Ground contact before the window: the word is what it said from the event to contact.
        let before_window = self.window_n == 0 && self.contact.is_some();
        let (sum, n) = if before_window { (self.pre_sum_s, self.pre_n) } else { (self.sum_s, self.window_n) };
        let (sink_sum, sink_n) =
            if before_window { (self.pre_sum_sink, self.pre_sink_n) } else { (self.sum_sink, self.sink_n) };
        let recovery_s = match (self.last_out_s, self.out_now) {
            (_, true) => None,
            (Some(t), false) => Some(t - a.from_s),
            (None, false) => Some(0.0),
        };
        Assessment {
            from_s: a.from_s,
            altitude_at_from_m: self.altitude_at_from,
            min_altitude_m: self.min_altitude,
            max_tilt_deg: self.max_tilt,
            first_switch: switches.iter().find(|w| w.t_s >= a.from_s - 1e-9).cloned(),
            min_s: self.min_s,
            mean_s: sum.map(|v| (n > 0).then(|| v / n as f64)),
            window_samples: n,
            final_mode,
            ground_contact_s: self.contact.map(|c| c.0),
            ground_contact_mode: self.contact.map(|c| c.1),
            recovery_s,
            steady_altitude_error_m: self.steady_alt_err,
            steady_tilt_deg: self.steady_tilt,
            steady_start_altitude_error_m: self.steady_start_err,
            final_altitude_error_m: self.last_err,
            mean_sink_m: [0, 1].map(|i| (sink_n[i] > 0).then(|| sink_sum[i] / sink_n[i] as f64)),
        }
    }
}

fn higher(a: Option<f64>, b: f64) -> Option<f64> {
    Some(a.map_or(b, |a| a.max(b)))
}
