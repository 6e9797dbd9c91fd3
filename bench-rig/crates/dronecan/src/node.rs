//! The node services a bench needs to bring real ESCs up, as DroneCAN GUI Tool uses them:
//! dynamic node ID allocation, GetNodeInfo, `param.GetSet` and `param.ExecuteOpcode`,
//! RestartNode, and `debug.LogMessage`. Their payloads are longer than a fixed-size
//! [`Payload`](crate::Payload) holds, and none of them is on a cycle's path, so they encode
//! to and decode from byte vectors.

use serde::Serialize;

use super::bits::{get_bits, put_bits};
use super::errors::DecodeError;

/// The node-service data types: messages (Allocation, LogMessage) and services.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
pub enum NodeKind {
    Allocation,
    LogMessage,
    GetNodeInfo,
    RestartNode,
    ParamGetSet,
    ParamExecuteOpcode,
}

impl NodeKind {
    pub const ALL: [NodeKind; 6] = [
        Self::Allocation,
        Self::LogMessage,
        Self::GetNodeInfo,
        Self::RestartNode,
        Self::ParamGetSet,
        Self::ParamExecuteOpcode,
    ];

    pub const fn is_service(self) -> bool {
        !matches!(self, Self::Allocation | Self::LogMessage)
    }

    /// Message data type ID, or service type ID.
    pub const fn data_type_id(self) -> u16 {
        match self {
            Self::Allocation => 1,
            Self::LogMessage => 16383,
            Self::GetNodeInfo => 1,
            Self::RestartNode => 5,
            Self::ParamGetSet => 11,
            Self::ParamExecuteOpcode => 10,
        }
    }

    /// DSDL signatures, as pydronecan 1.0.27 computes them.
    pub const fn signature(self) -> u64 {
        match self {
            Self::Allocation => 0x0B2A_8126_20A1_1D40,
            Self::LogMessage => 0xD654_A48E_0C04_9D75,
            Self::GetNodeInfo => 0xEE46_8A81_21C4_6A9E,
            Self::RestartNode => 0x569E_0539_4A30_17F0,
            Self::ParamGetSet => 0xA7B6_22F9_39D1_A4D5,
            Self::ParamExecuteOpcode => 0x3B13_1AC5_EB69_D2CD,
        }
    }

    pub const fn full_name(self) -> &'static str {
        match self {
            Self::Allocation => "uavcan.protocol.dynamic_node_id.Allocation",
            Self::LogMessage => "uavcan.protocol.debug.LogMessage",
            Self::GetNodeInfo => "uavcan.protocol.GetNodeInfo",
            Self::RestartNode => "uavcan.protocol.RestartNode",
            Self::ParamGetSet => "uavcan.protocol.param.GetSet",
            Self::ParamExecuteOpcode => "uavcan.protocol.param.ExecuteOpcode",
        }
    }

    /// The kind a frame's type names. Anonymous frames carry only the low 2 bits of their
    /// message type: of ours, only Allocation (ID 1) is sent anonymously.
    pub fn find(service: bool, anonymous: bool, data_type_id: u16) -> Option<Self> {
        if anonymous {
            return (data_type_id == Self::Allocation.data_type_id() & 0x3).then_some(Self::Allocation);
        }
        Self::ALL.into_iter().find(|k| k.is_service() == service && k.data_type_id() == data_type_id)
    }
}

/// Bits written MSB-first in libcanard's scheme into a growing buffer.
#[derive(Debug, Default)]
pub(crate) struct BitWriter {
    buf: Vec<u8>,
    bits: usize,
}

impl BitWriter {
    pub(crate) fn put(&mut self, bit_len: usize, value: u64) -> &mut Self {
        self.buf.resize((self.bits + bit_len).div_ceil(8), 0);
        put_bits(&mut self.buf, self.bits, bit_len, value);
        self.bits += bit_len;
        self
    }

