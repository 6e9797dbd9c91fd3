//! The receive side: multi-frame reassembly per (data type, source node), with the CRC,
//! toggle, transfer-ID and timeout checks, and counters of everything rejected.

use std::collections::HashMap;

use serde::Serialize;

use super::bits::{MAX_PAYLOAD_LEN, Payload};
use super::errors::{FrameError, RxError, SessionKey};
use super::frame::{CanFrame, Crc16, MessageId, TailByte};
use super::messages::{Message, MessageKind};

/// libcanard's default transfer timeout, 2 s.
pub const DEFAULT_TRANSFER_TIMEOUT_NS: u64 = 2_000_000_000;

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

#[cfg(test)]
#[allow(clippy::unwrap_used)] // in a test, a failed unwrap is a failed test
mod tests {
    use super::*;
    use crate::fixtures::*;
    use crate::{EscStatus, OutgoingTransfer, Transmitter, parse_candump_line};
    use proptest::prelude::*;

    fn frame(text: &str) -> CanFrame {
        parse_candump_line(text).expect("test frame").frame
    }

    /// Decodes a frame sequence in order with 1 ms between frames.
    fn receive_all(rx: &mut Receiver, frames: &[String]) -> Vec<Result<Option<Message>, RxError>> {
        frames
            .iter()
            .enumerate()
            .map(|(i, f)| rx.push(&frame(f), i as u64 * 1_000_000).map(|t| t.map(|t| t.message)))
            .collect()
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

    proptest! {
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
    }
}
