//! candump logs: parsing `candump -L` (and bare `ID#DATA`) lines, printing them as can-utils
//! does, and decoding a whole log into transfers.

use std::collections::HashMap;

use serde::Serialize;
use thiserror::Error;

use super::errors::{RxError, SessionKey};
use super::frame::{CAN_EXT_ID_MASK, CanFrame, CanId, MessageId, Route, TailByte};
use super::messages::{Message, MessageKind};
use super::node::{NodeKind, fields_json};
use super::reassembly::{Receiver, RxStats};
use super::transfer::TransferReceiver;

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

/// A node-service transfer in a log: allocation, log message, or a service request or
/// response.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoggedNode {
    pub line: usize,
    pub timestamp_ns: Option<u64>,
    pub type_name: &'static str,
    pub route: Route,
    pub priority: u8,
    pub source_node: u8,
    pub transfer_id: u8,
    pub fields: serde_json::Value,
}

/// The node-service kind of a frame, if it is one (broadcasts of the cycle's types are not).
fn node_kind_of(f: &CanFrame) -> Option<NodeKind> {
    let id = CanId::from_can_id(f.id()).ok()?;
    let anonymous = matches!(id.route, Route::Anonymous { .. });
    NodeKind::find(id.is_service(), anonymous, id.data_type_id)
}