    pub(crate) fn bytes(&mut self, b: &[u8]) -> &mut Self {
        for &x in b {
            self.put(8, x.into());
        }
        self
    }

    pub(crate) fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// Bits read MSB-first; reading past the end is a [`DecodeError::Truncated`].
#[derive(Debug)]
pub(crate) struct BitReader<'a> {
    buf: &'a [u8],
    at: usize,
    type_name: &'static str,
}

impl<'a> BitReader<'a> {
    pub(crate) fn new(buf: &'a [u8], type_name: &'static str) -> Self {
        Self { buf, at: 0, type_name }
    }

    pub(crate) fn get(&mut self, bit_len: usize) -> Result<u64, DecodeError> {
        if self.at + bit_len > self.buf.len() * 8 {
            return Err(DecodeError::Truncated { type_name: self.type_name, got: self.buf.len() });
        }
        let v = get_bits(self.buf, self.at, bit_len);
        self.at += bit_len;
        Ok(v)
    }

    pub(crate) fn signed(&mut self, bit_len: usize) -> Result<i64, DecodeError> {
        let raw = self.get(bit_len)?;
        let shift = 64 - bit_len as u32;
        Ok(((raw << shift) as i64) >> shift)
    }

    /// `n` whole bytes.
    pub(crate) fn bytes(&mut self, n: usize) -> Result<Vec<u8>, DecodeError> {
        (0..n).map(|_| self.get(8).map(|b| b as u8)).collect()
    }

    /// A tail array of bytes: everything left (whole bytes), at most `max`.
    pub(crate) fn tail(&mut self, max: usize) -> Result<Vec<u8>, DecodeError> {
        let n = (self.buf.len() * 8).saturating_sub(self.at) / 8;
        if n > max {
            return Err(DecodeError::TooManyElements { type_name: self.type_name, got: n, max });
        }
        self.bytes(n)
    }

    /// A length-prefixed byte array (`prefix_bits` of length), at most `max`.
    pub(crate) fn prefixed(&mut self, prefix_bits: usize, max: usize) -> Result<Vec<u8>, DecodeError> {
        let n = self.get(prefix_bits)? as usize;
        if n > max {
            return Err(DecodeError::TooManyElements { type_name: self.type_name, got: n, max });
        }
        self.bytes(n)
    }
}

/// `uavcan.protocol.dynamic_node_id.Allocation`: `uint7 node_id`, `bool
/// first_part_of_unique_id`, `uint8[<=16] unique_id` (a tail array).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Allocation {
    pub node_id: u8,
    pub first_part_of_unique_id: bool,
    pub unique_id: Vec<u8>,
}

impl Allocation {
    /// A request (anonymous) carries at most this many bytes of the unique ID.
    pub const MAX_IN_REQUEST: usize = 6;
    pub const UNIQUE_ID_LEN: usize = 16;
    const NAME: &'static str = NodeKind::Allocation.full_name();

    pub fn encode(&self) -> Vec<u8> {
        let mut w = BitWriter::default();
        w.put(7, u64::from(self.node_id & 0x7F)).put(1, self.first_part_of_unique_id.into());
        w.bytes(&self.unique_id[..self.unique_id.len().min(Self::UNIQUE_ID_LEN)]);
        w.finish()
    }

    pub fn decode(payload: &[u8]) -> Result<Self, DecodeError> {
        let mut r = BitReader::new(payload, Self::NAME);
        let node_id = r.get(7)? as u8;
        let first_part_of_unique_id = r.get(1)? == 1;
        Ok(Self { node_id, first_part_of_unique_id, unique_id: r.tail(Self::UNIQUE_ID_LEN)? })
    }
}

/// `uavcan.protocol.debug.LogMessage`: what a node tells its user.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct LogMessage {
    /// 0 debug, 1 info, 2 warning, 3 error.
    pub level: u8,
    pub source: String,
    pub text: String,
}

impl LogMessage {
    const NAME: &'static str = NodeKind::LogMessage.full_name();

