//! Transfers of any kind (service requests and responses, anonymous messages, messages of
//! any length) for the node services: sent from and reassembled into byte vectors. The
//! cycle's fixed-size messages keep [`Receiver`](crate::Receiver) and
//! [`Transmitter`](crate::Transmitter), which allocate nothing.

use std::collections::HashMap;

use serde::Serialize;
use thiserror::Error;

use super::frame::{CanFrame, CanId, Crc16, FRAME_PAYLOAD, MAX_NODE_ID, MAX_PRIORITY, Route, TailByte, TransferFrames};
use super::messages::MessageKind;
use super::node::NodeKind;

/// The longest transfer the node services use (GetNodeInfo: 41 bytes + 255 + 80).
pub const MAX_TRANSFER_LEN: usize = 400;

/// What a transfer's data type is, if this codec knows it: its signature checks the CRC.
pub fn signature_of(id: &CanId) -> Option<u64> {
    let anonymous = matches!(id.route, Route::Anonymous { .. });
    if let Some(k) = NodeKind::find(id.is_service(), anonymous, id.data_type_id) {
        return Some(k.signature());
    }
    match id.route {
        Route::Broadcast => MessageKind::from_data_type_id(id.data_type_id).map(MessageKind::signature),
        _ => None,
    }
}

/// A complete, CRC-checked transfer, its payload still encoded.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Transfer {
    pub id: CanId,
    pub transfer_id: u8,
    pub first_frame_ns: u64,
    pub last_frame_ns: u64,
    pub payload: Vec<u8>,
}

impl Transfer {
    /// The node-service kind of this transfer, if it is one.
    pub fn node_kind(&self) -> Option<NodeKind> {
        NodeKind::find(self.id.is_service(), matches!(self.id.route, Route::Anonymous { .. }), self.id.data_type_id)
    }
}

/// Why a frame was not part of a transfer here.
#[derive(Debug, Clone, PartialEq, Eq, Error, Serialize)]
pub enum TransferError {
    #[error(transparent)]
    Frame(#[from] super::FrameError),
    #[error("frame {id:08X}: no data bytes, so no tail byte")]
    Empty { id: u32 },
    #[error("frame {id:08X}: a multi-frame transfer of a data type this codec does not know (no signature)")]
    UnknownDataType { id: u32 },
    #[error("frame {id:08X}: an anonymous transfer must be a single frame")]
    MultiFrameAnonymous { id: u32 },
    #[error("frame {id:08X}: frame without start-of-transfer while no transfer is in progress")]
    MissedStart { id: u32 },
    #[error("frame {id:08X}: toggle or transfer ID out of sequence")]
    OutOfSequence { id: u32 },
    #[error("frame {id:08X}: transfer longer than {MAX_TRANSFER_LEN} bytes")]
    TooLong { id: u32 },
    #[error("frame {id:08X}: transfer CRC {computed:#06x}, its first frame says {expected:#06x}")]
    BadCrc { id: u32, expected: u16, computed: u16 },
}

#[derive(Debug, Clone)]
struct Session {
    transfer_id: u8,
    next_toggle: bool,
    started_ns: u64,
    expected_crc: u16,
    crc: Crc16,
    buf: Vec<u8>,
}

/// Reassembles transfers of every kind, keyed by their CAN ID without the priority, so a
/// request and a response of one service stay apart. Time comes in with each frame.
#[derive(Debug, Clone)]
pub struct TransferReceiver {
    timeout_ns: u64,
    sessions: HashMap<u32, Session>,
}

impl TransferReceiver {
    pub fn new(timeout_ns: u64) -> Self {
        Self { timeout_ns, sessions: HashMap::new() }
    }

