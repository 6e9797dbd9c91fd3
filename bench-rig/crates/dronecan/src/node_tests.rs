//! The node services against pydronecan 1.0.27: frames made by `tests/python/node_vectors.py`
//! decode to what pydronecan encoded, and encoding the same values gives the same frames.

#![allow(clippy::unwrap_used)] // in a test, a failed unwrap is a failed test

use super::node::*;
use super::*;

pub(super) const ALLOC_REQUEST: &[&str] = &["1EFF2900#01A0A1A2A3A4A5C0"];
pub(super) const ALLOC_FOLLOWUP: &[&str] = &["1ED47500#00A6A7A8A9AAABC0"];
pub(super) const ALLOC_RESPONSE: &[&str] =
    &["1E00017F#E2E8FAA0A1A2A383", "1E00017F#A4A5A6A7A8A9AA23", "1E00017F#ABACADAEAF43"];
pub(super) const NODE_INFO_REQUEST: &[&str] = &["1E0194FF#C1"];
pub(super) const NODE_INFO_RESPONSE: &[&str] = &[
    "1E017F94#7AB62A0000005381",
    "1E017F94#EFBE0214015F2921",
    "1E017F94#D12DEFCDAB896701",
    "1E017F94#4523010100A0A121",
    "1E017F94#A2A3A4A5A6A7A801",
    "1E017F94#A9AAABACADAEAF21",
    "1E017F94#03636F616F726701",
    "1E017F94#2E616D33322E7321",
    "1E017F94#69746C41",
];
pub(super) const GETSET_REQUEST_NAME: &[&str] =
    &["1E0B94FF#E28C000132000082", "1E0B94FF#0000000000544522", "1E0B94FF#4C454D5F52415402", "1E0B94FF#4562"];
pub(super) const GETSET_REQUEST_INDEX: &[&str] = &["1E0B94FF#0700C3"];
pub(super) const GETSET_RESPONSE: &[&str] = &[
    "1E0B7F94#BDE8011900000082",
    "1E0B7F94#0000000001190022",
    "1E0B7F94#0000000000000102",
    "1E0B7F94#6400000000000022",
    "1E0B7F94#0001000000000002",
    "1E0B7F94#00000054454C4522",
    "1E0B7F94#4D5F5241544542",
];
pub(super) const GETSET_RESPONSE_REAL_STRING: &[&str] =
    &["1E0B7F94#284A040263770284", "1E0B7F94#0000C03F00004424", "1E0B7F94#495244"];
pub(super) const OPCODE_REQUEST: &[&str] = &["1E0A94FF#00000000000000C5"];
pub(super) const OPCODE_RESPONSE: &[&str] = &["1E0A7F94#00000000000080C5"];
pub(super) const RESTART_REQUEST: &[&str] = &["1E0594FF#1E1B55CEACC6"];
pub(super) const RESTART_RESPONSE: &[&str] = &["1E057F94#80C6"];
pub(super) const LOG: &[&str] = &[
    "1E3FFF14#05EE436573636F87",
    "1E3FFF14#7665726375727227",
    "1E3FFF14#656E742074726907",
    "1E3FFF14#7020617420343027",
    "1E3FFF14#204147",
];
pub(super) const ARMING: &[&str] = &["14044C7F#FFC8"];
pub(super) const SAFETY: &[&str] = &["144E207F#FFC9"];
pub(super) const RPM_COMMAND: &[&str] = &["0804077F#11A7E8030C3E3F8A", "0804077F#FFF400020000012A", "0804077F#C0004A"];

fn frames(lines: &[&str]) -> Vec<CanFrame> {
    lines.iter().map(|l| parse_candump_line(l).unwrap().frame).collect()
}

/// The one transfer these frames make.
fn receive(lines: &[&str]) -> Transfer {
    let mut rx = TransferReceiver::new(DEFAULT_TRANSFER_TIMEOUT_NS);
    let mut out = None;
    for (i, f) in frames(lines).iter().enumerate() {
        if let Some(t) = rx.push(f, i as u64 * 1000).unwrap() {
            assert!(out.is_none(), "one transfer only");
            out = Some(t);
        }
    }
    out.expect("a complete transfer")
}

fn assert_sends(t: &Transfer, kind: NodeKind, payload: Vec<u8>, lines: &[&str]) {
    let out = OutgoingAny::new(kind, t.id.route, t.id.priority, t.id.source_node, t.transfer_id, payload).unwrap();
    let ours: Vec<String> = out.frames().map(|f| f.to_string()).collect();
    assert_eq!(ours, lines, "{kind:?}: our frames differ from pydronecan's");
}

