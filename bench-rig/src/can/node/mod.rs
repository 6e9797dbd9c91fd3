//! A node of the bench on a DroneCAN bus (SocketCAN or `mcast:`) for the node tools: the
//! [`services::Services`] on a bus of its own, its NodeStatus heartbeat, and service requests.

pub mod dna;
pub mod services;
pub mod tools;

use std::time::{Duration, Instant};

use dronecan::node::NodeKind;
use dronecan::{CanId, Message, MessageKind, NodeStatus, Route, Transfer, Transmitter};

pub use services::{NodeSeen, PRIORITY, Services, print_log, terminal_safe};

use crate::can::io::{BusFrame, CanBus};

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
    #[error("Cyphal: {0}")]
    Cyphal(String),
}

/// The bench as a node: its bus, its services and what it heard.
#[derive(Debug)]
pub struct NodeBus {
    bus: CanBus,
    pub sv: Services,
    /// The cycle codec's transmitter, for our NodeStatus (its transfer-ID counter).
    tx: Transmitter,
    started: Instant,
    last_status: Option<Instant>,
    out: Vec<dronecan::CanFrame>,
}

impl NodeBus {
    pub fn new(bus: CanBus, local_id: u8, dna: Option<dna::Dna>) -> Self {
        Self {
            bus,
            sv: Services::new(local_id, dna),
            tx: Transmitter::new(),
            started: Instant::now(),
            last_status: None,
            out: Vec::new(),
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
                    self.sv.bad_frames += 1;
                    continue;
                };
                let t = self.sv.push(&frame, r.wall_ns, &mut self.out);
                self.flush()?;
                if let Some(t) = t
                    && self.handle(&t, r.wall_ns)
                    && on_response(&t)
                {
                    return Ok(true);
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
        if let Ok(t) = self.tx.encode(&Message::NodeStatus(status), PRIORITY, self.sv.local_id) {
            self.out.extend(t.frames());
        }
        self.flush()
    }

    /// Sends what is queued; a full queue drops the frame (the node repeats, we re-ask).
    fn flush(&mut self) -> Result<(), RequestError> {
        for f in self.out.drain(..) {
            match self.bus.send(&f) {
                Ok(()) | Err(crate::can::io::CanIoError::TxFull { .. }) => {}
                Err(e) => return Err(e.into()),
            }
        }
        Ok(())
    }

    /// NodeStatus and ESC Status into the services; true for a service response to us.
    fn handle(&mut self, t: &Transfer, now_ns: u64) -> bool {
        match t.id.route {
            Route::Response { destination } => return destination == self.sv.local_id,
            Route::Broadcast => {}
            _ => return false,
        }
        let src = t.id.source_node;
        match MessageKind::from_data_type_id(t.id.data_type_id).and_then(|k| Message::decode(k, &t.payload).ok()) {
            Some(Message::NodeStatus(status)) => self.sv.node_status(src, status, now_ns),
            Some(Message::EscStatus(s)) => self.sv.esc_status(src, s.esc_index),
            _ => {}
        }
        false
    }

    /// Sends one service request to `node`; the transfer ID its response will carry.
    pub fn send_request(&mut self, node: u8, kind: NodeKind, payload: &[u8]) -> Result<u8, RequestError> {
        let tid = self.sv.frames(kind, Route::Request { destination: node }, payload.to_vec(), &mut self.out);
        self.flush()?;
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
