//! `bench run`: the orchestrator, the MCAP recorder and the report drawn from a run folder;
//! `console` runs `bench watch` for `bench run --watch`.

pub mod console;
pub mod orchestrator;
pub mod record;
pub mod report;
