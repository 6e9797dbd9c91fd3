//! The frame layer: the 29-bit message CAN ID, the tail byte, the CAN frame itself, and the
//! transfer (CRC-16 over signature and payload, split into frames, transfer-ID counters).

use std::collections::HashMap;
use std::fmt;

use serde::{Deserialize, Serialize};

use super::bits::Payload;
use super::errors::{EncodeError, FrameError, SessionKey};
use super::messages::Message;

/// Classic CAN: 8 data bytes, the last one is the tail byte.
pub const FRAME_PAYLOAD: usize = 7;
/// Priority is 5 bits; 0 is the highest.
pub const MAX_PRIORITY: u8 = 31;
/// Node 0 is anonymous, 1..=127 are real nodes.
pub const MAX_NODE_ID: u8 = 127;

/// The 29 bits of an extended CAN ID.
pub(super) const CAN_EXT_ID_MASK: u32 = 0x1FFF_FFFF;

/// Fields of a 29-bit message-transfer CAN ID.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct MessageId {
    pub priority: u8,
    pub data_type_id: u16,
    pub source_node: u8,
}

impl MessageId {
    pub fn new(priority: u8, data_type_id: u16, source_node: u8) -> Result<Self, EncodeError> {
        if priority > MAX_PRIORITY {
            return Err(EncodeError::BadPriority(priority));
        }
        if source_node == 0 || source_node > MAX_NODE_ID {
            return Err(EncodeError::BadNodeId(source_node));
        }
        Ok(Self { priority, data_type_id, source_node })
    }

    /// Priority 24..28, data type 8..23, service bit 7 = 0, source node 0..6.
    pub const fn to_can_id(self) -> u32 {
        ((self.priority as u32 & 0x1F) << 24) | ((self.data_type_id as u32) << 8) | (self.source_node as u32 & 0x7F)
    }

    pub fn from_can_id(id: u32) -> Result<Self, FrameError> {
        if id > CAN_EXT_ID_MASK {
            return Err(FrameError::IdTooLarge(id));
        }
        if id & 0x80 != 0 {
            return Err(FrameError::Service { id });
        }
        let source_node = (id & 0x7F) as u8;
        if source_node == 0 {
            // Anonymous frames reuse bits 10..23 as a discriminator.
            return Err(FrameError::Anonymous { id });
        }
        Ok(Self { priority: (id >> 24) as u8 & 0x1F, data_type_id: (id >> 8) as u16, source_node })
    }

    pub const fn key(self) -> SessionKey {
        SessionKey { data_type_id: self.data_type_id, source_node: self.source_node }
    }
}

/// Who a frame is from and for: the four kinds of DroneCAN CAN ID.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Route {
    /// A broadcast message from a node that has an ID.
    Broadcast,
    /// A message from a node without an ID yet (source 0, single frame only): dynamic node
    /// ID allocation requests. Only the low 2 bits of the data type are on the wire.
    Anonymous { discriminator: u16 },
    /// A service request to `destination`.
    Request { destination: u8 },
    /// A service response to `destination`.
    Response { destination: u8 },
}

/// Every field of a 29-bit DroneCAN CAN ID, whatever its kind. Service types are 8 bits, an
/// anonymous message's type only its low 2 bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct CanId {
    pub priority: u8,
    pub data_type_id: u16,
    pub source_node: u8,
    pub route: Route,
}

impl CanId {
    pub fn to_can_id(self) -> u32 {
        let base = (u32::from(self.priority) & 0x1F) << 24 | u32::from(self.source_node) & 0x7F;
        match self.route {
            Route::Broadcast => base | u32::from(self.data_type_id) << 8,
            Route::Anonymous { discriminator } => {
                base | (u32::from(discriminator) & 0x3FFF) << 10 | (u32::from(self.data_type_id) & 0x3) << 8
            }
            Route::Request { destination } | Route::Response { destination } => {
                let request = matches!(self.route, Route::Request { .. });
                base | (u32::from(self.data_type_id) & 0xFF) << 16
                    | u32::from(request) << 15
                    | (u32::from(destination) & 0x7F) << 8
                    | 0x80
            }
        }
    }

