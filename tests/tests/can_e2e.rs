//! End to end over CAN: `bench run` with can-bridge and esc-sim on a real vcan (tools/test
//! runs this binary under tools/vcan-run with HIL_VCAN=1).

use bench_rig::can_io::vcan_gate;

fn vcan() -> bool {
    vcan_gate("vcan0").unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn vcan0_is_there() {
    if !vcan() {
        return;
    }
    assert!(bench_rig::can_io::check_interface("vcan0").expect("vcan0 up") >= 16);
}
