//! Fixed-layout samples that the roles exchange over iceoryx2.
//!
//! Layout rules, checked at compile time below each type:
//! - `#[repr(C)]`, `Copy`, fixed arrays sized by [`MAX_ROTORS`], no pointers;
//! - every byte belongs to a named field (explicit `_pad`), so a sample compares and records
//!   bit for bit and never carries uninitialised padding;
//! - a versioned iceoryx2 type name (`hil/<Type>/vN`). The default type name is the Rust module
//!   path, which would differ between crates and make `open` fail with `IncompatibleTypes`.
//!   Change a layout, bump `vN` and the size assert together.
//!
//! Enumerations are carried as `u32` codes (a sample comes from another process: an enum with
//! an out-of-range discriminant would be undefined behaviour). Use the `TryFrom<u32>` impls.

use core::fmt::Debug;

#[cfg(feature = "bus")]
use iceoryx2::prelude::ZeroCopySend;

pub use control::{ControlSample, LatencyProbe, control_kind};
pub use esc::{EscCommand, EscTelemetry, bridge_state};
pub use estimate::DisturbanceEstimate;
pub use fault::{FaultCommand, OperatorCommand, fault_kind};
pub use mode::{MODE_INVALID, Mode, Model};
pub use plant::{PLANT_CRASHED, PLANT_ESC_IN_LOOP, PLANT_LANDED, PlantSample};
pub use verdict::{SafetyVerdict, verdict_model_valid, verdict_reason};

/// What a sample must be to travel: with the `bus` feature, iceoryx2's zero-copy contract.
#[cfg(feature = "bus")]
pub use iceoryx2::prelude::ZeroCopySend as Shareable;
/// What a sample must be to travel: without the `bus` feature, nothing more.
#[cfg(not(feature = "bus"))]
pub trait Shareable {}
#[cfg(not(feature = "bus"))]
impl<T> Shareable for T {}

/// Which role published a sample (`SampleHeader::source`).
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Role {
    Orchestrator = 1,
    Plant = 2,
    Observer = 3,
    Monitor = 4,
    FaultInjector = 5,
    CanBridge = 6,
    EscSim = 7,
    Recorder = 8,
    /// `bench inject` from an operator's terminal.
    Operator = 9,
    /// Benchmarks and tests.
    Tool = 10,
    /// `bench watch`: the live console.
    Watcher = 11,
    /// The Foxglove WebSocket server of `bench run --foxglove`.
    Foxglove = 12,
    /// The Zenoh gateway of `bench run --zenoh` (`bench gateway`).
    Gateway = 13,
}

impl Role {
    pub const ALL: [Role; 13] = [
        Role::Orchestrator,
        Role::Plant,
        Role::Observer,
        Role::Monitor,
        Role::FaultInjector,
        Role::CanBridge,
        Role::EscSim,
        Role::Recorder,
        Role::Operator,
        Role::Tool,
        Role::Watcher,
        Role::Foxglove,
        Role::Gateway,
    ];

    /// Name used for the iceoryx2 node and in logs.
    pub const fn as_str(self) -> &'static str {
        match self {
            Role::Orchestrator => "orchestrator",
            Role::Plant => "plant",
            Role::Observer => "observer",
            Role::Monitor => "monitor",
            Role::FaultInjector => "fault-injector",
            Role::CanBridge => "can-bridge",
            Role::EscSim => "esc-sim",
            Role::Recorder => "recorder",
            Role::Operator => "operator",
            Role::Tool => "tool",
            Role::Watcher => "watcher",
            Role::Foxglove => "foxglove",
            Role::Gateway => "gateway",
        }
    }

    /// Bit of this role in a role mask (ready sets and the like).
    pub const fn bit(self) -> u32 {
        1 << (self as u32)
    }
}

impl core::fmt::Display for Role {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl TryFrom<u32> for Role {
    type Error = u32;
    fn try_from(v: u32) -> Result<Self, u32> {
        Role::ALL.iter().copied().find(|r| *r as u32 == v).ok_or(v)
    }
}

/// Common header of every sample.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, bytemuck::Pod, bytemuck::Zeroable)]
#[cfg_attr(feature = "bus", derive(ZeroCopySend), type_name("hil/SampleHeader/v1"))]
pub struct SampleHeader {
    /// Plant cycle index this sample belongs to (for a [`FaultCommand`]: the cycle to apply at).
    pub cycle: u64,
    /// Simulated time of that cycle, ns.
    pub t_sim_ns: u64,
    /// CLOCK_MONOTONIC at publish, ns; stamped by the bus. Same clock in every process.
    pub t_pub_ns: u64,
    /// [`Role`] code of the publisher; stamped by the bus.
    pub source: u32,
    /// `HEADER_*` bits.
    pub flags: u32,
}
const _: () = assert!(size_of::<SampleHeader>() == 32 && align_of::<SampleHeader>() == 8);

/// Last sample of a run on this topic: the subscriber may finish once it has processed it.
pub const HEADER_FINAL: u32 = 1 << 0;
/// HIL spin-up before cycle 0: the airframe is held while the motors come up to speed.
pub const HEADER_PREROLL: u32 = 1 << 1;

impl SampleHeader {
    pub const fn new(cycle: u64, t_sim_ns: u64) -> Self {
        Self { cycle, t_sim_ns, t_pub_ns: 0, source: 0, flags: 0 }
    }
    pub const fn is_final(&self) -> bool {
        self.flags & HEADER_FINAL != 0
    }
}

/// A sample type that has its own iceoryx2 publish-subscribe service.
pub trait Topic: Copy + Debug + Default + Shareable + 'static {
    /// iceoryx2 service name. The paired wake-up event service uses the same name.
    const SERVICE: &'static str;
    /// The versioned layout name (as iceoryx2's `type_name`): what a byte copy of the sample
    /// is, off the host (the Zenoh gateway's encoding).
    const TYPE_NAME: &'static str;
    /// Publishers this topic allows (the service is created with this limit).
    const MAX_PUBLISHERS: usize = 2;
    /// Subscribers this topic allows (roles + recorder + spare for tools).
    const MAX_SUBSCRIBERS: usize = 8;

