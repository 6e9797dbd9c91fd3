//! The `bench` command line: every role and tool of the HIL bench as a subcommand.
//!
//! - [`cli`]: argument types, the subcommand table and the one-shot tools (acai, sim,
//!   threshold, budgets, inject/list);
//! - [`run`]: the orchestrator (`bench run`), the MCAP recorder and the report;
//! - [`roles`]: one thin file per role over one [`roles::RoleContext`];
//! - [`can`]: the DroneCAN codec, the bridge and its interlocks, esc-sim, SocketCAN io;
//! - [`live`]: onlookers of a running bench: the console (`bench watch`) and the Foxglove
//!   server (`bench foxglove`);
//! - [`campaign`]: `bench campaign`, sweeps of cases judged against the ground truth.

pub mod campaign;
pub mod can;
pub mod cli;
pub mod live;
pub mod net;
pub mod roles;
pub mod run;

pub use cli::{Cli, CliError, Command, init_tracing, run};
