//! The plant ↔ can-bridge samples: rotor commands out, ESC telemetry in.

#[cfg(feature = "bus")]
use iceoryx2::prelude::ZeroCopySend;

use super::{SampleHeader, Topic, finite};
use crate::MAX_ROTORS;

/// Plant (controller) → can-bridge: rotor commands of one cycle.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, bytemuck::Pod, bytemuck::Zeroable)]
#[cfg_attr(feature = "bus", derive(ZeroCopySend), type_name("hil/EscCommand/v2"))]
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
    const TYPE_NAME: &'static str = "hil/EscCommand/v2";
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
///
/// v4: a value is data only where its `*_reported` bit is set. Real ESCs send NaN for what
/// they do not measure (UDRAL's "unknown"); that is carried as 0.0 with the bit clear, so no
/// NaN reaches the plant or the recording as a number. Use [`EscTelemetry::set_status`].
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, bytemuck::Pod, bytemuck::Zeroable)]
#[cfg_attr(feature = "bus", derive(ZeroCopySend), type_name("hil/EscTelemetry/v4"))]
pub struct EscTelemetry {
    pub header: SampleHeader,
    pub rpm: [f64; MAX_ROTORS],
    pub voltage: [f64; MAX_ROTORS],
    pub current: [f64; MAX_ROTORS],
    /// K, as DroneCAN's ESC Status carries it (v3; v2 carried °C).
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
    /// Bit i set: rotor i's ESC has sent a Status (rpm, an integer field, is then always data).
    pub rpm_reported: u32,
    /// Bit i set: rotor i's last Status carried a voltage (not NaN); likewise below.
    pub voltage_reported: u32,
    pub current_reported: u32,
    pub temperature_reported: u32,
}
const _: () = assert!(size_of::<EscTelemetry>() == 360 && align_of::<EscTelemetry>() == 8);

impl EscTelemetry {
    /// Rotor `i`'s Status: each float field is data if finite, else "not reported" (0.0 with
    /// its bit clear). `temperature_k` in K, as DroneCAN carries it.
    pub fn set_status(&mut self, i: usize, rpm: f64, voltage: f64, current: f64, temperature_k: f64) {
        if i >= MAX_ROTORS {
            return;
        }
        let bit = 1u32 << i;
        let put = |v: f64, slot: &mut f64, mask: &mut u32| {
            *slot = if v.is_finite() { v } else { 0.0 };
            *mask = if v.is_finite() { *mask | bit } else { *mask & !bit };
        };
        put(rpm, &mut self.rpm[i], &mut self.rpm_reported);
        put(voltage, &mut self.voltage[i], &mut self.voltage_reported);
        put(current, &mut self.current[i], &mut self.current_reported);
        put(temperature_k, &mut self.temperature[i], &mut self.temperature_reported);
    }

    /// The four per-rotor fields with their masks, as the recording names them.
    pub fn fields(&self) -> [(&'static str, &[f64; MAX_ROTORS], u32); 4] {
        [
            ("rpm", &self.rpm, self.rpm_reported),
            ("voltage_v", &self.voltage, self.voltage_reported),
            ("current_a", &self.current, self.current_reported),
            ("temperature_k", &self.temperature, self.temperature_reported),
        ]
    }

    /// Rotor `i`'s value of a field, `None` where not reported.
    pub fn reported(value: &[f64; MAX_ROTORS], mask: u32, i: usize) -> Option<f64> {
        (i < MAX_ROTORS && mask & (1 << i) != 0).then(|| value[i])
    }
}

impl Topic for EscTelemetry {
    const SERVICE: &'static str = "hil/esc/telemetry";
    const TYPE_NAME: &'static str = "hil/EscTelemetry/v4";
    impl_header!();
    fn is_finite(&self) -> bool {
        finite(&self.rpm) && finite(&self.voltage) && finite(&self.current) && finite(&self.temperature)
    }
}
