//! Instruction counts (gungraun under callgrind) for the Cyphal codec work of the criterion
//! benches in `cyphal.rs`, the same count on every run. Hard limits from
//! `configs/budgets.toml` (`[instructions]`).

use std::hint::black_box;

use ::cyphal::udral::{self, Dynamics};
use ::cyphal::{Decoder, Encoder, Frame, Port, priority};
use gungraun::{Callgrind, EventKind, LibraryBenchmarkConfig, library_benchmark, library_benchmark_group, main};

mod common;
use common::{BRIDGE_NODE, DYNAMICS_SUBJECT, SETPOINT_SUBJECT, dynamics_frames};

/// The hard instruction limit of `name` from configs/budgets.toml.
fn limit(name: &str) -> LibraryBenchmarkConfig {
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

/// An encoder that has sent one setpoint (its transfer-ID entry exists); leaked, so the
/// measured call does not drop it.
fn setup_encode() -> (&'static mut Encoder, &'static mut Vec<Frame>) {
    let mut enc = Encoder::new(Some(BRIDGE_NODE));
    let mut out = Vec::with_capacity(16);
    let payload = udral::encode_setpoint(&[0.4; 6]).expect("encodes");
    enc.message(SETPOINT_SUBJECT, priority::FAST, &payload, &mut out).expect("encodes");
    assert_eq!(out.len(), 2, "six setpoints must be a two-frame transfer");
    out.clear();
    (Box::leak(Box::new(enc)), Box::leak(Box::new(out)))
}

#[library_benchmark(config = limit("cyphal/setpoint_encode"))]
#[bench::hexa(setup_encode())]
fn setpoint_encode(input: (&'static mut Encoder, &'static mut Vec<Frame>)) -> usize {
    let (enc, out) = input;
    let k = black_box(0.001f32);
    let sp = [0.4 + k, 0.41, 0.42 - k, 0.43, 0.44, 0.45];
    let payload = udral::encode_setpoint(black_box(&sp)).expect("encodes");
    enc.message(SETPOINT_SUBJECT, priority::FAST, &payload, out).expect("encodes");
    out.len()
}

/// A decoder that has reassembled transfer 0 (its session exists), and transfer 1's frames.
fn setup_decode() -> (&'static mut Decoder, &'static [Frame]) {
    let mut enc = Encoder::new(Some(20));
    let mut dec = Decoder::new(Some(BRIDGE_NODE), false).expect("decoder");
    dec.subscribe(Port::Message { subject: DYNAMICS_SUBJECT }, udral::DRIVE_EXTENT).expect("subscribes");
    let first = dynamics_frames(&mut enc, 0);
    let done = first.iter().enumerate().filter_map(|(i, f)| dec.push(f, 20 * i as u64 + 20)).count();
    assert_eq!(done, 1, "the warm-up transfer must complete");
    let next = dynamics_frames(&mut enc, 1);
    assert_eq!(next.len(), 4, "dynamics must be a four-frame transfer");
    (Box::leak(Box::new(dec)), next.leak())
}

#[library_benchmark(config = limit("cyphal/dynamics_decode"))]
#[bench::drive(setup_decode())]
fn dynamics_decode(input: (&'static mut Decoder, &'static [Frame])) -> f32 {
    let (dec, frames) = input;
    let mut out = None;
    for (i, f) in frames.iter().enumerate() {
        out = dec.push(black_box(f), 1000 + 20 * i as u64);
    }
    let t = out.expect("transfer complete");
    let v = Dynamics::decode(&t.payload).expect("decodes").angular_velocity_rad_s;
    std::mem::forget(t);
    v
}

library_benchmark_group!(name = cyphal, benchmarks = [setpoint_encode, dynamics_decode]);
main!(library_benchmark_groups = cyphal);