    /// Feeds one frame: `Ok(Some(_))` when it completed a transfer.
    pub fn push(&mut self, frame: &CanFrame, now_ns: u64) -> Result<Option<Transfer>, TransferError> {
        let raw = frame.id();
        let id = CanId::from_can_id(raw)?;
        let Some((&tail, body)) = frame.data().split_last() else { return Err(TransferError::Empty { id: raw }) };
        let tail = TailByte::from_byte(tail);
        let key = raw & 0x00FF_FFFF;
        self.sessions.retain(|_, s| now_ns.saturating_sub(s.started_ns) <= self.timeout_ns);
        if tail.start_of_transfer {
            self.sessions.remove(&key);
            if tail.end_of_transfer {
                let t = Transfer {
                    id,
                    transfer_id: tail.transfer_id,
                    first_frame_ns: now_ns,
                    last_frame_ns: now_ns,
                    payload: body.to_vec(),
                };
                return Ok(Some(t));
            }
            if matches!(id.route, Route::Anonymous { .. }) {
                return Err(TransferError::MultiFrameAnonymous { id: raw });
            }
            let Some(signature) = signature_of(&id) else { return Err(TransferError::UnknownDataType { id: raw }) };
            if body.len() < FRAME_PAYLOAD || tail.toggle {
                return Err(TransferError::OutOfSequence { id: raw });
            }
            let mut crc = Crc16::with_signature(signature);
            crc.add(&body[2..]);
            let session = Session {
                transfer_id: tail.transfer_id,
                next_toggle: true,
                started_ns: now_ns,
                expected_crc: u16::from_le_bytes([body[0], body[1]]),
                crc,
                buf: body[2..].to_vec(),
            };
            self.sessions.insert(key, session);
            return Ok(None);
        }
        let Some(s) = self.sessions.get_mut(&key) else { return Err(TransferError::MissedStart { id: raw }) };
        if tail.transfer_id != s.transfer_id || tail.toggle != s.next_toggle {
            return Err(TransferError::OutOfSequence { id: raw });
        }
        if s.buf.len() + body.len() > MAX_TRANSFER_LEN {
            self.sessions.remove(&key);
            return Err(TransferError::TooLong { id: raw });
        }
        s.crc.add(body);
        s.buf.extend_from_slice(body);
        s.next_toggle = !s.next_toggle;
        if !tail.end_of_transfer {
            return Ok(None);
        }
        let s = self.sessions.remove(&key).expect("the session just updated");
        if s.crc.value() != s.expected_crc {
            return Err(TransferError::BadCrc { id: raw, expected: s.expected_crc, computed: s.crc.value() });
        }
        Ok(Some(Transfer {
            id,
            transfer_id: s.transfer_id,
            first_frame_ns: s.started_ns,
            last_frame_ns: now_ns,
            payload: s.buf,
        }))
    }
}

/// A transfer to send, of any kind.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OutgoingAny {
    pub id: CanId,
    pub transfer_id: u8,
    pub signature: u64,
    pub payload: Vec<u8>,
}

/// Why a transfer cannot be sent as given.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum SendError {
    #[error("priority {0} is outside 0..=31")]
    BadPriority(u8),
    #[error("node {0} is outside 1..=127")]
    BadNodeId(u8),
    #[error("an anonymous transfer holds at most {FRAME_PAYLOAD} bytes, not {0}")]
    AnonymousTooLong(usize),
    #[error("a transfer holds at most {MAX_TRANSFER_LEN} bytes, not {0}")]
    TooLong(usize),
}

impl OutgoingAny {
    /// A node-service transfer: `route` says broadcast, anonymous, request or response
    /// (the anonymous discriminator is computed from the payload, as libcanard does).
    pub fn new(
        kind: NodeKind,
        route: Route,
        priority: u8,
        source_node: u8,
        transfer_id: u8,
        payload: Vec<u8>,
    ) -> Result<Self, SendError> {
        if priority > MAX_PRIORITY {
            return Err(SendError::BadPriority(priority));
        }
        if payload.len() > MAX_TRANSFER_LEN {
            return Err(SendError::TooLong(payload.len()));
        }
        let route = match route {
            Route::Anonymous { .. } => {
                if payload.len() > FRAME_PAYLOAD {
                    return Err(SendError::AnonymousTooLong(payload.len()));
                }
                let mut crc = Crc16::new();
                crc.add(&payload);
                // libcanard: bits 10..23 are (CRC & 0x7FFE) << 9.
                Route::Anonymous { discriminator: (crc.value() & 0x7FFE) >> 1 }
            }
            Route::Request { destination } | Route::Response { destination }
                if destination == 0 || destination > MAX_NODE_ID =>
            {
                return Err(SendError::BadNodeId(destination));
            }
            r => r,
        };
        let anonymous = matches!(route, Route::Anonymous { .. });
        if (!anonymous && (source_node == 0 || source_node > MAX_NODE_ID)) || (anonymous && source_node != 0) {
            return Err(SendError::BadNodeId(source_node));
        }
        let id = CanId { priority, data_type_id: kind.data_type_id(), source_node, route };
        Ok(Self { id, transfer_id: transfer_id & 0x1F, signature: kind.signature(), payload })
    }

    pub fn frames(&self) -> TransferFrames<'_> {
        TransferFrames::with_can_id(self.id.to_can_id(), self.transfer_id, self.signature, &self.payload)
    }
}
