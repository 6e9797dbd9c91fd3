//! The DroneCAN message types the bench uses (RawCommand, ESC Status, NodeStatus, and the
//! bench's own `bench.EscSimAnswered`): data type IDs and signatures, and each type's encoding
//! and decoding.

use serde::{Deserialize, Serialize};

use super::bits::{MAX_PAYLOAD_LEN, Payload, check_range, f16_saturated, f32_from_f16, get_bits, get_signed, put_bits};
use super::errors::{DecodeError, EncodeError};

/// The DroneCAN message types this codec knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum MessageKind {
    RawCommand,
    EscStatus,
    NodeStatus,
    RpmCommand,
    ArmingStatus,
    SafetyState,
    EscSimAnswered,
}

impl MessageKind {
    pub const ALL: [MessageKind; 7] = [
        Self::RawCommand,
        Self::EscStatus,
        Self::NodeStatus,
        Self::RpmCommand,
        Self::ArmingStatus,
        Self::SafetyState,
        Self::EscSimAnswered,
    ];

    pub const fn data_type_id(self) -> u16 {
        match self {
            Self::RawCommand => 1030,
            Self::EscStatus => 1034,
            Self::NodeStatus => 341,
            Self::RpmCommand => 1031,
            Self::ArmingStatus => 1100,
            Self::SafetyState => 20000,
            Self::EscSimAnswered => EscSimAnswered::DATA_TYPE_ID,
        }
    }

    /// DSDL data type signatures (as computed by pydronecan from the DSDL source).
    pub const fn signature(self) -> u64 {
        match self {
            Self::RawCommand => 0x217F_5C87_D7EC_951D,
            Self::EscStatus => 0xA9AF_28AE_A2FB_B254,
            Self::NodeStatus => 0x0F08_68D0_C1A7_C6F1,
            Self::RpmCommand => 0xCE0F_9F62_1CF7_E70B,
            Self::ArmingStatus => 0x8700_F375_556A_8003,
            Self::SafetyState => 0xE965_701A_95A1_A6A1,
            Self::EscSimAnswered => 0x2DB2_D119_87A6_85B9,
        }
    }

    pub const fn full_name(self) -> &'static str {
        match self {
            Self::RawCommand => "uavcan.equipment.esc.RawCommand",
            Self::EscStatus => "uavcan.equipment.esc.Status",
            Self::NodeStatus => "uavcan.protocol.NodeStatus",
            Self::RpmCommand => "uavcan.equipment.esc.RPMCommand",
            Self::ArmingStatus => "uavcan.equipment.safety.ArmingStatus",
            Self::SafetyState => "ardupilot.indication.SafetyState",
            Self::EscSimAnswered => "bench.EscSimAnswered",
        }
    }

    pub const fn max_payload_len(self) -> usize {
        match self {
            Self::RawCommand => 35,
            Self::EscStatus => 14,
            Self::NodeStatus => 7,
            Self::RpmCommand => MAX_PAYLOAD_LEN,
            Self::ArmingStatus | Self::SafetyState => 1,
            Self::EscSimAnswered => 4,
        }
    }

    pub fn from_data_type_id(id: u16) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.data_type_id() == id)
    }
}

/// `uavcan.equipment.esc.RawCommand`: `int14[<=20] cmd`, one entry per ESC index,
/// -8192..=8191 (8191 = full throttle, negative = reverse where supported).
///
/// The array is the last field, so on classic CAN it has no length prefix (tail array
/// optimisation): the element count follows from the payload length.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "RawCommandFields", into = "RawCommandFields")]
pub struct RawCommand {
    len: u8,
    cmd: [i16; RawCommand::MAX_LEN],
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCommandFields {
    cmd: Vec<i16>,
}

impl RawCommand {
    pub const MAX_LEN: usize = 20;
    pub const MIN: i16 = -8192;
    pub const MAX: i16 = 8191;
    const NAME: &'static str = MessageKind::RawCommand.full_name();

