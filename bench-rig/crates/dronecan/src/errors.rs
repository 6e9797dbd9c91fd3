//! The codec's error types: frames reception cannot use, messages that cannot be encoded,
//! payloads that do not decode, and why the receiver rejected a frame.

use std::fmt;

use serde::Serialize;
use thiserror::Error;

use super::messages::MessageKind;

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
    #[error("frame {id:08X}: a service frame with source or destination node 0")]
    AnonymousService { id: u32 },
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
    #[error("{type_name}: payload of {got} bytes ends inside a field")]
    Truncated { type_name: &'static str, got: usize },
    #[error("{type_name}: union tag {tag} names no field")]
    BadUnionTag { type_name: &'static str, tag: u8 },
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

/// Why a received frame was rejected. Every variant has a counter in
/// [`RxStats`](super::RxStats).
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