    fn header(&self) -> &SampleHeader;
    fn header_mut(&mut self) -> &mut SampleHeader;
    /// False when any floating-point field is NaN or infinite (samples are input, so is NaN).
    fn is_finite(&self) -> bool;
}

fn finite(values: &[f64]) -> bool {
    values.iter().all(|v| v.is_finite())
}

macro_rules! impl_header {
    () => {
        fn header(&self) -> &SampleHeader {
            &self.header
        }
        fn header_mut(&mut self) -> &mut SampleHeader {
            &mut self.header
        }
    };
}

// After `impl_header!`: macro_rules are visible only below their definition.
mod control;
mod esc;
mod estimate;
mod fault;
mod mode;
mod plant;
mod verdict;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::scenario::{FaultKind, SensorChannel};

    #[cfg(feature = "bus")]
    #[test]
    fn type_names_are_versioned() {
        // `type_name` is an `unsafe fn` because of what implementors promise; calling it only
        // reads a `&'static str`.
        #[allow(unsafe_code)]
        let names = unsafe {
            [
                <PlantSample as ZeroCopySend>::type_name(),
                <DisturbanceEstimate as ZeroCopySend>::type_name(),
                <SafetyVerdict as ZeroCopySend>::type_name(),
                <FaultCommand as ZeroCopySend>::type_name(),
                <EscCommand as ZeroCopySend>::type_name(),
                <EscTelemetry as ZeroCopySend>::type_name(),
                <ControlSample as ZeroCopySend>::type_name(),
                <LatencyProbe as ZeroCopySend>::type_name(),
            ]
        };
        // TYPE_NAME says the same off the host.
        let consts = [
            PlantSample::TYPE_NAME,
            DisturbanceEstimate::TYPE_NAME,
            SafetyVerdict::TYPE_NAME,
            FaultCommand::TYPE_NAME,
            EscCommand::TYPE_NAME,
            EscTelemetry::TYPE_NAME,
            ControlSample::TYPE_NAME,
            LatencyProbe::TYPE_NAME,
        ];
        assert_eq!(names, consts);
        for n in names {
            let version = n.rsplit_once("/v").map(|(_, v)| v).unwrap_or("");
            assert!(n.starts_with("hil/") && !version.is_empty() && version.bytes().all(|b| b.is_ascii_digit()), "{n}");
        }
    }

    #[test]
    fn codes_round_trip() {
        for r in Role::ALL {
            assert_eq!(Role::try_from(r as u32), Ok(r));
        }
        assert_eq!(Role::try_from(0), Err(0));
        for m in [Mode::M1, Mode::M2, Mode::M3, Mode::Land] {
            assert_eq!(Mode::from_code(m.code()), Some(m));
        }
        assert_eq!(Mode::from_code(MODE_INVALID), None);
        assert_eq!(Mode::from_code(9), None);
    }

    #[test]
    fn fault_commands_round_trip() {
        let kinds = [
            FaultKind::Rotor { rotor: 3, efficiency: 0.4 },
            FaultKind::Payload { mass_kg: 0.1, offset_m: [0.1, 0.0, 0.05], attach: true },
            FaultKind::Battery { drain_per_s: 0.02, min_scale: 0.5 },
            FaultKind::Wind { velocity_mps: [3.0, 0.0, 0.0], gust_mps: 1.0, gust_tau_s: 2.0 },
            FaultKind::Sensor { channel: SensorChannel::Pitch, bias: 0.01, noise_scale: 2.0 },
            FaultKind::Disturbance { force_n: [0.0, 0.0, -1.0], torque_nm: [0.1, 0.0, 0.0] },
            FaultKind::EscNoise { rotor: 4, rpm_sigma: 250.0 },
            FaultKind::EscThermal { rotor: 2, heat_w: 60.0 },
            FaultKind::EscStall { rotor: 1, stalled: true },
            FaultKind::EscStall { rotor: 1, stalled: false },
            FaultKind::EscWrong { rotor: 6, rpm_scale: 0.8, rpm_bias: -100.0, current_scale: 1.5, current_bias: 2.0 },
            FaultKind::EscStuck { rotor: 3, stuck: true },
        ];
        for k in kinds {
            assert_eq!(FaultCommand::from_kind(7, &k).to_kind(6), Ok(k));
        }
        let mut bad = FaultCommand::from_kind(7, &kinds[0]);
        bad.index = 9;
        assert!(bad.to_kind(6).expect_err("rotor 9").contains("rotor"));
        bad.values[0] = f64::NAN;
        assert!(bad.to_kind(6).is_err());
        let mut flag = FaultCommand::from_kind(7, &FaultKind::EscStuck { rotor: 3, stuck: true });
        flag.values[0] = 0.5;
        assert!(flag.to_kind(6).expect_err("flag").contains("neither 0 nor 1"));
        bad.kind = 99;
        bad.values[0] = 0.0;
        assert!(bad.to_kind(6).expect_err("kind").contains("99"));
    }

    #[test]
    fn nan_is_detected() {
        let mut s = PlantSample::default();
        assert!(s.is_finite());
        s.f_actual[7] = f64::NAN;
        assert!(!s.is_finite());
    }
}
