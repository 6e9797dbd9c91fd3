//! The monitor's safety verdict: ρ, σ, s per model and the mode.

#[cfg(feature = "bus")]
use iceoryx2::prelude::ZeroCopySend;

use super::{SampleHeader, Topic, finite};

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
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, bytemuck::Pod, bytemuck::Zeroable)]
#[cfg_attr(feature = "bus", derive(ZeroCopySend), type_name("hil/SafetyVerdict/v1"))]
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
    /// [`super::Mode`] code; `0` means the verdict itself is invalid.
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
    const TYPE_NAME: &'static str = "hil/SafetyVerdict/v1";
    impl_header!();
    fn is_finite(&self) -> bool {
        finite(&self.rho) && finite(&self.rho_max) && finite(&self.sigma) && finite(&self.s) && finite(&self.s_lower)
    }
}
