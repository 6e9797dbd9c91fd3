//! The `bench` command line: every role and tool of the HIL bench as a subcommand.
//!
//! - [`cli`]: argument types, the subcommand table and the one-shot tools (acai, sim,
//!   threshold, budgets, inject/list);
//! - [`run`]: the orchestrator (`bench run`), the MCAP recorder and the report;
//! - [`roles`]: one thin file per role over one [`roles::RoleContext`];
//! - the CAN stack (DroneCAN codec, bridge, esc-sim, interlocks, SocketCAN io).

pub mod can_bridge;
pub mod can_decode;
pub mod can_io;
pub mod cli;
pub mod dronecan;
pub mod esc_sim;
pub mod interlock;
pub mod roles;
pub mod run;

pub use cli::{Cli, CliError, Command, init_tracing, run};
