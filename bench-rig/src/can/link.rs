//! The bench's side of an ESC bus, shared by the bridge and esc-test: the socket and its
//! capture, the cycle codec, the node services (DNA, log messages), the ESCs found by their
//! `esc_index` ([`EscMap`]) and the arming broadcasts.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::time::Duration;

use anyhow::Context;
use dronecan::node::{NodeInfo, NodeKind};
use dronecan::{
    ArmingStatus, CanFrame, CanId, EscSimAnswered, EscStatus, Message, MessageKind, RawCommand, Receiver, Route,
    RpmCommand, SafetyState, Transfer, Transmitter,
};
use hil_harness::config::can::{CanConfig, CanMotor, CommandMode, Protocol, UniqueId};

use crate::can::cyphal::CyphalSide;
use crate::can::interlock::raw_command;
use crate::can::io::{BusFrame, CanBus, Capture};
use crate::can::node::{Services, dna::Dna};

/// Arming broadcasts are repeated at 10 Hz (as ArduPilot does), and sent at once on a change.
const ARMING_PERIOD_NS: u64 = 100_000_000;
const PRIO_ARMING: u8 = 20;
/// DroneCAN priorities of the command and of our NodeStatus.
pub const PRIO_COMMAND: u8 = 8;
pub const PRIO_HEARTBEAT: u8 = 24;
/// A node whose unique ID a pinned ESC needs is asked (GetNodeInfo) at most this often.
const ASK_PERIOD_NS: u64 = 500_000_000;

/// One tested ESC: found by its `esc_index`; its node is learned from its first Status (or,
/// until one comes, its configured node's NodeStatus: esc-sim in lockstep reports only when
/// commanded).
#[derive(Debug, Clone)]
struct Slot {
    esc_index: u8,
    configured: u8,
    pinned: bool,
    unique_id: Option<UniqueId>,
    node: Option<u8>,
    /// Learned from a Status, not only from the configured node's NodeStatus.
    confirmed: bool,
}

/// Which node is which ESC. A Status from an index no ESC has, from a second node with an
/// index already taken, or from another node than a pinned one (by node or unique ID) is
/// named once and counted. A unique-ID pin waits for the node's GetNodeInfo answer.
#[derive(Debug, Clone)]
pub struct EscMap {
    slots: Vec<Slot>,
    /// Indices of the whole `[[can.motor]]` table (esc-test tests a subset).
    known: BTreeSet<u8>,
    named: BTreeSet<(u8, u8)>,
    pub unexpected: u64,
    /// Unique IDs the nodes gave (GetNodeInfo).
    unique_ids: BTreeMap<u8, UniqueId>,
    /// Nodes whose unique ID a pinned ESC waits for.
    pub ask: BTreeSet<u8>,
}

impl EscMap {
    pub fn new(tested: &[CanMotor], table: &[CanMotor]) -> Self {
        let slots = tested
            .iter()
            .map(|m| Slot {
                esc_index: m.esc_index,
                configured: m.node_id,
                pinned: m.node_pinned,
                unique_id: m.unique_id,
                node: None,
                confirmed: false,
            })
            .collect();
        Self {
            slots,
            known: table.iter().map(|m| m.esc_index).collect(),
            named: BTreeSet::new(),
            unexpected: 0,
            unique_ids: BTreeMap::new(),
            ask: BTreeSet::new(),
        }
    }

    fn name_once(&mut self, node: u8, esc_index: u8, why: &str) {
        self.unexpected += 1;
        if self.named.insert((node, esc_index)) {
            tracing::warn!("ESC Status from node {node} with esc_index {esc_index}: {why}; ignored (counted)");
        }
    }

