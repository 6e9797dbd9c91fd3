//! The observer's disturbance estimate d̂ and its covariance.

#[cfg(feature = "bus")]
use iceoryx2::prelude::ZeroCopySend;

use super::{SampleHeader, Topic, finite};

/// Published by the observer for every plant cycle.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, bytemuck::Pod, bytemuck::Zeroable)]
#[cfg_attr(feature = "bus", derive(ZeroCopySend), type_name("hil/DisturbanceEstimate/v3"))]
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
    /// CLOCK_MONOTONIC at which the plant published the sample of `header.cycle` (0 outside
    /// a bench run). In real time the monitor judges the estimate's age by it: an observer
    /// catching up on a backlog answers old samples. Transport timing, like `t_pub_ns`: not
    /// recorded.
    #[serde(skip)]
    pub input_pub_ns: u64,
}
const _: () = assert!(size_of::<DisturbanceEstimate>() == 216 && align_of::<DisturbanceEstimate>() == 8);

impl Topic for DisturbanceEstimate {
    const SERVICE: &'static str = "hil/observer/estimate";
    const TYPE_NAME: &'static str = "hil/DisturbanceEstimate/v3";
    impl_header!();
    fn is_finite(&self) -> bool {
        finite(&self.d_hat) && finite(&self.p_dd)
    }
}
