//! The JSON Schema of each channel's body: every property required, no other allowed, units
//! in the descriptions, per-rotor arrays exactly the airframe's rotors long.

use hil_harness::wire::Role;
use serde_json::{Map, Value, json};

use super::names::{BRIDGE_NAMES, FAULT_NAMES, MODE_NAMES, REASON_NAMES};

fn integer(desc: &str) -> Value {
    json!({"type": "integer", "minimum": 0, "description": desc})
}

fn boolean(desc: &str) -> Value {
    json!({"type": "boolean", "description": desc})
}

fn names(desc: &str, names: &[&str]) -> Value {
    json!({"type": "string", "enum": names, "description": desc})
}

fn array(items: Value, n: usize, desc: &str) -> Value {
    json!({"type": "array", "items": items, "minItems": n, "maxItems": n, "description": desc})
}

/// `n` floats; NaN and ±∞ are carried as `null` (JSON has no such numbers).
fn numbers(n: usize, desc: &str) -> Value {
    array(json!({"type": ["number", "null"]}), n, desc)
}

/// An object whose every property is required and no other allowed.
fn object(title: &str, desc: &str, props: &[(&str, Value)]) -> Value {
    let mut p = Map::new();
    for (k, v) in props {
        p.insert((*k).to_string(), v.clone());
    }
    let required: Vec<&str> = props.iter().map(|(k, _)| *k).collect();
    json!({
        "title": title,
        "description": desc,
        "type": "object",
        "properties": p,
        "required": required,
        "additionalProperties": false,
    })
}

fn header_schema(what: &str) -> Value {
    let roles: Vec<&str> = Role::ALL.iter().map(|r| r.as_str()).chain(["unknown"]).collect();
    object(
        "hil.SampleHeader",
        "Common header; the publish clock (CLOCK_MONOTONIC, ns) is the message's publish time",
        &[
            ("cycle", integer(what)),
            ("t_sim_ns", integer("Simulated time of the cycle, ns since the run started")),
            ("source", names("Role that published the sample", &roles)),
            ("final", boolean("Last sample of the run on this topic")),
            ("preroll", boolean("HIL spin-up before cycle 0: the airframe is held while the motors come up")),
        ],
    )
}

const PLANT_CYCLE: &str = "Plant cycle index";
const MODEL_ARRAYS: &str = "index 0 = M1 (4-DoF), 1 = M2 (yaw given up), 2 = M3 (level only)";

pub(crate) fn plant_schema(n: usize) -> Value {
    object(
        "hil.PlantSample",
        "The plant's true state, measurements and commands of one cycle",
        &[
            ("header", header_schema(PLANT_CYCLE)),
            ("position_ned", numbers(3, "True position [north, east, down], m")),
            ("velocity_ned", numbers(3, "True velocity [north, east, down], m/s")),
            ("attitude", numbers(4, "True attitude, unit quaternion body (FRD) → NED, [w, x, y, z]")),
            ("body_rates", numbers(3, "True body rates [p, q, r], rad/s")),
            ("y_meas", numbers(4, "Measured outputs [h (m), roll φ (rad), pitch θ (rad), yaw ψ (rad)]")),
            ("rates_meas", numbers(3, "Measured body rates [p, q, r], rad/s")),
            ("u_cmd", numbers(4, "Commanded [thrust (N), τx (N·m), τy (N·m), τz (N·m)]")),
            ("f_cmd", numbers(n, "Commanded thrust per rotor (rotor 1 first), N")),
            ("f_actual", numbers(n, "Actual thrust per rotor after motor lag and faults, N")),
            ("n_rotors", integer("Rotors of the airframe")),
            ("mode", names("Control mode the controller flew this cycle (seed Table 1)", &MODE_NAMES)),
            (
                "status",
                object(
                    "hil.PlantStatus",
                    "Plant status flags",
                    &[
                        ("crashed", boolean("Hit the ground or left the envelope")),
                        ("landed", boolean("On the ground after a gentle touchdown")),
                        ("esc_in_loop", boolean("Rotor thrust came from real ESC telemetry (HIL)")),
                    ],
                ),
            ),
        ],
    )
}

pub(crate) fn estimate_schema() -> Value {
    object(
        "hil.DisturbanceEstimate",
        "The observer's disturbance estimate d̂ and its covariance",
        &[
            ("header", header_schema(PLANT_CYCLE)),
            ("d_hat", numbers(4, "d̂ = [m g + d_u (N), −d_τx (N·m), −d_τy (N·m), −d_τz (N·m)]")),
            ("p_dd", numbers(16, "Covariance P_dd of d̂, 4×4 row-major, units of d̂ squared")),
            ("measured_cycle", integer("Plant cycle of the measurement the estimate used")),
            ("valid", boolean("The filter has converged and its inputs were fresh")),
        ],
    )
}