    /// The slot a Status belongs to.
    pub fn status(&mut self, node: u8, esc_index: u8) -> Option<usize> {
        let Some(j) = self.slots.iter().position(|s| s.esc_index == esc_index) else {
            if !self.known.contains(&esc_index) {
                self.name_once(node, esc_index, "no [[can.motor]] has this index");
            }
            return None;
        };
        let s = &self.slots[j];
        if s.pinned && node != s.configured {
            let why = format!("ESC {esc_index} is pinned to node {}", s.configured);
            self.name_once(node, esc_index, &why);
            return None;
        }
        if let Some(want) = s.unique_id {
            match self.unique_ids.get(&node) {
                None => {
                    self.ask.insert(node);
                    return None;
                }
                Some(&u) if u != want => {
                    let why = format!("ESC {esc_index} is pinned to unique ID {want}, node {node} is {u}");
                    self.name_once(node, esc_index, &why);
                    return None;
                }
                Some(_) => {}
            }
        }
        match (s.node, s.confirmed) {
            (Some(n), true) if n != node => {
                let why = format!("node {n} reports ESC {esc_index} too");
                self.name_once(node, esc_index, &why);
                None
            }
            (Some(n), true) if n == node => Some(j),
            _ => {
                // A node is one ESC here: drop its provisional binding elsewhere.
                for o in &mut self.slots {
                    if o.node == Some(node) && !o.confirmed {
                        o.node = None;
                    }
                }
                if self.slots[j].node != Some(node) {
                    tracing::info!("ESC {esc_index} is node {node}");
                }
                self.slots[j].node = Some(node);
                self.slots[j].confirmed = true;
                Some(j)
            }
        }
    }

    /// The slots whose node `node` is (a NodeStatus); binds an unbound slot configured so.
    pub fn node_status(&mut self, node: u8) -> u32 {
        let taken = self.slots.iter().any(|s| s.node == Some(node));
        let mut m = 0;
        let uid = self.unique_ids.get(&node).copied();
        for (j, s) in self.slots.iter_mut().enumerate() {
            let may = s.unique_id.is_none_or(|u| Some(u) == uid);
            if s.node.is_none() && !taken && s.configured == node && may {
                s.node = Some(node);
            }
            if s.node == Some(node) {
                m |= 1 << j;
            }
        }
        m
    }

    /// A node's unique ID (its GetNodeInfo answer); a pinned ESC bound to it before, on
    /// another unique ID (a node ID reused after a swap), is unbound.
    pub fn node_info(&mut self, node: u8, unique_id: UniqueId) {
        self.ask.remove(&node);
        self.unique_ids.insert(node, unique_id);
        for s in &mut self.slots {
            if s.node == Some(node) && s.unique_id.is_some_and(|u| u != unique_id) {
                (s.node, s.confirmed) = (None, false);
            }
        }
    }

    pub fn node_of(&self, j: usize) -> Option<u8> {
        self.slots.get(j).and_then(|s| s.node)
    }
}

/// An ESC's observed Status period, idle and running (Sapog: 1 Hz idle, 10 Hz running), for
/// time-outs that follow each ESC rather than one number for all.
#[derive(Debug, Clone, Copy, Default)]
pub struct StatusPeriod {
    last_ns: Option<u64>,
    idle_ns: u64,
    running_ns: u64,
}

impl StatusPeriod {
    /// A Status at `now`; `running`: the ESC was commanded above zero.
    pub fn status(&mut self, now: u64, running: bool) {
        if let Some(l) = self.last_ns {
            let dt = now.saturating_sub(l);
            let e = if running { &mut self.running_ns } else { &mut self.idle_ns };
            *e = if *e == 0 { dt } else { (*e * 3 + dt) / 4 };
        }
        self.last_ns = Some(now);
    }

    /// Three periods of the state the ESC is in (until a running one is seen, the longer of
    /// both), never below `floor`.
    pub fn timeout(&self, floor: u64, running: bool) -> u64 {
        let p = if running && self.running_ns > 0 { self.running_ns } else { self.idle_ns.max(self.running_ns) };
        floor.max(p.saturating_mul(3))
    }
}

/// What a frame from the bus told.
#[derive(Debug, Clone, Copy)]
pub enum Heard {
    /// A NodeStatus from the node of these slots (bit j for slot j; may be 0).
    Node {
        slots: u32,
    },
    Status {
        j: usize,
        status: EscStatus,
        wall_ns: u64,
    },
    /// RawCommand or RPMCommand from another node: a second master on the bus.
    ForeignCommand {
        node: u8,
    },
    /// esc-sim's end of its answer to one command (lockstep).
    Answered(EscSimAnswered),
    /// Anything else (service traffic, other messages, our own echo).
    Other,
}

