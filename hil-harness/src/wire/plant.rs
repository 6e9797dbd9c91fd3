//! The plant's state of one cycle.

#[cfg(feature = "bus")]
use iceoryx2::prelude::ZeroCopySend;

use super::{SampleHeader, Topic, finite};
use crate::MAX_ROTORS;

/// `PlantSample::status` bit: the airframe hit the ground or left the envelope.
pub const PLANT_CRASHED: u32 = 1 << 0;
/// `PlantSample::status` bit: on the ground after a gentle touchdown.
pub const PLANT_LANDED: u32 = 1 << 2;
/// `PlantSample::status` bit: rotor thrust came from real ESC telemetry (HIL).
pub const PLANT_ESC_IN_LOOP: u32 = 1 << 1;

/// Published by the plant once per cycle, after integrating the step.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, bytemuck::Pod, bytemuck::Zeroable)]
#[cfg_attr(feature = "bus", derive(ZeroCopySend), type_name("hil/PlantSample/v1"))]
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
    /// [`super::Mode`] code the controller flew this cycle.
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
    const TYPE_NAME: &'static str = "hil/PlantSample/v1";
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
