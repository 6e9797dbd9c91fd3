//! Conversions between the in-process types of the closed loop and the fixed-layout samples
//! on the bus. `bench sim` and the separate roles both go through these, so their streams
//! can be compared field by field.

use hil_harness::MAX_ROTORS;
use hil_harness::samples::{
    DisturbanceEstimate, PLANT_CRASHED, PLANT_LANDED, PlantSample, SafetyVerdict, SampleHeader, verdict_model_valid,
    verdict_reason,
};
use monitor::{Estimate, Measurement, Mode, Validity, Verdict};
use nalgebra::{Matrix4, Vector4};

use crate::closed_loop::PlantOutput;
use crate::plant::Contact;

fn header(cycle: u64, dt_ns: u64) -> SampleHeader {
    SampleHeader::new(cycle, (cycle + 1) * dt_ns)
}

/// Plant output of cycle k → PlantSample k. `dt_ns`: the step length.
pub fn plant_sample(o: &PlantOutput, n_rotors: usize, dt_ns: u64) -> PlantSample {
    let mut f_cmd = [0.0; MAX_ROTORS];
    let mut f_actual = [0.0; MAX_ROTORS];
    f_cmd[..n_rotors].copy_from_slice(&o.command.f_cmd.as_slice()[..n_rotors]);
    f_actual[..n_rotors].copy_from_slice(&o.thrust.as_slice()[..n_rotors]);
    PlantSample {
        header: header(o.cycle, dt_ns),
        position_ned: o.position_ned,
        velocity_ned: o.velocity_ned,
        attitude: o.attitude,
        body_rates: o.rates,
        y_meas: [o.sensed.altitude_m, o.sensed.euler[0], o.sensed.euler[1], o.sensed.euler[2]],
        rates_meas: o.sensed.rates,
        u_cmd: o.command.u_cmd.into(),
        f_cmd,
        f_actual,
        n_rotors: n_rotors as u32,
        mode: o.mode.code(),
        status: match o.contact {
            Contact::Crashed => PLANT_CRASHED,
            Contact::Landed => PLANT_LANDED,
            Contact::Airborne => 0,
        },
        _pad: 0,
    }
}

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
        mode: if valid { v.mode.code() } else { 0 },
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