/// The command for the interlock's `output`: `motors[i]` at `output[i]`, every other index
/// of the first `len` zero. `Rpm` sends the speed the fraction stands for, through the
/// motor's curves (as esc-test expects it back).
pub fn command_for(mode: CommandMode, motors: &[CanMotor], output: &[f64], len: usize) -> Option<Message> {
    let len = len.min(RawCommand::MAX_LEN);
    match mode {
        CommandMode::Raw => {
            let mut cmd = [0i16; RawCommand::MAX_LEN];
            for (i, m) in motors.iter().enumerate() {
                cmd[usize::from(m.esc_index)] = raw_command(output.get(i).copied().unwrap_or(0.0));
            }
            RawCommand::new(&cmd[..len]).ok().map(Message::RawCommand)
        }
        CommandMode::Rpm => {
            let mut rpm = [0i32; RawCommand::MAX_LEN];
            for (i, m) in motors.iter().enumerate() {
                let f = output.get(i).copied().unwrap_or(0.0);
                // A zero command is a stop, not the curve's RPM at zero.
                let r = if f > 0.0 { m.rpm_for_command(f) } else { 0.0 };
                rpm[usize::from(m.esc_index)] = r.round().clamp(0.0, f64::from(1 << 17) - 1.0) as i32;
            }
            RpmCommand::new(&rpm[..len]).ok().map(Message::RpmCommand)
        }
    }
}

#[derive(Debug)]
pub struct EscLink {
    pub bus: CanBus,
    capture: Option<Capture>,
    /// A failed capture write is an error (esc-test) rather than a warning (the bridge).
    capture_strict: bool,
    tx: Transmitter,
    rx: Receiver,
    pub sv: Services,
    pub map: EscMap,
    local_id: u8,
    arming_status: bool,
    safety_state: bool,
    next_arming_ns: u64,
    last_armed: Option<bool>,
    out: Vec<CanFrame>,
    /// When each node was last asked its unique ID.
    asked: BTreeMap<u8, u64>,
    /// Frames the bus refused (the next command carries fresh values: counted, not retried).
    pub tx_dropped: u64,
    /// Lockstep: a full transmit queue is waited out this long before a frame is dropped.
    pub send_wait: Option<Duration>,
    /// `[can] protocol = "cyphal"`: the UDRAL side, in place of DroneCAN's messages.
    cyphal: Option<CyphalSide>,
    cy_out: Vec<cyphal::Frame>,
}

impl EscLink {
    /// Opens the bus, the capture (`capture`: its file, and whether its failure is an error)
    /// and, with `[can] dna`, the allocator's table `dna`.
    pub fn open(
        can: &CanConfig,
        tested: &[CanMotor],
        capture: Option<(&Path, bool)>,
        dna: Option<Dna>,
    ) -> anyhow::Result<Self> {
        let bus = CanBus::open(&can.iface, true)?;
        let (capture, capture_strict) = match capture {
            Some((p, strict)) => {
                (Some(Capture::create(p, &can.iface).with_context(|| format!("creating {}", p.display()))?), strict)
            }
            None => (None, false),
        };
        let cyphal_side = can.protocol == Protocol::Cyphal;
        let (dna, cyphal) = match cyphal_side {
            true => (None, Some(CyphalSide::new(can, tested, dna)?)),
            false => (dna, None),
        };
        Ok(Self {
            bus,
            capture,
            capture_strict,
            tx: Transmitter::new(),
            rx: Receiver::new(dronecan::DEFAULT_TRANSFER_TIMEOUT_NS),
            sv: Services::new(can.bridge_node_id, dna.filter(|_| can.dna)),
            cyphal,
            cy_out: Vec::new(),
            map: EscMap::new(tested, &can.motors),
            local_id: can.bridge_node_id,
            arming_status: can.arming_status,
            safety_state: can.safety_state,
            next_arming_ns: 0,
            last_armed: None,
            out: Vec::new(),
            asked: BTreeMap::new(),
            tx_dropped: 0,
            send_wait: None,
        })
    }

    pub fn rx_stats(&self) -> &dronecan::RxStats {
        self.rx.stats()
    }

