//! The node services the bench gives on any bus it is on, without the bus: what it heard of
//! each node, dynamic node ID allocation for the nodes that ask, their log messages shown,
//! and the transfer-ID counters of its service traffic. [`super::NodeBus`] (the node tools)
//! and [`crate::can::link::EscLink`] (the bridge, esc-test) put it on a bus.

use std::collections::{BTreeMap, HashMap};

use dronecan::node::{LogMessage, NodeKind};
use dronecan::{CanFrame, DEFAULT_TRANSFER_TIMEOUT_NS, NodeStatus, OutgoingAny, Route, Transfer, TransferReceiver};

use super::dna::Dna;

/// Priority of the bench's service traffic (DroneCAN GUI Tool's, "low").
pub const PRIORITY: u8 = 30;

/// What the bench knows of a node it heard.
#[derive(Debug, Clone)]
pub struct NodeSeen {
    pub status: NodeStatus,
    /// Wall clock of its last NodeStatus, ns.
    pub last_ns: u64,
    /// The `esc_index` of its last ESC Status, if it sent one.
    pub esc_index: Option<u8>,
}

#[derive(Debug)]
pub struct Services {
    pub local_id: u8,
    rx: TransferReceiver,
    /// Per (kind, destination; 0 for broadcasts).
    tids: HashMap<(NodeKind, u8), u8>,
    pub nodes: BTreeMap<u8, NodeSeen>,
    pub dna: Option<Dna>,
    /// Frames that were not DroneCAN transfers (bad CRC, out of sequence, other IDs).
    pub bad_frames: u64,
}

impl Services {
    pub fn new(local_id: u8, dna: Option<Dna>) -> Self {
        Self {
            local_id,
            rx: TransferReceiver::new(DEFAULT_TRANSFER_TIMEOUT_NS),
            tids: HashMap::new(),
            nodes: BTreeMap::new(),
            dna,
            bad_frames: 0,
        }
    }

    /// A frame: the transfer it completed, if any (`out` gets what to send in answer).
    pub fn push(&mut self, frame: &CanFrame, wall_ns: u64, out: &mut Vec<CanFrame>) -> Option<Transfer> {
        match self.rx.push(frame, wall_ns) {
            Ok(Some(t)) => {
                self.handle(&t, wall_ns, out);
                Some(t)
            }
            Ok(None) => None,
            Err(_) => {
                self.bad_frames += 1;
                None
            }
        }
    }

    /// Allocation requests and log messages; NodeStatus and ESC Status come through
    /// [`Services::node_status`] and [`Services::esc_status`].
    fn handle(&mut self, t: &Transfer, now_ns: u64, out: &mut Vec<CanFrame>) {
        match (t.id.route, t.node_kind()) {
            (Route::Anonymous { .. }, Some(NodeKind::Allocation)) => {
                let Some(dna) = self.dna.as_mut() else { return };
                let Ok(req) = dronecan::node::Allocation::decode(&t.payload) else { return };
                let (reply, note) = dna.on_request(&req, now_ns);
                if let Some(n) = note {
                    eprintln!("{n}");
                }
                if let Some(r) = reply {
                    self.frames(NodeKind::Allocation, Route::Broadcast, r.encode(), out);
                }
            }
            (Route::Broadcast, Some(NodeKind::LogMessage)) => {
                if let Ok(m) = LogMessage::decode(&t.payload) {
                    print_log(t.id.source_node, &m);
                }
            }
            _ => {}
        }
    }

    pub fn node_status(&mut self, src: u8, status: NodeStatus, now_ns: u64) {
        let e = self.nodes.entry(src).or_insert(NodeSeen { status, last_ns: now_ns, esc_index: None });
        (e.status, e.last_ns) = (status, now_ns);
        if let Some(d) = self.dna.as_mut() {
            d.allocator.note_online(src);
        }
    }

    pub fn esc_status(&mut self, src: u8, esc_index: u8) {
        if let Some(n) = self.nodes.get_mut(&src) {
            n.esc_index = Some(esc_index);
        }
    }

    /// The frames of one transfer of ours (`kind` to `route`), with its transfer ID.
    pub fn frames(&mut self, kind: NodeKind, route: Route, payload: Vec<u8>, out: &mut Vec<CanFrame>) -> u8 {
        let dest = match route {
            Route::Request { destination } | Route::Response { destination } => destination,
            _ => 0,
        };
        let tid = self.tids.entry((kind, dest)).or_insert(0);
        let now = *tid;
        *tid = (now + 1) % 32;
        if let Ok(t) = OutgoingAny::new(kind, route, PRIORITY, self.local_id, now, payload) {
            out.extend(t.frames());
        }
        now
    }
}

/// Text a node sent, safe to print (one escape for every input the bench shows).
pub use crate::exit::terminal_safe;

/// A node's log message, on stderr with the node's ID.
pub fn print_log(node: u8, m: &LogMessage) {
    eprintln!("node {node} {} [{}]: {}", m.level_name(), terminal_safe(&m.source), terminal_safe(&m.text));
}
