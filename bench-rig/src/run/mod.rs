//! `bench run`: the orchestrator, the MCAP recorder and the report drawn from a run folder;
//! the channels they share with the live view. `console` runs `bench watch` for `bench run --watch`.
//! The orchestrator's parts: `spawn` (the role processes), `capture` (its taps), `supervise` (the loop).

pub mod campaign;
mod capture;
pub mod console;
pub mod floor;
pub mod orchestrator;
pub mod report;
mod spawn;
pub mod summary;
mod supervise;
