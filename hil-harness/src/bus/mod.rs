//! The iceoryx2 0.10 wiring: one isolated iceoryx2 instance per run, one node per role, typed
//! publishers/subscribers with a paired wake-up event, lossless backpressure, a ready/start
//! handshake, wait strategies, CPU pinning, signal handling, stale-resource clean-up and
//! dying with the orchestrator.
//!
//! # Naming
//! - A run has a run id: 1–20 ASCII letters or digits (no `_`, it ends the prefix).
//! - iceoryx2 `global.prefix` = `hil_<run_id>_`. Every shm object is
//!   `/dev/shm/hil_<run_id>_<hash>...`, every file under the root path starts with it, so a
//!   run's leftovers can be found and removed by prefix alone.
//! - Root path: [`DEFAULT_ROOT`] (`/tmp/hil/`). Listener sockets are
//!   `<root><prefix><u128 id>.event`: the u128 takes up to 39 digits and `sun_path` holds 107
//!   characters, so `root + prefix` must stay ≤ [`MAX_ROOT_PLUS_PREFIX`] (62).
//! - Service names are the [`Topic::SERVICE`] constants (`hil/plant/state`, …); the wake-up
//!   event service has the same name (a name is unique per messaging pattern).
//! - Node name = role name (`plant`, `observer`, …).
//!
//! # Start-up order of a role (lossless from cycle 0)
//! 1. [`RoleNode::create`] (cleans up dead nodes of this run, installs the stop handler);
//! 2. create every subscriber, then every publisher;
//! 3. `control.announce_ready()`;
//! 4. the plant waits for `START`; every other role just blocks on its input.
//!
//! The orchestrator creates its control subscriber *before* it spawns the roles, waits for a
//! `READY` from every role, then sends `START`. A publisher connects to the subscribers that
//! exist when it sends, so once every role is ready no sample of cycle 0 or later is lost; with
//! `enable_safe_overflow(false)` and `RetryUntilDelivered` none is overwritten either.
//! Caveat: backpressure only holds once the *subscriber* side of a connection is attached,
//! which happens on its first `receive`/`update_connections` after the publisher appeared.
//! Until then a full queue is dropped silently (iceoryx2 avoids a deadlock on a receiver that
//! never reads). Keep queues deeper than what can pile up before a role first polls (lockstep:
//! 1–2; the recorder: it polls from the start).
//!
//! # Signals
//! iceoryx2 0.10 installs its own handler for SIGINT, SIGTERM (and SIGTSTP, SIGQUIT, SIGCONT,
//! SIGUSR1/2, …) lazily, the first time anything checks for a termination request, and
//! reports it once through `Node::wait` (`NodeWaitFailure::TerminationRequest` /
//! `Interrupt`) or `WaitSet::wait_and_process*` (`WaitSetRunResult::TerminationRequest` /
//! `Interrupt`). The request is consumed by the first check. [`RoleNode::create`] forces that
//! install and then chains a sticky, lock-free flag on top ([`stop_requested`]), so spinning
//! loops can poll an atomic and blocking waits still return `EINTR`. Loop pattern:
//!
//! ```text
//! loop {
//!     match est_sub.recv(wait, Duration::from_secs(2)) {
//!         Ok(est) => { /* compute, publish */ if est.header.is_final() { break } }
//!         Err(RecvError::Stopped { .. }) => break,         // a stop signal or STOP
//!         Err(e @ RecvError::Timeout { .. }) => return Err(e), // peer silent
//!         Err(e) => return Err(e),
//!     }
//! }
//! ```

mod cleanup;
mod config;
mod control;
mod live;
mod ports;
mod reserve;
mod root;
mod service;
mod wait;

pub use cleanup::{
    CleanupError, CleanupReport, DieWithParentError, PARENT_PID_ENV, SHM_DIR, alive_nodes, clean_up_if_orphaned,
    cleanup_dead_nodes, die_with_parent, remove_run_files, restrict_run_files, run_files, sweep_dead_runs,
};
pub use config::{
    BusConfig, ConfigError, DEFAULT_ROOT, MAX_ROOT_PLUS_PREFIX, MAX_RUN_ID_LEN, RUN_ID_ENV, parse_run_id,
};
pub use control::{
    ControlChannel, HandshakeError, STOP_SIGNALS, request_stop, stop_on_signals, stop_requested, stop_signal,
    take_continued,
};
pub use live::{LIVE_BUFFER, LIVE_MAX_SUBSCRIBERS, LivePublisher, LiveSubscriber};
pub use ports::{
    Backpressure, NodeError, PortError, PublishError, RecvError, RoleNode, SERVICE_MAX_BUFFER, SERVICE_MAX_NODES,
    SubscriberOptions, TopicPublisher, TopicSubscriber, TopicTap,
};
pub use reserve::{Bytes, Room, ShmError, ShmReservation, allocate, check_shm_room, expected_shm_bytes, name_unnamed};
pub use root::{RootError, check_root, secure_root, user_name};
pub use wait::{AffinityError, WaitStrategy, current_cpu, pin_to_cpu, sleep_until};

