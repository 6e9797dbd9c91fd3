//! `bench run`: the orchestrator, the MCAP recorder and the report drawn from a run folder;
//! the channels they share with the live view.

pub mod channels;
pub mod orchestrator;
pub mod record;
pub mod report;
pub mod wellknown;