    /// Encodes `m` as ours and sends it; its transfer ID when every frame went out.
    pub fn send(&mut self, m: &Message, prio: u8) -> Option<u8> {
        let Ok(t) = self.tx.encode(m, prio, self.local_id) else {
            self.tx_dropped += 1;
            return None;
        };
        let bus = &self.bus;
        let dropped = match self.send_wait {
            Some(d) => t.frames().filter(|f| bus.send_waiting(f, d).is_err()).count(),
            None => t.frames().filter(|f| bus.send(f).is_err()).count(),
        };
        self.tx_dropped += dropped as u64;
        (dropped == 0).then_some(t.transfer_id)
    }

    /// ArmingStatus and SafetyState (those configured) when due or when `armed` changed.
    pub fn arming(&mut self, now: u64, armed: bool) {
        if let Some(c) = self.cyphal.as_mut() {
            c.readiness(now, armed, &mut self.cy_out);
            self.send_cyphal();
            return;
        }
        if now < self.next_arming_ns && self.last_armed == Some(armed) {
            return;
        }
        self.next_arming_ns = now.saturating_add(ARMING_PERIOD_NS);
        self.last_armed = Some(armed);
        if self.arming_status {
            let status = if armed { ArmingStatus::FULLY_ARMED } else { ArmingStatus::DISARMED };
            self.send(&Message::ArmingStatus(ArmingStatus { status }), PRIO_ARMING);
        }
        if self.safety_state {
            let status = if armed { SafetyState::SAFETY_OFF } else { SafetyState::SAFETY_ON };
            self.send(&Message::SafetyState(SafetyState { status }), PRIO_ARMING);
        }
    }

    /// The next frame's news; `None` once the socket is drained.
    pub fn hear(&mut self) -> anyhow::Result<Option<Heard>> {
        let Some(r) = self.bus.recv()? else { return Ok(None) };
        if let Some(c) = self.capture.as_mut()
            && let Err(e) = c.write(&r)
        {
            if self.capture_strict {
                return Err(e).context("writing the bus capture");
            }
            tracing::warn!(error = %e, "bus capture failed; not capturing any more");
            self.capture = None;
        }
        let BusFrame::Extended(f) = r.frame else { return Ok(Some(Heard::Other)) };
        if let Some(c) = self.cyphal.as_mut() {
            let Some(cf) = cyphal::Frame::new(f.id(), f.data()) else { return Ok(Some(Heard::Other)) };
            let h = c.hear(&cf, r.wall_ns, &mut self.map, &mut self.cy_out);
            if matches!(h, Heard::Other) && !self.map.ask.is_empty() {
                self.ask_unique_ids(r.wall_ns);
            }
            self.send_cyphal();
            return Ok(Some(h));
        }
        if f.id() & 0x7F == u32::from(self.local_id) {
            return Ok(Some(Heard::Other)); // our own frame (captured, not decoded)
        }
        let cycle = CanId::from_can_id(f.id())
            .is_ok_and(|id| id.route == Route::Broadcast && MessageKind::from_data_type_id(id.data_type_id).is_some());
        if !cycle {
            if let Some(t) = self.sv.push(&f, r.wall_ns, &mut self.out) {
                self.node_info(&t);
            }
            self.send_out();
            return Ok(Some(Heard::Other));
        }
        let Ok(Some(t)) = self.rx.push(&f, r.wall_ns) else { return Ok(Some(Heard::Other)) };
        let node = t.id.source_node;
        Ok(Some(match t.message {
            Message::NodeStatus(s) => {
                self.sv.node_status(node, s, r.wall_ns);
                Heard::Node { slots: self.map.node_status(node) }
            }
            Message::EscStatus(status) => {
                self.sv.esc_status(node, status.esc_index);
                match self.map.status(node, status.esc_index) {
                    Some(j) => Heard::Status { j, status, wall_ns: r.wall_ns },
                    None => {
                        self.ask_unique_ids(r.wall_ns);
                        Heard::Other
                    }
                }
            }
            Message::RawCommand(_) | Message::RpmCommand(_) => Heard::ForeignCommand { node },
            Message::ArmingStatus(_) | Message::SafetyState(_) => Heard::Other,
            Message::EscSimAnswered(a) => Heard::Answered(a),
        }))
    }