    pub fn level_name(&self) -> &'static str {
        match self.level {
            0 => "debug",
            1 => "info",
            2 => "warning",
            3 => "error",
            _ => "level?",
        }
    }

    pub fn encode(&self) -> Vec<u8> {
        let source = &self.source.as_bytes()[..self.source.len().min(31)];
        let text = &self.text.as_bytes()[..self.text.len().min(90)];
        let mut w = BitWriter::default();
        w.put(3, u64::from(self.level & 7)).put(5, source.len() as u64).bytes(source).bytes(text);
        w.finish()
    }

    pub fn decode(payload: &[u8]) -> Result<Self, DecodeError> {
        let mut r = BitReader::new(payload, Self::NAME);
        let level = r.get(3)? as u8;
        let source = String::from_utf8_lossy(&r.prefixed(5, 31)?).into_owned();
        let text = String::from_utf8_lossy(&r.tail(90)?).into_owned();
        Ok(Self { level, source, text })
    }
}

/// `uavcan.protocol.GetNodeInfo` response: who a node is.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct NodeInfo {
    pub status: super::NodeStatus,
    pub software_major: u8,
    pub software_minor: u8,
    /// Bit 0: `vcs_commit` is valid; bit 1: `image_crc` is.
    pub software_optional_field_flags: u8,
    pub software_vcs_commit: u32,
    pub software_image_crc: u64,
    pub hardware_major: u8,
    pub hardware_minor: u8,
    pub unique_id: [u8; 16],
    pub certificate_of_authenticity: Vec<u8>,
    pub name: String,
}

impl NodeInfo {
    const NAME: &'static str = NodeKind::GetNodeInfo.full_name();

    pub fn encode(&self) -> Vec<u8> {
        let s = &self.status;
        let mut w = BitWriter::default();
        w.put(32, s.uptime_sec.into()).put(2, s.health.into()).put(3, s.mode.into()).put(3, s.sub_mode.into());
        w.put(16, s.vendor_specific_status_code.into());
        w.put(8, self.software_major.into()).put(8, self.software_minor.into());
        w.put(8, self.software_optional_field_flags.into()).put(32, self.software_vcs_commit.into());
        w.put(64, self.software_image_crc).put(8, self.hardware_major.into()).put(8, self.hardware_minor.into());
        let coa = &self.certificate_of_authenticity[..self.certificate_of_authenticity.len().min(255)];
        w.bytes(&self.unique_id).put(8, coa.len() as u64).bytes(coa);
        w.bytes(&self.name.as_bytes()[..self.name.len().min(80)]);
        w.finish()
    }

    pub fn decode(payload: &[u8]) -> Result<Self, DecodeError> {
        let mut r = BitReader::new(payload, Self::NAME);
        let status = super::NodeStatus {
            uptime_sec: r.get(32)? as u32,
            health: r.get(2)? as u8,
            mode: r.get(3)? as u8,
            sub_mode: r.get(3)? as u8,
            vendor_specific_status_code: r.get(16)? as u16,
        };
        let (software_major, software_minor) = (r.get(8)? as u8, r.get(8)? as u8);
        let software_optional_field_flags = r.get(8)? as u8;
        let software_vcs_commit = r.get(32)? as u32;
        let software_image_crc = r.get(64)?;
        let (hardware_major, hardware_minor) = (r.get(8)? as u8, r.get(8)? as u8);
        let mut unique_id = [0u8; 16];
        unique_id.copy_from_slice(&r.bytes(16)?);
        let certificate_of_authenticity = r.prefixed(8, 255)?;
        let name = String::from_utf8_lossy(&r.tail(80)?).into_owned();
        Ok(Self {
            status,
            software_major,
            software_minor,
            software_optional_field_flags,
            software_vcs_commit,
            software_image_crc,
            hardware_major,
            hardware_minor,
            unique_id,
            certificate_of_authenticity,
            name,
        })
    }
}

