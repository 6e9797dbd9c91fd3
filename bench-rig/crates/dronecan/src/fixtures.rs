//! Test vectors, sample messages and proptest strategies shared by the codec's unit tests.

#![allow(clippy::unwrap_used)] // in a test, a failed unwrap is a failed test

use proptest::prelude::*;

use super::*;

pub(super) fn raw(cmd: &[i16]) -> Message {
    Message::RawCommand(RawCommand::new(cmd).unwrap())
}

pub(super) fn node_status(uptime_sec: u32) -> NodeStatus {
    NodeStatus {
        uptime_sec,
        health: NodeStatus::HEALTH_OK,
        mode: NodeStatus::MODE_OPERATIONAL,
        sub_mode: 0,
        vendor_specific_status_code: 0,
    }
}

pub(super) fn esc_status() -> EscStatus {
    EscStatus {
        error_count: 7,
        voltage: 16.5,
        current: -2.25,
        temperature: 300.0,
        rpm: -12345,
        power_rating_pct: 42,
        esc_index: 3,
    }
}

// Vectors from pydronecan 1.0.27 (`Transfer(...).to_frames()`).
pub(super) const RAW_4: &str = "0004060A#E80F407B82C020C0";
pub(super) const NODE_STATUS_100: &str = "1801550A#64000000000000C3";
pub(super) const ESC_STATUS: [&str; 3] = ["10040A14#B628070000002085", "10040A14#4C80C0B05CC7CF25", "10040A14#D50C45"];
pub(super) const RAW_20: [&str; 6] = [
    "0004060A#551160C3C3180C89",
    "0004060A#C435A0D8C38C0E29",
    "0004060A#543BE0F1C3E00009",
    "0004060A#2401200EC0440129",
    "0004060A#B4076027C0A80309",
    "0004060A#040E69",
];

pub(super) fn raw_20_cmds() -> Vec<i16> {
    (0..20).map(|i| i * 400 - 4000).collect()
}

/// Floats that float16 holds exactly (no NaN, so equality works).
pub(super) fn f16_exact() -> impl Strategy<Value = f32> {
    any::<u16>().prop_filter("not NaN", |b| b & 0x7C00 != 0x7C00 || b & 0x3FF == 0).prop_map(f32_from_f16)
}

pub(super) fn esc_status_strategy() -> impl Strategy<Value = EscStatus> {
    (any::<u32>(), f16_exact(), f16_exact(), f16_exact(), -(1i32 << 17)..(1 << 17), 0u8..128, 0u8..32).prop_map(
        |(error_count, voltage, current, temperature, rpm, power_rating_pct, esc_index)| EscStatus {
            error_count,
            voltage,
            current,
            temperature,
            rpm,
            power_rating_pct,
            esc_index,
        },
    )
}

pub(super) fn node_status_strategy() -> impl Strategy<Value = NodeStatus> {
    (any::<u32>(), 0u8..4, 0u8..8, 0u8..8, any::<u16>()).prop_map(
        |(uptime_sec, health, mode, sub_mode, vendor_specific_status_code)| NodeStatus {
            uptime_sec,
            health,
            mode,
            sub_mode,
            vendor_specific_status_code,
        },
    )
}

pub(super) fn raw_command_strategy() -> impl Strategy<Value = RawCommand> {
    prop::collection::vec(RawCommand::MIN..=RawCommand::MAX, 0..=RawCommand::MAX_LEN)
        .prop_map(|c| RawCommand::new(&c).unwrap())
}

pub(super) fn message_strategy() -> impl Strategy<Value = Message> {
    prop_oneof![
        raw_command_strategy().prop_map(Message::RawCommand),
        esc_status_strategy().prop_map(Message::EscStatus),
        node_status_strategy().prop_map(Message::NodeStatus),
    ]
}
