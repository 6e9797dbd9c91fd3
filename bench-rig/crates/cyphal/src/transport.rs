//! Transfers to and from classic CAN frames, through canadensis's Cyphal/CAN transport. The
//! bench owns the socket: canadensis only splits and reassembles (a queue-only driver).

use std::collections::BTreeMap;

use canadensis_can::queue::QueueOnlyDriver;
use canadensis_can::{CanNodeId, CanReceiver, CanTransferId, CanTransmitter, CanTransport, Mtu};
use canadensis_core::time::{Clock, MicrosecondDuration32, Microseconds32};
use canadensis_core::transfer::{Header, MessageHeader, ServiceHeader, Transfer as CTransfer};
use canadensis_core::transport::{Receiver, Transmitter};
use canadensis_core::{Priority, ServiceId, SubjectId};

use crate::errors::{EncodeError, PortError};

/// A classic CAN data frame with a 29-bit ID (Cyphal/CAN uses no other on classic CAN).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    pub id: u32,
    pub len: u8,
    pub data: [u8; 8],
}

impl Frame {
    pub fn new(id: u32, data: &[u8]) -> Option<Frame> {
        if id > 0x1FFF_FFFF || data.len() > 8 {
            return None;
        }
        let mut d = [0u8; 8];
        d[..data.len()].copy_from_slice(data);
        Some(Frame { id, len: data.len() as u8, data: d })
    }

    pub fn data(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }
}

/// What a transfer is: a message on a subject, or a service request or response.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Port {
    Message { subject: u16 },
    Request { service: u16, destination: u8 },
    Response { service: u16, destination: u8 },
}

/// A whole transfer, sent or received.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Transfer {
    pub port: Port,
    /// `None`: anonymous (only a single-frame message can be).
    pub source: Option<u8>,
    /// 0 (exceptional) to 7 (optional), Cyphal's eight levels.
    pub priority: u8,
    pub transfer_id: u8,
    pub payload: Vec<u8>,
}

/// Cyphal's default transfer-ID timeout (2 s).
pub const TRANSFER_ID_TIMEOUT_US: u32 = 2_000_000;
/// Frames one transfer may need on classic CAN: 512 bytes of payload, 7 a frame, plus the CRC.
const TX_QUEUE: usize = 80;

/// The bench's clock as canadensis wants it: set before each call.
#[derive(Debug, Clone, Copy, Default)]
struct At(u32);

impl Clock for At {
    fn now(&mut self) -> Microseconds32 {
        Microseconds32::from_ticks(self.0)
    }
}

fn priority(p: u8) -> Priority {
    match p {
        0 => Priority::Exceptional,
        1 => Priority::Immediate,
        2 => Priority::Fast,
        3 => Priority::High,
        4 => Priority::Nominal,
        5 => Priority::Low,
        6 => Priority::Slow,
        _ => Priority::Optional,
    }
}

fn node_id(n: u8) -> Result<CanNodeId, PortError> {
    CanNodeId::try_from(n).map_err(|_| PortError::NodeId(n))
}

fn subject_id(s: u16) -> Result<SubjectId, PortError> {
    SubjectId::try_from(s).map_err(|_| PortError::Subject(s))
}

fn service_id(s: u16) -> Result<ServiceId, PortError> {
    ServiceId::try_from(s).map_err(|_| PortError::Service(s))
}

/// Splits transfers into frames, keeping the transfer IDs of each subject and of each
/// (service, destination) pair.
pub struct Encoder {
    tx: CanTransmitter<At, QueueOnlyDriver<TX_QUEUE, 1>>,
    driver: QueueOnlyDriver<TX_QUEUE, 1>,
    node: Option<u8>,
    next_tid: BTreeMap<Port, u8>,
}

impl std::fmt::Debug for Encoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Encoder").field("node", &self.node).field("next_tid", &self.next_tid).finish()
    }
}

impl Encoder {
    /// `node`: our node ID, `None` while anonymous.
    pub fn new(node: Option<u8>) -> Self {
        Encoder { tx: CanTransmitter::new(Mtu::Can8), driver: QueueOnlyDriver::new(), node, next_tid: BTreeMap::new() }
    }

