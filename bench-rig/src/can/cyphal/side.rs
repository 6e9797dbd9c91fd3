//! The bench's side of a Cyphal/UDRAL ESC bus (`[can] protocol = "cyphal"`), inside
//! [`crate::can::link::EscLink`]: the setpoint array and readiness out, each drive's
//! feedback, status, power and dynamics in, as the same [`Heard`] news DroneCAN gives;
//! Heartbeat, plug-and-play allocation and the GetInfo asked of nodes a unique-ID pin waits for.

use std::collections::BTreeMap;

use cyphal::node::{Heartbeat, NodeInfo};
use cyphal::udral::{self, Dynamics, Feedback, Power, Readiness, Status};
use cyphal::{Decoder, Encoder, Frame, Port, Transfer, ports, priority};
use dronecan::EscStatus;
use hil_harness::config::can::{CanConfig, CanMotor, CommandMode, CyphalConfig, UniqueId};

use crate::can::link::{EscMap, Heard};
use crate::can::node::dna::Dna;

/// Which of a drive's subjects.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Which {
    Feedback,
    Status,
    Power,
    Dynamics,
}

/// What a drive last said on each of its subjects (NaN until it did).
#[derive(Debug, Clone, Copy)]
struct Drive {
    feedback: Option<Feedback>,
    status: Option<Status>,
    power: Option<Power>,
}

/// A node heard (its Heartbeat).
#[derive(Debug, Clone, Copy)]
pub struct NodeSeen {
    pub heartbeat: Heartbeat,
    pub last_ns: u64,
}

#[derive(Debug)]
pub struct CyphalSide {
    enc: Encoder,
    dec: Decoder,
    cfg: CyphalConfig,
    mode: CommandMode,
    local_id: u8,
    by_subject: BTreeMap<u16, (usize, Which)>,
    esc_index: Vec<u8>,
    drives: Vec<Drive>,
    pub nodes: BTreeMap<u8, NodeSeen>,
    pub dna: Option<Dna>,
    next_readiness_ns: u64,
    last_engaged: Option<bool>,
    /// Transfers that did not decode as their port's type, named once per (source, port).
    pub bad_payloads: u64,
    named: std::collections::BTreeSet<(Option<u8>, Port)>,
}

/// Anything a drive or node sends on the ports the bench listens to is at most this long.
const SERVICE_EXTENT: usize = 320;

fn rpm(rad_s: f32) -> f64 {
    f64::from(rad_s) * 60.0 / std::f64::consts::TAU
}

impl CyphalSide {
    pub fn new(can: &CanConfig, tested: &[CanMotor], dna: Option<Dna>) -> anyhow::Result<Self> {
        let mut dec = Decoder::new(Some(can.bridge_node_id), false)?;
        let mut by_subject = BTreeMap::new();
        for (j, m) in tested.iter().enumerate() {
            let s = m.subjects;
            for (subject, which) in [
                (s.feedback, Which::Feedback),
                (s.status, Which::Status),
                (s.power, Which::Power),
                (s.dynamics, Which::Dynamics),
            ] {
                dec.subscribe(Port::Message { subject }, udral::DRIVE_EXTENT)?;
                by_subject.insert(subject, (j, which));
            }
        }
        // Another node's setpoint on the group's subject is a second master.
        dec.subscribe(Port::Message { subject: can.cyphal.setpoint_subject }, udral::SETPOINT_EXTENT)?;
        dec.subscribe(Port::Message { subject: ports::HEARTBEAT }, 12)?;
        dec.subscribe(Port::Message { subject: cyphal::sim::ESC_SIM_ANSWERED_SUBJECT }, 5)?;
        dec.subscribe(Port::Message { subject: ports::NODE_ID_ALLOCATION }, 48)?;
        dec.subscribe(Port::Response { service: ports::GET_INFO, destination: can.bridge_node_id }, SERVICE_EXTENT)?;
        Ok(CyphalSide {
            enc: Encoder::new(Some(can.bridge_node_id)),
            dec,
            cfg: can.cyphal,
            mode: can.command,
            local_id: can.bridge_node_id,
            by_subject,
            esc_index: tested.iter().map(|m| m.esc_index).collect(),
            drives: vec![Drive { feedback: None, status: None, power: None }; tested.len()],
            nodes: BTreeMap::new(),
            dna: dna.filter(|_| can.dna),
            next_readiness_ns: 0,
            last_engaged: None,
            bad_payloads: 0,
            named: Default::default(),
        })
    }