pub(crate) fn verdict_schema() -> Value {
    let per_model = |what: &str| numbers(3, &format!("{what}; {MODEL_ARRAYS}"));
    object(
        "hil.SafetyVerdict",
        "The monitor's safety verdict of one plant cycle",
        &[
            ("header", header_schema(PLANT_CYCLE)),
            ("rho", per_model("ACAI ρ(d̂, ∂Ω), distance of d̂ to the attainable set's boundary, N or N·m")),
            ("rho_max", per_model("ρ(u_c), the largest ρ of each model, N or N·m")),
            ("sigma", per_model("Degree of controllability σ ∈ [0, 1], dimensionless")),
            ("s", per_model("Safety measure s = σ − σ_th; safe when s ≥ 0, dimensionless")),
            ("s_lower", per_model("Confidence lower bound of s from ρ(d̂) − k·√λmax(P_dd)")),
            ("mode", names("Mode the monitor decided; INVALID when the verdict itself is invalid", &MODE_NAMES)),
            ("model_valid", array(json!({"type": "boolean"}), 3, &format!("Model judged valid; {MODEL_ARRAYS}"))),
            (
                "reason",
                names(
                    "OK, or why the verdict is not plain: a stale, NaN or invalid estimate, a switch held by \
                     the dwell time, or no safe model",
                    &REASON_NAMES,
                ),
            ),
        ],
    )
}

pub(crate) fn fault_schema() -> Value {
    object(
        "hil.FaultCommand",
        "A fault applied at the start of plant cycle header.cycle (log time = that cycle's time)",
        &[
            ("header", header_schema("Plant cycle the fault applies at")),
            ("kind", names("Fault kind; NONE marks the end of the scenario's timeline", &FAULT_NAMES)),
            (
                "index",
                integer(
                    "ROTOR, ESC_*: rotor (1-based); SENSOR: channel 0 h, 1 φ, 2 θ, 3 ψ; PAYLOAD: 1 attach, 0 detach",
                ),
            ),
            (
                "values",
                numbers(
                    6,
                    "ROTOR [efficiency 0–1]; PAYLOAD [mass kg, offset x, y, z m]; BATTERY [drain 1/s, min scale]; \
                     WIND [vn, ve, vd m/s, gust σ m/s, gust τ s]; SENSOR [bias m or rad, noise scale]; \
                     DISTURBANCE [fx, fy, fz N, τx, τy, τz N·m]; ESC_NOISE [RPM σ, rpm]; ESC_THERMAL [extra heat W]; ESC_STALL, ESC_STUCK [1 on, 0 off]; \
                     ESC_WRONG [RPM scale, RPM bias, current scale, current bias A]; unused entries 0",
                ),
            ),
            ("text", json!({"type": "string", "description": "The fault in words"})),
        ],
    )
}

pub(crate) fn esc_command_schema(n: usize) -> Value {
    object(
        "hil.EscCommand",
        "Plant (controller) → can-bridge: the rotor commands of one cycle",
        &[
            ("header", header_schema(PLANT_CYCLE)),
            ("throttle", numbers(n, "Thrust per rotor as a fraction of its maximum, 0–1")),
            ("thrust_n", numbers(n, "Commanded thrust per rotor, N")),
            ("seq", integer("Counts every command of the run, spin-up included")),
            ("armed", boolean("The controller asks for armed ESCs (the bridge owns the interlock)")),
            ("n_rotors", integer("Rotors of the airframe")),
        ],
    )
}

pub(crate) fn esc_telemetry_schema(n: usize) -> Value {
    let per_esc = |what: &str| numbers(n, &format!("{what}, per rotor (rotor 1 first)"));
    object(
        "hil.EscTelemetry",
        "can-bridge → plant: DroneCAN ESC Status of every rotor",
        &[
            ("header", header_schema("Plant cycle of the command this telemetry answers")),
            ("rpm", per_esc("Motor speed, rpm")),
            ("voltage_v", per_esc("Supply voltage, V")),
            ("current_a", per_esc("Current, A")),
            ("temperature_k", per_esc("ESC temperature, K (as DroneCAN carries it)")),
            (
                "not_reported",
                json!({
                    "type": "array",
                    "description": "Why a value above is null: the rotor (1 first), the field (\"all\": no Status yet) and the reason",
                    "items": {
                        "type": "object",
                        "properties": {
                            "rotor": {"type": "integer", "minimum": 1},
                            "field": {"enum": ["all", "rpm", "voltage_v", "current_a", "temperature_k"]},
                            "reason": {"type": "string"},
                        },
                        "required": ["rotor", "field", "reason"],
                        "additionalProperties": false,
                    },
                }),
            ),
            ("error_count", array(json!({"type": "integer", "minimum": 0}), n, "DroneCAN error count per ESC")),
            ("command_seq", integer("EscCommand seq of the last command sent before this telemetry was complete")),
            ("online", array(json!({"type": "boolean"}), n, "The ESC node is alive and its Status within the timeout")),
            ("fresh", array(json!({"type": "boolean"}), n, "The ESC's Status arrived after command command_seq")),
            ("bridge_state", names("The bridge's interlock", &BRIDGE_NAMES)),
            ("n_rotors", integer("Rotors of the airframe")),
        ],
    )
}
