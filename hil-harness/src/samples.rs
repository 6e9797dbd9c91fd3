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

use iceoryx2::prelude::ZeroCopySend;

use crate::MAX_ROTORS;
use crate::scenario::{FaultKind, SensorChannel, validate_fault};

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
}

impl Role {
    pub const ALL: [Role; 10] = [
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

/// Flight / safety mode code used in [`PlantSample::mode`] and [`SafetyVerdict::mode`].
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FlightMode {
    /// Only valid in a verdict: the monitor could not decide (stale or NaN input).
    Invalid = 0,
    /// 4-DoF control.
    M1 = 1,
    /// 3-DoF, yaw given up.
    M2 = 2,
    /// 2-DoF, level only.
    M3 = 3,
    Land = 4,
}

impl TryFrom<u32> for FlightMode {
    type Error = u32;
    fn try_from(v: u32) -> Result<Self, u32> {
        match v {
            0 => Ok(FlightMode::Invalid),
            1 => Ok(FlightMode::M1),
            2 => Ok(FlightMode::M2),
            3 => Ok(FlightMode::M3),
            4 => Ok(FlightMode::Land),
            other => Err(other),
        }
    }
}

/// Common header of every sample.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("hil/SampleHeader/v1")]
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
pub trait Topic: Copy + Debug + Default + ZeroCopySend + 'static {
    /// iceoryx2 service name. The paired wake-up event service uses the same name.
    const SERVICE: &'static str;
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

/// `PlantSample::status` bit: the airframe hit the ground or left the envelope.
pub const PLANT_CRASHED: u32 = 1 << 0;
/// `PlantSample::status` bit: on the ground after a gentle touchdown.
pub const PLANT_LANDED: u32 = 1 << 2;
/// `PlantSample::status` bit: rotor thrust came from real ESC telemetry (HIL).
pub const PLANT_ESC_IN_LOOP: u32 = 1 << 1;

/// Published by the plant once per cycle, after integrating the step.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("hil/PlantSample/v1")]
pub struct PlantSample {
    pub header: SampleHeader,
    /// True position, NED, m.
    pub position_ned: [f64; 3],
    /// True velocity, NED, m/s.
    pub velocity_ned: [f64; 3],
    /// True attitude, quaternion body→NED, `[w, x, y, z]`.
    pub attitude: [f64; 4],
    /// True body rates `[p, q, r]`, rad/s.
    pub body_rates: [f64; 3],
    /// Measured outputs `y = [h, φ, θ, ψ]` (m, rad).
    pub y_meas: [f64; 4],
    /// Measured body rates `[p, q, r]`, rad/s.
    pub rates_meas: [f64; 3],
    /// Commanded `u = [thrust, τx, τy, τz]` (N, N·m).
    pub u_cmd: [f64; 4],
    /// Commanded rotor thrusts, N; entries past `n_rotors` are 0.
    pub f_cmd: [f64; MAX_ROTORS],
    /// Actual rotor thrusts after motor lag and faults, N.
    pub f_actual: [f64; MAX_ROTORS],
    pub n_rotors: u32,
    /// [`FlightMode`] code the controller flew this cycle.
    pub mode: u32,
    /// `PLANT_*` bits.
    pub status: u32,
    #[serde(skip)]
    pub _pad: u32,
}
const _: () = assert!(size_of::<PlantSample>() == 368 && align_of::<PlantSample>() == 8);

impl PlantSample {
    pub const fn crashed(&self) -> bool {
        self.status & PLANT_CRASHED != 0
    }
}

impl Topic for PlantSample {
    const SERVICE: &'static str = "hil/plant/state";
    impl_header!();
    fn is_finite(&self) -> bool {
        finite(&self.position_ned)
            && finite(&self.velocity_ned)
            && finite(&self.attitude)
            && finite(&self.body_rates)
            && finite(&self.y_meas)
            && finite(&self.rates_meas)
            && finite(&self.u_cmd)
            && finite(&self.f_cmd)
            && finite(&self.f_actual)
    }
}

/// Published by the observer for every plant cycle.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("hil/DisturbanceEstimate/v2")]
pub struct DisturbanceEstimate {
    pub header: SampleHeader,
    /// `d̂ = [m g + d_u, −d_τ]` (N, N·m).
    pub d_hat: [f64; 4],
    /// Covariance `P_dd`, 4×4 row-major.
    pub p_dd: [f64; 16],
    /// Plant cycle of the measurement the estimate used (older than `header.cycle` when the
    /// estimate is delayed).
    pub measured_cycle: u64,
    /// Non-zero once the filter has converged and its inputs were fresh.
    pub valid: u32,
    #[serde(skip)]
    pub _pad: u32,
}
const _: () = assert!(size_of::<DisturbanceEstimate>() == 208 && align_of::<DisturbanceEstimate>() == 8);

impl Topic for DisturbanceEstimate {
    const SERVICE: &'static str = "hil/observer/estimate";
    impl_header!();
    fn is_finite(&self) -> bool {
        finite(&self.d_hat) && finite(&self.p_dd)
    }
}

/// `SafetyVerdict::reason` codes.
pub mod verdict_reason {
    pub const OK: u32 = 0;
    pub const STALE_ESTIMATE: u32 = 1;
    pub const NAN_INPUT: u32 = 2;
    pub const ESTIMATE_INVALID: u32 = 3;
    /// A mode change is pending but the dwell time has not passed.
    pub const DWELL_HOLD: u32 = 4;
    pub const NO_SAFE_MODEL: u32 = 5;
}

/// `SafetyVerdict::valid` bit for model `i` (0 = M1, 1 = M2, 2 = M3).
pub const fn verdict_model_valid(i: usize) -> u32 {
    1 << i
}

/// Published by the monitor for every plant cycle. Index `i` of each array is model M(i+1).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("hil/SafetyVerdict/v1")]
pub struct SafetyVerdict {
    pub header: SampleHeader,
    /// ACAI ρ(d̂, ∂Ω).
    pub rho: [f64; 3],
    /// ρ(u_c), the largest ρ of each model.
    pub rho_max: [f64; 3],
    /// Degree of controllability σ ∈ [0, 1].
    pub sigma: [f64; 3],
    /// Safety measure s; safe when s ≥ 0.
    pub s: [f64; 3],
    /// Confidence lower bound of s from `ρ(d̂) − k·√λmax(P_dd)`.
    pub s_lower: [f64; 3],
    /// [`FlightMode`] code; `0` means the verdict itself is invalid.
    pub mode: u32,
    /// `verdict_model_valid(i)` bits.
    pub valid: u32,
    /// `verdict_reason::*` code.
    pub reason: u32,
    #[serde(skip)]
    pub _pad: u32,
}
const _: () = assert!(size_of::<SafetyVerdict>() == 168 && align_of::<SafetyVerdict>() == 8);

impl Topic for SafetyVerdict {
    const SERVICE: &'static str = "hil/monitor/verdict";
    impl_header!();
    fn is_finite(&self) -> bool {
        finite(&self.rho) && finite(&self.rho_max) && finite(&self.sigma) && finite(&self.s) && finite(&self.s_lower)
    }
}

/// `FaultCommand::kind` codes, one per [`crate::scenario::FaultKind`] variant; see
/// [`FaultCommand::from_kind`] for what `index` and `values` carry.
pub mod fault_kind {
    pub const ROTOR: u32 = 1;
    pub const PAYLOAD: u32 = 2;
    pub const BATTERY: u32 = 3;
    pub const WIND: u32 = 4;
    pub const SENSOR: u32 = 5;
    pub const DISTURBANCE: u32 = 6;
    pub const ESC_NOISE: u32 = 7;
}

/// A fault to apply at `header.cycle` (the plant applies it at the start of that cycle).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("hil/FaultCommand/v1")]
pub struct FaultCommand {
    pub header: SampleHeader,
    /// `fault_kind::*` code.
    pub kind: u32,
    /// Rotor or sensor index, if the kind has one.
    pub index: u32,
    pub values: [f64; 6],
}
const _: () = assert!(size_of::<FaultCommand>() == 88 && align_of::<FaultCommand>() == 8);

impl FaultCommand {
    /// Encode a fault to apply at `cycle`.
    pub fn from_kind(cycle: u64, kind: &FaultKind) -> Self {
        let mut c = FaultCommand { header: SampleHeader::new(cycle, 0), ..Default::default() };
        match *kind {
            FaultKind::Rotor { rotor, efficiency } => {
                c.kind = fault_kind::ROTOR;
                c.index = rotor as u32;
                c.values[0] = efficiency;
            }
            FaultKind::Payload { mass_kg, offset_m, attach } => {
                c.kind = fault_kind::PAYLOAD;
                c.index = u32::from(attach);
                c.values[0] = mass_kg;
                c.values[1..4].copy_from_slice(&offset_m);
            }
            FaultKind::Battery { drain_per_s, min_scale } => {
                c.kind = fault_kind::BATTERY;
                c.values[0] = drain_per_s;
                c.values[1] = min_scale;
            }
            FaultKind::Wind { velocity_mps, gust_mps, gust_tau_s } => {
                c.kind = fault_kind::WIND;
                c.values[..3].copy_from_slice(&velocity_mps);
                c.values[3] = gust_mps;
                c.values[4] = gust_tau_s;
            }
            FaultKind::Sensor { channel, bias, noise_scale } => {
                c.kind = fault_kind::SENSOR;
                c.index = channel.index() as u32;
                c.values[0] = bias;
                c.values[1] = noise_scale;
            }
            FaultKind::EscNoise { rotor, rpm_sigma } => {
                c.kind = fault_kind::ESC_NOISE;
                c.index = rotor as u32;
                c.values[0] = rpm_sigma;
            }
            FaultKind::Disturbance { force_n, torque_nm } => {
                c.kind = fault_kind::DISTURBANCE;
                c.values[..3].copy_from_slice(&force_n);
                c.values[3..6].copy_from_slice(&torque_nm);
            }
        }
        c
    }

    /// Decode, checking the values as a scenario file would be checked. A sample is input
    /// from another process: a bad one is an error naming what is wrong, never applied.
    pub fn to_kind(&self, n_rotors: usize) -> Result<FaultKind, String> {
        if !self.is_finite() {
            return Err(format!("fault command for cycle {} has non-finite values", self.header.cycle));
        }
        let v = &self.values;
        let v3 = |i: usize| [v[i], v[i + 1], v[i + 2]];
        let kind = match self.kind {
            fault_kind::ROTOR => FaultKind::Rotor { rotor: self.index as usize, efficiency: v[0] },
            fault_kind::PAYLOAD => FaultKind::Payload { mass_kg: v[0], offset_m: v3(1), attach: self.index != 0 },
            fault_kind::BATTERY => FaultKind::Battery { drain_per_s: v[0], min_scale: v[1] },
            fault_kind::WIND => FaultKind::Wind { velocity_mps: v3(0), gust_mps: v[3], gust_tau_s: v[4] },
            fault_kind::SENSOR => {
                let channel = match self.index {
                    0 => SensorChannel::Altitude,
                    1 => SensorChannel::Roll,
                    2 => SensorChannel::Pitch,
                    3 => SensorChannel::Yaw,
                    i => return Err(format!("fault command: sensor channel {i} unknown")),
                };
                FaultKind::Sensor { channel, bias: v[0], noise_scale: v[1] }
            }
            fault_kind::DISTURBANCE => FaultKind::Disturbance { force_n: v3(0), torque_nm: v3(3) },
            fault_kind::ESC_NOISE => FaultKind::EscNoise { rotor: self.index as usize, rpm_sigma: v[0] },
            k => return Err(format!("fault command: unknown kind code {k}")),
        };
        validate_fault(&kind, n_rotors).map_err(|(field, msg)| format!("fault command: {field}: {msg}"))?;
        Ok(kind)
    }
}

impl Topic for FaultCommand {
    const SERVICE: &'static str = "hil/faults/command";
    // fault-injector (scenario) and `bench inject` (operator) at once, plus spares.
    const MAX_PUBLISHERS: usize = 4;
    impl_header!();
    fn is_finite(&self) -> bool {
        finite(&self.values)
    }
}

/// `bench inject` → fault injector: a fault to apply as soon as possible. The injector
/// stamps it with the plant's next cycle and publishes it as a [`FaultCommand`].
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("hil/OperatorCommand/v1")]
pub struct OperatorCommand {
    pub fault: FaultCommand,
}
const _: () = assert!(size_of::<OperatorCommand>() == 88 && align_of::<OperatorCommand>() == 8);

impl Topic for OperatorCommand {
    const SERVICE: &'static str = "hil/operator/command";
    const MAX_PUBLISHERS: usize = 8;
    fn header(&self) -> &SampleHeader {
        &self.fault.header
    }
    fn header_mut(&mut self) -> &mut SampleHeader {
        &mut self.fault.header
    }
    fn is_finite(&self) -> bool {
        self.fault.is_finite()
    }
}

/// Plant (controller) → can-bridge: rotor commands of one cycle.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("hil/EscCommand/v2")]
pub struct EscCommand {
    pub header: SampleHeader,
    /// Thrust per rotor as a fraction of its maximum, [0, 1] (for logs).
    pub throttle: [f64; MAX_ROTORS],
    /// Commanded thrust per rotor, N: the bridge maps it through the rotor's
    /// `thrust_to_command` curve to a RawCommand.
    pub thrust_n: [f64; MAX_ROTORS],
    /// Counts every command of the run, spin-up included; telemetry echoes it.
    pub seq: u64,
    /// Non-zero when the controller asks for armed ESCs; the bridge owns the interlock.
    pub armed: u32,
    pub n_rotors: u32,
}
const _: () = assert!(size_of::<EscCommand>() == 176 && align_of::<EscCommand>() == 8);

impl Topic for EscCommand {
    const SERVICE: &'static str = "hil/esc/command";
    impl_header!();
    fn is_finite(&self) -> bool {
        finite(&self.throttle) && finite(&self.thrust_n)
    }
}

/// `EscTelemetry::bridge_state` codes (the bridge's interlock).
pub mod bridge_state {
    pub const DISARMED: u32 = 0;
    pub const ARMED: u32 = 1;
    /// Sending zero commands before stopping (or disarming).
    pub const ZERO_HOLD: u32 = 2;
    /// Latched off after a fault; restart the bridge to arm again.
    pub const STOPPED: u32 = 3;
}

/// can-bridge → plant: ESC Status of every rotor (index = rotor), as of `header.t_pub_ns`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("hil/EscTelemetry/v2")]
pub struct EscTelemetry {
    pub header: SampleHeader,
    pub rpm: [f64; MAX_ROTORS],
    pub voltage: [f64; MAX_ROTORS],
    pub current: [f64; MAX_ROTORS],
    /// °C.
    pub temperature: [f64; MAX_ROTORS],
    /// DroneCAN error counts per ESC.
    pub error_count: [u32; MAX_ROTORS],
    /// `EscCommand::seq` of the last command sent before this telemetry was complete.
    pub command_seq: u64,
    /// Bit i set: rotor i's ESC node is alive and its Status is within the timeout.
    pub online: u32,
    /// Bit i set: rotor i's Status arrived after command `command_seq` was sent.
    pub fresh: u32,
    /// `bridge_state::*` code.
    pub bridge_state: u32,
    pub n_rotors: u32,
}
const _: () = assert!(size_of::<EscTelemetry>() == 344 && align_of::<EscTelemetry>() == 8);

impl Topic for EscTelemetry {
    const SERVICE: &'static str = "hil/esc/telemetry";
    impl_header!();
    fn is_finite(&self) -> bool {
        finite(&self.rpm) && finite(&self.voltage) && finite(&self.current) && finite(&self.temperature)
    }
}

/// `ControlSample::kind` codes.
pub mod control_kind {
    /// Role → orchestrator: all my subscribers and publishers exist.
    pub const READY: u32 = 1;
    /// Orchestrator → roles: every role is ready, cycle 0 may start. `value` = cycles to run
    /// (0 = until stopped).
    pub const START: u32 = 2;
    /// Orchestrator → roles: stop after cycle `value` (`u64::MAX` = now). `code` = reason.
    pub const STOP: u32 = 3;
    /// Role → orchestrator: leaving, `code` = exit code, `value` = last cycle processed.
    pub const EXITING: u32 = 4;
}

/// Run control: ready/start/stop handshake between the orchestrator and the roles. Events
/// alone can't say *who* is ready, and a sample is kept in the subscriber's queue, so nobody
/// misses a Start that came while it was busy.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("hil/ControlSample/v1")]
pub struct ControlSample {
    pub header: SampleHeader,
    /// `control_kind::*` code.
    pub kind: u32,
    /// [`Role`] code the message is about (normally the sender).
    pub role: u32,
    /// OS process id of the sender.
    pub pid: u32,
    pub code: u32,
    pub value: u64,
}
const _: () = assert!(size_of::<ControlSample>() == 56 && align_of::<ControlSample>() == 8);

impl Topic for ControlSample {
    const SERVICE: &'static str = "hil/run/control";
    const MAX_PUBLISHERS: usize = 16;
    const MAX_SUBSCRIBERS: usize = 16;
    impl_header!();
    fn is_finite(&self) -> bool {
        true
    }
}

/// 256-byte probe for bus latency benchmarks and self-tests (`bench` bus check).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("hil/LatencyProbe/v1")]
pub struct LatencyProbe {
    pub header: SampleHeader,
    pub payload: [u64; 28],
}
const _: () = assert!(size_of::<LatencyProbe>() == 256 && align_of::<LatencyProbe>() == 8);

impl Topic for LatencyProbe {
    const SERVICE: &'static str = "hil/tool/probe";
    impl_header!();
    fn is_finite(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        assert_eq!(FlightMode::try_from(4), Ok(FlightMode::Land));
        assert_eq!(FlightMode::try_from(9), Err(9));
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
        ];
        for k in kinds {
            assert_eq!(FaultCommand::from_kind(7, &k).to_kind(6), Ok(k));
        }
        let mut bad = FaultCommand::from_kind(7, &kinds[0]);
        bad.index = 9;
        assert!(bad.to_kind(6).expect_err("rotor 9").contains("rotor"));
        bad.values[0] = f64::NAN;
        assert!(bad.to_kind(6).is_err());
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
