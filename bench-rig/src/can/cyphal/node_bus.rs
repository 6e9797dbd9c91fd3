//! The bench as a Cyphal node for the node tools: its Heartbeat at 1 Hz, plug-and-play
//! allocation for the nodes that ask, the Heartbeats it heard, and service requests with
//! their responses.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use cyphal::node::Heartbeat;
use cyphal::{Decoder, Encoder, Frame, Port, Transfer, ports, priority};

use crate::can::io::{BusFrame, CanBus, CanIoError};
use crate::can::node::RequestError;
use crate::can::node::dna::Dna;

/// What the tools heard of a node.
#[derive(Debug, Clone, Copy)]
pub struct Seen {
    pub heartbeat: Heartbeat,
    pub last: Instant,
}

#[derive(Debug)]
pub struct CyphalBus {
    bus: CanBus,
    pub local_id: u8,
    enc: Encoder,
    dec: Decoder,
    pub dna: Option<Dna>,
    pub nodes: BTreeMap<u8, Seen>,
    started: Instant,
    last_heartbeat: Option<Instant>,
    out: Vec<Frame>,
}

/// The services the tools ask, and the largest answer each may bring.
const SERVICES: [(u16, usize); 4] =
    [(ports::GET_INFO, 320), (ports::REGISTER_ACCESS, 300), (ports::REGISTER_LIST, 260), (ports::EXECUTE_COMMAND, 60)];

impl CyphalBus {
    pub fn new(bus: CanBus, local_id: u8, dna: Option<Dna>) -> Result<Self, RequestError> {
        let mut dec = Decoder::new(Some(local_id), false).map_err(|e| RequestError::Cyphal(e.to_string()))?;
        let sub = |dec: &mut Decoder, p, n| dec.subscribe(p, n).map_err(|e| RequestError::Cyphal(e.to_string()));
        sub(&mut dec, Port::Message { subject: ports::HEARTBEAT }, 12)?;
        sub(&mut dec, Port::Message { subject: ports::NODE_ID_ALLOCATION }, 48)?;
        for (service, extent) in SERVICES {
            sub(&mut dec, Port::Response { service, destination: local_id }, extent)?;
        }
        Ok(CyphalBus {
            bus,
            local_id,
            enc: Encoder::new(Some(local_id)),
            dec,
            dna,
            nodes: BTreeMap::new(),
            started: Instant::now(),
            last_heartbeat: None,
            out: Vec::new(),
        })
    }

    /// Receives for `d`; a response to us goes to `on_response`, which says whether it is
    /// the one waited for.
    fn pump_until(
        &mut self,
        d: Duration,
        mut on_response: impl FnMut(&Transfer) -> bool,
    ) -> Result<bool, RequestError> {
        let end = Instant::now() + d;
        loop {
            self.heartbeat()?;
            while let Some(r) = self.bus.recv()? {
                let BusFrame::Extended(f) = r.frame else { continue };
                let Some(t) = Frame::new(f.id(), f.data()).and_then(|cf| self.dec.push(&cf, r.wall_ns / 1000)) else {
                    continue;
                };
                match t.port {
                    Port::Message { subject: ports::HEARTBEAT } => self.on_heartbeat(&t),
                    Port::Message { subject: ports::NODE_ID_ALLOCATION } => self.on_allocation(&t)?,
                    Port::Response { .. } if on_response(&t) => return Ok(true),
                    _ => {}
                }
            }
            let now = Instant::now();
            if now >= end {
                return Ok(false);
            }
            self.bus.wait_readable((end - now).min(Duration::from_millis(100)))?;
        }
    }

    pub fn listen(&mut self, d: Duration) -> Result<(), RequestError> {
        self.pump_until(d, |_| false).map(|_| ())
    }

    fn on_heartbeat(&mut self, t: &Transfer) {
        if let (Some(n), Ok(h)) = (t.source, Heartbeat::decode(&t.payload)) {
            self.nodes.insert(n, Seen { heartbeat: h, last: Instant::now() });
            if let Some(d) = self.dna.as_mut() {
                d.allocator.note_online(n);
            }
        }
    }

    fn on_allocation(&mut self, t: &Transfer) -> Result<(), RequestError> {
        let Some(dna) = self.dna.as_mut().filter(|_| t.source.is_none()) else { return Ok(()) };
        let Ok(req) = cyphal::pnp::Allocation::decode(&t.payload) else { return Ok(()) };
        let (id, note) = dna.on_pnp_request(req.unique_id_hash);
        if let Some(n) = note {
            eprintln!("{n}");
        }
        if let Some(id) = id {
            let a = cyphal::pnp::Allocation { unique_id_hash: req.unique_id_hash, node_id: Some(u16::from(id)) };
            let _ = self.enc.message(ports::NODE_ID_ALLOCATION, priority::SLOW, &a.encode(), &mut self.out);
        }
        self.flush()
    }

    /// Our Heartbeat at 1 Hz, as every Cyphal node sends it.
    fn heartbeat(&mut self) -> Result<(), RequestError> {
        if self.last_heartbeat.is_some_and(|t| t.elapsed() < Duration::from_secs(1)) {
            return Ok(());
        }
        self.last_heartbeat = Some(Instant::now());
        let h = Heartbeat {
            uptime_s: self.started.elapsed().as_secs() as u32,
            health: Heartbeat::HEALTH_NOMINAL,
            mode: Heartbeat::MODE_OPERATIONAL,
            vendor_specific_status_code: 0,
        };
        let _ = self.enc.message(ports::HEARTBEAT, priority::SLOW, &h.encode(), &mut self.out);
        self.flush()
    }

    fn flush(&mut self) -> Result<(), RequestError> {
        for f in self.out.drain(..) {
            let Ok(cf) = dronecan::CanFrame::new(f.id, f.data()) else { continue };
            match self.bus.send(&cf) {
                Ok(()) | Err(CanIoError::TxFull { .. }) => {}
                Err(e) => return Err(e.into()),
            }
        }
        Ok(())
    }

    /// One request to `node` and its response's payload; `timeout` per attempt.
    pub fn request(
        &mut self,
        node: u8,
        service: u16,
        payload: &[u8],
        timeout: Duration,
        attempts: u32,
    ) -> Result<Vec<u8>, RequestError> {
        let started = Instant::now();
        for _ in 0..attempts.max(1) {
            let tid = self
                .enc
                .request(service, node, priority::SLOW, payload, &mut self.out)
                .map_err(|e| RequestError::Cyphal(e.to_string()))?;
            self.flush()?;
            let mut got = None;
            self.pump_until(timeout, |t| {
                let ok = t.source == Some(node)
                    && t.transfer_id == tid
                    && matches!(t.port, Port::Response { service: s, .. } if s == service);
                if ok {
                    got = Some(t.payload.clone());
                }
                ok
            })?;
            if let Some(p) = got {
                return Ok(p);
            }
        }
        let kind = service_name(service).unwrap_or("a Cyphal service");
        Err(RequestError::NoResponse { node, kind, waited_ms: started.elapsed().as_millis() })
    }
}

/// The standard service on `service`, of those the tools ask.
pub fn service_name(service: u16) -> Option<&'static str> {
    Some(match service {
        ports::GET_INFO => "uavcan.node.GetInfo",
        ports::REGISTER_ACCESS => "uavcan.register.Access",
        ports::REGISTER_LIST => "uavcan.register.List",
        ports::EXECUTE_COMMAND => "uavcan.node.ExecuteCommand",
        _ => return None,
    })
}
