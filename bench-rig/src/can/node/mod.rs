//! A node of the bench on a DroneCAN bus (SocketCAN or `mcast:`) for the node services: it
//! hears every node's NodeStatus (and the ESC index of its Status), allocates node IDs to
//! the nodes that ask, shows their log messages, and makes service requests.

pub mod dna;
pub mod tools;

use std::collections::{BTreeMap, HashMap};
use std::time::{Duration, Instant};

use dronecan::node::{LogMessage, NodeKind};
use dronecan::{
    CanId, DEFAULT_TRANSFER_TIMEOUT_NS, Message, MessageKind, NodeStatus, OutgoingAny, Route, Transfer,
    TransferReceiver, Transmitter,
};

use crate::can::io::{BusFrame, CanBus};

/// Priority of the bench's service traffic (DroneCAN GUI Tool's, "low").
const PRIORITY: u8 = 30;

/// What the bench knows of a node it heard.
#[derive(Debug, Clone)]
pub struct NodeSeen {
    pub status: NodeStatus,
    /// Wall clock of its last NodeStatus, ns.
    pub last_ns: u64,
    /// The `esc_index` of its last ESC Status, if it sent one.
    pub esc_index: Option<u8>,
}

/// Why a service request got no answer.
#[derive(Debug, thiserror::Error)]
pub enum RequestError {
    #[error(
        "node {node}: no {kind} response within {waited_ms} ms (is the node on the bus? `bench can nodes` lists them)"
    )]
    NoResponse { node: u8, kind: &'static str, waited_ms: u128 },
    #[error(transparent)]
    Bus(#[from] crate::can::io::CanIoError),
    #[error("node {node}: {kind} response: {error}")]
    Decode { node: u8, kind: &'static str, error: dronecan::DecodeError },
}

/// The bench as a node: its bus, ID, allocator and what it heard.
#[derive(Debug)]
pub struct NodeBus {
    bus: CanBus,
    pub local_id: u8,
    rx: TransferReceiver,
    /// The cycle codec's transmitter, for our NodeStatus (its transfer-ID counter).
    tx: Transmitter,
    /// Transfer-ID counters of the node services, per (kind, destination; 0 for broadcasts).
    tids: HashMap<(NodeKind, u8), u8>,
    pub nodes: BTreeMap<u8, NodeSeen>,
    pub dna: Option<dna::Dna>,
    /// Frames that were not DroneCAN transfers (bad CRC, out of sequence, other IDs).
    pub bad_frames: u64,
    started: Instant,
    last_status: Option<Instant>,
}

impl NodeBus {
    pub fn new(bus: CanBus, local_id: u8, dna: Option<dna::Dna>) -> Self {
        Self {
            bus,
            local_id,
            rx: TransferReceiver::new(DEFAULT_TRANSFER_TIMEOUT_NS),
            tx: Transmitter::new(),
            tids: HashMap::new(),
            nodes: BTreeMap::new(),
            dna,
            bad_frames: 0,
            started: Instant::now(),
            last_status: None,
        }
    }

    pub fn bus(&self) -> &CanBus {
        &self.bus
    }

    /// Receives and handles frames for `d`; service responses to us are returned to the
    /// caller through `on_response`, which says whether it got the one it waits for.
    fn pump_until(
        &mut self,
        d: Duration,
        mut on_response: impl FnMut(&Transfer) -> bool,
    ) -> Result<bool, RequestError> {
        let end = Instant::now() + d;
        loop {
            self.heartbeat()?;
            while let Some(r) = self.bus.recv()? {
                let BusFrame::Extended(frame) = r.frame else {
                    self.bad_frames += 1;
                    continue;
                };
                match self.rx.push(&frame, r.wall_ns) {
                    Ok(Some(t)) => {
                        if self.handle(&t, r.wall_ns)? && on_response(&t) {
                            return Ok(true);
                        }
                    }
                    Ok(None) => {}
                    Err(_) => self.bad_frames += 1,
                }
            }
            let now = Instant::now();
            if now >= end {
                return Ok(false);
            }
            self.bus.wait_readable((end - now).min(Duration::from_millis(100)))?;
        }
    }

    /// Listens for `d`: NodeStatus, allocation, log messages.
    pub fn listen(&mut self, d: Duration) -> Result<(), RequestError> {
        self.pump_until(d, |_| false).map(|_| ())
    }

    /// Our own NodeStatus at 1 Hz, as every node sends it.
    fn heartbeat(&mut self) -> Result<(), RequestError> {
        if self.last_status.is_some_and(|t| t.elapsed() < Duration::from_secs(1)) {
            return Ok(());
        }
        self.last_status = Some(Instant::now());
        let status = NodeStatus {
            uptime_sec: self.started.elapsed().as_secs() as u32,
            health: NodeStatus::HEALTH_OK,
            mode: NodeStatus::MODE_OPERATIONAL,
            sub_mode: 0,
            vendor_specific_status_code: 0,
        };
        if let Ok(t) = self.tx.encode(&Message::NodeStatus(status), PRIORITY, self.local_id) {
            for f in t.frames() {
                self.send_frame(&f)?;
            }
        }
        Ok(())
    }

    fn send_frame(&self, f: &dronecan::CanFrame) -> Result<(), RequestError> {
        match self.bus.send(f) {
            Ok(()) | Err(crate::can::io::CanIoError::TxFull { .. }) => Ok(()),
            Err(e) => Err(e.into()),
        }
    }

    /// Handles a broadcast; true for a service response addressed to us.
    fn handle(&mut self, t: &Transfer, now_ns: u64) -> Result<bool, RequestError> {
        match t.id.route {
            Route::Response { destination } => return Ok(destination == self.local_id),
            Route::Request { .. } => return Ok(false),
            Route::Anonymous { .. } => {
                if let (Some(NodeKind::Allocation), Some(dna)) = (t.node_kind(), self.dna.as_mut())
                    && let Ok(req) = dronecan::node::Allocation::decode(&t.payload)
                {
                    let (reply, note) = dna.on_request(&req, now_ns);
                    if let Some(n) = note {
                        eprintln!("{n}");
                    }
                    if let Some(r) = reply {
                        self.broadcast(NodeKind::Allocation, r.encode())?;
                    }
                }
                return Ok(false);
            }
            Route::Broadcast => {}
        }
        let src = t.id.source_node;
        match MessageKind::from_data_type_id(t.id.data_type_id).and_then(|k| Message::decode(k, &t.payload).ok()) {
            Some(Message::NodeStatus(status)) => {
                let e = self.nodes.entry(src).or_insert(NodeSeen { status, last_ns: now_ns, esc_index: None });
                (e.status, e.last_ns) = (status, now_ns);
                if let Some(d) = self.dna.as_mut() {
                    d.allocator.note_online(src);
                }
            }
            Some(Message::EscStatus(s)) => {
                if let Some(n) = self.nodes.get_mut(&src) {
                    n.esc_index = Some(s.esc_index);
                }
            }
            _ => {
                if t.node_kind() == Some(NodeKind::LogMessage)
                    && let Ok(m) = LogMessage::decode(&t.payload)
                {
                    print_log(src, &m);
                }
            }
        }
        Ok(false)
    }

    fn broadcast(&mut self, kind: NodeKind, payload: Vec<u8>) -> Result<(), RequestError> {
        let tid = self.next_tid(kind, 0);
        if let Ok(t) = OutgoingAny::new(kind, Route::Broadcast, PRIORITY, self.local_id, tid, payload) {
            for f in t.frames() {
                self.send_frame(&f)?;
            }
        }
        Ok(())
    }

    fn next_tid(&mut self, kind: NodeKind, dest: u8) -> u8 {
        let tid = self.tids.entry((kind, dest)).or_insert(0);
        let now = *tid;
        *tid = (now + 1) % 32;
        now
    }

    /// Sends one service request to `node`; the transfer ID its response will carry.
    pub fn send_request(&mut self, node: u8, kind: NodeKind, payload: &[u8]) -> Result<u8, RequestError> {
        let tid = self.next_tid(kind, node);
        let route = Route::Request { destination: node };
        if let Ok(t) = OutgoingAny::new(kind, route, PRIORITY, self.local_id, tid, payload.to_vec()) {
            for f in t.frames() {
                self.send_frame(&f)?;
            }
        }
        Ok(tid)
    }

    /// Handles frames for up to `d`; the response to (`node`, `kind`, `tid`) if it came.
    pub fn await_response(
        &mut self,
        node: u8,
        kind: NodeKind,
        tid: u8,
        d: Duration,
    ) -> Result<Option<Vec<u8>>, RequestError> {
        let mut got = None;
        self.pump_until(d, |r| {
            let ok = is_response(r, node, kind, tid);
            if ok {
                got = Some(r.payload.clone());
            }
            ok
        })?;
        Ok(got)
    }

    /// A service request to `node`, and its response's payload; `timeout` per attempt,
    /// `attempts` tries (a node that rebooted misses one).
    pub fn request(
        &mut self,
        node: u8,
        kind: NodeKind,
        payload: &[u8],
        timeout: Duration,
        attempts: u32,
    ) -> Result<Vec<u8>, RequestError> {
        let started = Instant::now();
        for _ in 0..attempts.max(1) {
            let tid = self.send_request(node, kind, payload)?;
            if let Some(p) = self.await_response(node, kind, tid, timeout)? {
                return Ok(p);
            }
        }
        Err(RequestError::NoResponse { node, kind: kind.full_name(), waited_ms: started.elapsed().as_millis() })
    }
}

fn is_response(r: &Transfer, node: u8, kind: NodeKind, tid: u8) -> bool {
    let CanId { source_node, data_type_id, .. } = r.id;
    source_node == node && data_type_id == kind.data_type_id() && r.transfer_id == tid && r.node_kind() == Some(kind)
}

/// Text a node sent, safe to print: control characters and escapes shown, not obeyed.
pub fn terminal_safe(s: &str) -> String {
    s.chars().flat_map(char::escape_debug).collect()
}

/// A node's log message, on stderr with the node's ID.
pub fn print_log(node: u8, m: &LogMessage) {
    eprintln!("node {node} {} [{}]: {}", m.level_name(), terminal_safe(&m.source), terminal_safe(&m.text));
}
