//! Faults: the injector's cycle-stamped commands and the operator's requests.

#[cfg(feature = "bus")]
use iceoryx2::prelude::ZeroCopySend;

use super::{SampleHeader, Topic, finite};
use crate::config::scenario::{FaultKind, SensorChannel, validate_fault};

/// `FaultCommand::kind` codes, one per [`crate::config::scenario::FaultKind`] variant; see
/// [`FaultCommand::from_kind`] for what `index` and `values` carry.
pub mod fault_kind {
    pub const ROTOR: u32 = 1;
    pub const PAYLOAD: u32 = 2;
    pub const BATTERY: u32 = 3;
    pub const WIND: u32 = 4;
    pub const SENSOR: u32 = 5;
    pub const DISTURBANCE: u32 = 6;
    pub const ESC_NOISE: u32 = 7;
    pub const ESC_THERMAL: u32 = 8;
    pub const ESC_STALL: u32 = 9;
    pub const ESC_WRONG: u32 = 10;
    pub const ESC_STUCK: u32 = 11;

    /// Kinds only virtual ESCs act on (they need a `[can]` table).
    pub fn acts_on_escs(code: u32) -> bool {
        (ESC_NOISE..=ESC_STUCK).contains(&code)
    }
}

/// A fault to apply at `header.cycle` (the plant applies it at the start of that cycle).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, bytemuck::Pod, bytemuck::Zeroable)]
#[cfg_attr(feature = "bus", derive(ZeroCopySend), type_name("hil/FaultCommand/v1"))]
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
            FaultKind::EscThermal { rotor, heat_w } => {
                c.kind = fault_kind::ESC_THERMAL;
                c.index = rotor as u32;
                c.values[0] = heat_w;
            }
            FaultKind::EscStall { rotor, stalled } => {
                c.kind = fault_kind::ESC_STALL;
                c.index = rotor as u32;
                c.values[0] = f64::from(u8::from(stalled));
            }
            FaultKind::EscWrong { rotor, rpm_scale, rpm_bias, current_scale, current_bias } => {
                c.kind = fault_kind::ESC_WRONG;
                c.index = rotor as u32;
                c.values[..4].copy_from_slice(&[rpm_scale, rpm_bias, current_scale, current_bias]);
            }
            FaultKind::EscStuck { rotor, stuck } => {
                c.kind = fault_kind::ESC_STUCK;
                c.index = rotor as u32;
                c.values[0] = f64::from(u8::from(stuck));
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
        let flag = |x: f64| match x {
            0.0 => Ok(false),
            1.0 => Ok(true),
            _ => Err(format!("fault command for cycle {}: flag {x} is neither 0 nor 1", self.header.cycle)),
        };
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
            fault_kind::ESC_THERMAL => FaultKind::EscThermal { rotor: self.index as usize, heat_w: v[0] },
            fault_kind::ESC_STALL => FaultKind::EscStall { rotor: self.index as usize, stalled: flag(v[0])? },
            fault_kind::ESC_WRONG => FaultKind::EscWrong {
                rotor: self.index as usize,
                rpm_scale: v[0],
                rpm_bias: v[1],
                current_scale: v[2],
                current_bias: v[3],
            },
            fault_kind::ESC_STUCK => FaultKind::EscStuck { rotor: self.index as usize, stuck: flag(v[0])? },
            k => return Err(format!("fault command: unknown kind code {k}")),
        };
        validate_fault(&kind, n_rotors).map_err(|(field, msg)| format!("fault command: {field}: {msg}"))?;
        Ok(kind)
    }
}

impl Topic for FaultCommand {
    const SERVICE: &'static str = "hil/faults/command";
    const TYPE_NAME: &'static str = "hil/FaultCommand/v1";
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
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
#[cfg_attr(feature = "bus", derive(ZeroCopySend), type_name("hil/OperatorCommand/v1"))]
pub struct OperatorCommand {
    pub fault: FaultCommand,
}
const _: () = assert!(size_of::<OperatorCommand>() == 88 && align_of::<OperatorCommand>() == 8);

impl Topic for OperatorCommand {
    const SERVICE: &'static str = "hil/operator/command";
    const TYPE_NAME: &'static str = "hil/OperatorCommand/v1";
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