const UID: [u8; 16] = [0xA0, 0xA1, 0xA2, 0xA3, 0xA4, 0xA5, 0xA6, 0xA7, 0xA8, 0xA9, 0xAA, 0xAB, 0xAC, 0xAD, 0xAE, 0xAF];

#[test]
fn allocation_anonymous_requests_and_the_response() {
    let t = receive(ALLOC_REQUEST);
    assert!(matches!(t.id.route, Route::Anonymous { .. }));
    assert_eq!(t.node_kind(), Some(NodeKind::Allocation));
    let a = Allocation::decode(&t.payload).unwrap();
    assert_eq!(a, Allocation { node_id: 0, first_part_of_unique_id: true, unique_id: UID[..6].to_vec() });
    assert_sends(&t, NodeKind::Allocation, a.encode(), ALLOC_REQUEST);
    let f = receive(ALLOC_FOLLOWUP);
    let a = Allocation::decode(&f.payload).unwrap();
    assert_eq!(a, Allocation { node_id: 0, first_part_of_unique_id: false, unique_id: UID[6..12].to_vec() });
    assert_sends(&f, NodeKind::Allocation, a.encode(), ALLOC_FOLLOWUP);
    let r = receive(ALLOC_RESPONSE);
    assert_eq!((r.id.route, r.id.source_node, r.transfer_id), (Route::Broadcast, 127, 3));
    let a = Allocation::decode(&r.payload).unwrap();
    assert_eq!(a, Allocation { node_id: 125, first_part_of_unique_id: false, unique_id: UID.to_vec() });
    assert_sends(&r, NodeKind::Allocation, a.encode(), ALLOC_RESPONSE);
}

#[test]
fn get_node_info_request_and_response() {
    let q = receive(NODE_INFO_REQUEST);
    assert_eq!(q.id.route, Route::Request { destination: 20 });
    assert_eq!(q.node_kind(), Some(NodeKind::GetNodeInfo));
    assert_sends(&q, NodeKind::GetNodeInfo, Vec::new(), NODE_INFO_REQUEST);
    let r = receive(NODE_INFO_RESPONSE);
    assert_eq!(r.id.route, Route::Response { destination: 127 });
    let info = NodeInfo::decode(&r.payload).unwrap();
    let status = NodeStatus { uptime_sec: 42, health: 1, mode: 2, sub_mode: 3, vendor_specific_status_code: 0xBEEF };
    assert_eq!(info.status, status);
    assert_eq!((info.software_major, info.software_minor, info.software_optional_field_flags), (2, 20, 1));
    assert_eq!((info.software_vcs_commit, info.software_image_crc), (0x2DD1_295F, 0x0123_4567_89AB_CDEF));
    assert_eq!((info.hardware_major, info.hardware_minor, info.unique_id), (1, 0, UID));
    assert_eq!((info.certificate_of_authenticity.as_slice(), info.name.as_str()), (&b"coa"[..], "org.am32.sitl"));
    assert_sends(&r, NodeKind::GetNodeInfo, info.encode(), NODE_INFO_RESPONSE);
}

#[test]
fn param_get_set_by_name_and_index_and_its_responses() {
    let q = receive(GETSET_REQUEST_NAME);
    let req = GetSetRequest::decode(&q.payload).unwrap();
    assert_eq!(req, GetSetRequest { index: 0, value: ParamValue::Integer(50), name: "TELEM_RATE".into() });
    assert_sends(&q, NodeKind::ParamGetSet, req.encode(), GETSET_REQUEST_NAME);
    let q = receive(GETSET_REQUEST_INDEX);
    let req = GetSetRequest::decode(&q.payload).unwrap();
    assert_eq!(req, GetSetRequest { index: 7, value: ParamValue::Empty, name: String::new() });
    assert_sends(&q, NodeKind::ParamGetSet, req.encode(), GETSET_REQUEST_INDEX);
    let r = receive(GETSET_RESPONSE);
    let resp = GetSetResponse::decode(&r.payload).unwrap();
    let want = GetSetResponse {
        value: ParamValue::Integer(25),
        default_value: ParamValue::Integer(25),
        max_value: ParamValue::Integer(100),
        min_value: ParamValue::Integer(0),
        name: "TELEM_RATE".into(),
    };
    assert_eq!(resp, want);
    assert_sends(&r, NodeKind::ParamGetSet, resp.encode(), GETSET_RESPONSE);
    let r = receive(GETSET_RESPONSE_REAL_STRING);
    let resp = GetSetResponse::decode(&r.payload).unwrap();
    assert_eq!((&resp.value, &resp.default_value), (&ParamValue::String("cw".into()), &ParamValue::Real(1.5)));
    assert_eq!((&resp.max_value, &resp.min_value, resp.name.as_str()), (&ParamValue::Empty, &ParamValue::Empty, "DIR"));
    assert_sends(&r, NodeKind::ParamGetSet, resp.encode(), GETSET_RESPONSE_REAL_STRING);
}

