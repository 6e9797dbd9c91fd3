//! `bench run`: the orchestrator, the MCAP recorder and the report drawn from a run folder.

pub mod orchestrator;
pub mod record;
pub mod report;
