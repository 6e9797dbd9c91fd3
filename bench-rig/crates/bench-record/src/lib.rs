//! The bench's recording, shared by the recorder (`bench run`), the live onlookers (console,
//! Foxglove, Zenoh) and the CAN tools, so that all of them carry the same channels:
//!
//! - [`folder`]: run folders created, never clobbered (new files only, no symlink followed);
//! - [`channels`]: the channel table, each sample's JSON body and schema, the run's clock;
//! - [`wellknown`]: Foxglove well-known channels (FrameTransform, SceneUpdate, Log);
//! - [`record`]: the MCAP writer and reader;
//! - [`recover`]: a truncated or damaged recording rewritten from what checks out;
//! - [`room`]: room on disk for a run's recording (and a recovered copy), checked before;
//! - [`summary`]: what every run summary shares (the monitor-path latency);
//! - [`time`]: the one UTC wall clock and its calendar forms.

pub mod channels;
pub mod folder;
pub mod record;
pub mod recover;
pub mod room;
pub mod summary;
pub mod time;
pub mod wellknown;