    pub fn node(&self) -> Option<u8> {
        self.node
    }

    /// A message's frames, appended to `out`; its transfer ID.
    pub fn message(&mut self, subject: u16, prio: u8, payload: &[u8], out: &mut Vec<Frame>) -> Result<u8, EncodeError> {
        let source = match self.node {
            Some(n) => Some(node_id(n)?),
            None if payload.len() > 7 => return Err(EncodeError::AnonymousMultiFrame { len: payload.len() }),
            None => None,
        };
        let port = Port::Message { subject };
        let tid = self.take_tid(port);
        let header = Header::Message(MessageHeader {
            timestamp: Microseconds32::from_ticks(0),
            transfer_id: CanTransferId::try_from(tid).map_err(|_| EncodeError::TransferId(tid))?,
            priority: priority(prio),
            subject: subject_id(subject)?,
            source,
        });
        self.push(header, payload, out)?;
        Ok(tid)
    }

    /// A request to `destination`; its transfer ID (the response carries it back).
    pub fn request(
        &mut self,
        service: u16,
        destination: u8,
        prio: u8,
        payload: &[u8],
        out: &mut Vec<Frame>,
    ) -> Result<u8, EncodeError> {
        let tid = self.take_tid(Port::Request { service, destination });
        self.service(Port::Request { service, destination }, tid, prio, payload, out)?;
        Ok(tid)
    }

    /// The response to a request from `destination` with transfer ID `tid`.
    pub fn response(
        &mut self,
        service: u16,
        destination: u8,
        tid: u8,
        prio: u8,
        payload: &[u8],
        out: &mut Vec<Frame>,
    ) -> Result<(), EncodeError> {
        self.service(Port::Response { service, destination }, tid, prio, payload, out)
    }

    fn service(
        &mut self,
        port: Port,
        tid: u8,
        prio: u8,
        payload: &[u8],
        out: &mut Vec<Frame>,
    ) -> Result<(), EncodeError> {
        let source = node_id(self.node.ok_or(EncodeError::AnonymousService)?)?;
        let (Port::Request { service, destination } | Port::Response { service, destination }) = port else {
            return Err(EncodeError::AnonymousService);
        };
        let h = ServiceHeader {
            timestamp: Microseconds32::from_ticks(0),
            transfer_id: CanTransferId::try_from(tid).map_err(|_| EncodeError::TransferId(tid))?,
            priority: priority(prio),
            service: service_id(service)?,
            source,
            destination: node_id(destination)?,
        };
        let header = if matches!(port, Port::Request { .. }) { Header::Request(h) } else { Header::Response(h) };
        self.push(header, payload, out)
    }

    fn take_tid(&mut self, port: Port) -> u8 {
        let t = self.next_tid.entry(port).or_insert(0);
        let tid = *t;
        *t = (tid + 1) % 32;
        tid
    }

    fn push(&mut self, header: Header<CanTransport>, payload: &[u8], out: &mut Vec<Frame>) -> Result<(), EncodeError> {
        if payload.len() > 512 {
            return Err(EncodeError::TooLong { len: payload.len() });
        }
        let t = CTransfer { header, loopback: false, payload };
        self.tx.push(t, &mut At(0), &mut self.driver).map_err(|_| EncodeError::Queue)?;
        while let Some(f) = self.driver.pop_tx_frame() {
            out.extend(Frame::new(f.id().into(), f.data()));
        }
        Ok(())
    }
}

type Rx = CanReceiver<At, QueueOnlyDriver<0, 1>>;

/// Reassembles frames into the transfers of the ports subscribed. `promiscuous`: services to
/// any node are taken too, each destination with a receiver of its own (a capture's reader is
/// an onlooker, not a node; canadensis keeps a service session per source only).
pub struct Decoder {
    rx: Rx,
    driver: QueueOnlyDriver<0, 1>,
    promiscuous: bool,
    /// Promiscuous: a receiver per destination node, made on its first frame.
    by_destination: BTreeMap<u8, Rx>,
    services: Vec<(Port, usize)>,
}