    fn send_out(&mut self) {
        for f in self.out.drain(..) {
            self.tx_dropped += u64::from(self.bus.send(&f).is_err());
        }
    }

    /// A GetNodeInfo answer to us: the node's unique ID, for the ESCs pinned to one.
    fn node_info(&mut self, t: &Transfer) {
        let to_us = t.id.route == Route::Response { destination: self.local_id };
        if to_us
            && t.node_kind() == Some(NodeKind::GetNodeInfo)
            && let Ok(i) = NodeInfo::decode(&t.payload)
        {
            self.map.node_info(t.id.source_node, UniqueId(i.unique_id));
        }
    }

    /// Asks the nodes whose unique ID a pinned ESC waits for (each at most every 0.5 s).
    fn ask_unique_ids(&mut self, now: u64) {
        let due = |t: Option<&u64>| t.is_none_or(|&t| now >= t.saturating_add(ASK_PERIOD_NS));
        let nodes: Vec<u8> = self.map.ask.iter().copied().filter(|n| due(self.asked.get(n))).collect();
        for n in nodes {
            self.asked.insert(n, now);
            match self.cyphal.as_mut() {
                Some(c) => c.ask_info(n, &mut self.cy_out),
                None => {
                    self.sv.frames(NodeKind::GetNodeInfo, Route::Request { destination: n }, Vec::new(), &mut self.out);
                }
            }
        }
        self.send_out();
        self.send_cyphal();
    }

    /// The command for the interlock's `output` in the bus's protocol: DroneCAN's RawCommand
    /// or RPMCommand, or Cyphal's setpoint array. `None`: it did not encode (nothing sent);
    /// `Some(tid)`: sent, with its transfer ID when it went out whole.
    pub fn send_command(
        &mut self,
        mode: CommandMode,
        motors: &[CanMotor],
        output: &[f64],
        len: usize,
    ) -> Option<Option<u8>> {
        if let Some(c) = self.cyphal.as_mut() {
            let tid = c.setpoint(motors, output, len, &mut self.cy_out)?;
            let dropped = self.send_cyphal();
            return Some((dropped == 0).then_some(tid));
        }
        let m = command_for(mode, motors, output, len)?;
        Some(self.send(&m, PRIO_COMMAND))
    }

    /// Our heartbeat: `s` as DroneCAN's NodeStatus, or as Cyphal's Heartbeat (ERROR and
    /// CRITICAL as WARNING, Cyphal's worst; the vendor code's low byte).
    pub fn heartbeat(&mut self, s: dronecan::NodeStatus) {
        match self.cyphal.as_mut() {
            Some(c) => {
                let warning = s.health >= dronecan::NodeStatus::HEALTH_ERROR;
                c.heartbeat(s.uptime_sec, warning, s.vendor_specific_status_code as u8, &mut self.cy_out);
                self.send_cyphal();
            }
            None => {
                self.send(&Message::NodeStatus(s), PRIO_HEARTBEAT);
            }
        }
    }

    /// The uptime `node` last reported (NodeStatus or Heartbeat).
    pub fn node_uptime(&self, node: u8) -> Option<u32> {
        match &self.cyphal {
            Some(c) => c.uptime(node),
            None => self.sv.nodes.get(&node).map(|n| n.status.uptime_sec),
        }
    }

    /// Sends what the Cyphal side queued; the frames the bus refused.
    fn send_cyphal(&mut self) -> usize {
        let bus = &self.bus;
        let wait = self.send_wait;
        let mut dropped = 0;
        for f in self.cy_out.drain(..) {
            let Ok(cf) = CanFrame::new(f.id, f.data()) else { continue };
            let r = match wait {
                Some(d) => bus.send_waiting(&cf, d),
                None => bus.send(&cf),
            };
            dropped += usize::from(r.is_err());
        }
        self.tx_dropped += dropped as u64;
        dropped
    }

