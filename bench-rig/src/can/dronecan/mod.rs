//! DroneCAN (UAVCAN v0) on classic CAN: frame layer, multi-frame transfers, the three message
//! types the bench uses, and candump log parsing/formatting.
//!
//! Wire rules follow libcanard (`canardBroadcast`, `canardHandleRxFrame`,
//! `canardEncodeScalar`/`canardDecodeScalar`) and pydronecan. The transmit path and frame
//! reassembly allocate nothing per frame, so they can sit in the bridge's cycle loop.

use std::collections::HashMap;
use std::fmt;

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Classic CAN: 8 data bytes, the last one is the tail byte.
pub const FRAME_PAYLOAD: usize = 7;
/// Largest payload of the supported types (RawCommand: 20 × int14 = 280 bits).
pub const MAX_PAYLOAD_LEN: usize = 35;
/// Priority is 5 bits; 0 is the highest.
pub const MAX_PRIORITY: u8 = 31;
/// Node 0 is anonymous, 1..=127 are real nodes.
pub const MAX_NODE_ID: u8 = 127;
/// libcanard's default transfer timeout, 2 s.
pub const DEFAULT_TRANSFER_TIMEOUT_NS: u64 = 2_000_000_000;

const CAN_EXT_ID_MASK: u32 = 0x1FFF_FFFF;

// ---------------------------------------------------------------------------------------------
// Errors

/// A CAN frame that DroneCAN message reception cannot use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error, Serialize)]
pub enum FrameError {
    #[error("CAN ID {0:#x} does not fit in 29 bits")]
    IdTooLarge(u32),
    #[error("frame {id:08X}: {len} data bytes, classic CAN carries at most 8")]
    TooLong { id: u32, len: usize },
    #[error("frame {id:08X}: no data bytes, so no tail byte")]
    Empty { id: u32 },
    #[error("frame {id:08X}: service transfers (bit 7 set) are not handled")]
    Service { id: u32 },
    #[error("frame {id:08X}: anonymous transfers (source node 0) are not handled")]
    Anonymous { id: u32 },
}

/// A message that cannot be put on the wire as given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error, Serialize)]
pub enum EncodeError {
    #[error("{type_name}.{field} = {value} is outside {min}..={max}")]
    OutOfRange { type_name: &'static str, field: &'static str, value: i64, min: i64, max: i64 },
    #[error("{type_name}.{field}: {len} elements, at most {max} allowed")]
    TooManyElements { type_name: &'static str, field: &'static str, len: usize, max: usize },
    #[error("priority {0} is outside 0..=31")]
    BadPriority(u8),
    #[error("source node {0} is outside 1..=127")]
    BadNodeId(u8),
}

/// A payload that does not hold a valid message of its type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error, Serialize)]
pub enum DecodeError {
    #[error("{type_name}: payload is {got} bytes, expected {expected}")]
    WrongLength { type_name: &'static str, expected: usize, got: usize },
    #[error("{type_name}: payload of {got} bytes is not a whole number of int14 elements")]
    RaggedArray { type_name: &'static str, got: usize },
    #[error("{type_name}: payload of {got} bytes holds more than {max} elements")]
    TooManyElements { type_name: &'static str, got: usize, max: usize },
}

/// Which transfer a reception error belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
pub struct SessionKey {
    pub data_type_id: u16,
    pub source_node: u8,
}

impl fmt::Display for SessionKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match MessageKind::from_data_type_id(self.data_type_id) {
            Some(kind) => write!(f, "{} from node {}", kind.full_name(), self.source_node),
            None => write!(f, "data type {} from node {}", self.data_type_id, self.source_node),
        }
    }
}

/// Why a received frame was rejected. Every variant has a counter in [`RxStats`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error, Serialize)]
pub enum RxError {
    #[error(transparent)]
    Frame(#[from] FrameError),
    #[error("{0}: unknown data type, no signature to check its CRC")]
    UnknownDataType(SessionKey),
    #[error("{key}: frame without start-of-transfer (transfer ID {transfer_id}) while no transfer is in progress")]
    MissedStart { key: SessionKey, transfer_id: u8 },
    #[error("{key}: toggle bit {got} where {expected} was expected")]
    WrongToggle { key: SessionKey, expected: bool, got: bool },
    #[error("{key}: transfer ID {got} in the middle of transfer {expected}")]
    UnexpectedTransferId { key: SessionKey, expected: u8, got: u8 },
    #[error("{key}: transfer {transfer_id} has CRC {computed:#06x}, its first frame says {expected:#06x}")]
    BadCrc { key: SessionKey, transfer_id: u8, expected: u16, computed: u16 },
    #[error("{key}: transfer {transfer_id} timed out after {elapsed_ns} ns")]
    Timeout { key: SessionKey, transfer_id: u8, elapsed_ns: u64 },
    #[error("{key}: {len}-byte frame inside a multi-frame transfer, only the last frame may be short")]
    ShortFrame { key: SessionKey, len: usize },
    #[error("{key}: transfer exceeds {max} payload bytes")]
    PayloadTooLong { key: SessionKey, max: usize },
    #[error("{key}: {error}")]
    Decode { key: SessionKey, error: DecodeError },
}

// ---------------------------------------------------------------------------------------------
// Frame layer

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
        let mut crc = Crc16::with_signature(signature);
        crc.add(payload);
        Self {
            can_id: id.to_can_id(),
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

// ---------------------------------------------------------------------------------------------
// Bit packing (libcanard scheme)

/// A serialized payload in a fixed buffer, so encoding allocates nothing.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Payload {
    len: u8,
    bytes: [u8; MAX_PAYLOAD_LEN],
}

impl Payload {
    pub fn as_bytes(&self) -> &[u8] {
        &self.bytes[..self.len as usize]
    }