    pub fn from_can_id(id: u32) -> Result<Self, FrameError> {
        if id > CAN_EXT_ID_MASK {
            return Err(FrameError::IdTooLarge(id));
        }
        let priority = (id >> 24) as u8 & 0x1F;
        let source_node = (id & 0x7F) as u8;
        if id & 0x80 != 0 {
            let destination = (id >> 8) as u8 & 0x7F;
            if source_node == 0 || destination == 0 {
                return Err(FrameError::AnonymousService { id });
            }
            let route = if id & 0x8000 != 0 { Route::Request { destination } } else { Route::Response { destination } };
            return Ok(Self { priority, data_type_id: (id >> 16) as u16 & 0xFF, source_node, route });
        }
        if source_node == 0 {
            let route = Route::Anonymous { discriminator: (id >> 10) as u16 & 0x3FFF };
            return Ok(Self { priority, data_type_id: (id >> 8) as u16 & 0x3, source_node, route });
        }
        Ok(Self { priority, data_type_id: (id >> 8) as u16, source_node, route: Route::Broadcast })
    }

    pub const fn is_service(self) -> bool {
        matches!(self.route, Route::Request { .. } | Route::Response { .. })
    }

    /// The node a service frame is for (`None` for messages).
    pub const fn destination(self) -> Option<u8> {
        match self.route {
            Route::Request { destination } | Route::Response { destination } => Some(destination),
            _ => None,
        }
    }
}

/// The last data byte of every frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct TailByte {
    pub start_of_transfer: bool,
    pub end_of_transfer: bool,
    pub toggle: bool,
    pub transfer_id: u8,
}

impl TailByte {
    pub const fn to_byte(self) -> u8 {
        ((self.start_of_transfer as u8) << 7)
            | ((self.end_of_transfer as u8) << 6)
            | ((self.toggle as u8) << 5)
            | (self.transfer_id & 0x1F)
    }

    pub const fn from_byte(b: u8) -> Self {
        Self {
            start_of_transfer: b & 0x80 != 0,
            end_of_transfer: b & 0x40 != 0,
            toggle: b & 0x20 != 0,
            transfer_id: b & 0x1F,
        }
    }
}

/// A classic extended-ID CAN data frame. `Display` gives candump's `ID#DATA`.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct CanFrame {
    id: u32,
    len: u8,
    data: [u8; 8],
}

impl CanFrame {
    pub fn new(id: u32, data: &[u8]) -> Result<Self, FrameError> {
        if id > CAN_EXT_ID_MASK {
            return Err(FrameError::IdTooLarge(id));
        }
        if data.len() > 8 {
            return Err(FrameError::TooLong { id, len: data.len() });
        }
        let mut buf = [0; 8];
        buf[..data.len()].copy_from_slice(data);
        Ok(Self { id, len: data.len() as u8, data: buf })
    }

    pub const fn id(&self) -> u32 {
        self.id
    }

    pub fn data(&self) -> &[u8] {
        &self.data[..self.len as usize]
    }
}

impl fmt::Display for CanFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:08X}#", self.id)?;
        self.data().iter().try_for_each(|b| write!(f, "{b:02X}"))
    }
}

impl fmt::Debug for CanFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "CanFrame({self})")
    }
}

/// CRC-16-CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Crc16(u16);

impl Crc16 {
    pub const fn new() -> Self {
        Self(0xFFFF)
    }

    /// The transfer CRC starts from the data type signature, fed little-endian.
    pub fn with_signature(signature: u64) -> Self {
        let mut crc = Self::new();
        crc.add(&signature.to_le_bytes());
        crc
    }

    pub fn add(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= (b as u16) << 8;
            for _ in 0..8 {
                self.0 = if self.0 & 0x8000 != 0 { (self.0 << 1) ^ 0x1021 } else { self.0 << 1 };
            }
        }
    }

    pub const fn value(self) -> u16 {
        self.0
    }
}

impl Default for Crc16 {
    fn default() -> Self {
        Self::new()
    }
}

