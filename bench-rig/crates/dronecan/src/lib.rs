//! DroneCAN (UAVCAN v0) on classic CAN: frame layer, multi-frame transfers, the message types
//! of a cycle, the node services, and candump log parsing/formatting.
//!
//! Wire rules follow libcanard (`canardBroadcast`, `canardHandleRxFrame`,
//! `canardEncodeScalar`/`canardDecodeScalar`) and pydronecan. The transmit path and frame
//! reassembly allocate nothing per frame, so they can sit in the bridge's cycle loop.
//!
//! One file per concern: `bits` (bit packing, float16), `frame` (CAN IDs of every kind, tail
//! byte, frames, transfers), `messages` (the fixed-size message types of a cycle),
//! `reassembly` (their receive side), `node` (the node services: allocation, GetNodeInfo,
//! parameters, restart, log messages), `transfer` (transfers of any kind and length, for the
//! node services) and `candump` (log lines); `errors` holds the error types they share.

pub mod allocator;
mod bits;
mod candump;
mod errors;
#[cfg(test)]
mod fixtures;
mod frame;
mod messages;
pub mod node;
#[cfg(test)]
mod node_tests;
mod reassembly;
mod transfer;

pub use bits::{MAX_PAYLOAD_LEN, Payload, f16_from_f32, f32_from_f16};
pub use candump::{
    CandumpError, CandumpLine, DecodedLog, LogDecoder, LogError, LoggedNode, LoggedTransfer, decode_log,
    format_candump, parse_candump_line,
};
pub use errors::{DecodeError, EncodeError, FrameError, RxError, SessionKey};
pub use frame::{
    CanFrame, CanId, Crc16, FRAME_PAYLOAD, MAX_NODE_ID, MAX_PRIORITY, MessageId, OutgoingTransfer, Route, TailByte,
    TransferFrames, Transmitter,
};
pub use messages::{
    ArmingStatus, EscSimAnswered, EscStatus, Message, MessageKind, NodeStatus, RawCommand, RpmCommand, SafetyState,
};
pub use reassembly::{DEFAULT_TRANSFER_TIMEOUT_NS, ReceivedTransfer, Receiver, RxStats};
pub use transfer::{MAX_TRANSFER_LEN, OutgoingAny, SendError, Transfer, TransferError, TransferReceiver, signature_of};