/// Why a log line gave no transfer.
#[derive(Debug, Clone, PartialEq, Eq, Error, Serialize)]
pub enum LogError {
    #[error(transparent)]
    Parse(#[from] CandumpError),
    #[error(transparent)]
    Rx(#[from] RxError),
    /// A node-service frame that does not complete or decode.
    #[error("{0}")]
    Node(String),
}

/// Everything decoded from a log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DecodedLog {
    pub transfers: Vec<LoggedTransfer>,
    /// (1-based line number, what was wrong).
    pub errors: Vec<(usize, LogError)>,
    pub stats: RxStats,
    /// Frames of transfers already under way when the log began (skipped, not errors).
    pub joined_mid_transfer: u64,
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

/// Decodes a candump log one line at a time (either format, may be mixed), so a log of any
/// length takes bounded memory. Lines without a timestamp take the last one seen (0 before
/// any), so timeouts only act on timestamped logs. A log taken from a live bus can begin in
/// the middle of a transfer: those frames are skipped and counted, not errors.
#[derive(Debug)]
pub struct LogDecoder {
    rx: Receiver,
    /// Node-service transfers (anonymous, service, Allocation and LogMessage frames), and
    /// the last one completed for [`LogDecoder::take_node`].
    services: TransferReceiver,
    node: Option<LoggedNode>,
    clock: u64,
    /// Per source seen so far: the transfer ID it was in the middle of when the log began,
    /// until its first start of transfer. One entry per (data type, node), so bounded.
    joined: HashMap<SessionKey, Option<u8>>,
    joined_frames: u64,
}

impl LogDecoder {
    pub fn new(timeout_ns: u64) -> Self {
        LogDecoder {
            rx: Receiver::new(timeout_ns),
            services: TransferReceiver::new(timeout_ns),
            node: None,
            clock: 0,
            joined: HashMap::new(),
            joined_frames: 0,
        }
    }

    /// Whether `frame` belongs to the transfer its source was in the middle of when the log
    /// began. Any other frame without a start still reaches the receiver as a missed start.
    fn began_mid_transfer(&mut self, frame: &CanFrame) -> bool {
        let (Ok(id), Some(&tail)) = (MessageId::from_can_id(frame.id()), frame.data().last()) else {
            return false;
        };
        if MessageKind::from_data_type_id(id.data_type_id).is_none() {
            return false;
        }
        let tail = TailByte::from_byte(tail);
        if tail.start_of_transfer {
            self.joined.insert(id.key(), None);
            return false;
        }
        let mid = Some(tail.transfer_id);
        *self.joined.entry(id.key()).or_insert(mid) == mid
    }

    /// Frames skipped as the rest of a transfer under way when the log began.
    pub fn joined_mid_transfer(&self) -> u64 {
        self.joined_frames
    }

    /// One line (1-based `line_no`): a completed transfer, nothing yet, or what is wrong with
    /// it. Blank lines give nothing.
    pub fn line(&mut self, line_no: usize, line: &str) -> Result<Option<LoggedTransfer>, LogError> {
        // Our captures note bad SITL packets as `#` comments.
        if line.trim().is_empty() || line.trim_start().starts_with('#') {
            return Ok(None);
        }
        let parsed = parse_candump_line(line)?;
        if let Some(ts) = parsed.timestamp_ns {
            self.clock = ts;
        }
        if let Some(kind) = node_kind_of(&parsed.frame) {
            self.node_frame(line_no, parsed.timestamp_ns, kind, &parsed.frame)?;
            return Ok(None);
        }
        if self.began_mid_transfer(&parsed.frame) {
            self.joined_frames += 1;
            return Ok(None);
        }
        Ok(self.rx.push(&parsed.frame, self.clock)?.map(|t| LoggedTransfer {
            line: line_no,
            timestamp_ns: parsed.timestamp_ns,
            type_name: t.message.kind().full_name(),
            priority: t.id.priority,
            source_node: t.id.source_node,
            transfer_id: t.transfer_id,
            fields: t.message,
        }))
    }

    pub fn stats(&self) -> RxStats {
        *self.rx.stats()
    }

    /// The node-service transfer the last line completed, if any.
    pub fn take_node(&mut self) -> Option<LoggedNode> {
        self.node.take()
    }

    fn node_frame(&mut self, line: usize, ts: Option<u64>, kind: NodeKind, f: &CanFrame) -> Result<(), LogError> {
        let t = self.services.push(f, self.clock).map_err(|e| LogError::Node(e.to_string()))?;
        let Some(t) = t else { return Ok(()) };
        let request = matches!(t.id.route, Route::Request { .. });
        let fields = fields_json(kind, request, &t.payload).map_err(|e| LogError::Node(e.to_string()))?;
        self.node = Some(LoggedNode {
            line,
            timestamp_ns: ts,
            type_name: kind.full_name(),
            route: t.id.route,
            priority: t.id.priority,
            source_node: t.id.source_node,
            transfer_id: t.transfer_id,
            fields,
        });
        Ok(())
    }
}

/// Decodes a whole candump log held in memory (captures the bench wrote itself).
pub fn decode_log(text: &str, timeout_ns: u64) -> DecodedLog {
    let mut d = LogDecoder::new(timeout_ns);
    let mut transfers = Vec::new();
    let mut errors = Vec::new();
    for (i, line) in text.lines().enumerate() {
        match d.line(i + 1, line) {
            Ok(Some(t)) => transfers.push(t),
            Ok(None) => {}
            Err(e) => errors.push((i + 1, e)),
        }
    }
    DecodedLog { transfers, errors, stats: d.stats(), joined_mid_transfer: d.joined_mid_transfer() }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // in a test, a failed unwrap is a failed test
mod tests {
    use super::*;
    use crate::fixtures::*;
    use crate::{DEFAULT_TRANSFER_TIMEOUT_NS, OutgoingTransfer};
    use proptest::prelude::*;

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
    fn a_log_that_begins_mid_transfer_skips_only_that_transfers_frames() {
        // Tail 0x26: a middle frame of transfer 6, whose start is not in the log.
        let other_tid = "10040A14#4C80C0B05CC7CF26";
        let log = format!(
            "{}\n{}\n{RAW_4}\n{}\n{}\n{}\n{}\n",
            ESC_STATUS[1], ESC_STATUS[2], ESC_STATUS[0], ESC_STATUS[1], ESC_STATUS[2], ESC_STATUS[1]
        );
        let d = decode_log(&log, DEFAULT_TRANSFER_TIMEOUT_NS);
        assert_eq!(d.joined_mid_transfer, 2);
        let lines: Vec<_> = d.transfers.iter().map(|t| (t.line, t.type_name)).collect();
        assert_eq!(lines, [(3, "uavcan.equipment.esc.RawCommand"), (6, "uavcan.equipment.esc.Status")]);
        // Once its source has started a transfer in the log, a frame without a start is lost data.
        assert!(
            matches!(d.errors[..], [(7, LogError::Rx(RxError::MissedStart { transfer_id: 5, .. }))]),
            "{:?}",
            d.errors
        );

        // Only the transfer under way at the log's start is skipped: the next one's start is lost.
        let d = decode_log(&format!("{}\n{other_tid}\n", ESC_STATUS[1]), DEFAULT_TRANSFER_TIMEOUT_NS);
        assert_eq!(d.joined_mid_transfer, 1);
        assert!(
            matches!(d.errors[..], [(2, LogError::Rx(RxError::MissedStart { transfer_id: 6, .. }))]),
            "{:?}",
            d.errors
        );

        // An unknown data type is reported, even as the log's first frame.
        let d = decode_log("10FFFF14#4C80C0B05CC7CF25\n", DEFAULT_TRANSFER_TIMEOUT_NS);
        assert_eq!(d.joined_mid_transfer, 0);
        assert!(matches!(d.errors[..], [(1, LogError::Rx(RxError::UnknownDataType(_)))]), "{:?}", d.errors);
    }

    proptest! {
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
