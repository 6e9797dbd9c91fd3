//! DroneCAN (UAVCAN v0) on classic CAN: frame layer, multi-frame transfers, the three message
//! types the bench uses, and candump log parsing/formatting.
//!
//! Wire rules follow libcanard (`canardBroadcast`, `canardHandleRxFrame`,
//! `canardEncodeScalar`/`canardDecodeScalar`) and pydronecan. The transmit path and frame
//! reassembly allocate nothing per frame, so they can sit in the bridge's cycle loop.
//!
//! One file per concern: `bits` (bit packing, float16), `frame` (CAN ID, tail byte, frames,
//! transfers), `messages` (the message types), `reassembly` (the receive side) and `candump`
//! (log lines); `errors` holds the error types they share.

mod bits;
mod candump;
mod errors;
#[cfg(test)]
mod fixtures;
mod frame;
mod messages;
mod reassembly;

pub use bits::{MAX_PAYLOAD_LEN, Payload, f16_from_f32, f32_from_f16};
pub use candump::{
    CandumpError, CandumpLine, DecodedLog, LogDecoder, LogError, LoggedTransfer, decode_log, format_candump,
    parse_candump_line,
};
pub use errors::{DecodeError, EncodeError, FrameError, RxError, SessionKey};
pub use frame::{
    CanFrame, Crc16, FRAME_PAYLOAD, MAX_NODE_ID, MAX_PRIORITY, MessageId, OutgoingTransfer, TailByte, TransferFrames,
    Transmitter,
};
pub use messages::{EscStatus, Message, MessageKind, NodeStatus, RawCommand};
pub use reassembly::{DEFAULT_TRANSFER_TIMEOUT_NS, ReceivedTransfer, Receiver, RxStats};