/// Frames of one transfer, produced without allocating.
#[derive(Debug, Clone)]
pub struct TransferFrames<'a> {
    can_id: u32,
    transfer_id: u8,
    crc: [u8; 2],
    payload: &'a [u8],
    /// Position in the virtual stream `crc ++ payload` (multi-frame) or `payload` (single).
    pos: usize,
    index: usize,
    done: bool,
}

impl<'a> TransferFrames<'a> {
    /// `transfer_id` is taken mod 32. A payload of up to 7 bytes goes in one frame; longer
    /// ones get the transfer CRC in front and are split 7 bytes a frame.
    pub fn new(id: MessageId, transfer_id: u8, signature: u64, payload: &'a [u8]) -> Self {
        Self::with_can_id(id.to_can_id(), transfer_id, signature, payload)
    }

    /// Frames under any 29-bit ID (services, anonymous messages: see [`CanId`]).
    pub fn with_can_id(can_id: u32, transfer_id: u8, signature: u64, payload: &'a [u8]) -> Self {
        let mut crc = Crc16::with_signature(signature);
        crc.add(payload);
        Self {
            can_id,
            transfer_id: transfer_id & 0x1F,
            crc: crc.value().to_le_bytes(),
            payload,
            pos: 0,
            index: 0,
            done: false,
        }
    }

    fn multi_frame(&self) -> bool {
        self.payload.len() > FRAME_PAYLOAD
    }
}

impl Iterator for TransferFrames<'_> {
    type Item = CanFrame;

    fn next(&mut self) -> Option<CanFrame> {
        if self.done {
            return None;
        }
        let multi = self.multi_frame();
        let stream_len = self.payload.len() + if multi { 2 } else { 0 };
        let mut data = [0u8; 8];
        let mut n = 0;
        while n < FRAME_PAYLOAD && self.pos < stream_len {
            data[n] = match (multi, self.pos) {
                (true, p) if p < 2 => self.crc[p],
                (true, p) => self.payload[p - 2],
                (false, p) => self.payload[p],
            };
            n += 1;
            self.pos += 1;
        }
        let end = self.pos >= stream_len;
        data[n] = TailByte {
            start_of_transfer: self.index == 0,
            end_of_transfer: end,
            toggle: self.index % 2 == 1,
            transfer_id: self.transfer_id,
        }
        .to_byte();
        self.index += 1;
        self.done = end;
        Some(CanFrame { id: self.can_id, len: (n + 1) as u8, data })
    }
}

/// Transmit side: one transfer-ID counter per (data type, source node), wrapping mod 32.
#[derive(Debug, Default, Clone)]
pub struct Transmitter {
    next_tid: HashMap<SessionKey, u8>,
}

impl Transmitter {
    pub fn new() -> Self {
        Self::default()
    }

    /// The transfer ID to use now; advances the counter.
    pub fn next_transfer_id(&mut self, key: SessionKey) -> u8 {
        let tid = self.next_tid.entry(key).or_insert(0);
        let now = *tid;
        *tid = (now + 1) % 32;
        now
    }

    /// Encodes `message`, takes the next transfer ID, and returns the transfer ready to frame.
    pub fn encode(
        &mut self,
        message: &Message,
        priority: u8,
        source_node: u8,
    ) -> Result<OutgoingTransfer, EncodeError> {
        let id = MessageId::new(priority, message.kind().data_type_id(), source_node)?;
        let payload = message.encode()?;
        let transfer_id = self.next_transfer_id(id.key());
        Ok(OutgoingTransfer { id, transfer_id, signature: message.kind().signature(), payload })
    }
}

/// An encoded transfer; `frames()` yields its CAN frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OutgoingTransfer {
    pub id: MessageId,
    pub transfer_id: u8,
    pub signature: u64,
    pub payload: Payload,
}

impl OutgoingTransfer {
    /// With an explicit transfer ID (taken mod 32), e.g. to reproduce a capture.
    pub fn new(message: &Message, priority: u8, source_node: u8, transfer_id: u8) -> Result<Self, EncodeError> {
        Ok(Self {
            id: MessageId::new(priority, message.kind().data_type_id(), source_node)?,
            transfer_id: transfer_id & 0x1F,
            signature: message.kind().signature(),
            payload: message.encode()?,
        })
    }

