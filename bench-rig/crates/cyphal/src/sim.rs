//! The bench's own message on Cyphal: esc-sim's end of its answer to one setpoint in lockstep
//! (the Cyphal twin of DroneCAN's `bench.EscSimAnswered`), on a subject of the vendor range.

/// In 6144..=7167, the range Cyphal leaves to vendors' fixed subject IDs.
pub const ESC_SIM_ANSWERED_SUBJECT: u16 = 6200;

/// The setpoint's transfer ID, and a bit per ESC index that sent its feedback.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EscSimAnswered {
    pub command_transfer_id: u8,
    pub answered: u32,
}

impl EscSimAnswered {
    pub fn encode(&self) -> [u8; 5] {
        let a = self.answered.to_le_bytes();
        [self.command_transfer_id, a[0], a[1], a[2], a[3]]
    }

    pub fn decode(payload: &[u8]) -> Option<EscSimAnswered> {
        let p: [u8; 5] = payload.get(..5)?.try_into().ok()?;
        Some(EscSimAnswered { command_transfer_id: p[0] & 31, answered: u32::from_le_bytes([p[1], p[2], p[3], p[4]]) })
    }
}