#[test]
fn execute_opcode_and_restart() {
    let q = receive(OPCODE_REQUEST);
    assert_sends(&q, NodeKind::ParamExecuteOpcode, execute_opcode_request(OPCODE_SAVE), OPCODE_REQUEST);
    assert!(execute_opcode_ok(&receive(OPCODE_RESPONSE).payload).unwrap());
    let q = receive(RESTART_REQUEST);
    assert_eq!(q.payload, restart_request());
    assert_sends(&q, NodeKind::RestartNode, restart_request(), RESTART_REQUEST);
    assert!(restart_response_ok(&receive(RESTART_RESPONSE).payload).unwrap());
}

#[test]
fn log_message() {
    let t = receive(LOG);
    let m = LogMessage::decode(&t.payload).unwrap();
    assert_eq!(m, LogMessage { level: 2, source: "esc".into(), text: "overcurrent trip at 40 A".into() });
    assert_eq!(m.level_name(), "warning");
    assert_sends(&t, NodeKind::LogMessage, m.encode(), LOG);
}

#[test]
fn arming_safety_and_rpm_command_through_the_cycle_codec() {
    let mut rx = Receiver::new(DEFAULT_TRANSFER_TIMEOUT_NS);
    for (lines, want) in [
        (ARMING, Message::ArmingStatus(ArmingStatus { status: ArmingStatus::FULLY_ARMED })),
        (SAFETY, Message::SafetyState(SafetyState { status: SafetyState::SAFETY_OFF })),
        (RPM_COMMAND, Message::RpmCommand(RpmCommand::new(&[1000, -2000, 131_071, -131_072, 0, 7]).unwrap())),
    ] {
        let mut got = None;
        for (i, f) in frames(lines).iter().enumerate() {
            got = rx.push(f, i as u64).unwrap().or(got);
        }
        let got = got.expect("complete");
        assert_eq!(got.message, want);
        let out = OutgoingTransfer::new(&want, got.id.priority, got.id.source_node, got.transfer_id).unwrap();
        let ours: Vec<String> = out.frames().map(|f| f.to_string()).collect();
        assert_eq!(ours, lines);
    }
}

#[test]
fn bad_node_transfers_are_errors_not_panics() {
    assert!(Allocation::decode(&[]).is_err());
    assert!(NodeInfo::decode(&[0; 10]).is_err());
    assert!(GetSetResponse::decode(&[0xFF; 3]).is_err());
    let mut rx = TransferReceiver::new(DEFAULT_TRANSFER_TIMEOUT_NS);
    // A middle frame with no start, a multi-frame anonymous start, an empty frame.
    assert!(rx.push(&CanFrame::new(0x1E0B_7F94, &[0, 0x02]).unwrap(), 0).is_err());
    assert!(rx.push(&CanFrame::new(0x1EFF_2900, &[1, 2, 3, 4, 5, 6, 7, 0x80]).unwrap(), 0).is_err());
    assert!(rx.push(&CanFrame::new(0x1EFF_2900, &[]).unwrap(), 0).is_err());
    // A corrupted CRC.
    let mut lines: Vec<CanFrame> = frames(GETSET_RESPONSE);
    lines[0] = CanFrame::new(lines[0].id(), &[0, 0, 1, 0x19, 0, 0, 0, 0x82]).unwrap();
    let results: Vec<_> = lines.iter().map(|f| rx.push(f, 1)).collect();
    assert!(matches!(results.last(), Some(Err(TransferError::BadCrc { .. }))), "{results:?}");
}

#[test]
fn can_ids_of_every_kind_round_trip() {
    for raw in [0x1EFF_2900u32, 0x1E00_017F, 0x1E01_94FF, 0x1E01_7F94, 0x1404_4C7F, 0x0804_077F] {
        let id = CanId::from_can_id(raw).unwrap();
        assert_eq!(id.to_can_id(), raw, "{id:?}");
    }
    assert!(CanId::from_can_id(0x1E01_0080).is_err(), "a service frame from node 0");
}
