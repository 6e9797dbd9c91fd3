//! The names of the wire's codes, as the recording, the schemas and the log lines spell them.

use hil_harness::wire::{FaultCommand, Mode, Role, bridge_state, fault_kind, verdict_reason};

/// Mode names on the wire: the mode, or `INVALID` (code 0, an undecided verdict).
pub const MODE_NAMES: [&str; 6] = ["INVALID", "M1", "M2", "M3", "LAND", "UNKNOWN"];

pub fn mode_name(code: u32) -> &'static str {
    match Mode::from_code(code) {
        Some(m) => m.name(),
        None if code == 0 => "INVALID",
        None => "UNKNOWN",
    }
}

pub(crate) const REASON_NAMES: [&str; 7] =
    ["OK", "STALE_ESTIMATE", "NAN_INPUT", "ESTIMATE_INVALID", "DWELL_HOLD", "NO_SAFE_MODEL", "UNKNOWN"];

pub fn reason_name(code: u32) -> &'static str {
    match code {
        verdict_reason::OK => "OK",
        verdict_reason::STALE_ESTIMATE => "STALE_ESTIMATE",
        verdict_reason::NAN_INPUT => "NAN_INPUT",
        verdict_reason::ESTIMATE_INVALID => "ESTIMATE_INVALID",
        verdict_reason::DWELL_HOLD => "DWELL_HOLD",
        verdict_reason::NO_SAFE_MODEL => "NO_SAFE_MODEL",
        _ => "UNKNOWN",
    }
}

/// Fault kind names; `NONE` is the end-of-timeline marker.
pub(crate) const FAULT_NAMES: [&str; 13] = [
    "NONE",
    "ROTOR",
    "PAYLOAD",
    "BATTERY",
    "WIND",
    "SENSOR",
    "DISTURBANCE",
    "ESC_NOISE",
    "ESC_THERMAL",
    "ESC_STALL",
    "ESC_WRONG",
    "ESC_STUCK",
    "UNKNOWN",
];

pub fn fault_name(code: u32) -> &'static str {
    match code {
        0 => "NONE",
        fault_kind::ROTOR => "ROTOR",
        fault_kind::PAYLOAD => "PAYLOAD",
        fault_kind::BATTERY => "BATTERY",
        fault_kind::WIND => "WIND",
        fault_kind::SENSOR => "SENSOR",
        fault_kind::DISTURBANCE => "DISTURBANCE",
        fault_kind::ESC_NOISE => "ESC_NOISE",
        fault_kind::ESC_THERMAL => "ESC_THERMAL",
        fault_kind::ESC_STALL => "ESC_STALL",
        fault_kind::ESC_WRONG => "ESC_WRONG",
        fault_kind::ESC_STUCK => "ESC_STUCK",
        _ => "UNKNOWN",
    }
}

pub(crate) const BRIDGE_NAMES: [&str; 5] = ["DISARMED", "ARMED", "ZERO_HOLD", "STOPPED", "UNKNOWN"];

pub fn bridge_state_name(code: u32) -> &'static str {
    match code {
        bridge_state::DISARMED => "DISARMED",
        bridge_state::ARMED => "ARMED",
        bridge_state::ZERO_HOLD => "ZERO_HOLD",
        bridge_state::STOPPED => "STOPPED",
        _ => "UNKNOWN",
    }
}

pub(super) fn role_name(code: u32) -> &'static str {
    Role::try_from(code).map_or("unknown", Role::as_str)
}

/// A human line for a fault command, e.g. `rotor 2 efficiency 0`.
pub fn describe_fault(f: &FaultCommand) -> String {
    let v = &f.values;
    match f.kind {
        0 => "end of the fault timeline".into(),
        fault_kind::ROTOR => format!("rotor {} efficiency {}", f.index, v[0]),
        fault_kind::PAYLOAD if f.index != 0 => {
            format!("payload {} kg attached at [{}, {}, {}] m", v[0], v[1], v[2], v[3])
        }
        fault_kind::PAYLOAD => format!("payload {} kg detached", v[0]),
        fault_kind::BATTERY => format!("battery drain {}/s down to {}", v[0], v[1]),
        fault_kind::WIND => format!("wind [{}, {}, {}] m/s NED, gusts {} m/s (τ {} s)", v[0], v[1], v[2], v[3], v[4]),
        fault_kind::SENSOR => {
            let ch = ["altitude", "roll", "pitch", "yaw"].get(f.index as usize).copied().unwrap_or("unknown");
            format!("sensor {ch} bias {} noise ×{}", v[0], v[1])
        }
        fault_kind::DISTURBANCE => {
            format!("disturbance force [{}, {}, {}] N, torque [{}, {}, {}] N·m", v[0], v[1], v[2], v[3], v[4], v[5])
        }
        fault_kind::ESC_NOISE => format!("rotor {} ESC RPM noise σ {} rpm", f.index, v[0]),
        fault_kind::ESC_THERMAL => format!("rotor {} ESC thermal runaway, {} W extra heat", f.index, v[0]),
        fault_kind::ESC_STALL => format!("rotor {} motor stall {}", f.index, if v[0] != 0.0 { "on" } else { "off" }),
        fault_kind::ESC_WRONG => {
            format!("rotor {} ESC telemetry wrong: RPM ×{} {:+}, current ×{} {:+} A", f.index, v[0], v[1], v[2], v[3])
        }
        fault_kind::ESC_STUCK => {
            format!("rotor {} ESC telemetry {}", f.index, if v[0] != 0.0 { "stuck" } else { "live" })
        }
        k => format!("unknown fault kind {k}"),
    }
}