    pub fn new(cmd: &[i16]) -> Result<Self, EncodeError> {
        if cmd.len() > Self::MAX_LEN {
            return Err(EncodeError::TooManyElements {
                type_name: Self::NAME,
                field: "cmd",
                len: cmd.len(),
                max: Self::MAX_LEN,
            });
        }
        let mut out = [0; Self::MAX_LEN];
        for (slot, &c) in out.iter_mut().zip(cmd) {
            check_range(Self::NAME, "cmd", c.into(), 14, true)?;
            *slot = c;
        }
        Ok(Self { len: cmd.len() as u8, cmd: out })
    }

    pub fn cmd(&self) -> &[i16] {
        &self.cmd[..self.len as usize]
    }

    pub fn encode(&self) -> Payload {
        let mut buf = [0u8; MAX_PAYLOAD_LEN];
        for (i, &c) in self.cmd().iter().enumerate() {
            put_bits(&mut buf, i * 14, 14, c as u64 & 0x3FFF);
        }
        Payload::from_bits(buf, self.cmd().len() * 14)
    }

    pub fn decode(payload: &[u8]) -> Result<Self, DecodeError> {
        let bits = payload.len() * 8;
        let n = bits / 14;
        // More than 7 spare bits would be a whole byte that belongs to no element.
        if bits - n * 14 >= 8 {
            return Err(DecodeError::RaggedArray { type_name: Self::NAME, got: payload.len() });
        }
        if n > Self::MAX_LEN {
            return Err(DecodeError::TooManyElements { type_name: Self::NAME, got: payload.len(), max: Self::MAX_LEN });
        }
        let mut cmd = [0; Self::MAX_LEN];
        for (i, slot) in cmd.iter_mut().take(n).enumerate() {
            *slot = get_signed(payload, i * 14, 14) as i16;
        }
        Ok(Self { len: n as u8, cmd })
    }
}

impl TryFrom<RawCommandFields> for RawCommand {
    type Error = EncodeError;
    fn try_from(f: RawCommandFields) -> Result<Self, EncodeError> {
        Self::new(&f.cmd)
    }
}

impl From<RawCommand> for RawCommandFields {
    fn from(r: RawCommand) -> Self {
        Self { cmd: r.cmd().to_vec() }
    }
}

/// `uavcan.equipment.esc.Status`: 110 bits, 14 bytes, so always a multi-frame transfer.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EscStatus {
    pub error_count: u32,
    /// V
    pub voltage: f32,
    /// A; negative when braking regeneratively.
    pub current: f32,
    /// K
    pub temperature: f32,
    /// int18; negative when spinning in reverse.
    pub rpm: i32,
    /// uint7, percent of maximum power, 0..=127.
    pub power_rating_pct: u8,
    /// uint5, index into RawCommand.cmd.
    pub esc_index: u8,
}

impl EscStatus {
    const NAME: &'static str = MessageKind::EscStatus.full_name();
    const LEN: usize = 14;

    pub fn encode(&self) -> Result<Payload, EncodeError> {
        let rpm = check_range(Self::NAME, "rpm", self.rpm.into(), 18, true)?;
        let power = check_range(Self::NAME, "power_rating_pct", self.power_rating_pct.into(), 7, false)?;
        let index = check_range(Self::NAME, "esc_index", self.esc_index.into(), 5, false)?;
        let mut buf = [0u8; MAX_PAYLOAD_LEN];
        put_bits(&mut buf, 0, 32, self.error_count.into());
        put_bits(&mut buf, 32, 16, f16_saturated(self.voltage).into());
        put_bits(&mut buf, 48, 16, f16_saturated(self.current).into());
        put_bits(&mut buf, 64, 16, f16_saturated(self.temperature).into());
        put_bits(&mut buf, 80, 18, rpm);
        put_bits(&mut buf, 98, 7, power);
        put_bits(&mut buf, 105, 5, index);
        Ok(Payload::from_bits(buf, 110))
    }

