//! The wiring of the bench: config schemas (airframes, later scenarios), and the
//! fixed-layout samples and bus that the roles share. Depends on no other crate here.

pub mod airframe;
pub mod budgets;
pub mod bus;
pub mod can;
pub mod config;
pub mod samples;
pub mod scenario;

pub use airframe::{Airframe, AirframeError, Rotor, Spin};
pub use scenario::{Scenario, ScenarioError};

/// Largest rotor count a sample or an effectiveness matrix can carry.
pub const MAX_ROTORS: usize = 8;