    /// The group's setpoint array: `motors[i]` at `output[i]` (a fraction; in speed mode the
    /// rad/s the fraction stands for through the motor's curves), every other index of the
    /// first `len` zero.
    pub fn setpoint(&mut self, motors: &[CanMotor], output: &[f64], len: usize, out: &mut Vec<Frame>) -> Option<u8> {
        let mut v = vec![0f32; len.min(udral::MAX_DRIVES)];
        for (i, m) in motors.iter().enumerate() {
            let f = output.get(i).copied().unwrap_or(0.0);
            let x = match self.mode {
                CommandMode::Raw => f,
                CommandMode::Rpm if f > 0.0 => m.rpm_for_command(f) * std::f64::consts::TAU / 60.0,
                CommandMode::Rpm => 0.0,
            };
            if let Some(slot) = v.get_mut(usize::from(m.esc_index)) {
                *slot = x as f32;
            }
        }
        let payload = udral::encode_setpoint(&v).ok()?;
        self.enc.message(self.cfg.setpoint_subject, priority::FAST, &payload, out).ok()
    }

    /// Readiness ENGAGED while armed, STANDBY otherwise: when due and at once on a change.
    pub fn readiness(&mut self, now: u64, armed: bool, out: &mut Vec<Frame>) {
        if now < self.next_readiness_ns && self.last_engaged == Some(armed) {
            return;
        }
        self.next_readiness_ns = now.saturating_add((1e9 / self.cfg.readiness_rate_hz) as u64);
        self.last_engaged = Some(armed);
        let r = if armed { Readiness::Engaged } else { Readiness::Standby };
        let _ = self.enc.message(self.cfg.readiness_subject, priority::FAST, &r.encode(), out);
    }

    /// Our Heartbeat (health WARNING after a latched stop, as DroneCAN's NodeStatus says ERROR).
    pub fn heartbeat(&mut self, uptime_s: u32, warning: bool, state_code: u8, out: &mut Vec<Frame>) {
        let h = Heartbeat {
            uptime_s,
            health: if warning { Heartbeat::HEALTH_WARNING } else { Heartbeat::HEALTH_NOMINAL },
            mode: Heartbeat::MODE_OPERATIONAL,
            vendor_specific_status_code: state_code,
        };
        let _ = self.enc.message(ports::HEARTBEAT, priority::SLOW, &h.encode(), out);
    }

    /// Asks `node` its GetInfo (a unique-ID pin waits for the answer).
    pub fn ask_info(&mut self, node: u8, out: &mut Vec<Frame>) {
        let _ = self.enc.request(ports::GET_INFO, node, priority::SLOW, &[], out);
    }

    /// A frame from the bus: what it told (`out` gets what to send in answer).
    pub fn hear(&mut self, f: &Frame, wall_ns: u64, map: &mut EscMap, out: &mut Vec<Frame>) -> Heard {
        if f.id & 0x7F == u32::from(self.local_id) && f.id & (1 << 24) == 0 {
            return Heard::Other; // our own frame (captured, not decoded)
        }
        let Some(t) = self.dec.push(f, wall_ns / 1000) else { return Heard::Other };
        match t.port {
            Port::Message { subject: ports::HEARTBEAT } => self.on_heartbeat(&t, wall_ns, map),
            Port::Message { subject: ports::NODE_ID_ALLOCATION } => {
                self.on_allocation(&t, out);
                Heard::Other
            }
            Port::Message { subject: cyphal::sim::ESC_SIM_ANSWERED_SUBJECT } => {
                match cyphal::sim::EscSimAnswered::decode(&t.payload) {
                    Some(a) => Heard::Answered(dronecan::EscSimAnswered {
                        command_transfer_id: a.command_transfer_id,
                        answered: a.answered,
                    }),
                    None => Heard::Other,
                }
            }
            Port::Message { subject } if subject == self.cfg.setpoint_subject => {
                t.source.map_or(Heard::Other, |node| Heard::ForeignCommand { node })
            }
            Port::Message { subject } => match self.by_subject.get(&subject).copied() {
                Some((j, which)) => self.on_drive(&t, j, which, wall_ns, map),
                None => Heard::Other,
            },
            Port::Response { service: ports::GET_INFO, .. } => {
                if let (Some(node), Ok(i)) = (t.source, NodeInfo::decode(&t.payload)) {
                    map.node_info(node, UniqueId(i.unique_id));
                    if let Some(d) = self.dna.as_mut() {
                        d.learn_cyphal(node, &i.unique_id, &String::from_utf8_lossy(&i.name));
                    }
                }
                Heard::Other
            }
            _ => Heard::Other,
        }
    }