    pub fn decode(payload: &[u8]) -> Result<Self, DecodeError> {
        fixed_len(Self::NAME, Self::LEN, payload)?;
        Ok(Self {
            error_count: get_bits(payload, 0, 32) as u32,
            voltage: f32_from_f16(get_bits(payload, 32, 16) as u16),
            current: f32_from_f16(get_bits(payload, 48, 16) as u16),
            temperature: f32_from_f16(get_bits(payload, 64, 16) as u16),
            rpm: get_signed(payload, 80, 18) as i32,
            power_rating_pct: get_bits(payload, 98, 7) as u8,
            esc_index: get_bits(payload, 105, 5) as u8,
        })
    }
}

/// `uavcan.protocol.NodeStatus`: every node's 1 Hz heartbeat, 56 bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeStatus {
    pub uptime_sec: u32,
    /// uint2: HEALTH_OK, _WARNING, _ERROR, _CRITICAL.
    pub health: u8,
    /// uint3: MODE_OPERATIONAL, _INITIALIZATION, _MAINTENANCE, _SOFTWARE_UPDATE, _OFFLINE.
    pub mode: u8,
    /// uint3, vendor-specific.
    pub sub_mode: u8,
    pub vendor_specific_status_code: u16,
}

impl NodeStatus {
    pub const HEALTH_OK: u8 = 0;
    pub const HEALTH_WARNING: u8 = 1;
    pub const HEALTH_ERROR: u8 = 2;
    pub const HEALTH_CRITICAL: u8 = 3;
    pub const MODE_OPERATIONAL: u8 = 0;
    pub const MODE_INITIALIZATION: u8 = 1;
    pub const MODE_MAINTENANCE: u8 = 2;
    pub const MODE_SOFTWARE_UPDATE: u8 = 3;
    pub const MODE_OFFLINE: u8 = 7;
    const NAME: &'static str = MessageKind::NodeStatus.full_name();
    const LEN: usize = 7;

    pub fn encode(&self) -> Result<Payload, EncodeError> {
        let health = check_range(Self::NAME, "health", self.health.into(), 2, false)?;
        let mode = check_range(Self::NAME, "mode", self.mode.into(), 3, false)?;
        let sub_mode = check_range(Self::NAME, "sub_mode", self.sub_mode.into(), 3, false)?;
        let mut buf = [0u8; MAX_PAYLOAD_LEN];
        put_bits(&mut buf, 0, 32, self.uptime_sec.into());
        put_bits(&mut buf, 32, 2, health);
        put_bits(&mut buf, 34, 3, mode);
        put_bits(&mut buf, 37, 3, sub_mode);
        put_bits(&mut buf, 40, 16, self.vendor_specific_status_code.into());
        Ok(Payload::from_bits(buf, 56))
    }

    pub fn decode(payload: &[u8]) -> Result<Self, DecodeError> {
        fixed_len(Self::NAME, Self::LEN, payload)?;
        Ok(Self {
            uptime_sec: get_bits(payload, 0, 32) as u32,
            health: get_bits(payload, 32, 2) as u8,
            mode: get_bits(payload, 34, 3) as u8,
            sub_mode: get_bits(payload, 37, 3) as u8,
            vendor_specific_status_code: get_bits(payload, 40, 16) as u16,
        })
    }
}

/// Any supported message. Serializes as the bare fields of the inner struct.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(untagged)]
pub enum Message {
    RawCommand(RawCommand),
    EscStatus(EscStatus),
    NodeStatus(NodeStatus),
    RpmCommand(RpmCommand),
    ArmingStatus(ArmingStatus),
    SafetyState(SafetyState),
    EscSimAnswered(EscSimAnswered),
}

impl Message {
    pub const fn kind(&self) -> MessageKind {
        match self {
            Self::RawCommand(_) => MessageKind::RawCommand,
            Self::EscStatus(_) => MessageKind::EscStatus,
            Self::NodeStatus(_) => MessageKind::NodeStatus,
            Self::RpmCommand(_) => MessageKind::RpmCommand,
            Self::ArmingStatus(_) => MessageKind::ArmingStatus,
            Self::SafetyState(_) => MessageKind::SafetyState,
            Self::EscSimAnswered(_) => MessageKind::EscSimAnswered,
        }
    }