/// `uavcan.protocol.RestartNode` request: the magic number, so no stray frame restarts a node.
pub const RESTART_MAGIC: u64 = 0xAC_CE55_1B1E;

pub fn restart_request() -> Vec<u8> {
    let mut w = BitWriter::default();
    w.put(40, RESTART_MAGIC);
    w.finish()
}

/// `RestartNode` response: `bool ok`.
pub fn restart_response_ok(payload: &[u8]) -> Result<bool, DecodeError> {
    Ok(BitReader::new(payload, NodeKind::RestartNode.full_name()).get(1)? == 1)
}

/// `uavcan.protocol.param.Value`: a parameter's value, or empty.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum ParamValue {
    Empty,
    Integer(i64),
    Real(f32),
    Boolean(bool),
    String(String),
}

impl ParamValue {
    fn encode(&self, w: &mut BitWriter) {
        match self {
            Self::Empty => {
                w.put(3, 0);
            }
            Self::Integer(v) => {
                w.put(3, 1).put(64, *v as u64);
            }
            Self::Real(v) => {
                w.put(3, 2).put(32, v.to_bits().into());
            }
            Self::Boolean(v) => {
                w.put(3, 3).put(8, u64::from(*v));
            }
            Self::String(s) => {
                let b = &s.as_bytes()[..s.len().min(128)];
                w.put(3, 4).put(8, b.len() as u64).bytes(b);
            }
        }
    }

    fn decode(r: &mut BitReader<'_>) -> Result<Self, DecodeError> {
        Ok(match r.get(3)? {
            0 => Self::Empty,
            1 => Self::Integer(r.signed(64)?),
            2 => Self::Real(f32::from_bits(r.get(32)? as u32)),
            3 => Self::Boolean(r.get(8)? != 0),
            4 => Self::String(String::from_utf8_lossy(&r.prefixed(8, 128)?).into_owned()),
            tag => return Err(DecodeError::BadUnionTag { type_name: "uavcan.protocol.param.Value", tag: tag as u8 }),
        })
    }

    /// `NumericValue` (tag 2 bits: empty, integer, real).
    fn decode_numeric(r: &mut BitReader<'_>) -> Result<Self, DecodeError> {
        Ok(match r.get(2)? {
            0 => Self::Empty,
            1 => Self::Integer(r.signed(64)?),
            2 => Self::Real(f32::from_bits(r.get(32)? as u32)),
            tag => {
                return Err(DecodeError::BadUnionTag {
                    type_name: "uavcan.protocol.param.NumericValue",
                    tag: tag as u8,
                });
            }
        })
    }

    fn encode_numeric(&self, w: &mut BitWriter) {
        match self {
            Self::Integer(v) => {
                w.put(2, 1).put(64, *v as u64);
            }
            Self::Real(v) => {
                w.put(2, 2).put(32, v.to_bits().into());
            }
            _ => {
                w.put(2, 0);
            }
        }
    }
}

impl std::fmt::Display for ParamValue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Empty => f.write_str("(empty)"),
            Self::Integer(v) => write!(f, "{v}"),
            Self::Real(v) => write!(f, "{v}"),
            Self::Boolean(v) => write!(f, "{v}"),
            Self::String(s) => write!(f, "{s:?}"),
        }
    }
}

/// `param.GetSet` request: by `index` when `name` is empty, else by name; a non-empty
/// `value` sets it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GetSetRequest {
    pub index: u16,
    pub value: ParamValue,
    pub name: String,
}

impl GetSetRequest {
    pub fn encode(&self) -> Vec<u8> {
        let mut w = BitWriter::default();
        w.put(13, u64::from(self.index & 0x1FFF));
        self.value.encode(&mut w);
        w.bytes(&self.name.as_bytes()[..self.name.len().min(92)]);
        w.finish()
    }

    pub fn decode(payload: &[u8]) -> Result<Self, DecodeError> {
        let mut r = BitReader::new(payload, NodeKind::ParamGetSet.full_name());
        let index = r.get(13)? as u16;
        let value = ParamValue::decode(&mut r)?;
        Ok(Self { index, value, name: String::from_utf8_lossy(&r.tail(92)?).into_owned() })
    }
}

