//! `dronecan`: the codec work the CAN bridge does every cycle, without the socket.
//! `raw_command_encode`: six throttles → RawCommand → transfer ID → CAN frames (11 payload
//! bytes + CRC: two frames, as the hexacopter sends them). `status_decode`: the three frames
//! of one ESC Status transfer (14 payload bytes + CRC) → reassembled, CRC-checked and
//! decoded, the way the bridge receives each ESC's telemetry.

use std::hint::black_box;

use criterion::measurement::WallTime;
use criterion::{BenchmarkGroup, Criterion, criterion_group, criterion_main};
use dronecan::{CanFrame, DEFAULT_TRANSFER_TIMEOUT_NS, Message, RawCommand, Receiver, Transmitter};

mod common;
use common::{BRIDGE_NODE, PRIORITY, esc_status_frames};

fn raw_command_encode(g: &mut BenchmarkGroup<'_, WallTime>) {
    let mut tx = Transmitter::new();
    let probe = RawCommand::new(&[4000; 6]).expect("in range");
    let probe = tx.encode(&Message::RawCommand(probe), PRIORITY, BRIDGE_NODE).expect("encodes");
    assert_eq!(probe.frames().count(), 2, "six RawCommand entries must be a two-frame transfer");
    let mut k = 0i16;
    g.bench_function("raw_command_encode", |b| {
        b.iter(|| {
            k = (k + 1) & 0x0FFF;
            let cmd = [4000 + k, 4100, 4200 - k, 4300, 4400, 4500];
            let raw = RawCommand::new(black_box(&cmd)).expect("in range");
            let t = tx.encode(&Message::RawCommand(raw), PRIORITY, BRIDGE_NODE).expect("encodes");
            let mut n = 0usize;
            for f in t.frames() {
                n += black_box(f).data().len();
            }
            n
        })
    });
}

fn status_decode(g: &mut BenchmarkGroup<'_, WallTime>) {
    // All 32 transfer IDs, so the receiver sees a real sequence rather than one repeated transfer.
    let transfers: Vec<Vec<CanFrame>> = (0..32u8).map(esc_status_frames).collect();
    // 14 payload bytes + 2 CRC bytes at 7 per frame.
    assert!(transfers.iter().all(|f| f.len() == 3), "ESC Status must be a three-frame transfer");
    let mut rx = Receiver::new(DEFAULT_TRANSFER_TIMEOUT_NS);
    let mut i = 0usize;
    let mut now = 0u64;
    g.bench_function("status_decode", |b| {
        b.iter(|| {
            i = (i + 1) % transfers.len();
            let mut out = None;
            for f in &transfers[i] {
                now += 20_000;
                out = rx.push(black_box(f), now).expect("valid frame");
            }
            black_box(out.expect("transfer complete"))
        })
    });
    assert_eq!(rx.stats().errors(), 0, "the decode bench must not hit an error path");
}

fn dronecan(c: &mut Criterion) {
    let mut g = c.benchmark_group("dronecan");
    raw_command_encode(&mut g);
    status_decode(&mut g);
    g.finish();
}

criterion_group!(benches, dronecan);
criterion_main!(benches);
