//! `cyphal`: the Cyphal/CAN codec work the bridge does every cycle, without the socket.
//! `setpoint_encode`: six setpoints → sp.Vector6 → transfer ID → CAN frames (12 payload
//! bytes and the CRC: two frames). `dynamics_decode`: the four frames of one drive's dynamics
//! (23 bytes and the CRC) → reassembled by canadensis, CRC-checked, decoded: what the bridge
//! does per drive.

use std::hint::black_box;

use criterion::measurement::WallTime;
use criterion::{BenchmarkGroup, Criterion, criterion_group, criterion_main};
use cyphal::udral::{self, Dynamics};
use cyphal::{Decoder, Encoder, Frame, Port, priority};

mod common;
use common::{BRIDGE_NODE, DYNAMICS_SUBJECT, SETPOINT_SUBJECT, dynamics_frames};

fn setpoint_encode(g: &mut BenchmarkGroup<'_, WallTime>) {
    let mut enc = Encoder::new(Some(BRIDGE_NODE));
    let mut out = Vec::with_capacity(16);
    let mut k = 0.0f32;
    g.bench_function("setpoint_encode", |b| {
        b.iter(|| {
            k = (k + 0.001) % 0.5;
            let sp = [0.4 + k, 0.41, 0.42 - k, 0.43, 0.44, 0.45];
            let payload = udral::encode_setpoint(black_box(&sp)).expect("encodes");
            out.clear();
            enc.message(SETPOINT_SUBJECT, priority::FAST, &payload, &mut out).expect("encodes");
            black_box(out.len())
        })
    });
    assert_eq!(out.len(), 2, "six setpoints must be a two-frame transfer");
}

fn dynamics_decode(g: &mut BenchmarkGroup<'_, WallTime>) {
    let mut enc = Encoder::new(Some(20));
    let transfers: Vec<Vec<Frame>> = (0..32u8).map(|k| dynamics_frames(&mut enc, k)).collect();
    assert!(transfers.iter().all(|f| f.len() == 4), "dynamics must be a four-frame transfer");
    let mut dec = Decoder::new(Some(BRIDGE_NODE), false).expect("decoder");
    dec.subscribe(Port::Message { subject: DYNAMICS_SUBJECT }, udral::DRIVE_EXTENT).expect("subscribes");
    let (mut i, mut now) = (0usize, 0u64);
    g.bench_function("dynamics_decode", |b| {
        b.iter(|| {
            i = (i + 1) % transfers.len();
            let mut out = None;
            for f in &transfers[i] {
                now += 20;
                out = dec.push(black_box(f), now);
            }
            let t = out.expect("transfer complete");
            black_box(Dynamics::decode(&t.payload).expect("decodes").angular_velocity_rad_s)
        })
    });
    assert_eq!(dec.errors(), 0, "the decode bench must not hit an error path");
}

fn cyphal(c: &mut Criterion) {
    let mut g = c.benchmark_group("cyphal");
    setpoint_encode(&mut g);
    dynamics_decode(&mut g);
    g.finish();
}

criterion_group!(benches, cyphal);
criterion_main!(benches);