    fn from_bits(buf: [u8; MAX_PAYLOAD_LEN], bits: usize) -> Self {
        Self { len: bits.div_ceil(8) as u8, bytes: buf }
    }
}

impl fmt::Debug for Payload {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("Payload(")?;
        self.as_bytes().iter().try_for_each(|b| write!(f, "{b:02X}"))?;
        f.write_str(")")
    }
}

/// `canardEncodeScalar`: the value's little-endian bytes, the last partial byte shifted up to
/// its top bits, then copied MSB-first into the stream at `offset`.
fn put_bits(buf: &mut [u8], offset: usize, bit_len: usize, value: u64) {
    let mut storage = value.to_le_bytes();
    if !bit_len.is_multiple_of(8) {
        storage[bit_len / 8] <<= 8 - bit_len % 8;
    }
    for i in 0..bit_len {
        let bit = storage[i / 8] >> (7 - i % 8) & 1;
        let at = offset + i;
        let mask = 0x80 >> (at % 8);
        if bit == 1 {
            buf[at / 8] |= mask;
        } else {
            buf[at / 8] &= !mask;
        }
    }
}

/// `canardDecodeScalar` without sign extension; the caller checked the bits are there.
fn get_bits(buf: &[u8], offset: usize, bit_len: usize) -> u64 {
    let mut storage = [0u8; 8];
    for i in 0..bit_len {
        let at = offset + i;
        let bit = buf[at / 8] >> (7 - at % 8) & 1;
        storage[i / 8] |= bit << (7 - i % 8);
    }
    if !bit_len.is_multiple_of(8) {
        storage[bit_len / 8] >>= 8 - bit_len % 8;
    }
    u64::from_le_bytes(storage)
}

fn get_signed(buf: &[u8], offset: usize, bit_len: usize) -> i64 {
    let raw = get_bits(buf, offset, bit_len);
    let shift = 64 - bit_len as u32;
    ((raw << shift) as i64) >> shift
}

fn check_range(
    type_name: &'static str,
    field: &'static str,
    value: i64,
    bits: u32,
    signed: bool,
) -> Result<u64, EncodeError> {
    let (min, max) = if signed { (-(1i64 << (bits - 1)), (1i64 << (bits - 1)) - 1) } else { (0, (1i64 << bits) - 1) };
    if value < min || value > max {
        return Err(EncodeError::OutOfRange { type_name, field, value, min, max });
    }
    Ok(value as u64 & ((1u64 << bits) - 1))
}

const F16_MAX: f32 = 65504.0;

/// IEEE 754 binary16 bits from f32, round to nearest, ties to even.
///
/// libcanard and pydronecan round ties away from zero instead; the two differ only for
/// values exactly halfway between two halves.
pub fn f16_from_f32(value: f32) -> u16 {
    let x = value.to_bits();
    let sign = ((x >> 16) & 0x8000) as u16;
    let exp = ((x >> 23) & 0xFF) as i32;
    let man = x & 0x7F_FFFF;
    if exp == 0xFF {
        // Keep NaN a (quiet) NaN, infinity an infinity.
        return sign | if man == 0 { 0x7C00 } else { 0x7E00 | (man >> 13) as u16 };
    }
    let e = exp - 127 + 15;
    if e >= 0x1F {
        return sign | 0x7C00;
    }
    let (mantissa, shift) = if e <= 0 {
        // Subnormal half (or zero): shift the full 24-bit significand further right.
        if e < -10 {
            return sign;
        }
        (man | 0x80_0000, (14 - e) as u32)
    } else {
        (man, 13)
    };
    let kept = mantissa >> shift;
    let rest = mantissa & ((1 << shift) - 1);
    let half = 1 << (shift - 1);
    let base = if e <= 0 { kept } else { ((e as u32) << 10) | kept };
    // A carry out of the mantissa correctly bumps the exponent (up to infinity).
    let rounded = if rest > half || (rest == half && base & 1 == 1) { base + 1 } else { base };
    sign | rounded as u16
}

/// f32 from IEEE 754 binary16 bits; exact.
pub fn f32_from_f16(bits: u16) -> f32 {
    let sign = ((bits & 0x8000) as u32) << 16;
    let exp = ((bits >> 10) & 0x1F) as u32;
    let man = (bits & 0x3FF) as u32;
    let magnitude = match exp {
        0 => return signed_subnormal(sign, man),
        0x1F => 0x7F80_0000 | (man << 13),
        _ => ((exp + 112) << 23) | (man << 13),
    };
    f32::from_bits(sign | magnitude)
}

fn signed_subnormal(sign: u32, man: u32) -> f32 {
    // man × 2^-24 is exact in f32; keeps the sign of zero.
    let v = man as f32 * f32::from_bits(0x3380_0000);
    if sign != 0 { -v } else { v }
}

/// DSDL's default "saturated" cast for float16: finite values clamp to ±65504, infinities and
/// NaN pass (as libuavcan does).
fn f16_saturated(value: f32) -> u16 {
    let v = if value.is_finite() { value.clamp(-F16_MAX, F16_MAX) } else { value };
    f16_from_f32(v)
}

// ---------------------------------------------------------------------------------------------
// Message types

/// The DroneCAN message types this codec knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum MessageKind {
    RawCommand,
    EscStatus,
    NodeStatus,
}

impl MessageKind {
    pub const ALL: [MessageKind; 3] = [Self::RawCommand, Self::EscStatus, Self::NodeStatus];

    pub const fn data_type_id(self) -> u16 {
        match self {
            Self::RawCommand => 1030,
            Self::EscStatus => 1034,
            Self::NodeStatus => 341,
        }
    }

    /// DSDL data type signatures (as computed by pydronecan from the DSDL source).
    pub const fn signature(self) -> u64 {
        match self {
            Self::RawCommand => 0x217F_5C87_D7EC_951D,
            Self::EscStatus => 0xA9AF_28AE_A2FB_B254,
            Self::NodeStatus => 0x0F08_68D0_C1A7_C6F1,
        }
    }

    pub const fn full_name(self) -> &'static str {
        match self {
            Self::RawCommand => "uavcan.equipment.esc.RawCommand",
            Self::EscStatus => "uavcan.equipment.esc.Status",
            Self::NodeStatus => "uavcan.protocol.NodeStatus",
        }
    }

    pub const fn max_payload_len(self) -> usize {
        match self {
            Self::RawCommand => MAX_PAYLOAD_LEN,
            Self::EscStatus => 14,
            Self::NodeStatus => 7,
        }
    }

    pub fn from_data_type_id(id: u16) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.data_type_id() == id)
    }
}

/// `uavcan.equipment.esc.RawCommand`: `int14[<=20] cmd`, one entry per ESC index,
/// -8192..=8191 (8191 = full throttle, negative = reverse where supported).
///
/// The array is the last field, so on classic CAN it has no length prefix (tail array
/// optimisation): the element count follows from the payload length.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "RawCommandFields", into = "RawCommandFields")]
pub struct RawCommand {
    len: u8,
    cmd: [i16; RawCommand::MAX_LEN],
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCommandFields {
    cmd: Vec<i16>,
}

impl RawCommand {
    pub const MAX_LEN: usize = 20;
    pub const MIN: i16 = -8192;
    pub const MAX: i16 = 8191;
    const NAME: &'static str = MessageKind::RawCommand.full_name();

    pub fn new(cmd: &[i16]) -> Result<Self, EncodeError> {
        if cmd.len() > Self::MAX_LEN {
            return Err(EncodeError::TooManyElements {
                type_name: Self::NAME,
                field: "cmd",
                len: cmd.len(),
                max: Self::MAX_LEN,
            });
        }
        let mut out = [0; Self::MAX_LEN];
        for (slot, &c) in out.iter_mut().zip(cmd) {
            check_range(Self::NAME, "cmd", c.into(), 14, true)?;
            *slot = c;
        }
        Ok(Self { len: cmd.len() as u8, cmd: out })
    }

    pub fn cmd(&self) -> &[i16] {
        &self.cmd[..self.len as usize]
    }

    pub fn encode(&self) -> Payload {
        let mut buf = [0u8; MAX_PAYLOAD_LEN];
        for (i, &c) in self.cmd().iter().enumerate() {
            put_bits(&mut buf, i * 14, 14, c as u64 & 0x3FFF);
        }
        Payload::from_bits(buf, self.cmd().len() * 14)
    }

    pub fn decode(payload: &[u8]) -> Result<Self, DecodeError> {
        let bits = payload.len() * 8;
        let n = bits / 14;
        // More than 7 spare bits would be a whole byte that belongs to no element.
        if bits - n * 14 >= 8 {
            return Err(DecodeError::RaggedArray { type_name: Self::NAME, got: payload.len() });
        }
        if n > Self::MAX_LEN {
            return Err(DecodeError::TooManyElements { type_name: Self::NAME, got: payload.len(), max: Self::MAX_LEN });
        }
        let mut cmd = [0; Self::MAX_LEN];
        for (i, slot) in cmd.iter_mut().take(n).enumerate() {
            *slot = get_signed(payload, i * 14, 14) as i16;
        }
        Ok(Self { len: n as u8, cmd })
    }
}

impl TryFrom<RawCommandFields> for RawCommand {
    type Error = EncodeError;
    fn try_from(f: RawCommandFields) -> Result<Self, EncodeError> {
        Self::new(&f.cmd)
    }
}

impl From<RawCommand> for RawCommandFields {
    fn from(r: RawCommand) -> Self {
        Self { cmd: r.cmd().to_vec() }
    }
}

/// `uavcan.equipment.esc.Status`: 110 bits, 14 bytes, so always a multi-frame transfer.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EscStatus {
    pub error_count: u32,
    /// V
    pub voltage: f32,
    /// A; negative when braking regeneratively.
    pub current: f32,
    /// K
    pub temperature: f32,
    /// int18; negative when spinning in reverse.
    pub rpm: i32,
    /// uint7, percent of maximum power, 0..=127.
    pub power_rating_pct: u8,
    /// uint5, index into RawCommand.cmd.
    pub esc_index: u8,
}

impl EscStatus {
    const NAME: &'static str = MessageKind::EscStatus.full_name();
    const LEN: usize = 14;

