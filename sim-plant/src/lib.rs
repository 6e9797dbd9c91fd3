//! The simulated multicopter, the flight controller under test and the in-process closed
//! loop (`bench sim`).

pub mod algorithm1;
pub mod allocation;
mod assess;
pub mod closed_loop;
pub mod controller;
pub mod dynamics;
pub mod plant;

pub use closed_loop::{ClosedLoop, CycleRecord, PlantLoop, PlantOutput, SimError, Summary, run_scenario};
