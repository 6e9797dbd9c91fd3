//! Onlookers of a running bench: they read the run's live tap and never slow it.

pub mod foxglove;

/// JSON Schema of `foxglove.Log`: the Foxglove SDK's, as the recording has it.
pub use crate::run::wellknown::LOG_SCHEMA;