    pub fn encode(&self) -> Result<Payload, EncodeError> {
        let rpm = check_range(Self::NAME, "rpm", self.rpm.into(), 18, true)?;
        let power = check_range(Self::NAME, "power_rating_pct", self.power_rating_pct.into(), 7, false)?;
        let index = check_range(Self::NAME, "esc_index", self.esc_index.into(), 5, false)?;
        let mut buf = [0u8; MAX_PAYLOAD_LEN];
        put_bits(&mut buf, 0, 32, self.error_count.into());
        put_bits(&mut buf, 32, 16, f16_saturated(self.voltage).into());
        put_bits(&mut buf, 48, 16, f16_saturated(self.current).into());
        put_bits(&mut buf, 64, 16, f16_saturated(self.temperature).into());
        put_bits(&mut buf, 80, 18, rpm);
        put_bits(&mut buf, 98, 7, power);
        put_bits(&mut buf, 105, 5, index);
        Ok(Payload::from_bits(buf, 110))
    }

    pub fn decode(payload: &[u8]) -> Result<Self, DecodeError> {
        if payload.len() != Self::LEN {
            return Err(DecodeError::WrongLength { type_name: Self::NAME, expected: Self::LEN, got: payload.len() });
        }
        Ok(Self {
            error_count: get_bits(payload, 0, 32) as u32,
            voltage: f32_from_f16(get_bits(payload, 32, 16) as u16),
            current: f32_from_f16(get_bits(payload, 48, 16) as u16),
            temperature: f32_from_f16(get_bits(payload, 64, 16) as u16),
            rpm: get_signed(payload, 80, 18) as i32,
            power_rating_pct: get_bits(payload, 98, 7) as u8,
            esc_index: get_bits(payload, 105, 5) as u8,
        })
    }
}

/// `uavcan.protocol.NodeStatus`: every node's 1 Hz heartbeat, 56 bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeStatus {
    pub uptime_sec: u32,
    /// uint2: HEALTH_OK, _WARNING, _ERROR, _CRITICAL.
    pub health: u8,
    /// uint3: MODE_OPERATIONAL, _INITIALIZATION, _MAINTENANCE, _SOFTWARE_UPDATE, _OFFLINE.
    pub mode: u8,
    /// uint3, vendor-specific.
    pub sub_mode: u8,
    pub vendor_specific_status_code: u16,
}

impl NodeStatus {
    pub const HEALTH_OK: u8 = 0;
    pub const HEALTH_WARNING: u8 = 1;
    pub const HEALTH_ERROR: u8 = 2;
    pub const HEALTH_CRITICAL: u8 = 3;
    pub const MODE_OPERATIONAL: u8 = 0;
    pub const MODE_INITIALIZATION: u8 = 1;
    pub const MODE_MAINTENANCE: u8 = 2;
    pub const MODE_SOFTWARE_UPDATE: u8 = 3;
    pub const MODE_OFFLINE: u8 = 7;
    const NAME: &'static str = MessageKind::NodeStatus.full_name();
    const LEN: usize = 7;

    pub fn encode(&self) -> Result<Payload, EncodeError> {
        let health = check_range(Self::NAME, "health", self.health.into(), 2, false)?;
        let mode = check_range(Self::NAME, "mode", self.mode.into(), 3, false)?;
        let sub_mode = check_range(Self::NAME, "sub_mode", self.sub_mode.into(), 3, false)?;
        let mut buf = [0u8; MAX_PAYLOAD_LEN];
        put_bits(&mut buf, 0, 32, self.uptime_sec.into());
        put_bits(&mut buf, 32, 2, health);
        put_bits(&mut buf, 34, 3, mode);
        put_bits(&mut buf, 37, 3, sub_mode);
        put_bits(&mut buf, 40, 16, self.vendor_specific_status_code.into());
        Ok(Payload::from_bits(buf, 56))
    }

    pub fn decode(payload: &[u8]) -> Result<Self, DecodeError> {
        if payload.len() != Self::LEN {
            return Err(DecodeError::WrongLength { type_name: Self::NAME, expected: Self::LEN, got: payload.len() });
        }
        Ok(Self {
            uptime_sec: get_bits(payload, 0, 32) as u32,
            health: get_bits(payload, 32, 2) as u8,
            mode: get_bits(payload, 34, 3) as u8,
            sub_mode: get_bits(payload, 37, 3) as u8,
            vendor_specific_status_code: get_bits(payload, 40, 16) as u16,
        })
    }
}

/// Any supported message. Serializes as the bare fields of the inner struct.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(untagged)]
pub enum Message {
    RawCommand(RawCommand),
    EscStatus(EscStatus),
    NodeStatus(NodeStatus),
}

impl Message {
    pub const fn kind(&self) -> MessageKind {
        match self {
            Self::RawCommand(_) => MessageKind::RawCommand,
            Self::EscStatus(_) => MessageKind::EscStatus,
            Self::NodeStatus(_) => MessageKind::NodeStatus,
        }
    }

    pub fn encode(&self) -> Result<Payload, EncodeError> {
        match self {
            Self::RawCommand(m) => Ok(m.encode()),
            Self::EscStatus(m) => m.encode(),
            Self::NodeStatus(m) => m.encode(),
        }
    }

    pub fn decode(kind: MessageKind, payload: &[u8]) -> Result<Self, DecodeError> {
        Ok(match kind {
            MessageKind::RawCommand => Self::RawCommand(RawCommand::decode(payload)?),
            MessageKind::EscStatus => Self::EscStatus(EscStatus::decode(payload)?),
            MessageKind::NodeStatus => Self::NodeStatus(NodeStatus::decode(payload)?),
        })
    }
}

// ---------------------------------------------------------------------------------------------
// Receive side

/// Counters of everything the receiver saw; one per [`RxError`] kind.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct RxStats {
    pub frames: u64,
    pub transfers: u64,
    pub invalid_frame: u64,
    pub unknown_data_type: u64,
    pub missed_start: u64,
    pub wrong_toggle: u64,
    pub unexpected_transfer_id: u64,
    pub bad_crc: u64,
    pub timeout: u64,
    pub short_frame: u64,
    pub payload_too_long: u64,
    pub decode_error: u64,
    /// Partial transfers dropped because a new one started from the same source.
    pub restarted: u64,
}

impl RxStats {
    pub fn errors(&self) -> u64 {
        self.invalid_frame
            + self.unknown_data_type
            + self.missed_start
            + self.wrong_toggle
            + self.unexpected_transfer_id
            + self.bad_crc
            + self.timeout
            + self.short_frame
            + self.payload_too_long
            + self.decode_error
    }

    fn count(&mut self, e: &RxError) {
        let c = match e {
            RxError::Frame(_) => &mut self.invalid_frame,
            RxError::UnknownDataType(_) => &mut self.unknown_data_type,
            RxError::MissedStart { .. } => &mut self.missed_start,
            RxError::WrongToggle { .. } => &mut self.wrong_toggle,
            RxError::UnexpectedTransferId { .. } => &mut self.unexpected_transfer_id,
            RxError::BadCrc { .. } => &mut self.bad_crc,
            RxError::Timeout { .. } => &mut self.timeout,
            RxError::ShortFrame { .. } => &mut self.short_frame,
            RxError::PayloadTooLong { .. } => &mut self.payload_too_long,
            RxError::Decode { .. } => &mut self.decode_error,
        };
        *c += 1;
    }
}

/// A complete, CRC-checked and decoded transfer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReceivedTransfer {
    pub id: MessageId,
    pub transfer_id: u8,
    pub first_frame_ns: u64,
    pub last_frame_ns: u64,
    pub payload: Payload,
    pub message: Message,
}

#[derive(Debug, Clone, Copy)]
struct Session {
    kind: MessageKind,
    transfer_id: u8,
    next_toggle: bool,
    started_ns: u64,
    expected_crc: u16,
    crc: Crc16,
    len: usize,
    buf: [u8; MAX_PAYLOAD_LEN],
}

/// Reassembles transfers per (data type, source node). Time comes in with each frame, so
/// the same frames always give the same result.
#[derive(Debug, Clone)]
pub struct Receiver {
    timeout_ns: u64,
    sessions: HashMap<SessionKey, Session>,
    stats: RxStats,
}

