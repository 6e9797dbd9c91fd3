//! CAN tests on a real kernel vcan (tools/test runs this binary under tools/vcan-run with
//! HIL_VCAN=1; see `bench_rig::can_io::vcan_gate` for when it skips). Run one test at a time:
//! they share vcan0.

use std::time::Duration;

use bench_rig::can_io::{BusFrame, CanBus, CanIoError, vcan_gate};
use bench_rig::dronecan::{Message, RawCommand, Receiver, Transmitter};

const IFACE: &str = "vcan0";

/// Skips (returns false) or panics as the gate says.
fn vcan() -> bool {
    vcan_gate(IFACE).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn transport_sends_and_receives_dronecan_with_timestamps() {
    if !vcan() {
        return;
    }
    let tx = CanBus::open(IFACE, false).expect("open tx");
    let rx = CanBus::open(IFACE, false).expect("open rx");
    while rx.recv().expect("drain").is_some() {}
    let msg = Message::RawCommand(RawCommand::new(&[1000, 2000, 3000, -8192, 5, 6]).expect("cmd"));
    let out = Transmitter::new().encode(&msg, 0, 10).expect("encode");
    let before = bench_rig::can_io::wall_now_ns();
    let mut n = 0;
    for f in out.frames() {
        tx.send(&f).expect("send");
        n += 1;
    }
    assert!(n > 1, "six commands take more than one frame");
    let mut receiver = Receiver::new(bench_rig::dronecan::DEFAULT_TRANSFER_TIMEOUT_NS);
    let mut got = None;
    while got.is_none() {
        assert!(rx.wait_readable(Duration::from_secs(5)).expect("poll"), "nothing received in 5 s");
        while let Some(r) = rx.recv().expect("recv") {
            assert!(r.wall_ns + 1_000_000 >= before, "receive timestamp is wall clock");
            if let BusFrame::Extended(f) = r.frame
                && let Some(t) = receiver.push(&f, r.wall_ns).expect("valid frames")
            {
                got = Some(t.message);
            }
        }
    }
    assert_eq!(got, Some(msg));
    // The sender does not see its own frames unless it asked to.
    assert!(tx.recv().expect("recv").is_none());
}

#[test]
fn a_missing_interface_is_named_with_how_to_create_it() {
    if !vcan() {
        return;
    }
    let err = CanBus::open("vcan9", false).expect_err("no vcan9");
    assert!(matches!(err, CanIoError::NoSuchInterface { .. }));
    let text = err.to_string();
    assert!(text.contains("vcan9") && text.contains("ip link add dev vcan9 type vcan"), "{text}");
    let err = CanBus::open("lo", false).expect_err("lo is not CAN");
    assert!(err.to_string().contains("not a CAN interface"), "{err}");
}