    pub fn encode(&self) -> Result<Payload, EncodeError> {
        match self {
            Self::RawCommand(m) => Ok(m.encode()),
            Self::EscStatus(m) => m.encode(),
            Self::NodeStatus(m) => m.encode(),
            Self::RpmCommand(m) => Ok(m.encode()),
            Self::ArmingStatus(m) => Ok(one_byte(m.status)),
            Self::SafetyState(m) => Ok(one_byte(m.status)),
            Self::EscSimAnswered(m) => m.encode(),
        }
    }

    pub fn decode(kind: MessageKind, payload: &[u8]) -> Result<Self, DecodeError> {
        Ok(match kind {
            MessageKind::RawCommand => Self::RawCommand(RawCommand::decode(payload)?),
            MessageKind::EscStatus => Self::EscStatus(EscStatus::decode(payload)?),
            MessageKind::NodeStatus => Self::NodeStatus(NodeStatus::decode(payload)?),
            MessageKind::RpmCommand => Self::RpmCommand(RpmCommand::decode(payload)?),
            MessageKind::ArmingStatus => Self::ArmingStatus(ArmingStatus { status: status_byte(kind, payload)? }),
            MessageKind::SafetyState => Self::SafetyState(SafetyState { status: status_byte(kind, payload)? }),
            MessageKind::EscSimAnswered => Self::EscSimAnswered(EscSimAnswered::decode(payload)?),
        })
    }
}

/// `uavcan.equipment.esc.RPMCommand`: `int18[<=20] rpm`, one entry per ESC index, for ESCs
/// that close the speed loop themselves. A tail array, like RawCommand's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "RpmCommandFields", into = "RpmCommandFields")]
pub struct RpmCommand {
    len: u8,
    rpm: [i32; RawCommand::MAX_LEN],
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RpmCommandFields {
    rpm: Vec<i32>,
}

impl RpmCommand {
    pub const MAX_LEN: usize = 20;
    pub const MIN: i32 = -(1 << 17);
    pub const MAX: i32 = (1 << 17) - 1;
    const NAME: &'static str = MessageKind::RpmCommand.full_name();

    pub fn new(rpm: &[i32]) -> Result<Self, EncodeError> {
        if rpm.len() > Self::MAX_LEN {
            return Err(EncodeError::TooManyElements {
                type_name: Self::NAME,
                field: "rpm",
                len: rpm.len(),
                max: Self::MAX_LEN,
            });
        }
        let mut out = [0; Self::MAX_LEN];
        for (slot, &r) in out.iter_mut().zip(rpm) {
            check_range(Self::NAME, "rpm", r.into(), 18, true)?;
            *slot = r;
        }
        Ok(Self { len: rpm.len() as u8, rpm: out })
    }

    pub fn rpm(&self) -> &[i32] {
        &self.rpm[..self.len as usize]
    }

    pub fn encode(&self) -> Payload {
        let mut buf = [0u8; MAX_PAYLOAD_LEN];
        for (i, &r) in self.rpm().iter().enumerate() {
            put_bits(&mut buf, i * 18, 18, r as u64 & 0x3_FFFF);
        }
        Payload::from_bits(buf, self.rpm().len() * 18)
    }

    pub fn decode(payload: &[u8]) -> Result<Self, DecodeError> {
        let bits = payload.len() * 8;
        let n = bits / 18;
        if bits - n * 18 >= 8 {
            return Err(DecodeError::RaggedArray { type_name: Self::NAME, got: payload.len() });
        }
        if n > Self::MAX_LEN {
            return Err(DecodeError::TooManyElements { type_name: Self::NAME, got: payload.len(), max: Self::MAX_LEN });
        }
        let mut rpm = [0; Self::MAX_LEN];
        for (i, slot) in rpm.iter_mut().take(n).enumerate() {
            *slot = get_signed(payload, i * 18, 18) as i32;
        }
        Ok(Self { len: n as u8, rpm })
    }
}

impl TryFrom<RpmCommandFields> for RpmCommand {
    type Error = EncodeError;
    fn try_from(f: RpmCommandFields) -> Result<Self, EncodeError> {
        Self::new(&f.rpm)
    }
}

impl From<RpmCommand> for RpmCommandFields {
    fn from(r: RpmCommand) -> Self {
        Self { rpm: r.rpm().to_vec() }
    }
}

/// `uavcan.equipment.safety.ArmingStatus`: what AM32 (`REQUIRE_ARMING`) waits for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmingStatus {
    pub status: u8,
}

