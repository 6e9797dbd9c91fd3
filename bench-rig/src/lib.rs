//! The `bench` command line: every role and tool of the HIL bench as a subcommand.
//!
//! Every arrow points down (a test checks it: `tests/tests/structure.rs`):
//! `cli → run → live → net → {can, faults, onlooker} → registry → roles → exit`.
//!
//! - [`cli`]: the subcommand table and dispatch, and the one-shot tools (acai, sim, threshold,
//!   budgets, inject/list);
//! - [`run`]: the orchestrator (`bench run`), `bench floor`, the report, campaigns, the summary;
//! - [`live`]: onlookers with a screen: the console (`bench watch`, local or `--connect`) and
//!   the Foxglove server;
//! - [`net`]: Zenoh: the gateway, the remote recorder and the remote client;
//! - [`can`]: the bridge and its interlocks, esc-sim, SocketCAN io, esc-test, the load cell,
//!   `bench can decode` (the codec is the `dronecan` crate);
//! - [`faults`]: the fault client every way of injecting shares;
//! - [`onlooker`]: what every onlooker does alike (CPU placement, knowing the run is over);
//! - [`registry`]: the live runs' entries under the bench root;
//! - [`roles`]: one thin file per role over one [`roles::RoleContext`];
//! - [`exit`]: [`CliError`] and the exit codes.
//!
//! The recording, the plot kit and campaigns are crates of their own under `bench-rig/crates/`.

pub mod can;
pub mod cli;
pub mod exit;
pub mod faults;
pub mod live;
pub mod net;
pub mod onlooker;
pub mod registry;
pub mod roles;
pub mod run;

pub use cli::{Cli, Command, init_tracing, run};
pub use exit::CliError;