impl Receiver {
    /// `timeout_ns`: a multi-frame transfer not finished this long after its first frame is
    /// dropped.
    pub fn new(timeout_ns: u64) -> Self {
        Self { timeout_ns, sessions: HashMap::new(), stats: RxStats::default() }
    }

    pub fn stats(&self) -> &RxStats {
        &self.stats
    }

    /// Feeds one frame. `Ok(Some(_))` when it completed a transfer, `Ok(None)` when it was
    /// accepted as part of one, `Err` (also counted in [`Receiver::stats`]) when rejected.
    pub fn push(&mut self, frame: &CanFrame, timestamp_ns: u64) -> Result<Option<ReceivedTransfer>, RxError> {
        self.stats.frames += 1;
        let result = self.accept(frame, timestamp_ns);
        match &result {
            Ok(Some(_)) => self.stats.transfers += 1,
            Ok(None) => {}
            Err(e) => self.stats.count(e),
        }
        result
    }

    /// Drops partial transfers older than the timeout; returns how many (counted as timeouts).
    pub fn expire(&mut self, now_ns: u64) -> usize {
        let timeout = self.timeout_ns;
        let before = self.sessions.len();
        self.sessions.retain(|_, s| now_ns.saturating_sub(s.started_ns) <= timeout);
        let dropped = before - self.sessions.len();
        self.stats.timeout += dropped as u64;
        dropped
    }

    /// Number of transfers in progress.
    pub fn in_progress(&self) -> usize {
        self.sessions.len()
    }

    fn accept(&mut self, frame: &CanFrame, now: u64) -> Result<Option<ReceivedTransfer>, RxError> {
        let id = MessageId::from_can_id(frame.id())?;
        let data = frame.data();
        let Some((&tail, body)) = data.split_last() else {
            return Err(FrameError::Empty { id: frame.id() }.into());
        };
        let tail = TailByte::from_byte(tail);
        let key = id.key();
        let kind = MessageKind::from_data_type_id(id.data_type_id).ok_or(RxError::UnknownDataType(key))?;

        if tail.start_of_transfer {
            if tail.toggle {
                return Err(RxError::WrongToggle { key, expected: false, got: true });
            }
            if let Some(old) = self.sessions.remove(&key) {
                if now.saturating_sub(old.started_ns) > self.timeout_ns {
                    self.stats.timeout += 1;
                } else {
                    self.stats.restarted += 1;
                }
            }
            if tail.end_of_transfer {
                return finish(kind, id, tail.transfer_id, now, now, body).map(Some);
            }
            // First of several frames: CRC, then payload; it must be a full frame.
            if data.len() < 8 {
                return Err(RxError::ShortFrame { key, len: data.len() });
            }
            let mut session = Session {
                kind,
                transfer_id: tail.transfer_id,
                next_toggle: true,
                started_ns: now,
                expected_crc: u16::from_le_bytes([body[0], body[1]]),
                crc: Crc16::with_signature(kind.signature()),
                len: 0,
                buf: [0; MAX_PAYLOAD_LEN],
            };
            append(&mut session, key, &body[2..])?;
            self.sessions.insert(key, session);
            return Ok(None);
        }

        let Some(session) = self.sessions.get_mut(&key) else {
            return Err(RxError::MissedStart { key, transfer_id: tail.transfer_id });
        };
        let elapsed_ns = now.saturating_sub(session.started_ns);
        if elapsed_ns > self.timeout_ns {
            let transfer_id = session.transfer_id;
            self.sessions.remove(&key);
            return Err(RxError::Timeout { key, transfer_id, elapsed_ns });
        }
        // Like libcanard, a stray frame is rejected but the transfer stays open: a duplicate
        // does no harm, and a lost frame shows up as a CRC error at the end.
        if tail.transfer_id != session.transfer_id {
            return Err(RxError::UnexpectedTransferId { key, expected: session.transfer_id, got: tail.transfer_id });
        }
        if tail.toggle != session.next_toggle {
            return Err(RxError::WrongToggle { key, expected: session.next_toggle, got: tail.toggle });
        }
        if !tail.end_of_transfer && data.len() < 8 {
            return Err(RxError::ShortFrame { key, len: data.len() });
        }
        if let Err(e) = append(session, key, body) {
            self.sessions.remove(&key);
            return Err(e);
        }
        session.next_toggle = !session.next_toggle;
        if !tail.end_of_transfer {
            return Ok(None);
        }
        let s = self.sessions.remove(&key).expect("session looked up above");
        let computed = s.crc.value();
        if computed != s.expected_crc {
            return Err(RxError::BadCrc { key, transfer_id: s.transfer_id, expected: s.expected_crc, computed });
        }
        finish(s.kind, id, s.transfer_id, s.started_ns, now, &s.buf[..s.len]).map(Some)
    }
}

fn append(s: &mut Session, key: SessionKey, bytes: &[u8]) -> Result<(), RxError> {
    let max = s.kind.max_payload_len();
    if s.len + bytes.len() > max {
        return Err(RxError::PayloadTooLong { key, max });
    }
    s.buf[s.len..s.len + bytes.len()].copy_from_slice(bytes);
    s.len += bytes.len();
    s.crc.add(bytes);
    Ok(())
}

fn finish(
    kind: MessageKind,
    id: MessageId,
    transfer_id: u8,
    first_frame_ns: u64,
    last_frame_ns: u64,
    payload: &[u8],
) -> Result<ReceivedTransfer, RxError> {
    let key = id.key();
    if payload.len() > kind.max_payload_len() {
        return Err(RxError::PayloadTooLong { key, max: kind.max_payload_len() });
    }
    let message = Message::decode(kind, payload).map_err(|error| RxError::Decode { key, error })?;
    let mut bytes = [0; MAX_PAYLOAD_LEN];
    bytes[..payload.len()].copy_from_slice(payload);
    Ok(ReceivedTransfer {
        id,
        transfer_id,
        first_frame_ns,
        last_frame_ns,
        payload: Payload { len: payload.len() as u8, bytes },
        message,
    })
}

// ---------------------------------------------------------------------------------------------
// candump logs

/// What is wrong with a candump line.
#[derive(Debug, Clone, PartialEq, Eq, Error, Serialize)]
pub enum CandumpError {
    #[error("empty line")]
    Empty,
    #[error("bad timestamp '{0}', expected (SECONDS.FRACTION)")]
    BadTimestamp(String),
    #[error("timestamp '{0}' is not followed by an interface and a frame")]
    MissingFrame(String),
    #[error("'{0}' has no '#' between CAN ID and data")]
    MissingSeparator(String),
    #[error("CAN ID '{0}' is not hexadecimal")]
    BadId(String),
    #[error("CAN ID '{0}' is a standard 11-bit ID; DroneCAN uses 29-bit IDs (8 hex digits)")]
    StandardId(String),
    #[error("CAN ID '{0}' needs exactly 8 hex digits for a 29-bit ID")]
    IdLength(String),
    #[error("CAN ID '{0}' exceeds 29 bits (error frame?)")]
    IdTooLarge(String),
    #[error("'{0}' is a CAN FD frame ('##'); only classic CAN is handled")]
    CanFd(String),
    #[error("'{0}' is a remote frame; DroneCAN sends none")]
    Remote(String),
    #[error("data '{0}' is not an even number of hex digits")]
    BadData(String),
    #[error("data '{data}' is {len} bytes, classic CAN carries at most 8")]
    DataTooLong { data: String, len: usize },
    #[error("unexpected '{0}' after the frame")]
    Trailing(String),
}

/// One parsed candump line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CandumpLine {
    /// `candump -L` only; bare `ID#DATA` lines have none.
    pub timestamp_ns: Option<u64>,
    pub interface: Option<String>,
    pub frame: CanFrame,
}

