//! What the DroneCAN criterion bench (`dronecan.rs`) and its instruction counts
//! (`instructions.rs`) share, so both measure the same frames.

use dronecan::{CanFrame, EscStatus, Message, OutgoingTransfer};

pub const BRIDGE_NODE: u8 = 100;
pub const ESC_NODE: u8 = 11;
pub const PRIORITY: u8 = 8;

/// The three frames of ESC 1's Status transfer `tid` (14 payload bytes + 2 CRC bytes at 7 per
/// frame), as esc-sim sends it.
pub fn esc_status_frames(tid: u8) -> Vec<CanFrame> {
    let s = EscStatus {
        error_count: u32::from(tid),
        voltage: 15.8,
        current: 4.2,
        temperature: 310.0,
        rpm: 6000 + i32::from(tid),
        power_rating_pct: 40,
        esc_index: 1,
    };
    let t = OutgoingTransfer::new(&Message::EscStatus(s), 16, ESC_NODE, tid).expect("encodes");
    t.frames().collect()
}
