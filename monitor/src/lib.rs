//! The safety monitor's mathematics: the attainable set and ACAI, the degree of
//! controllability σ, the safety measure s, and mode selection; beyond the seed, the
//! predicted sink (`transient`), a companion of s kept apart from it.

pub mod authority;
pub mod linalg;
pub mod modes;
pub mod observer;
pub mod safety;
pub mod transient;
pub mod wire;

pub use authority::{
    AttainableSet, Authority, AuthorityError, ModelAuthority, ThrustReach, acai_lower_bound, doc_from_rho,
    safety_measure,
};
pub use hil_harness::wire::{Mode, Model};
pub use modes::{ModeFilter, select_mode};
pub use observer::{DisturbanceObserver, Estimate, Measurement, ObserverTuning};
pub use safety::{MonitorSettings, SafetyMonitor, Validity, Verdict};
pub use transient::{SinkModel, SinkPredictor, predicted_sink, sink_margin};
