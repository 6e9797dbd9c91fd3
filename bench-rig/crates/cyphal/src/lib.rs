//! Cyphal/CAN (UAVCAN v1) on classic CAN for the bench: transfers split into frames and
//! reassembled by canadensis (its transport, none of its node layer: the bench owns the
//! socket and the clock), the UDRAL ESC service's types, the node services a user needs at
//! bring-up (GetInfo, registers, ExecuteCommand) and plug-and-play allocation, each as plain
//! structs over canadensis's generated regulated types. No bench dependency.

pub mod errors;
pub mod node;
pub mod pnp;
pub mod register;
pub mod sim;
pub mod transport;
pub mod udral;

pub use canadensis_data_types as types;
pub use errors::{DecodeError, EncodeError, PortError};
pub use transport::{Decoder, Encoder, Frame, Port, Transfer};

use canadensis_encoding::{Deserialize, Serialize};

/// The fixed port IDs of the standard types the bench uses.
pub mod ports {
    pub const HEARTBEAT: u16 = 7509;
    pub const NODE_ID_ALLOCATION: u16 = 8166;
    pub const GET_INFO: u16 = 430;
    pub const EXECUTE_COMMAND: u16 = 435;
    pub const REGISTER_ACCESS: u16 = 384;
    pub const REGISTER_LIST: u16 = 385;
}

/// Priorities (Cyphal's eight levels) the bench sends at.
pub mod priority {
    /// The setpoint and readiness: the drives' control loop.
    pub const FAST: u8 = 2;
    pub const NOMINAL: u8 = 4;
    /// Heartbeat and node services.
    pub const SLOW: u8 = 6;
}

/// Serializes a canadensis type into its payload bytes.
pub fn encode<T: Serialize>(value: &T) -> Vec<u8> {
    let mut bytes = vec![0u8; value.size_bits().div_ceil(8)];
    value.serialize_to_bytes(&mut bytes);
    bytes
}

/// Deserializes a payload (shorter than the type: zero-extended, as Cyphal's implicit zero
/// extension says).
pub fn decode<T: Deserialize>(type_name: &'static str, payload: &[u8]) -> Result<T, DecodeError> {
    T::deserialize_from_bytes(payload).map_err(|e| DecodeError { type_name, why: format!("{e:?}") })
}
