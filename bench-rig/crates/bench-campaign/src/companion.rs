//! Beyond the seed: the word of the predicted sink (monitor::transient), judged apart from s
//! against the transient's bound and against loss of control, and together with s.
//!
//! The word is "the altitude stays within `max_altitude_loss_m`": the mean predicted sink
//! over the assessment window, of the model flown (forced M1, M2), or of either holding model
//! for the monitor's flights (as its s says safe when some s ≥ 0). Forced M3 descends on
//! purpose and has no word; nor has the run engine, whose verdict samples do not carry the
//! prediction.

use serde::{Deserialize, Serialize};

use crate::results::{CaseResult, Verdict, per_flight};
use crate::spec::Fly;

/// The companion's word for one case: within the bound (`None`: no prediction for it).
pub fn word(fly: Fly, sink_m: [Option<f64>; 2], bound_m: f64) -> Option<bool> {
    let within = |v: Option<f64>| v.map(|x| x <= bound_m);
    match fly {
        Fly::Monitor => match (within(sink_m[0]), within(sink_m[1])) {
            (Some(a), Some(b)) => Some(a || b),
            (a, b) => a.or(b),
        },
        Fly::M1 => within(sink_m[0]),
        Fly::M2 => within(sink_m[1]),
        Fly::M3 => None,
    }
}

/// A 2 × 2 matrix: what was said (an alarm or not) against what happened (bad or not).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Cells {
    /// Alarm, and it happened.
    pub caught: u64,
    /// No alarm, and it happened.
    pub missed: u64,
    /// Alarm, and it did not happen.
    pub false_alarms: u64,
    /// No alarm, and it did not happen.
    pub quiet: u64,
}

impl Cells {
    fn add(&mut self, alarm: bool, happened: bool) {
        *match (alarm, happened) {
            (true, true) => &mut self.caught,
            (false, true) => &mut self.missed,
            (true, false) => &mut self.false_alarms,
            (false, false) => &mut self.quiet,
        } += 1;
    }
}

/// The companion's matrices for one (variant, fly), over the cases with a word.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CompanionConfusion {
    pub variant: String,
    pub fly: String,
    pub cases: u64,
    /// The sink's alarm against the transient beyond its bound.
    pub transient: Cells,
    /// The sink's alarm against loss of control.
    pub loss: Cells,
    /// s alone against loss of control, on the same cases (the seed's matrix).
    pub s_alone: Cells,
    /// s and the sink: an alarm when either raises one, against loss of control.
    pub s_and_sink: Cells,
    /// The cases whose transient beyond bound the sink said would stay within it.
    pub transient_missed: Vec<String>,
    /// The cases the sink alarmed on whose transient stayed within the bound.
    pub transient_false_alarms: Vec<String>,
}

/// One matrix per (variant, fly) with a word, in case order.
pub fn confusion(results: &[CaseResult]) -> Vec<CompanionConfusion> {
    let with_word = results.iter().filter(|r| r.verdict != Verdict::Error && r.sink_said_within.is_some());
    let new =
        |r: &CaseResult| CompanionConfusion { variant: r.variant.clone(), fly: r.fly.clone(), ..Default::default() };
    per_flight(with_word, new, |m, r| {
        let within = r.sink_said_within.unwrap_or(true);
        m.cases += 1;
        m.transient.add(!within, r.transient_beyond_bound);
        m.loss.add(!within, r.lost);
        m.s_alone.add(!r.said_safe, r.lost);
        m.s_and_sink.add(!r.said_safe || !within, r.lost);
        match (within, r.transient_beyond_bound) {
            (true, true) => m.transient_missed.push(r.key.clone()),
            (false, false) => m.transient_false_alarms.push(r.key.clone()),
            _ => {}
        }
    })
}

/// The companion's table on stdout, after the seed's.
pub fn print(matrices: &[CompanionConfusion], bound_m: f64) {
    if matrices.is_empty() {
        return;
    }
    println!();
    println!("predicted sink (beyond the seed: an alarm when the window's mean predicted sink exceeds {bound_m} m):");
    println!(
        "{:<16} {:<8} {:>6} {:>22} {:>18} {:>18}",
        "variant", "fly", "cases", "transient > bound", "s alone", "s + sink"
    );
    println!(
        "{:<16} {:<8} {:>6} {:>22} {:>18} {:>18}",
        "", "", "", "caught/of, false", "missed, false", "missed, false"
    );
    for m in matrices {
        let t = &m.transient;
        println!(
            "{:<16} {:<8} {:>6} {:>22} {:>18} {:>18}",
            m.variant,
            m.fly,
            m.cases,
            format!("{}/{}, {}", t.caught, t.caught + t.missed, t.false_alarms),
            format!("{}, {}", m.s_alone.missed, m.s_alone.false_alarms),
            format!("{}, {}", m.s_and_sink.missed, m.s_and_sink.false_alarms),
        );
    }
    println!("(missed and false against loss of control; s + sink: an alarm from either)");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_word_is_the_flown_models_or_either_holding_ones() {
        let s = [Some(0.6), Some(0.4)];
        assert_eq!(word(Fly::Monitor, s, 0.5), Some(true), "M2 keeps the bound");
        assert_eq!(word(Fly::M1, s, 0.5), Some(false));
        assert_eq!(word(Fly::M2, s, 0.5), Some(true));
        assert_eq!(word(Fly::M3, s, 0.5), None, "M3 descends on purpose");
        assert_eq!(word(Fly::Monitor, [None, None], 0.5), None, "the run engine");
    }

    #[test]
    fn cells_count_each_case_once() {
        let mut c = Cells::default();
        for (a, h) in [(true, true), (true, false), (false, true), (false, false), (true, true)] {
            c.add(a, h);
        }
        assert_eq!(c, Cells { caught: 2, missed: 1, false_alarms: 1, quiet: 1 });
    }
}
