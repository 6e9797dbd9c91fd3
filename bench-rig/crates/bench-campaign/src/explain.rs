//! The written cause of a missed alarm (said safe, lost control): which class of miss it is,
//! read from the case's numbers, so that every miss in the outputs says why.

use crate::results::CaseResult;
use crate::spec::GroundTruth;

/// A missed alarm in one sentence: what the word rested on, what was lost, and the class.
pub fn miss_cause(r: &CaseResult, g: &GroundTruth) -> String {
    let why = r.lost_because.as_deref().unwrap_or("?");
    let flown = model_of(r.final_mode.as_deref());
    let s = |i: usize| r.mean_s[i].map_or("-".to_string(), |v| format!("{v:+.3}"));
    let word = match r.fly.as_str() {
        "monitor" => format!("mean s {}/{}/{}", s(0), s(1), s(2)),
        f => format!("forced {f}, mean s {}", model_of(Some(f)).map_or("-".into(), s)),
    };
    let class = if r.sigma_th.iter().all(|t| *t <= 0.0) {
        "σ_th 0: s = σ ≥ 0 says safe whatever the authority left (the threshold, not the measure)".to_string()
    } else if let Some(i) = flown.filter(|i| r.mean_s[*i].is_some_and(|v| v >= 0.0)) {
        let margin = r.mean_s[i].unwrap_or(0.0);
        if margin < 0.2 {
            format!(
                "the flown M{}'s s {margin:+.3} is just above 0: its σ_th {} is too low for this controller (raise it)",
                i + 1,
                r.sigma_th[i]
            )
        } else {
            format!(
                "the flown M{} had authority by the measure (s {margin:+.3}) and still lost control: a limit of the measure for this transient, or of the controller",
                i + 1
            )
        }
    } else {
        "the word rested on a model the monitor did not fly (some s ≥ 0, not the flown mode's)".to_string()
    };
    format!("said safe ({word}), lost control ({why}, tilt bound {}°): {class}", g.max_tilt_deg)
}

/// The model index of a mode name (M1..M3), `None` for LAND or none.
fn model_of(mode: Option<&str>) -> Option<usize> {
    match mode? {
        "M1" | "m1" => Some(0),
        "M2" | "m2" => Some(1),
        "M3" | "m3" => Some(2),
        _ => None,
    }
}
