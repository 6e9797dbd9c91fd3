//! The UDRAL ESC service (reg.udral.service.actuator.esc): the group's setpoint array and
//! readiness, and each drive's feedback, status, power and dynamics, as plain structs.
//! Unknown floats are NaN, as UDRAL says; nothing here turns them into numbers.

use canadensis_data_types::reg::udral::physics::dynamics::rotation::planar_ts_0_1::PlanarTs;
use canadensis_data_types::reg::udral::physics::electricity::power_ts_0_1::PowerTs;
use canadensis_data_types::reg::udral::service::actuator::common::feedback_0_1::Feedback as CFeedback;
use canadensis_data_types::reg::udral::service::actuator::common::sp;
use canadensis_data_types::reg::udral::service::actuator::common::status_0_1::Status as CStatus;
use canadensis_data_types::reg::udral::service::common::readiness_0_1::Readiness as CReadiness;
use half::f16;

use crate::{DecodeError, EncodeError, decode, encode};

/// Drives a setpoint array can address (sp.Vector31).
pub const MAX_DRIVES: usize = 31;
/// UDRAL's CONTROL_TIMEOUT: a drive without readiness or setpoint for this long stops.
pub const CONTROL_TIMEOUT_S: f64 = 1.0;

/// reg.udral.service.common.Readiness.0.1.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Readiness {
    Sleep,
    Standby,
    Engaged,
}

impl Readiness {
    pub fn code(self) -> u8 {
        match self {
            Readiness::Sleep => CReadiness::SLEEP,
            Readiness::Standby => CReadiness::STANDBY,
            Readiness::Engaged => CReadiness::ENGAGED,
        }
    }

    /// 1 is invalid; UDRAL says to read it as SLEEP or STANDBY: STANDBY here (the safe one
    /// that keeps the drive on the bus).
    pub fn from_code(v: u8) -> Readiness {
        match v & 3 {
            0 => Readiness::Sleep,
            3 => Readiness::Engaged,
            _ => Readiness::Standby,
        }
    }

    pub fn encode(self) -> Vec<u8> {
        encode(&CReadiness { value: self.code() })
    }

    pub fn decode(payload: &[u8]) -> Result<Readiness, DecodeError> {
        let r: CReadiness = decode("reg.udral.service.common.Readiness.0.1", payload)?;
        Ok(Readiness::from_code(r.value))
    }

    pub fn name(self) -> &'static str {
        match self {
            Readiness::Sleep => "SLEEP",
            Readiness::Standby => "STANDBY",
            Readiness::Engaged => "ENGAGED",
        }
    }
}

/// The setpoint array (reg.udral.service.actuator.common.sp.Vector4/6/8/31): the smallest
/// that holds `values`; a drive past its end reads zero (implicit zero extension). float16 is
/// saturated: a value beyond ±65504 is refused here, not clamped.
pub fn encode_setpoint(values: &[f32]) -> Result<Vec<u8>, EncodeError> {
    if values.len() > MAX_DRIVES {
        return Err(EncodeError::Value { field: "setpoint", why: format!("{} drives, at most 31", values.len()) });
    }
    if let Some(v) = values.iter().find(|v| v.is_finite() && v.abs() > f16::MAX.to_f32()) {
        return Err(EncodeError::Value { field: "setpoint", why: format!("{v} is beyond float16's ±65504") });
    }
    let h = |i: usize| values.get(i).map_or(f16::ZERO, |v| f16::from_f32(*v));
    Ok(match values.len() {
        0..=4 => encode(&sp::vector4_0_1::Vector4 { value: std::array::from_fn(h) }),
        5..=6 => encode(&sp::vector6_0_1::Vector6 { value: std::array::from_fn(h) }),
        7..=8 => encode(&sp::vector8_0_1::Vector8 { value: std::array::from_fn(h) }),
        _ => encode(&sp::vector31_0_1::Vector31 { value: std::array::from_fn(h) }),
    })
}

/// Every setpoint of an array of any of the sp.Vector types (they share one layout).
pub fn decode_setpoint(payload: &[u8]) -> Vec<f32> {
    payload.chunks_exact(2).take(MAX_DRIVES).map(|b| f16::from_le_bytes([b[0], b[1]]).to_f32()).collect()
}

/// reg.udral.service.actuator.common.Feedback.0.1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Feedback {
    pub readiness: Readiness,
    /// uavcan.node.Health: 0 nominal, 1 advisory, 2 caution, 3 warning.
    pub health: u8,
    /// The demand (setpoint applied) as a percentage of the maximum; negative: reverse.
    pub demand_factor_pct: i8,
}

