//! Instruction counts (gungraun under callgrind) for the DroneCAN codec work of the
//! criterion benches in `dronecan.rs`, the same count on every run. `raw_command_encode`:
//! six throttles → RawCommand → transfer ID → two CAN frames. `status_decode`: the three
//! frames of one ESC Status transfer → reassembled, CRC-checked, decoded. Hard limits from
//! `configs/budgets.toml` (`[instructions]`).

use std::hint::black_box;

use ::dronecan::{CanFrame, DEFAULT_TRANSFER_TIMEOUT_NS, Message, RawCommand, ReceivedTransfer, Receiver, Transmitter};
use gungraun::{Callgrind, EventKind, LibraryBenchmarkConfig, library_benchmark, library_benchmark_group, main};

mod common;
use common::{BRIDGE_NODE, PRIORITY, esc_status_frames};

/// The hard instruction limit of `name` from configs/budgets.toml.
fn limit(name: &str) -> LibraryBenchmarkConfig {
    // Read with toml alone: the codec crate depends on no bench crate, not even in its benches.
    let text = include_str!("../../../../configs/budgets.toml");
    let table: toml::Table = toml::from_str(text).unwrap_or_else(|e| panic!("configs/budgets.toml: {e}"));
    let n = table
        .get("instructions")
        .and_then(|t| t.get(name))
        .and_then(toml::Value::as_integer)
        .and_then(|n| u64::try_from(n).ok())
        .unwrap_or_else(|| panic!("configs/budgets.toml: no [instructions] limit {name:?}"));
    LibraryBenchmarkConfig::default().tool(Callgrind::default().hard_limits([(EventKind::Ir, n)])).clone()
}

/// A transmitter that has sent one RawCommand already, so its transfer-ID session exists, as
/// in the criterion bench after its probe. Leaked (here and below), so the measured call does
/// not drop it.
fn setup_encode() -> &'static mut Transmitter {
    let mut tx = Transmitter::new();
    let probe = RawCommand::new(&[4000; 6]).expect("in range");
    let probe = tx.encode(&Message::RawCommand(probe), PRIORITY, BRIDGE_NODE).expect("encodes");
    assert_eq!(probe.frames().count(), 2, "six RawCommand entries must be a two-frame transfer");
    Box::leak(Box::new(tx))
}

#[library_benchmark(config = limit("dronecan/raw_command_encode"))]
#[bench::hexa(setup_encode())]
fn raw_command_encode(tx: &'static mut Transmitter) -> usize {
    let k = black_box(1i16);
    let cmd = [4000 + k, 4100, 4200 - k, 4300, 4400, 4500];
    let raw = RawCommand::new(black_box(&cmd)).expect("in range");
    let t = tx.encode(&Message::RawCommand(raw), PRIORITY, BRIDGE_NODE).expect("encodes");
    let mut n = 0usize;
    for f in t.frames() {
        n += black_box(f).data().len();
    }
    n
}

/// A receiver that has reassembled transfer 0 (its session exists), and the frames of
/// transfer 1 with their time stamps 20 µs apart, as in the criterion bench's sequence.
fn setup_decode() -> (&'static mut Receiver, &'static [CanFrame], u64) {
    let mut rx = Receiver::new(DEFAULT_TRANSFER_TIMEOUT_NS);
    let mut now = 0u64;
    for f in &esc_status_frames(0) {
        now += 20_000;
        rx.push(f, now).expect("valid frame");
    }
    assert_eq!(rx.stats().transfers, 1, "the warm-up transfer must complete");
    let next = esc_status_frames(1);
    // 14 payload bytes + 2 CRC bytes at 7 per frame.
    assert_eq!(next.len(), 3, "ESC Status must be a three-frame transfer");
    (Box::leak(Box::new(rx)), next.leak(), now)
}

#[library_benchmark(config = limit("dronecan/status_decode"))]
#[bench::esc(setup_decode())]
fn status_decode(input: (&'static mut Receiver, &'static [CanFrame], u64)) -> ReceivedTransfer {
    let (rx, frames, mut now) = input;
    let mut out = None;
    for f in frames {
        now += 20_000;
        out = rx.push(black_box(f), now).expect("valid frame");
    }
    black_box(out.expect("transfer complete"))
}

library_benchmark_group!(name = dronecan, benchmarks = [raw_command_encode, status_decode]);
main!(library_benchmark_groups = dronecan);
