//! The wiring of the bench, below every other crate here:
//! - [`config`]: the file schemas (airframes, scenarios, the `[can]` table, budgets), with
//!   errors at file:line:column; no IPC;
//! - [`wire`]: the fixed-layout samples the roles exchange, and [`wire::Mode`] /
//!   [`wire::Model`], defined once;
//! - [`bus`] (default feature `bus`): the iceoryx2 runtime. The math crates build without it;
//! - [`testkit`] (with `bus`): the watchdog and the skip every process-level test uses.

pub mod config;
pub mod wire;

#[cfg(feature = "bus")]
pub mod bus;

pub use config::airframe::{Airframe, AirframeError, Rotor, Spin};
pub use config::scenario::{Scenario, ScenarioError};

/// Largest rotor count a sample or an effectiveness matrix can carry.
pub const MAX_ROTORS: usize = 8;
#[cfg(feature = "bus")]
pub mod testkit;