impl Feedback {
    pub fn decode(payload: &[u8]) -> Result<Feedback, DecodeError> {
        let f: CFeedback = decode("reg.udral.service.actuator.common.Feedback.0.1", payload)?;
        Ok(Feedback {
            readiness: Readiness::from_code(f.heartbeat.readiness.value),
            health: f.heartbeat.health.value,
            demand_factor_pct: f.demand_factor_pct,
        })
    }

    pub fn encode(&self) -> Vec<u8> {
        use canadensis_data_types::reg::udral::service::common::heartbeat_0_1::Heartbeat;
        use canadensis_data_types::uavcan::node::health_1_0::Health;
        encode(&CFeedback {
            heartbeat: Heartbeat {
                readiness: CReadiness { value: self.readiness.code() },
                health: Health { value: self.health },
            },
            demand_factor_pct: self.demand_factor_pct,
        })
    }
}

/// reg.udral.service.actuator.common.Status.0.1 (temperatures in kelvin, NaN: no sensor).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Status {
    pub motor_temperature_k: f32,
    pub controller_temperature_k: f32,
    pub error_count: u32,
    /// FaultFlags, bit 0 overload … bit 9 control mode, bit 15 other.
    pub fault_flags: u16,
}

impl Status {
    pub fn decode(payload: &[u8]) -> Result<Status, DecodeError> {
        let s: CStatus = decode("reg.udral.service.actuator.common.Status.0.1", payload)?;
        let f = &s.fault_flags;
        let bits = [
            f.overload,
            f.voltage,
            f.motor_temperature,
            f.controller_temperature,
            f.velocity,
            f.mechanical,
            f.vibration,
            f.configuration,
            f.control_mode,
        ];
        let mut flags = bits.iter().enumerate().fold(0u16, |a, (i, b)| a | (u16::from(*b) << i));
        flags |= u16::from(f.other) << 15;
        Ok(Status {
            motor_temperature_k: s.motor_temperature.kelvin,
            controller_temperature_k: s.controller_temperature.kelvin,
            error_count: s.error_count,
            fault_flags: flags,
        })
    }

    pub fn encode(&self) -> Vec<u8> {
        use canadensis_data_types::reg::udral::service::actuator::common::fault_flags_0_1::FaultFlags;
        use canadensis_data_types::uavcan::si::unit::temperature::scalar_1_0::Scalar;
        let b = |i: u32| self.fault_flags & (1 << i) != 0;
        encode(&CStatus {
            motor_temperature: Scalar { kelvin: self.motor_temperature_k },
            controller_temperature: Scalar { kelvin: self.controller_temperature_k },
            error_count: self.error_count,
            fault_flags: FaultFlags {
                overload: b(0),
                voltage: b(1),
                motor_temperature: b(2),
                controller_temperature: b(3),
                velocity: b(4),
                mechanical: b(5),
                vibration: b(6),
                configuration: b(7),
                control_mode: b(8),
                other: b(15),
            },
        })
    }
}

/// reg.udral.physics.electricity.PowerTs.0.1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Power {
    /// uavcan.time.SynchronizedTimestamp, µs; 0: unknown.
    pub timestamp_us: u64,
    pub current_a: f32,
    pub voltage_v: f32,
}

impl Power {
    pub fn decode(payload: &[u8]) -> Result<Power, DecodeError> {
        let p: PowerTs = decode("reg.udral.physics.electricity.PowerTs.0.1", payload)?;
        Ok(Power {
            timestamp_us: p.timestamp.microsecond,
            current_a: p.value.current.ampere,
            voltage_v: p.value.voltage.volt,
        })
    }

    pub fn encode(&self) -> Vec<u8> {
        use canadensis_data_types::reg::udral::physics::electricity::power_0_1::Power as CPower;
        use canadensis_data_types::uavcan::si::unit::{electric_current, voltage};
        use canadensis_data_types::uavcan::time::synchronized_timestamp_1_0::SynchronizedTimestamp;
        encode(&PowerTs {
            timestamp: SynchronizedTimestamp { microsecond: self.timestamp_us },
            value: CPower {
                current: electric_current::scalar_1_0::Scalar { ampere: self.current_a },
                voltage: voltage::scalar_1_0::Scalar { volt: self.voltage_v },
            },
        })
    }
}