impl std::fmt::Debug for Decoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Decoder").field("promiscuous", &self.promiscuous).field("errors", &self.errors()).finish()
    }
}

fn subscribe(rx: &mut Rx, driver: &mut QueueOnlyDriver<0, 1>, port: Port, extent: usize) -> Result<(), PortError> {
    let timeout = MicrosecondDuration32::from_ticks(TRANSFER_ID_TIMEOUT_US);
    let r = match port {
        Port::Message { subject } => rx.subscribe_message(subject_id(subject)?, extent, timeout, driver).map_err(drop),
        Port::Request { service, .. } => {
            rx.subscribe_request(service_id(service)?, extent, timeout, driver).map_err(drop)
        }
        Port::Response { service, .. } => {
            rx.subscribe_response(service_id(service)?, extent, timeout, driver).map_err(drop)
        }
    };
    r.map_err(|()| if matches!(port, Port::Message { .. }) { PortError::Memory } else { PortError::Anonymous })
}

impl Decoder {
    /// `node`: ours, to which services must be addressed (`None`: messages only, unless
    /// promiscuous).
    pub fn new(node: Option<u8>, promiscuous: bool) -> Result<Self, PortError> {
        let rx = match node {
            Some(n) => CanReceiver::new(node_id(n)?),
            None => CanReceiver::new_anonymous(),
        };
        Ok(Decoder {
            rx,
            driver: QueueOnlyDriver::new(),
            promiscuous,
            by_destination: BTreeMap::new(),
            services: Vec::new(),
        })
    }

    /// Transfers on `port` of at most `extent` bytes are taken (longer ones are cut there, as
    /// Cyphal's implicit truncation says). A service port's destination is not looked at.
    pub fn subscribe(&mut self, port: Port, extent: usize) -> Result<(), PortError> {
        if self.promiscuous && !matches!(port, Port::Message { .. }) {
            for rx in self.by_destination.values_mut() {
                subscribe(rx, &mut self.driver, port, extent)?;
            }
            self.services.push((port, extent));
            return Ok(());
        }
        subscribe(&mut self.rx, &mut self.driver, port, extent)
    }

    /// Frames that were not part of a good transfer (bad tail, toggle, CRC, or a session's
    /// lost frames), as canadensis counts them.
    pub fn errors(&self) -> u64 {
        self.rx.error_count() + self.by_destination.values().map(|r| r.error_count()).sum::<u64>()
    }

    /// One frame at `now_us` (any monotonic µs); the transfer it completes, if any.
    pub fn push(&mut self, frame: &Frame, now_us: u64) -> Option<Transfer> {
        let now = now_us as u32; // canadensis's clock wraps at 2^32 µs by design
        let f = canadensis_can::Frame::new(
            Microseconds32::from_ticks(now),
            canadensis_can::CanId::try_from(frame.id).ok()?,
            frame.data(),
        );
        let to = (self.promiscuous && frame.id & (1 << 25) != 0).then_some((frame.id >> 7) as u8 & 0x7F);
        if let Some(d) = to {
            self.make_receiver(d)?;
        }
        self.driver.push_rx_frame(f).ok()?;
        let rx = if let Some(d) = to { self.by_destination.get_mut(&d)? } else { &mut self.rx };
        let t = rx.receive(&mut At(now), &mut self.driver).ok()??;
        Some(convert(t))
    }

    fn make_receiver(&mut self, destination: u8) -> Option<()> {
        if !self.by_destination.contains_key(&destination) {
            let mut rx = CanReceiver::new(node_id(destination).ok()?);
            for (port, extent) in &self.services {
                subscribe(&mut rx, &mut self.driver, *port, *extent).ok()?;
            }
            self.by_destination.insert(destination, rx);
        }
        Some(())
    }
}

