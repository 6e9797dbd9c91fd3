//! `bench can decode --protocol cyphal`: a candump log's Cyphal/CAN transfers as JSON lines,
//! each with its type where the port says it: the fixed ports of the node services, and the
//! UDRAL subjects of a scenario's `[can.cyphal]` plan (the default plan without one).

use std::collections::BTreeMap;
use std::io::{BufRead, Write};

use cyphal::node::{Heartbeat, NodeInfo};
use cyphal::udral::{self, Dynamics, Feedback, Power, Readiness, Status};
use cyphal::{Decoder, Frame, Port, Transfer, ports};
use hil_harness::config::can::{CanConfig, DriveSubjects, MAX_ESC_INDEX};
use serde_json::{Value, json};

/// What each subject carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Setpoint,
    Readiness,
    Feedback,
    Status,
    Power,
    Dynamics,
}

/// The subjects of a plan: the scenario's `[can]`, else the default one for ESC indices 0..=19.
#[derive(Debug)]
pub struct Plan(BTreeMap<u16, Kind>);

impl Plan {
    pub fn new(can: Option<&CanConfig>) -> Plan {
        let mut m = BTreeMap::new();
        let (setpoint, readiness, drives): (u16, u16, Vec<DriveSubjects>) = match can {
            Some(c) => {
                (c.cyphal.setpoint_subject, c.cyphal.readiness_subject, c.motors.iter().map(|m| m.subjects).collect())
            }
            None => (1100, 1101, (0..=MAX_ESC_INDEX).filter_map(|i| DriveSubjects::planned(1200, i)).collect()),
        };
        m.insert(setpoint, Kind::Setpoint);
        m.insert(readiness, Kind::Readiness);
        for d in drives {
            for (s, k) in [
                (d.feedback, Kind::Feedback),
                (d.status, Kind::Status),
                (d.power, Kind::Power),
                (d.dynamics, Kind::Dynamics),
            ] {
                m.insert(s, k);
            }
        }
        Plan(m)
    }
}

/// JSON cannot hold NaN or infinities: they are the strings "NaN", "Infinity", "-Infinity".
fn f(x: f32) -> Value {
    match x {
        x if x.is_nan() => "NaN".into(),
        x if x.is_infinite() => (if x > 0.0 { "Infinity" } else { "-Infinity" }).into(),
        x => json!(x),
    }
}

