//! Conversions between the monitor's types (measurement, estimate, verdict) and the
//! fixed-layout samples on the bus. `bench sim` and the roles both go through these, so their
//! streams compare field by field.

use hil_harness::wire::{
    DisturbanceEstimate, MODE_INVALID, PlantSample, SafetyVerdict, SampleHeader, verdict_model_valid, verdict_reason,
};
use nalgebra::{Matrix4, Vector4};

use crate::{Estimate, Measurement, Mode, Validity, Verdict};

/// The observer's input, from the sample alone.
pub fn measurement(s: &PlantSample) -> Measurement {
    Measurement { cycle: s.header.cycle, y: s.y_meas, rates: s.rates_meas, u_cmd: s.u_cmd }
}

/// Estimate published at plant cycle `cycle`.
pub fn estimate_sample(cycle: u64, e: &Estimate, t_sim_ns: u64) -> DisturbanceEstimate {
    let mut p = [0.0; 16];
    for r in 0..4 {
        for c in 0..4 {
            p[r * 4 + c] = e.p_dd[(r, c)];
        }
    }
    DisturbanceEstimate {
        header: SampleHeader::new(cycle, t_sim_ns),
        d_hat: e.d_hat.into(),
        p_dd: p,
        measured_cycle: e.cycle,
        valid: 1,
        _pad: 0,
        input_pub_ns: 0,
    }
}

pub fn estimate(s: &DisturbanceEstimate) -> Estimate {
    Estimate { cycle: s.measured_cycle, d_hat: Vector4::from(s.d_hat), p_dd: Matrix4::from_row_slice(&s.p_dd) }
}

pub fn verdict_sample(v: &Verdict, t_sim_ns: u64) -> SafetyVerdict {
    let valid = v.validity == Validity::Valid;
    SafetyVerdict {
        header: SampleHeader::new(v.cycle, t_sim_ns),
        rho: v.models.map(|m| m.rho),
        rho_max: v.models.map(|m| m.rho_max),
        sigma: v.models.map(|m| m.sigma),
        s: v.models.map(|m| m.s),
        s_lower: v.s_lower,
        mode: if valid { v.mode.code() } else { MODE_INVALID },
        valid: if valid { verdict_model_valid(0) | verdict_model_valid(1) | verdict_model_valid(2) } else { 0 },
        reason: match v.validity {
            Validity::Valid => verdict_reason::OK,
            Validity::Stale => verdict_reason::STALE_ESTIMATE,
            Validity::NonFinite => verdict_reason::NAN_INPUT,
        },
        _pad: 0,
    }
}

/// The mode a verdict sample asks the plant to fly: None for an invalid verdict or a
/// mode code this build does not know.
pub fn verdict_mode(v: &SafetyVerdict) -> Option<Mode> {
    if v.reason != verdict_reason::OK {
        return None;
    }
    Mode::from_code(v.mode)
}