    pub fn frames(&self) -> TransferFrames<'_> {
        TransferFrames::new(self.id, self.transfer_id, self.signature, self.payload.as_bytes())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // in a test, a failed unwrap is a failed test
mod tests {
    use super::*;
    use crate::NodeStatus;
    use crate::fixtures::*;

    fn frames_of(m: &Message, priority: u8, node: u8, tid: u8) -> Vec<String> {
        let t = OutgoingTransfer::new(m, priority, node, tid).expect("encode");
        t.frames().map(|f| f.to_string()).collect()
    }

    #[test]
    fn pydronecan_vectors_encode() {
        assert_eq!(frames_of(&raw(&[1000, 2000, 3000, -8192]), 0, 10, 0), [RAW_4]);
        let ns = Message::NodeStatus(node_status(100));
        assert_eq!(frames_of(&ns, 24, 10, 3), [NODE_STATUS_100]);
        let ns2 = Message::NodeStatus(NodeStatus {
            uptime_sec: 0xDEAD_BEEF,
            health: 2,
            mode: 7,
            sub_mode: 5,
            vendor_specific_status_code: 0xABCD,
        });
        assert_eq!(frames_of(&ns2, 31, 127, 31), ["1F01557F#EFBEADDEBDCDABDF"]);
        assert_eq!(frames_of(&Message::EscStatus(esc_status()), 16, 20, 5), ESC_STATUS);
        assert_eq!(frames_of(&raw(&raw_20_cmds()), 0, 10, 9), RAW_20);
        assert_eq!(frames_of(&raw(&[]), 0, 10, 1), ["0004060A#C1"]);
        assert_eq!(frames_of(&raw(&[8191]), 0, 10, 1), ["0004060A#FF7CC1"]);
        assert_eq!(frames_of(&raw(&[1, 2, 3, 4]), 0, 10, 31), ["0004060A#01000800300100DF"]);
    }

    #[test]
    fn frame_layer_fields() {
        let id = MessageId::from_can_id(0x1801_550A).unwrap();
        assert_eq!(id, MessageId::new(24, 341, 10).unwrap());
        assert_eq!(id.to_can_id(), 0x1801_550A);
        assert_eq!(MessageId::from_can_id(0x0004_068A), Err(FrameError::Service { id: 0x0004_068A }));
        assert_eq!(MessageId::from_can_id(0x0004_0600), Err(FrameError::Anonymous { id: 0x0004_0600 }));
        assert_eq!(MessageId::from_can_id(0x2000_0000), Err(FrameError::IdTooLarge(0x2000_0000)));
        assert_eq!(MessageId::new(32, 1, 1), Err(EncodeError::BadPriority(32)));
        assert_eq!(MessageId::new(0, 1, 0), Err(EncodeError::BadNodeId(0)));
        assert_eq!(MessageId::new(0, 1, 128), Err(EncodeError::BadNodeId(128)));
        let tail = TailByte::from_byte(0xA5);
        assert!(tail.start_of_transfer && !tail.end_of_transfer && tail.toggle);
        assert_eq!(tail.transfer_id, 5);
        assert_eq!(tail.to_byte(), 0xA5);
    }

    #[test]
    fn crc16_ccitt_false_check_value() {
        let mut crc = Crc16::new();
        crc.add(b"123456789");
        assert_eq!(crc.value(), 0x29B1);
    }

    #[test]
    fn transfer_ids_count_per_type_and_node_mod_32() {
        let mut tx = Transmitter::new();
        let ns = Message::NodeStatus(node_status(1));
        for i in 0..70u32 {
            let t = tx.encode(&ns, 24, 10).unwrap();
            assert_eq!(u32::from(t.transfer_id), i % 32);
        }
        // Other node and other type have their own counters.
        assert_eq!(tx.encode(&ns, 24, 11).unwrap().transfer_id, 0);
        assert_eq!(tx.encode(&raw(&[0]), 0, 10).unwrap().transfer_id, 0);
        assert_eq!(tx.encode(&ns, 24, 0), Err(EncodeError::BadNodeId(0)));
    }
}