type Decoded = Result<(&'static str, Value), String>;

fn message(kind: Kind, p: &[u8]) -> Decoded {
    let e = |e: cyphal::DecodeError| e.to_string();
    Ok(match kind {
        Kind::Setpoint => {
            let v: Vec<Value> = udral::decode_setpoint(p).into_iter().map(f).collect();
            ("reg.udral.service.actuator.common.sp", json!({ "value": v }))
        }
        Kind::Readiness => {
            ("reg.udral.service.common.Readiness.0.1", json!({ "value": Readiness::decode(p).map_err(e)?.name() }))
        }
        Kind::Feedback => {
            let x = Feedback::decode(p).map_err(e)?;
            let v = json!({ "readiness": x.readiness.name(), "health": x.health, "demand_factor_pct": x.demand_factor_pct });
            ("reg.udral.service.actuator.common.Feedback.0.1", v)
        }
        Kind::Status => {
            let x = Status::decode(p).map_err(e)?;
            let v = json!({ "motor_temperature_k": f(x.motor_temperature_k), "controller_temperature_k": f(x.controller_temperature_k),
                "error_count": x.error_count, "fault_flags": x.fault_flags });
            ("reg.udral.service.actuator.common.Status.0.1", v)
        }
        Kind::Power => {
            let x = Power::decode(p).map_err(e)?;
            let v = json!({ "timestamp_us": x.timestamp_us, "current_a": f(x.current_a), "voltage_v": f(x.voltage_v) });
            ("reg.udral.physics.electricity.PowerTs.0.1", v)
        }
        Kind::Dynamics => {
            let x = Dynamics::decode(p).map_err(e)?;
            let v = json!({ "timestamp_us": x.timestamp_us, "angular_position_rad": f(x.angular_position_rad),
                "angular_velocity_rad_s": f(x.angular_velocity_rad_s), "angular_acceleration_rad_s2": f(x.angular_acceleration_rad_s2),
                "torque_nm": f(x.torque_nm) });
            ("reg.udral.physics.dynamics.rotation.PlanarTs.0.1", v)
        }
    })
}

/// The type and fields of `t`, where its port says them; `None`: a port of no known type.
fn fields(plan: &Plan, t: &Transfer) -> Option<Decoded> {
    let e = |e: cyphal::DecodeError| e.to_string();
    let p = &t.payload[..];
    Some(match t.port {
        Port::Message { subject: ports::HEARTBEAT } => Heartbeat::decode(p).map_err(e).map(|h| {
            let v = json!({ "uptime_s": h.uptime_s, "health": Heartbeat::health_name(h.health), "mode": Heartbeat::mode_name(h.mode),
                "vendor_specific_status_code": h.vendor_specific_status_code });
            ("uavcan.node.Heartbeat.1.0", v)
        }),
        Port::Message { subject: ports::NODE_ID_ALLOCATION } => cyphal::pnp::Allocation::decode(p).map_err(e).map(|a| {
            ("uavcan.pnp.NodeIDAllocationData.1.0", json!({ "unique_id_hash": a.unique_id_hash, "allocated_node_id": a.node_id }))
        }),
        Port::Message { subject: cyphal::sim::ESC_SIM_ANSWERED_SUBJECT } => match cyphal::sim::EscSimAnswered::decode(p) {
            Some(a) => Ok(("bench.EscSimAnswered", json!({ "command_transfer_id": a.command_transfer_id, "answered": a.answered }))),
            None => Err(format!("bench.EscSimAnswered: {} bytes, 5 expected", p.len())),
        },
        Port::Message { subject } => message(*plan.0.get(&subject)?, p),
        Port::Response { service: ports::GET_INFO, .. } => NodeInfo::decode(p).map_err(e).map(|i| {
            let v = json!({ "name": String::from_utf8_lossy(&i.name), "unique_id": crate::can::node::dna::hex(&i.unique_id),
                "software_version": [i.software_version.0, i.software_version.1] });
            ("uavcan.node.GetInfo.1.0", v)
        }),
        Port::Request { service, .. } | Port::Response { service, .. } => {
            let name = crate::can::cyphal::node_bus::service_name(service)?;
            Ok((name, json!({ "bytes": p.len() })))
        }
    })
}

fn line_json(t: &Transfer, line: usize, ts: Option<u64>, decoded: Option<Decoded>) -> Value {
    let (kind, port, dest) = match t.port {
        Port::Message { subject } => ("message", subject, None),
        Port::Request { service, destination } => ("request", service, Some(destination)),
        Port::Response { service, destination } => ("response", service, Some(destination)),
    };
    let (ty, fields, error) = match decoded {
        None => (None, Value::Null, None),
        Some(Ok((ty, v))) => (Some(ty), v, None),
        Some(Err(e)) => (None, Value::Null, Some(e)),
    };
    json!({ "kind": kind, "port": port, "source": t.source, "destination": dest, "transfer_id": t.transfer_id,
        "priority": t.priority, "line": line, "timestamp_ns": ts, "type": ty, "fields": fields, "error": error })
}

/// Every transfer of the log on stdout; bad lines and undecodable payloads on stderr, counted.
/// (lines, transfers, bad lines or payloads).
pub fn decode_stream(
    name: &str,
    input: &mut dyn BufRead,
    plan: &Plan,
    next_line: impl Fn(&mut dyn BufRead, &mut Vec<u8>) -> std::io::Result<Option<usize>>,
) -> anyhow::Result<(usize, u64, u64)> {
    let mut dec = Decoder::new(None, true)?;
    for p in plan.0.keys() {
        dec.subscribe(Port::Message { subject: *p }, udral::SETPOINT_EXTENT)?;
    }
    for s in [ports::HEARTBEAT, ports::NODE_ID_ALLOCATION, cyphal::sim::ESC_SIM_ANSWERED_SUBJECT] {
        dec.subscribe(Port::Message { subject: s }, 64)?;
    }
    for s in [ports::GET_INFO, ports::REGISTER_ACCESS, ports::REGISTER_LIST, ports::EXECUTE_COMMAND] {
        dec.subscribe(Port::Request { service: s, destination: 0 }, 320)?;
        dec.subscribe(Port::Response { service: s, destination: 0 }, 320)?;
    }
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    let mut err = std::io::stderr().lock();
    let (mut buf, mut line_no, mut transfers, mut bad) = (Vec::new(), 0usize, 0u64, 0u64);
    while next_line(input, &mut buf)?.is_some() {
        line_no += 1;
        let text = String::from_utf8_lossy(&buf);
        if text.starts_with('#') || text.trim().is_empty() {
            continue;
        }
        let l = match dronecan::parse_candump_line(&text) {
            Ok(l) => l,
            Err(e) => {
                bad += 1;
                let _ = writeln!(err, "{name}:{line_no}: {e}");
                continue;
            }
        };
        let Some(fr) = Frame::new(l.frame.id(), l.frame.data()) else { continue };
        let Some(t) = dec.push(&fr, l.timestamp_ns.unwrap_or(0) / 1000) else { continue };
        transfers += 1;
        let decoded = fields(plan, &t);
        if let Some(Err(e)) = &decoded {
            bad += 1;
            let _ = writeln!(err, "{name}:{line_no}: {}", crate::exit::terminal_safe(e));
        }
        if writeln!(out, "{}", line_json(&t, line_no, l.timestamp_ns, decoded)).is_err() {
            break; // a closed pipe (`| head`)
        }
    }
    let _ = out.flush();
    let _ = writeln!(
        err,
        "{name}: {line_no} lines, {transfers} Cyphal transfers, {bad} bad, {} frame errors",
        dec.errors()
    );
    Ok((line_no, transfers, bad))
}