/// reg.udral.physics.dynamics.rotation.PlanarTs.0.1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dynamics {
    pub timestamp_us: u64,
    pub angular_position_rad: f32,
    pub angular_velocity_rad_s: f32,
    pub angular_acceleration_rad_s2: f32,
    pub torque_nm: f32,
}

impl Dynamics {
    pub fn decode(payload: &[u8]) -> Result<Dynamics, DecodeError> {
        let d: PlanarTs = decode("reg.udral.physics.dynamics.rotation.PlanarTs.0.1", payload)?;
        let k = &d.value.kinematics;
        Ok(Dynamics {
            timestamp_us: d.timestamp.microsecond,
            angular_position_rad: k.angular_position.radian,
            angular_velocity_rad_s: k.angular_velocity.radian_per_second,
            angular_acceleration_rad_s2: k.angular_acceleration.radian_per_second_per_second,
            torque_nm: d.value.torque.newton_meter,
        })
    }

    pub fn encode(&self) -> Vec<u8> {
        use canadensis_data_types::reg::udral::physics::dynamics::rotation::planar_0_1::Planar;
        use canadensis_data_types::reg::udral::physics::kinematics::rotation::planar_0_1::Planar as Kin;
        use canadensis_data_types::uavcan::si::unit::{angle, angular_acceleration, angular_velocity, torque};
        use canadensis_data_types::uavcan::time::synchronized_timestamp_1_0::SynchronizedTimestamp;
        encode(&PlanarTs {
            timestamp: SynchronizedTimestamp { microsecond: self.timestamp_us },
            value: Planar {
                kinematics: Kin {
                    angular_position: angle::scalar_1_0::Scalar { radian: self.angular_position_rad },
                    angular_velocity: angular_velocity::scalar_1_0::Scalar {
                        radian_per_second: self.angular_velocity_rad_s,
                    },
                    angular_acceleration: angular_acceleration::scalar_1_0::Scalar {
                        radian_per_second_per_second: self.angular_acceleration_rad_s2,
                    },
                },
                torque: torque::scalar_1_0::Scalar { newton_meter: self.torque_nm },
            },
        })
    }
}

/// The largest payload of each drive subject (their extents: 63 bytes, single-frame on CAN FD).
pub const DRIVE_EXTENT: usize = 63;
/// The setpoint's extent (sp.* are delimited at 512 bytes).
pub const SETPOINT_EXTENT: usize = 512;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_setpoint_array_is_the_smallest_vector_and_reads_back() {
        let b = encode_setpoint(&[0.5, 0.25, 0.0]).expect("encodes");
        assert_eq!(b.len(), 8, "Vector4: four float16");
        assert_eq!(decode_setpoint(&b), vec![0.5, 0.25, 0.0, 0.0]);
        assert_eq!(encode_setpoint(&[0.0; 8]).expect("8").len(), 16);
        assert_eq!(encode_setpoint(&[0.0; 9]).expect("9").len(), 62);
        assert!(encode_setpoint(&[1e6]).is_err(), "refused, not saturated");
        assert!(encode_setpoint(&[0.0; 32]).is_err());
        assert!(decode_setpoint(&encode_setpoint(&[f32::NAN]).expect("nan"))[0].is_nan());
    }

    #[test]
    fn drive_messages_round_trip_with_nan_kept() {
        let s = Status {
            motor_temperature_k: f32::NAN,
            controller_temperature_k: 300.5,
            error_count: 7,
            fault_flags: 0x8005,
        };
        let d = Status::decode(&s.encode()).expect("status");
        assert!(d.motor_temperature_k.is_nan());
        assert_eq!((d.controller_temperature_k, d.error_count, d.fault_flags), (300.5, 7, 0x8005));
        let f = Feedback { readiness: Readiness::Engaged, health: 0, demand_factor_pct: -12 };
        assert_eq!(Feedback::decode(&f.encode()).expect("feedback"), f);
        let p = Power { timestamp_us: 0, current_a: 3.5, voltage_v: 15.9 };
        assert_eq!(Power::decode(&p.encode()).expect("power"), p);
        let y = Dynamics {
            timestamp_us: 5,
            angular_position_rad: f32::NAN,
            angular_velocity_rad_s: 420.0,
            angular_acceleration_rad_s2: 1.0,
            torque_nm: 0.1,
        };
        assert_eq!(Dynamics::decode(&y.encode()).expect("dynamics").angular_velocity_rad_s, 420.0);
        assert_eq!(Readiness::decode(&Readiness::Engaged.encode()).expect("r"), Readiness::Engaged);
        assert_eq!(Readiness::from_code(1), Readiness::Standby);
    }
}