impl ArmingStatus {
    pub const DISARMED: u8 = 0;
    pub const FULLY_ARMED: u8 = 255;
}

/// `ardupilot.indication.SafetyState`: what AP_Periph with a safety switch waits for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyState {
    pub status: u8,
}

impl SafetyState {
    pub const SAFETY_ON: u8 = 0;
    pub const SAFETY_OFF: u8 = 255;
}

/// `bench.EscSimAnswered`, the bench's own message (a vendor-specific data type ID): esc-sim in
/// lockstep ends its answer to each command with it, after the Status of every ESC that
/// answered, so that the bridge knows which ESCs did not from the bus alone, never from a
/// clock. DSDL (the signature is pydronecan's for it):
///
/// ```text
/// uint5 command_transfer_id   # of the RawCommand or RPMCommand answered
/// uint20 answered             # bit i: ESC index i sent its Status before this
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EscSimAnswered {
    pub command_transfer_id: u8,
    pub answered: u32,
}

impl EscSimAnswered {
    pub const DATA_TYPE_ID: u16 = 20990;
    const NAME: &'static str = MessageKind::EscSimAnswered.full_name();
    const LEN: usize = 4;

    pub fn encode(&self) -> Result<Payload, EncodeError> {
        let tid = check_range(Self::NAME, "command_transfer_id", self.command_transfer_id.into(), 5, false)?;
        let answered = check_range(Self::NAME, "answered", self.answered.into(), 20, false)?;
        let mut buf = [0u8; MAX_PAYLOAD_LEN];
        put_bits(&mut buf, 0, 5, tid);
        put_bits(&mut buf, 5, 20, answered);
        Ok(Payload::from_bits(buf, 25))
    }

    pub fn decode(payload: &[u8]) -> Result<Self, DecodeError> {
        fixed_len(Self::NAME, Self::LEN, payload)?;
        Ok(Self { command_transfer_id: get_bits(payload, 0, 5) as u8, answered: get_bits(payload, 5, 20) as u32 })
    }
}

/// A fixed-size message's payload is `expected` bytes long.
fn fixed_len(type_name: &'static str, expected: usize, payload: &[u8]) -> Result<(), DecodeError> {
    if payload.len() == expected {
        Ok(())
    } else {
        Err(DecodeError::WrongLength { type_name, expected, got: payload.len() })
    }
}

fn one_byte(b: u8) -> Payload {
    let mut buf = [0u8; MAX_PAYLOAD_LEN];
    buf[0] = b;
    Payload::from_bits(buf, 8)
}

