//! Run control (ready, start, stop) and the latency probe of the benchmarks.

#[cfg(feature = "bus")]
use iceoryx2::prelude::ZeroCopySend;

use super::{SampleHeader, Topic};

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
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
#[cfg_attr(feature = "bus", derive(ZeroCopySend), type_name("hil/ControlSample/v1"))]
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
    const TYPE_NAME: &'static str = "hil/ControlSample/v1";
    const MAX_PUBLISHERS: usize = 16;
    const MAX_SUBSCRIBERS: usize = 16;
    impl_header!();
    fn is_finite(&self) -> bool {
        true
    }
}

/// 256-byte probe for bus latency benchmarks and self-tests (`bench` bus check).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
#[cfg_attr(feature = "bus", derive(ZeroCopySend), type_name("hil/LatencyProbe/v1"))]
pub struct LatencyProbe {
    pub header: SampleHeader,
    pub payload: [u64; 28],
}
const _: () = assert!(size_of::<LatencyProbe>() == 256 && align_of::<LatencyProbe>() == 8);

impl Topic for LatencyProbe {
    const SERVICE: &'static str = "hil/tool/probe";
    const TYPE_NAME: &'static str = "hil/LatencyProbe/v1";
    impl_header!();
    fn is_finite(&self) -> bool {
        true
    }
}