/// Parses `(1700000000.123456) vcan0 0004060A#E80F...` (candump -L) or bare `0004060A#E80F...`.
/// A trailing direction field (`candump -x`: R or T) is accepted.
pub fn parse_candump_line(line: &str) -> Result<CandumpLine, CandumpError> {
    let mut fields = line.split_whitespace();
    let first = fields.next().ok_or(CandumpError::Empty)?;
    let (timestamp_ns, interface, frame_text) = if first.starts_with('(') {
        let ts = parse_timestamp(first)?;
        let iface = fields.next().ok_or_else(|| CandumpError::MissingFrame(first.to_string()))?;
        let frame = fields.next().ok_or_else(|| CandumpError::MissingFrame(first.to_string()))?;
        (Some(ts), Some(iface.to_string()), frame)
    } else {
        (None, None, first)
    };
    let frame = parse_frame(frame_text)?;
    match fields.next() {
        None | Some("R" | "T" | "r" | "t") => {}
        Some(other) => return Err(CandumpError::Trailing(other.to_string())),
    }
    if let Some(other) = fields.next() {
        return Err(CandumpError::Trailing(other.to_string()));
    }
    Ok(CandumpLine { timestamp_ns, interface, frame })
}

fn parse_timestamp(field: &str) -> Result<u64, CandumpError> {
    let bad = || CandumpError::BadTimestamp(field.to_string());
    let inner = field.strip_prefix('(').and_then(|s| s.strip_suffix(')')).ok_or_else(bad)?;
    let (secs, frac) = inner.split_once('.').unwrap_or((inner, ""));
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    if !digits(secs) || !(frac.is_empty() || digits(frac)) || frac.len() > 9 {
        return Err(bad());
    }
    let secs: u64 = secs.parse().map_err(|_| bad())?;
    let mut nanos: u64 = if frac.is_empty() { 0 } else { frac.parse().map_err(|_| bad())? };
    for _ in frac.len()..9 {
        nanos *= 10;
    }
    secs.checked_mul(1_000_000_000).and_then(|s| s.checked_add(nanos)).ok_or_else(bad)
}

fn parse_frame(text: &str) -> Result<CanFrame, CandumpError> {
    let (id_text, data_text) = text.split_once('#').ok_or_else(|| CandumpError::MissingSeparator(text.to_string()))?;
    if data_text.starts_with('#') {
        return Err(CandumpError::CanFd(text.to_string()));
    }
    if data_text.starts_with(['R', 'r']) {
        return Err(CandumpError::Remote(text.to_string()));
    }
    if id_text.is_empty() || !id_text.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(CandumpError::BadId(id_text.to_string()));
    }
    match id_text.len() {
        3 => return Err(CandumpError::StandardId(id_text.to_string())),
        8 => {}
        _ => return Err(CandumpError::IdLength(id_text.to_string())),
    }
    let id = u32::from_str_radix(id_text, 16).map_err(|_| CandumpError::BadId(id_text.to_string()))?;
    if id > CAN_EXT_ID_MASK {
        return Err(CandumpError::IdTooLarge(id_text.to_string()));
    }
    // cansend syntax allows '.' between bytes.
    let hex: Vec<u8> = data_text.bytes().filter(|&b| b != b'.').collect();
    if !hex.len().is_multiple_of(2) || !hex.iter().all(u8::is_ascii_hexdigit) {
        return Err(CandumpError::BadData(data_text.to_string()));
    }
    if hex.len() > 16 {
        return Err(CandumpError::DataTooLong { data: data_text.to_string(), len: hex.len() / 2 });
    }
    let mut data = [0u8; 8];
    for (slot, pair) in data.iter_mut().zip(hex.chunks(2)) {
        let s = std::str::from_utf8(pair).map_err(|_| CandumpError::BadData(data_text.to_string()))?;
        *slot = u8::from_str_radix(s, 16).map_err(|_| CandumpError::BadData(data_text.to_string()))?;
    }
    CanFrame::new(id, &data[..hex.len() / 2]).map_err(|_| CandumpError::IdTooLarge(id_text.to_string()))
}

/// One `candump -L` line (no newline): `(SECONDS.MICROS) IFACE ID#DATA`, as can-utils writes it.
pub fn format_candump(frame: &CanFrame, timestamp_ns: u64, interface: &str) -> String {
    let micros = timestamp_ns / 1_000;
    format!("({:010}.{:06}) {interface} {frame}", micros / 1_000_000, micros % 1_000_000)
}

/// A transfer found in a log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoggedTransfer {
    /// 1-based line of the frame that completed the transfer.
    pub line: usize,
    pub timestamp_ns: Option<u64>,
    pub type_name: &'static str,
    pub priority: u8,
    pub source_node: u8,
    pub transfer_id: u8,
    pub fields: Message,
}

/// Why a log line gave no transfer.
#[derive(Debug, Clone, PartialEq, Eq, Error, Serialize)]
pub enum LogError {
    #[error(transparent)]
    Parse(#[from] CandumpError),
    #[error(transparent)]
    Rx(#[from] RxError),
}

/// Everything decoded from a log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DecodedLog {
    pub transfers: Vec<LoggedTransfer>,
    /// (1-based line number, what was wrong).
    pub errors: Vec<(usize, LogError)>,
    pub stats: RxStats,
}

impl DecodedLog {
    /// One JSON object per transfer and line.
    pub fn transfers_json_lines(&self) -> Result<String, serde_json::Error> {
        let mut out = String::new();
        for t in &self.transfers {
            out.push_str(&serde_json::to_string(t)?);
            out.push('\n');
        }
        Ok(out)
    }
}

/// Decodes a candump log (either format, may be mixed). Blank lines are skipped. Lines
/// without a timestamp take the last one seen (0 before any), so timeouts only act on
/// timestamped logs.
pub fn decode_log(text: &str, timeout_ns: u64) -> DecodedLog {
    let mut rx = Receiver::new(timeout_ns);
    let mut transfers = Vec::new();
    let mut errors = Vec::new();
    let mut clock = 0;
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        if line.trim().is_empty() {
            continue;
        }
        let parsed = match parse_candump_line(line) {
            Ok(p) => p,
            Err(e) => {
                errors.push((line_no, e.into()));
                continue;
            }
        };
        if let Some(ts) = parsed.timestamp_ns {
            clock = ts;
        }
        match rx.push(&parsed.frame, clock) {
            Ok(Some(t)) => transfers.push(LoggedTransfer {
                line: line_no,
                timestamp_ns: parsed.timestamp_ns,
                type_name: t.message.kind().full_name(),
                priority: t.id.priority,
                source_node: t.id.source_node,
                transfer_id: t.transfer_id,
                fields: t.message,
            }),
            Ok(None) => {}
            Err(e) => errors.push((line_no, e.into())),
        }
    }
    DecodedLog { transfers, errors, stats: *rx.stats() }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // in a test, a failed unwrap is a failed test
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn frame(text: &str) -> CanFrame {
        parse_candump_line(text).expect("test frame").frame
    }

    fn frames_of(m: &Message, priority: u8, node: u8, tid: u8) -> Vec<String> {
        let t = OutgoingTransfer::new(m, priority, node, tid).expect("encode");
        t.frames().map(|f| f.to_string()).collect()
    }

    fn raw(cmd: &[i16]) -> Message {
        Message::RawCommand(RawCommand::new(cmd).unwrap())
    }

    fn node_status(uptime_sec: u32) -> NodeStatus {
        NodeStatus {
            uptime_sec,
            health: NodeStatus::HEALTH_OK,
            mode: NodeStatus::MODE_OPERATIONAL,
            sub_mode: 0,
            vendor_specific_status_code: 0,
        }
    }

    fn esc_status() -> EscStatus {
        EscStatus {
            error_count: 7,
            voltage: 16.5,
            current: -2.25,
            temperature: 300.0,
            rpm: -12345,
            power_rating_pct: 42,
            esc_index: 3,
        }
    }

    /// Decodes a frame sequence in order with 1 ms between frames.
    fn receive_all(rx: &mut Receiver, frames: &[String]) -> Vec<Result<Option<Message>, RxError>> {
        frames
            .iter()
            .enumerate()
            .map(|(i, f)| rx.push(&frame(f), i as u64 * 1_000_000).map(|t| t.map(|t| t.message)))
            .collect()
    }

