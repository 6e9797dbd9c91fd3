//! Onlookers of a running bench: they read the run's live tap and never slow it.

pub mod foxglove;
pub mod watch;