fn convert(t: CTransfer<Vec<u8>, CanTransport>) -> Transfer {
    let (port, source, prio, tid) = match &t.header {
        Header::Message(m) => {
            (Port::Message { subject: m.subject.into() }, m.source.map(u8::from), m.priority, m.transfer_id)
        }
        Header::Request(s) => (
            Port::Request { service: s.service.into(), destination: s.destination.into() },
            Some(s.source.into()),
            s.priority,
            s.transfer_id,
        ),
        Header::Response(s) => (
            Port::Response { service: s.service.into(), destination: s.destination.into() },
            Some(s.source.into()),
            s.priority,
            s.transfer_id,
        ),
    };
    Transfer { port, source, priority: prio as u8, transfer_id: tid.into(), payload: t.payload }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn through(dec: &mut Decoder, frames: &[Frame]) -> Vec<Transfer> {
        frames.iter().enumerate().filter_map(|(i, f)| dec.push(f, 1000 + i as u64)).collect()
    }

    #[test]
    fn multi_frame_messages_and_services_reassemble() {
        let mut enc = Encoder::new(Some(100));
        let payload: Vec<u8> = (0..62).collect();
        let mut frames = Vec::new();
        assert_eq!(enc.message(1100, 2, &payload, &mut frames), Ok(0));
        assert_eq!(frames.len(), 10, "62 bytes + CRC at 7 a frame");
        assert_eq!(frames[0].data()[7] & 0xE0, 0xA0, "start, not end, toggle 1");
        let mut dec = Decoder::new(Some(20), false).expect("decoder");
        dec.subscribe(Port::Message { subject: 1100 }, 512).expect("sub");
        dec.subscribe(Port::Request { service: 384, destination: 20 }, 300).expect("sub");
        let got = through(&mut dec, &frames);
        assert_eq!(got.len(), 1);
        assert_eq!((got[0].source, got[0].priority, &got[0].payload), (Some(100), 2, &payload));
        // A request to us is taken; one to another node only by a promiscuous decoder.
        let mut f = Vec::new();
        enc.request(384, 20, 6, &[1, 2, 3], &mut f).expect("req");
        enc.request(384, 21, 6, &[4], &mut f).expect("req");
        let got = through(&mut dec, &f);
        assert_eq!(
            got.iter().map(|t| t.port).collect::<Vec<_>>(),
            vec![Port::Request { service: 384, destination: 20 }]
        );
        let mut onlooker = Decoder::new(None, true).expect("decoder");
        onlooker.subscribe(Port::Message { subject: 1100 }, 512).expect("sub");
        onlooker.subscribe(Port::Request { service: 384, destination: 0 }, 300).expect("sub");
        assert_eq!(through(&mut onlooker, &f).len(), 2);
        assert_eq!(through(&mut onlooker, &frames).len(), 1, "and messages");
        assert_eq!(dec.errors(), 0);
    }

    #[test]
    fn an_anonymous_node_sends_single_frames_only() {
        let mut enc = Encoder::new(None);
        let mut f = Vec::new();
        assert!(enc.message(8166, 4, &[0; 7], &mut f).is_ok());
        assert_eq!(f.len(), 1);
        assert_eq!(f[0].id >> 24 & 1, 1, "the anonymous bit");
        assert_eq!(enc.message(8166, 4, &[0; 9], &mut f), Err(EncodeError::AnonymousMultiFrame { len: 9 }));
        assert_eq!(enc.request(430, 5, 4, &[], &mut f), Err(EncodeError::AnonymousService));
    }

    #[test]
    fn transfer_ids_count_per_port_and_wrap_at_32() {
        let mut enc = Encoder::new(Some(1));
        let mut f = Vec::new();
        let tids: Vec<u8> = (0..33).map(|_| enc.message(7509, 6, &[0; 7], &mut f).expect("hb")).collect();
        assert_eq!((tids[31], tids[32]), (31, 0));
        assert_eq!(enc.request(430, 5, 6, &[], &mut f), Ok(0), "its own counter");
        assert_eq!(enc.message(9000, 6, &[], &mut f), Err(EncodeError::Port(PortError::Subject(9000))));
    }
}