/// `param.GetSet` response: an empty name means no such parameter.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GetSetResponse {
    pub value: ParamValue,
    pub default_value: ParamValue,
    pub max_value: ParamValue,
    pub min_value: ParamValue,
    pub name: String,
}

impl GetSetResponse {
    pub fn encode(&self) -> Vec<u8> {
        let mut w = BitWriter::default();
        w.put(5, 0);
        self.value.encode(&mut w);
        w.put(5, 0);
        self.default_value.encode(&mut w);
        w.put(6, 0);
        self.max_value.encode_numeric(&mut w);
        w.put(6, 0);
        self.min_value.encode_numeric(&mut w);
        w.bytes(&self.name.as_bytes()[..self.name.len().min(92)]);
        w.finish()
    }

    pub fn decode(payload: &[u8]) -> Result<Self, DecodeError> {
        let mut r = BitReader::new(payload, NodeKind::ParamGetSet.full_name());
        r.get(5)?;
        let value = ParamValue::decode(&mut r)?;
        r.get(5)?;
        let default_value = ParamValue::decode(&mut r)?;
        r.get(6)?;
        let max_value = ParamValue::decode_numeric(&mut r)?;
        r.get(6)?;
        let min_value = ParamValue::decode_numeric(&mut r)?;
        let name = String::from_utf8_lossy(&r.tail(92)?).into_owned();
        Ok(Self { value, default_value, max_value, min_value, name })
    }
}

/// `param.ExecuteOpcode`: 0 saves the parameters to non-volatile memory, 1 erases them.
pub const OPCODE_SAVE: u8 = 0;
pub const OPCODE_ERASE: u8 = 1;

pub fn execute_opcode_request(opcode: u8) -> Vec<u8> {
    let mut w = BitWriter::default();
    w.put(8, opcode.into()).put(48, 0);
    w.finish()
}

/// `ExecuteOpcode` response: `int48 argument`, `bool ok`.
pub fn execute_opcode_ok(payload: &[u8]) -> Result<bool, DecodeError> {
    let mut r = BitReader::new(payload, NodeKind::ParamExecuteOpcode.full_name());
    r.get(48)?;
    Ok(r.get(1)? == 1)
}

/// A node-service transfer's fields as JSON, for `bench can decode`: `request` picks the
/// request or the response layout of a service.
pub fn fields_json(kind: NodeKind, request: bool, payload: &[u8]) -> Result<serde_json::Value, DecodeError> {
    use serde_json::{json, to_value};
    let name = kind.full_name();
    let v = match (kind, request) {
        (NodeKind::Allocation, _) => to_value(Allocation::decode(payload)?),
        (NodeKind::LogMessage, _) => to_value(LogMessage::decode(payload)?),
        (NodeKind::GetNodeInfo, true) => Ok(json!({})),
        (NodeKind::GetNodeInfo, false) => to_value(NodeInfo::decode(payload)?),
        (NodeKind::ParamGetSet, true) => to_value(GetSetRequest::decode(payload)?),
        (NodeKind::ParamGetSet, false) => to_value(GetSetResponse::decode(payload)?),
        (NodeKind::ParamExecuteOpcode, true) => {
            let mut r = BitReader::new(payload, name);
            let opcode = r.get(8)?;
            Ok(json!({ "opcode": opcode, "argument": r.get(48)? }))
        }
        (NodeKind::ParamExecuteOpcode, false) => Ok(json!({ "ok": execute_opcode_ok(payload)? })),
        (NodeKind::RestartNode, true) => Ok(json!({ "magic_number": BitReader::new(payload, name).get(40)? })),
        (NodeKind::RestartNode, false) => Ok(json!({ "ok": restart_response_ok(payload)? })),
    };
    Ok(v.unwrap_or(serde_json::Value::Null))
}