    fn on_heartbeat(&mut self, t: &Transfer, wall_ns: u64, map: &mut EscMap) -> Heard {
        let (Some(node), Ok(h)) = (t.source, Heartbeat::decode(&t.payload)) else {
            self.bad(t);
            return Heard::Other;
        };
        self.nodes.insert(node, NodeSeen { heartbeat: h, last_ns: wall_ns });
        if let Some(d) = self.dna.as_mut() {
            d.allocator.note_online(node);
        }
        Heard::Node { slots: map.node_status(node) }
    }

    fn on_allocation(&mut self, t: &Transfer, out: &mut Vec<Frame>) {
        // Only anonymous requests are asked; an answer (ours or another allocator's) is not.
        let Some(dna) = self.dna.as_mut().filter(|_| t.source.is_none()) else { return };
        let Ok(req) = cyphal::pnp::Allocation::decode(&t.payload) else { return };
        let (id, note) = dna.on_pnp_request(req.unique_id_hash);
        if let Some(n) = note {
            eprintln!("{n}");
        }
        if let Some(id) = id {
            let a = cyphal::pnp::Allocation { unique_id_hash: req.unique_id_hash, node_id: Some(u16::from(id)) };
            let _ = self.enc.message(ports::NODE_ID_ALLOCATION, priority::SLOW, &a.encode(), out);
        }
    }

    /// A drive's subject: kept; a dynamics sample (the speed) is one Status of the drive.
    fn on_drive(&mut self, t: &Transfer, j: usize, which: Which, wall_ns: u64, map: &mut EscMap) -> Heard {
        let Some(node) = t.source else { return Heard::Other };
        let d = &mut self.drives[j];
        let ok = match which {
            Which::Feedback => Feedback::decode(&t.payload).map(|f| d.feedback = Some(f)).is_ok(),
            Which::Status => Status::decode(&t.payload).map(|s| d.status = Some(s)).is_ok(),
            Which::Power => Power::decode(&t.payload).map(|p| d.power = Some(p)).is_ok(),
            Which::Dynamics => match Dynamics::decode(&t.payload) {
                Ok(y) => return self.status_of(j, node, &y, wall_ns, map),
                Err(_) => false,
            },
        };
        if !ok {
            self.bad(t);
        }
        Heard::Other
    }

    fn status_of(&mut self, j: usize, node: u8, y: &Dynamics, wall_ns: u64, map: &mut EscMap) -> Heard {
        let esc_index = self.esc_index[j];
        if map.status(node, esc_index) != Some(j) {
            return Heard::Other;
        }
        // The speed is what a Status is for: a drive that does not know it sent no Status.
        if !y.angular_velocity_rad_s.is_finite() {
            return Heard::Node { slots: 1 << j };
        }
        let d = self.drives[j];
        let nan = f32::NAN;
        let status = EscStatus {
            error_count: d.status.map_or(0, |s| s.error_count),
            voltage: d.power.map_or(nan, |p| p.voltage_v),
            current: d.power.map_or(nan, |p| p.current_a),
            temperature: d.status.map_or(nan, |s| s.controller_temperature_k),
            rpm: rpm(y.angular_velocity_rad_s).round() as i32,
            power_rating_pct: d.feedback.map_or(0, |f| f.demand_factor_pct.unsigned_abs().min(127)),
            esc_index,
        };
        Heard::Status { j, status, wall_ns }
    }

    fn bad(&mut self, t: &Transfer) {
        self.bad_payloads += 1;
        if self.named.insert((t.source, t.port)) {
            tracing::warn!(source = ?t.source, port = ?t.port, len = t.payload.len(), "a Cyphal transfer that is not its port's type");
        }
    }

    /// The uptime of `node`'s last Heartbeat.
    pub fn uptime(&self, node: u8) -> Option<u32> {
        self.nodes.get(&node).map(|n| n.heartbeat.uptime_s)
    }

    pub fn decode_errors(&self) -> u64 {
        self.dec.errors()
    }
}