/// The iceoryx2 service flavour every role uses: inter-process, single-threaded ports, and no
/// file another user can open, not even for a moment (see [`service`]).
pub type Ipc = service::Service;

/// Any bus error, for callers that mix operations (a role's set-up, a test). Each operation
/// returns its own small enum; this only wraps them.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Node(#[from] NodeError),
    #[error(transparent)]
    Port(#[from] PortError),
    #[error(transparent)]
    Publish(#[from] PublishError),
    #[error(transparent)]
    Recv(#[from] RecvError),
    #[error(transparent)]
    Handshake(#[from] HandshakeError),
    #[error(transparent)]
    Cleanup(#[from] CleanupError),
    #[error(transparent)]
    Affinity(#[from] AffinityError),
}

impl BusError {
    /// A stop signal (SIGINT, SIGTERM, SIGHUP, SIGQUIT) or a STOP ended a wait: leave, it is
    /// not a failure.
    pub fn is_stop(&self) -> bool {
        matches!(self, BusError::Recv(e) | BusError::Handshake(HandshakeError::Recv(e)) if e.is_stop())
    }
}

/// CLOCK_MONOTONIC in ns: the clock of `SampleHeader::t_pub_ns`, equal in every process.
pub fn monotonic_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    (t.tv_sec as u64) * 1_000_000_000 + t.tv_nsec as u64
}

#[cfg(test)]
mod tests {
    use core::time::Duration;

    use iceoryx2::prelude::SemanticString;

    use super::*;

    #[test]
    fn run_ids_are_checked() {
        assert!(BusConfig::for_run("abc123").is_ok());
        assert!(matches!(BusConfig::for_run(""), Err(ConfigError::InvalidRunId { .. })));
        assert!(matches!(BusConfig::for_run("a_b"), Err(ConfigError::InvalidRunId { .. })));
        assert!(matches!(BusConfig::for_run("a".repeat(21).as_str()), Err(ConfigError::InvalidRunId { .. })));
        let long_root = format!("/tmp/{}/", "r".repeat(50));
        assert!(matches!(BusConfig::for_run_in("abcdefghij", &long_root), Err(ConfigError::PathTooLong { .. })));
        let id = BusConfig::new_run_id("t");
        assert!(BusConfig::for_run(&id).is_ok(), "{id}");
        assert_ne!(id, BusConfig::new_run_id("t"));
    }

    #[test]
    fn run_id_parser_keeps_the_id_or_says_why_not() {
        assert_eq!(parse_run_id("abc123").ok().as_deref(), Some("abc123"));
        let e = parse_run_id("a_b").expect_err("underscore").to_string();
        assert!(e.contains("\"a_b\"") && e.contains("only ASCII letters and digits"), "{e}");
    }

    #[test]
    fn prefix_and_root_land_in_the_config() {
        let bus = BusConfig::for_run_in("r1", "/tmp/x").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(bus.prefix(), "hil_r1_");
        assert_eq!(bus.root(), "/tmp/x/");
        assert_eq!(bus.config().global.prefix.as_bytes(), b"hil_r1_");
        assert_eq!(bus.config().global.root_path().as_bytes(), b"/tmp/x/");
    }

    /// iceoryx2's own fallback (its defaults, and a warning on stderr) is never used: the
    /// first run config of the process is (another test's, if it made a node first).
    #[test]
    fn a_run_config_is_iceoryx2s_process_wide_one() {
        let bus = BusConfig::for_run_in("pw1", "/tmp/x").unwrap_or_else(|e| panic!("{e}"));
        assert!(bus.make_process_wide());
        let global = iceoryx2::config::Config::global_config();
        assert!(global.global.prefix.as_bytes().starts_with(b"hil_"), "{:?}", global.global.prefix);
    }

    #[test]
    fn wait_strategy_parses() {
        assert_eq!("block".parse(), Ok(WaitStrategy::Block));
        assert_eq!("spin".parse(), Ok(WaitStrategy::Spin));
        assert_eq!("yield".parse(), Ok(WaitStrategy::Yield));
        assert_eq!("spin-then-block:50".parse(), Ok(WaitStrategy::SpinThenBlock { spin: Duration::from_micros(50) }));
        assert_eq!("paced:120".parse(), Ok(WaitStrategy::Paced { lead: Duration::from_micros(120) }));
        assert!("sometimes".parse::<WaitStrategy>().is_err());
        assert!("paced:".parse::<WaitStrategy>().is_err());
        for w in ["block", "spin", "yield", "spin-then-block:50", "paced:100"] {
            assert_eq!(w.parse::<WaitStrategy>().map(|w| w.to_string()), Ok(w.to_string()));
        }
    }
}