    pub fn flush_capture(&mut self) -> anyhow::Result<()> {
        if let Some(c) = self.capture.as_mut() {
            c.flush().context("writing the bus capture")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hil_harness::config::can::Curve;

    fn motor(esc_index: u8, node_id: u8, node_pinned: bool) -> CanMotor {
        let c = Curve::sampled(1.0, 3, |x| x);
        let subjects = hil_harness::config::can::DriveSubjects::planned(1200, esc_index).expect("plan");
        CanMotor {
            esc_index,
            node_id,
            node_pinned,
            unique_id: None,
            subjects,
            thrust_to_command: c.clone(),
            rpm_to_thrust: c,
        }
    }

    #[test]
    fn an_esc_pinned_to_a_unique_id_is_the_node_that_has_it() {
        let (a, b) = (UniqueId([0xaa; 16]), UniqueId([0xbb; 16]));
        let table = [CanMotor { unique_id: Some(a), ..motor(0, 20, false) }, motor(1, 21, false)];
        let mut m = EscMap::new(&table, &table);
        // Unknown yet: the node is to be asked, its Status neither taken nor counted.
        assert_eq!(m.node_status(20), 0, "no binding by configured node before the unique ID is known");
        assert_eq!(m.status(40, 0), None);
        assert_eq!((m.ask.iter().copied().collect::<Vec<_>>(), m.unexpected), (vec![40], 0));
        m.node_info(40, b);
        assert_eq!(m.status(40, 0), None, "another unique ID");
        assert_eq!(m.unexpected, 1);
        m.node_info(41, a);
        assert_eq!(m.status(41, 0), Some(0));
        assert_eq!(m.node_of(0), Some(41));
        // The node's ID goes to other hardware (a swap): the binding goes with it.
        m.node_info(41, b);
        assert_eq!(m.node_of(0), None);
        assert_eq!(m.status(1, 1), Some(1), "unpinned ESCs are found by index as before");
    }

    #[test]
    fn escs_are_found_by_index_whatever_node_they_are() {
        let table = [motor(0, 20, false), motor(1, 21, false), motor(2, 22, true)];
        let mut m = EscMap::new(&table, &table);
        // An allocated ESC 0 at node 125; a NodeStatus first binds nothing.
        assert_eq!(m.node_status(125), 0);
        assert_eq!(m.status(125, 0), Some(0));
        assert_eq!(m.node_status(125), 0b001);
        // esc-sim in lockstep: its configured node's NodeStatus binds it until a Status says.
        assert_eq!(m.node_status(21), 0b010);
        assert_eq!(m.status(21, 1), Some(1));
        // A second node with index 0, a pinned ESC from the wrong node, an unknown index.
        assert_eq!(m.status(30, 0), None);
        assert_eq!(m.status(31, 2), None);
        assert_eq!(m.status(32, 7), None);
        assert_eq!(m.status(32, 7), None);
        assert_eq!(m.unexpected, 4);
        assert_eq!(m.named.len(), 3, "each named once");
        assert_eq!(m.status(22, 2), Some(2));
    }

    #[test]
    fn time_outs_follow_the_status_period_of_each_state() {
        const MS: u64 = 1_000_000;
        let mut p = StatusPeriod::default();
        assert_eq!(p.timeout(250 * MS, false), 250 * MS, "nothing seen: the configured one");
        for k in 0..4 {
            p.status(k * 1000 * MS, false);
        }
        assert_eq!(p.timeout(250 * MS, false), 3000 * MS, "1 Hz idle");
        assert_eq!(p.timeout(250 * MS, true), 3000 * MS, "running not seen yet: the idle one");
        for k in 1..=40 {
            p.status(3000 * MS + k * 100 * MS, true);
        }
        let t = p.timeout(250 * MS, true);
        assert!((300 * MS..=320 * MS).contains(&t), "10 Hz running: {t}");
        assert_eq!(p.timeout(250 * MS, false), 3000 * MS);
        assert_eq!(p.timeout(900 * MS, true), 900 * MS, "never below the configured one");
    }

    #[test]
    fn a_status_overrides_a_binding_by_configured_node() {
        let table = [motor(0, 20, false), motor(3, 23, false)];
        let mut m = EscMap::new(&table, &table);
        // The allocator gave node 20 to ESC 3.
        assert_eq!(m.node_status(20), 0b01);
        assert_eq!(m.status(20, 3), Some(1));
        assert_eq!(m.node_of(0), None, "node 20 is ESC 3, not ESC 0");
        assert_eq!(m.status(40, 0), Some(0));
    }
}