    // Vectors from pydronecan 1.0.27 (`Transfer(...).to_frames()`).
    const RAW_4: &str = "0004060A#E80F407B82C020C0";
    const NODE_STATUS_100: &str = "1801550A#64000000000000C3";
    const ESC_STATUS: [&str; 3] = ["10040A14#B628070000002085", "10040A14#4C80C0B05CC7CF25", "10040A14#D50C45"];
    const RAW_20: [&str; 6] = [
        "0004060A#551160C3C3180C89",
        "0004060A#C435A0D8C38C0E29",
        "0004060A#543BE0F1C3E00009",
        "0004060A#2401200EC0440129",
        "0004060A#B4076027C0A80309",
        "0004060A#040E69",
    ];

    fn raw_20_cmds() -> Vec<i16> {
        (0..20).map(|i| i * 400 - 4000).collect()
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
    fn pydronecan_vectors_decode() {
        let mut rx = Receiver::new(DEFAULT_TRANSFER_TIMEOUT_NS);
        let t = rx.push(&frame(RAW_4), 0).unwrap().unwrap();
        assert_eq!(t.message, raw(&[1000, 2000, 3000, -8192]));
        assert_eq!((t.id.priority, t.id.source_node, t.transfer_id), (0, 10, 0));
        let t = rx.push(&frame(NODE_STATUS_100), 0).unwrap().unwrap();
        assert_eq!(t.message, Message::NodeStatus(node_status(100)));
        assert_eq!((t.id.priority, t.id.source_node, t.transfer_id), (24, 10, 3));

        let got = receive_all(&mut rx, &ESC_STATUS.map(String::from));
        assert_eq!(got, [Ok(None), Ok(None), Ok(Some(Message::EscStatus(esc_status())))]);
        let got = receive_all(&mut rx, &RAW_20.map(String::from));
        assert_eq!(got.last(), Some(&Ok(Some(raw(&raw_20_cmds())))));
        assert_eq!(rx.stats().transfers, 4);
        assert_eq!(rx.stats().errors(), 0);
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

    #[test]
    fn value_ranges_are_checked() {
        assert!(matches!(RawCommand::new(&[8192]), Err(EncodeError::OutOfRange { field: "cmd", .. })));
        assert!(matches!(RawCommand::new(&[-8193]), Err(EncodeError::OutOfRange { .. })));
        assert!(matches!(RawCommand::new(&[0; 21]), Err(EncodeError::TooManyElements { len: 21, .. })));
        let mut s = esc_status();
        s.rpm = 1 << 17;
        assert!(matches!(s.encode(), Err(EncodeError::OutOfRange { field: "rpm", .. })));
        s.rpm = -(1 << 17);
        assert!(s.encode().is_ok());
        s.esc_index = 32;
        assert!(matches!(s.encode(), Err(EncodeError::OutOfRange { field: "esc_index", .. })));
        let mut n = node_status(0);
        n.health = 4;
        let err = n.encode().unwrap_err();
        assert_eq!(err.to_string(), "uavcan.protocol.NodeStatus.health = 4 is outside 0..=3");
    }

    #[test]
    fn decode_rejects_wrong_lengths() {
        assert_eq!(
            NodeStatus::decode(&[0; 6]),
            Err(DecodeError::WrongLength { type_name: "uavcan.protocol.NodeStatus", expected: 7, got: 6 })
        );
        assert!(matches!(EscStatus::decode(&[0; 15]), Err(DecodeError::WrongLength { .. })));
        // 3 bytes = 24 bits: one int14 plus a byte that belongs to nothing.
        assert!(matches!(RawCommand::decode(&[0; 3]), Err(DecodeError::RaggedArray { got: 3, .. })));
        assert!(matches!(RawCommand::decode(&[0; 37]), Err(DecodeError::TooManyElements { .. })));
        assert_eq!(RawCommand::decode(&[0; 2]).unwrap().cmd(), &[0]);
    }

    #[test]
    fn f16_known_values() {
        // pydronecan's f16_from_f32 gives the same bits for these (none is a tie).
        for (v, bits) in [
            (0.0f32, 0x0000u16),
            (-0.0, 0x8000),
            (1.0, 0x3C00),
            (0.1, 0x2E66),
            (65504.0, 0x7BFF),
            (1e-5, 0x00A8),
            (6e-8, 0x0001),
            (std::f32::consts::PI, 0x4248),
            (-1234.5678, 0xE4D3),
            (0.33333, 0x3555),
        ] {
            assert_eq!(f16_from_f32(v), bits, "{v}");
        }
        assert_eq!(f16_from_f32(f32::INFINITY), 0x7C00);
        assert_eq!(f16_from_f32(65520.0), 0x7C00); // rounds up past the largest finite
        assert!(f32_from_f16(f16_from_f32(f32::NAN)).is_nan());
        // Saturated cast: finite values clamp, infinity stays infinity.
        assert_eq!(f16_saturated(1e9), 0x7BFF);
        assert_eq!(f16_saturated(-1e9), 0xFBFF);
        assert_eq!(f16_saturated(f32::NEG_INFINITY), 0xFC00);
    }

    #[test]
    fn f16_round_trip_and_round_to_nearest_even_everywhere() {
        for bits in 0..=0xFFFFu16 {
            let v = f32_from_f16(bits);
            if v.is_nan() {
                assert!(f32_from_f16(f16_from_f32(v)).is_nan());
                continue;
            }
            assert_eq!(f16_from_f32(v), bits, "{bits:#06x}");
        }
        // Between each pair of neighbouring positive halves, the midpoint is exact in f32.
        for bits in 0..0x7BFFu16 {
            let (lo, hi) = (f32_from_f16(bits) as f64, f32_from_f16(bits + 1) as f64);
            let mid = ((lo + hi) / 2.0) as f32;
            let even = if bits % 2 == 0 { bits } else { bits + 1 };
            assert_eq!(f16_from_f32(mid), even, "tie above {bits:#06x}");
            assert_eq!(f16_from_f32(f32::from_bits(mid.to_bits() - 1)), bits);
            assert_eq!(f16_from_f32(f32::from_bits(mid.to_bits() + 1)), bits + 1);
            assert_eq!(f16_from_f32(-mid), 0x8000 | even);
        }
    }

    #[test]
    fn reassembler_rejects_bad_crc() {
        let mut rx = Receiver::new(DEFAULT_TRANSFER_TIMEOUT_NS);
        let mut bad = ESC_STATUS.map(String::from);
        bad[1] = "10040A14#4C80C0B05CC7CE25".into(); // one payload bit flipped
        let got = receive_all(&mut rx, &bad);
        assert!(matches!(got[2], Err(RxError::BadCrc { expected: 0x28B6, transfer_id: 5, .. })), "{got:?}");
        assert_eq!(rx.stats().bad_crc, 1);
        assert_eq!(rx.in_progress(), 0);
    }

    #[test]
    fn reassembler_rejects_wrong_toggle_and_transfer_id() {
        let mut rx = Receiver::new(DEFAULT_TRANSFER_TIMEOUT_NS);
        let key = SessionKey { data_type_id: 1034, source_node: 20 };
        rx.push(&frame(ESC_STATUS[0]), 0).unwrap();
        // Second frame repeated with the toggle it already had (0): rejected.
        let dup_toggle = "10040A14#4C80C0B05CC7CF05";
        assert_eq!(rx.push(&frame(dup_toggle), 1), Err(RxError::WrongToggle { key, expected: true, got: false }));
        let other_tid = "10040A14#4C80C0B05CC7CF26";
        assert_eq!(rx.push(&frame(other_tid), 2), Err(RxError::UnexpectedTransferId { key, expected: 5, got: 6 }));
        // The transfer itself is still intact.
        rx.push(&frame(ESC_STATUS[1]), 3).unwrap();
        let t = rx.push(&frame(ESC_STATUS[2]), 4).unwrap().unwrap();
        assert_eq!((t.first_frame_ns, t.last_frame_ns), (0, 4));
        let s = rx.stats();
        assert_eq!((s.wrong_toggle, s.unexpected_transfer_id, s.transfers), (1, 1, 1));
        // A start frame must have toggle 0.
        assert!(matches!(rx.push(&frame("10040A14#B6280700000020A5"), 5), Err(RxError::WrongToggle { .. })));
    }

    #[test]
    fn reassembler_rejects_missing_start_and_short_frames() {
        let mut rx = Receiver::new(DEFAULT_TRANSFER_TIMEOUT_NS);
        let key = SessionKey { data_type_id: 1034, source_node: 20 };
        assert_eq!(rx.push(&frame(ESC_STATUS[1]), 0), Err(RxError::MissedStart { key, transfer_id: 5 }));
        assert_eq!(rx.push(&frame("10040A14#B62885"), 0), Err(RxError::ShortFrame { key, len: 3 }));
        rx.push(&frame(ESC_STATUS[0]), 0).unwrap();
        assert_eq!(rx.push(&frame("10040A14#4C8025"), 0), Err(RxError::ShortFrame { key, len: 3 }));
        assert_eq!(rx.push(&frame("10040A14#"), 0), Err(RxError::Frame(FrameError::Empty { id: 0x1004_0A14 })));
        let unknown = rx.push(&frame("10FFFF14#C0"), 0).unwrap_err();
        assert_eq!(
            unknown.to_string(),
            "data type 65535 from node 20: unknown data type, no signature to check its CRC"
        );
        let s = rx.stats();
        assert_eq!((s.missed_start, s.short_frame, s.invalid_frame, s.unknown_data_type), (1, 2, 1, 1));
        assert_eq!(s.frames, 6);
    }

    #[test]
    fn reassembler_times_out_partial_transfers() {
        let timeout = 10_000_000;
        let mut rx = Receiver::new(timeout);
        rx.push(&frame(ESC_STATUS[0]), 1_000).unwrap();
        rx.push(&frame(ESC_STATUS[1]), 2_000).unwrap();
        let err = rx.push(&frame(ESC_STATUS[2]), 1_000 + timeout + 1).unwrap_err();
        assert!(matches!(err, RxError::Timeout { transfer_id: 5, elapsed_ns, .. } if elapsed_ns == timeout + 1));
        assert_eq!(rx.in_progress(), 0);

        // expire() drops stale ones without a frame arriving; a fresh start replaces one too.
        rx.push(&frame(ESC_STATUS[0]), 0).unwrap();
        assert_eq!(rx.expire(timeout), 0);
        assert_eq!(rx.expire(timeout + 1), 1);
        rx.push(&frame(ESC_STATUS[0]), 0).unwrap();
        rx.push(&frame(ESC_STATUS[0]), 1).unwrap();
        assert_eq!(rx.stats().restarted, 1);
        assert_eq!(rx.stats().timeout, 2);
        // Time going backwards is not a timeout (and not a panic).
        rx.push(&frame(ESC_STATUS[1]), 0).unwrap();
        assert!(rx.push(&frame(ESC_STATUS[2]), 0).unwrap().is_some());
    }

    #[test]
    fn interleaved_sources_reassemble_independently() {
        let mut rx = Receiver::new(DEFAULT_TRANSFER_TIMEOUT_NS);
        let mut tx = Transmitter::new();
        let a = Message::EscStatus(EscStatus { esc_index: 0, ..esc_status() });
        let b = Message::EscStatus(EscStatus { esc_index: 1, ..esc_status() });
        let ta = tx.encode(&a, 16, 20).unwrap();
        let tb = tx.encode(&b, 16, 21).unwrap();
        let mut done = Vec::new();
        for (fa, fb) in ta.frames().zip(tb.frames()) {
            for f in [fa, fb] {
                if let Some(t) = rx.push(&f, 0).unwrap() {
                    done.push(t.message);
                }
            }
        }
        assert_eq!(done, [a, b]);
    }

    #[test]
    fn candump_lines_parse() {
        let l = parse_candump_line("(1700000000.123456) vcan0 0004060A#E80F407B82C020C0").unwrap();
        assert_eq!(l.timestamp_ns, Some(1_700_000_000_123_456_000));
        assert_eq!(l.interface.as_deref(), Some("vcan0"));
        assert_eq!(l.frame.id(), 0x0004_060A);
        assert_eq!(l.frame.data(), [0xE8, 0x0F, 0x40, 0x7B, 0x82, 0xC0, 0x20, 0xC0]);
        let bare = parse_candump_line("  0004060A#E80F407B82C020C0\r").unwrap();
        assert_eq!((bare.timestamp_ns, bare.interface, bare.frame), (None, None, l.frame));
        assert!(parse_candump_line("(1.5) can0 10040A14#D5.0C.45 R").is_ok());
        assert_eq!(parse_candump_line("(2) can0 0004060A#").unwrap().timestamp_ns, Some(2_000_000_000));
        assert_eq!(
            format_candump(&l.frame, 1_700_000_000_123_456_789, "vcan0"),
            "(1700000000.123456) vcan0 0004060A#E80F407B82C020C0"
        );
        assert_eq!(
            format_candump(&l.frame, 1_500_000_000, "can0"),
            "(0000000001.500000) can0 0004060A#E80F407B82C020C0"
        );
    }

    #[test]
    fn candump_errors_say_what_is_wrong() {
        use CandumpError as E;
        let cases: [(&str, E); 13] = [
            ("   ", E::Empty),
            ("(17x.1) vcan0 0004060A#C0", E::BadTimestamp("(17x.1)".into())),
            ("(1.1234567890) vcan0 0004060A#C0", E::BadTimestamp("(1.1234567890)".into())),
            ("(1.5) vcan0", E::MissingFrame("(1.5)".into())),
            ("0004060AC0", E::MissingSeparator("0004060AC0".into())),
            ("0004G60A#C0", E::BadId("0004G60A".into())),
            ("123#C0", E::StandardId("123".into())),
            ("4060A#C0", E::IdLength("4060A".into())),
            ("2004060A#C0", E::IdTooLarge("2004060A".into())),
            ("0004060A##1C0", E::CanFd("0004060A##1C0".into())),
            ("0004060A#R", E::Remote("0004060A#R".into())),
            ("0004060A#C", E::BadData("C".into())),
            ("0004060A#000000000000000000", E::DataTooLong { data: "000000000000000000".into(), len: 9 }),
        ];
        for (line, want) in cases {
            assert_eq!(parse_candump_line(line), Err(want), "{line:?}");
        }
        assert_eq!(parse_candump_line("0004060A#C0 X"), Err(E::Trailing("X".into())));
        assert_eq!(
            E::StandardId("123".into()).to_string(),
            "CAN ID '123' is a standard 11-bit ID; DroneCAN uses 29-bit IDs (8 hex digits)"
        );
    }

    #[test]
    fn decode_log_collects_transfers_and_numbered_errors() {
        let log = format!(
            "(1700000000.000000) vcan0 {RAW_4}\n\
             \n\
             not a frame\n\
             (1700000000.001000) vcan0 {}\n\
             (1700000000.001100) vcan0 {}\n\
             (1700000000.001200) vcan0 {}\n\
             {NODE_STATUS_100}\n\
             10040A14#4C80C0B05CC7CF25\n",
            ESC_STATUS[0], ESC_STATUS[1], ESC_STATUS[2]
        );
        let d = decode_log(&log, DEFAULT_TRANSFER_TIMEOUT_NS);
        let names: Vec<_> = d.transfers.iter().map(|t| (t.line, t.type_name)).collect();
        assert_eq!(
            names,
            [
                (1, "uavcan.equipment.esc.RawCommand"),
                (6, "uavcan.equipment.esc.Status"),
                (7, "uavcan.protocol.NodeStatus"),
            ]
        );
        assert_eq!(d.transfers[1].timestamp_ns, Some(1_700_000_000_001_200_000));
        assert_eq!((d.transfers[1].source_node, d.transfers[1].transfer_id), (20, 5));
        assert_eq!(d.errors.len(), 2);
        assert!(matches!(d.errors[0], (3, LogError::Parse(CandumpError::MissingSeparator(_)))));
        assert!(matches!(d.errors[1], (8, LogError::Rx(RxError::MissedStart { .. }))));
        assert_eq!(d.stats.transfers, 3);

        let json = d.transfers_json_lines().unwrap();
        let first: serde_json::Value = serde_json::from_str(json.lines().next().unwrap()).unwrap();
        assert_eq!(first["type_name"], "uavcan.equipment.esc.RawCommand");
        assert_eq!(first["fields"]["cmd"], serde_json::json!([1000, 2000, 3000, -8192]));
        let status: serde_json::Value = serde_json::from_str(json.lines().nth(1).unwrap()).unwrap();
        assert_eq!(status["fields"]["rpm"], -12345);
        assert_eq!(status["fields"]["voltage"], 16.5);
    }

    #[test]
    fn serde_round_trip_of_fields() {
        let r = RawCommand::new(&[1, -2, 3]).unwrap();
        let json = serde_json::to_string(&r).unwrap();
        assert_eq!(json, r#"{"cmd":[1,-2,3]}"#);
        assert_eq!(serde_json::from_str::<RawCommand>(&json).unwrap(), r);
        assert!(serde_json::from_str::<RawCommand>(r#"{"cmd":[9000]}"#).is_err());
        let s = esc_status();
        assert_eq!(serde_json::from_str::<EscStatus>(&serde_json::to_string(&s).unwrap()).unwrap(), s);
    }

    // --- properties ---------------------------------------------------------------------

    /// Floats that float16 holds exactly (no NaN, so equality works).
    fn f16_exact() -> impl Strategy<Value = f32> {
        any::<u16>().prop_filter("not NaN", |b| b & 0x7C00 != 0x7C00 || b & 0x3FF == 0).prop_map(f32_from_f16)
    }

    fn esc_status_strategy() -> impl Strategy<Value = EscStatus> {
        (any::<u32>(), f16_exact(), f16_exact(), f16_exact(), -(1i32 << 17)..(1 << 17), 0u8..128, 0u8..32).prop_map(
            |(error_count, voltage, current, temperature, rpm, power_rating_pct, esc_index)| EscStatus {
                error_count,
                voltage,
                current,
                temperature,
                rpm,
                power_rating_pct,
                esc_index,
            },
        )
    }

    fn node_status_strategy() -> impl Strategy<Value = NodeStatus> {
        (any::<u32>(), 0u8..4, 0u8..8, 0u8..8, any::<u16>()).prop_map(
            |(uptime_sec, health, mode, sub_mode, vendor_specific_status_code)| NodeStatus {
                uptime_sec,
                health,
                mode,
                sub_mode,
                vendor_specific_status_code,
            },
        )
    }

    fn raw_command_strategy() -> impl Strategy<Value = RawCommand> {
        prop::collection::vec(RawCommand::MIN..=RawCommand::MAX, 0..=RawCommand::MAX_LEN)
            .prop_map(|c| RawCommand::new(&c).unwrap())
    }

    fn message_strategy() -> impl Strategy<Value = Message> {
        prop_oneof![
            raw_command_strategy().prop_map(Message::RawCommand),
            esc_status_strategy().prop_map(Message::EscStatus),
            node_status_strategy().prop_map(Message::NodeStatus),
        ]
    }

    proptest! {
        #[test]
        fn raw_command_round_trips(r in raw_command_strategy()) {
            let p = r.encode();
            prop_assert_eq!(p.as_bytes().len(), (r.cmd().len() * 14).div_ceil(8));
            prop_assert_eq!(RawCommand::decode(p.as_bytes()).unwrap(), r);
        }

        #[test]
        fn esc_status_round_trips(s in esc_status_strategy()) {
            let p = s.encode().unwrap();
            prop_assert_eq!(p.as_bytes().len(), 14);
            prop_assert_eq!(EscStatus::decode(p.as_bytes()).unwrap(), s);
        }

        #[test]
        fn node_status_round_trips(n in node_status_strategy()) {
            let p = n.encode().unwrap();
            prop_assert_eq!(NodeStatus::decode(p.as_bytes()).unwrap(), n);
        }

        #[test]
        fn any_float_encodes_to_nearest_half(v in any::<f32>()) {
            let s = EscStatus { voltage: v, ..esc_status() };
            let back = EscStatus::decode(s.encode().unwrap().as_bytes()).unwrap().voltage;
            if v.is_nan() {
                prop_assert!(back.is_nan());
            } else if v.abs() >= F16_MAX {
                prop_assert_eq!(back, if v.is_infinite() { v } else { F16_MAX.copysign(v) });
            } else {
                // Within half a unit in the last place of float16.
                let ulp = f32_from_f16(f16_from_f32(v.abs()) | 1) - f32_from_f16(f16_from_f32(v.abs()) & !1);
                prop_assert!((back - v).abs() <= ulp.abs(), "{} -> {}", v, back);
            }
        }

        #[test]
        fn transfers_round_trip_through_frames(
            m in message_strategy(),
            priority in 0u8..32,
            node in 1u8..128,
            tid in 0u8..32,
            gap_ns in 0u64..1_000_000,
        ) {
            let t = OutgoingTransfer::new(&m, priority, node, tid).unwrap();
            let frames: Vec<_> = t.frames().collect();
            let len = t.payload.as_bytes().len();
            let want_frames = if len <= 7 { 1 } else { (len + 2).div_ceil(7) };
            prop_assert_eq!(frames.len(), want_frames);
            let mut rx = Receiver::new(DEFAULT_TRANSFER_TIMEOUT_NS);
            let mut out = None;
            for (i, f) in frames.iter().enumerate() {
                prop_assert!(out.is_none());
                out = rx.push(f, i as u64 * gap_ns).unwrap();
            }
            let got = out.expect("transfer completes on its last frame");
            prop_assert_eq!(got.message, m);
            prop_assert_eq!(got.id, t.id);
            prop_assert_eq!(got.transfer_id, tid);
            prop_assert_eq!(rx.in_progress(), 0);
        }

        #[test]
        fn esc_status_multi_frame_via_candump_text(s in esc_status_strategy(), node in 1u8..128, tid in 0u8..32) {
            let t = OutgoingTransfer::new(&Message::EscStatus(s), 16, node, tid).unwrap();
            let log: String = t.frames().enumerate()
                .map(|(i, f)| format_candump(&f, 1_000_000 * i as u64, "vcan0") + "\n")
                .collect();
            let d = decode_log(&log, DEFAULT_TRANSFER_TIMEOUT_NS);
            prop_assert!(d.errors.is_empty(), "{:?}", d.errors);
            prop_assert_eq!(d.transfers.len(), 1);
            prop_assert_eq!(d.transfers[0].fields, Message::EscStatus(s));
        }

        #[test]
        fn arbitrary_frames_never_panic(
            frames in prop::collection::vec(
                (
                    prop_oneof![any::<u32>(), (0u8..32, prop::sample::select(vec![341u16, 1030, 1034]), any::<u8>())
                        .prop_map(|(p, t, n)| (u32::from(p) << 24) | (u32::from(t) << 8) | u32::from(n))],
                    prop::collection::vec(any::<u8>(), 0..=8),
                    any::<u64>(),
                ),
                0..64,
            ),
            timeout in any::<u64>(),
        ) {
            let mut rx = Receiver::new(timeout);
            for (id, data, ts) in &frames {
                match CanFrame::new(*id, data) {
                    Ok(f) => {
                        let _ = rx.push(&f, *ts);
                        let _ = rx.expire(*ts);
                    }
                    Err(e) => prop_assert!(matches!(e, FrameError::IdTooLarge(_))),
                }
            }
            let s = *rx.stats();
            prop_assert!(s.transfers + s.errors() <= s.frames + s.timeout);
        }

        #[test]
        fn arbitrary_text_never_panics(line in ".{0,80}") {
            let _ = parse_candump_line(&line);
            let _ = decode_log(&line, 1);
        }

        #[test]
        fn candump_format_parses_back(id in 0u32..=0x1FFF_FFFF, data in prop::collection::vec(any::<u8>(), 0..=8), ts in 0u64..(u64::MAX / 2)) {
            let f = CanFrame::new(id, &data).unwrap();
            let line = parse_candump_line(&format_candump(&f, ts, "can0")).unwrap();
            prop_assert_eq!(line.frame, f);
            prop_assert_eq!(line.timestamp_ns, Some(ts / 1000 * 1000));
        }
    }
}
