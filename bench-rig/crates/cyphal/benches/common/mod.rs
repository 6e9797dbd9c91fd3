//! What both bench files share: the hexacopter's group as the bridge and esc-sim see it.

use cyphal::udral::Dynamics;
use cyphal::{Encoder, Frame, priority};

pub const BRIDGE_NODE: u8 = 100;
pub const SETPOINT_SUBJECT: u16 = 1100;
pub const DYNAMICS_SUBJECT: u16 = 1203;

/// Drive 0's dynamics (23 bytes + CRC: four frames), as esc-sim sends it, transfer `k`.
pub fn dynamics_frames(enc: &mut Encoder, k: u8) -> Vec<Frame> {
    let y = Dynamics {
        timestamp_us: 0,
        angular_position_rad: f32::NAN,
        angular_velocity_rad_s: 400.0 + f32::from(k),
        angular_acceleration_rad_s2: f32::NAN,
        torque_nm: f32::NAN,
    };
    let mut out = Vec::new();
    enc.message(DYNAMICS_SUBJECT, priority::NOMINAL, &y.encode(), &mut out).expect("encodes");
    out
}