fn status_byte(kind: MessageKind, payload: &[u8]) -> Result<u8, DecodeError> {
    match payload {
        [b] => Ok(*b),
        _ => Err(DecodeError::WrongLength { type_name: kind.full_name(), expected: 1, got: payload.len() }),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // in a test, a failed unwrap is a failed test
mod tests {
    use super::*;
    use crate::fixtures::*;
    use proptest::prelude::*;

    #[test]
    fn value_ranges_are_checked() {
        assert!(matches!(RawCommand::new(&[8192]), Err(EncodeError::OutOfRange { field: "cmd", .. })));
        assert!(matches!(RawCommand::new(&[-8193]), Err(EncodeError::OutOfRange { .. })));
        assert!(matches!(RawCommand::new(&[0; 21]), Err(EncodeError::TooManyElements { len: 21, .. })));
        let mut s = esc_status();
        s.rpm = 1 << 17;
        assert!(matches!(s.encode(), Err(EncodeError::OutOfRange { field: "rpm", .. })));
        s.rpm = -(1 << 17);
        assert!(s.encode().is_ok());
        s.esc_index = 32;
        assert!(matches!(s.encode(), Err(EncodeError::OutOfRange { field: "esc_index", .. })));
        let mut n = node_status(0);
        n.health = 4;
        let err = n.encode().unwrap_err();
        assert_eq!(err.to_string(), "uavcan.protocol.NodeStatus.health = 4 is outside 0..=3");
    }

    #[test]
    fn decode_rejects_wrong_lengths() {
        assert_eq!(
            NodeStatus::decode(&[0; 6]),
            Err(DecodeError::WrongLength { type_name: "uavcan.protocol.NodeStatus", expected: 7, got: 6 })
        );
        assert!(matches!(EscStatus::decode(&[0; 15]), Err(DecodeError::WrongLength { .. })));
        // 3 bytes = 24 bits: one int14 plus a byte that belongs to nothing.
        assert!(matches!(RawCommand::decode(&[0; 3]), Err(DecodeError::RaggedArray { got: 3, .. })));
        assert!(matches!(RawCommand::decode(&[0; 37]), Err(DecodeError::TooManyElements { .. })));
        assert_eq!(RawCommand::decode(&[0; 2]).unwrap().cmd(), &[0]);
    }

    #[test]
    fn serde_round_trip_of_fields() {
        let r = RawCommand::new(&[1, -2, 3]).unwrap();
        let json = serde_json::to_string(&r).unwrap();
        assert_eq!(json, r#"{"cmd":[1,-2,3]}"#);
        assert_eq!(serde_json::from_str::<RawCommand>(&json).unwrap(), r);
        assert!(serde_json::from_str::<RawCommand>(r#"{"cmd":[9000]}"#).is_err());
        let s = esc_status();
        assert_eq!(serde_json::from_str::<EscStatus>(&serde_json::to_string(&s).unwrap()).unwrap(), s);
    }

    /// Frames pydronecan makes from the DSDL in [`EscSimAnswered`]'s documentation.
    #[test]
    fn esc_sim_answered_encodes_as_pydronecan_does() {
        for (tid, answered, want) in
            [(17, 0b11_1101, "1051FE14#89E80000C3"), (31, (1 << 20) - 1, "1051FE14#FFFFFF80C3")]
        {
            let m = Message::EscSimAnswered(EscSimAnswered { command_transfer_id: tid, answered });
            let t = crate::frame::OutgoingTransfer::new(&m, 16, 20, 3).unwrap();
            let frames: Vec<String> = t.frames().map(|f| f.to_string()).collect();
            assert_eq!(frames, [want]);
            assert_eq!(Message::decode(MessageKind::EscSimAnswered, t.payload.as_bytes()).unwrap(), m);
        }
        let m = EscSimAnswered { command_transfer_id: 32, answered: 0 };
        assert!(matches!(m.encode(), Err(EncodeError::OutOfRange { field: "command_transfer_id", .. })));
        let m = EscSimAnswered { command_transfer_id: 0, answered: 1 << 20 };
        assert!(matches!(m.encode(), Err(EncodeError::OutOfRange { field: "answered", .. })));
        assert!(matches!(EscSimAnswered::decode(&[0; 3]), Err(DecodeError::WrongLength { expected: 4, .. })));
    }

    proptest! {
        #[test]
        fn raw_command_round_trips(r in raw_command_strategy()) {
            let p = r.encode();
            prop_assert_eq!(p.as_bytes().len(), (r.cmd().len() * 14).div_ceil(8));
            prop_assert_eq!(RawCommand::decode(p.as_bytes()).unwrap(), r);
        }

        #[test]
        fn esc_status_round_trips(s in esc_status_strategy()) {
            let p = s.encode().unwrap();
            prop_assert_eq!(p.as_bytes().len(), 14);
            prop_assert_eq!(EscStatus::decode(p.as_bytes()).unwrap(), s);
        }

        #[test]
        fn node_status_round_trips(n in node_status_strategy()) {
            let p = n.encode().unwrap();
            prop_assert_eq!(NodeStatus::decode(p.as_bytes()).unwrap(), n);
        }
    }
}
