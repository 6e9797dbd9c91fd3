//! One small error type per operation.

/// A port or node ID outside what Cyphal/CAN allows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PortError {
    #[error("node ID {0} is not 0..=127")]
    NodeId(u8),
    #[error("subject ID {0} is not 0..=8191")]
    Subject(u16),
    #[error("service ID {0} is not 0..=511")]
    Service(u16),
    #[error("an anonymous node takes no service transfers")]
    Anonymous,
    #[error("out of memory for a subscription")]
    Memory,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    #[error(transparent)]
    Port(#[from] PortError),
    #[error("an anonymous node sends only single-frame messages (this one is {len} bytes)")]
    AnonymousMultiFrame { len: usize },
    #[error("an anonymous node cannot send a service transfer")]
    AnonymousService,
    #[error("transfer ID {0} is not 0..=31")]
    TransferId(u8),
    #[error("a {len}-byte payload is longer than the 512 bytes the bench sends")]
    TooLong { len: usize },
    #[error("the frame queue is full")]
    Queue,
    #[error("{field}: {why}")]
    Value { field: &'static str, why: String },
}

/// A payload that is not the type its port says.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{type_name}: {why}")]
pub struct DecodeError {
    pub type_name: &'static str,
    pub why: String,
}
