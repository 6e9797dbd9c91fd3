//! `bench run`: the orchestrator, the MCAP recorder and the report drawn from a run folder;
//! the channels they share with the live view. `console` runs `bench watch` for `bench run --watch`.

pub mod campaign;
pub mod console;
pub mod floor;
pub mod orchestrator;
pub mod report;
pub mod summary;
