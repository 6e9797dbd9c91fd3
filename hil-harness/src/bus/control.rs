//! The run's ready/start/stop handshake, and the process-wide stop flag that the stop
//! signals ([`STOP_SIGNALS`]) set.

use core::time::Duration;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, LazyLock, OnceLock};
use std::time::Instant;

use iceoryx2::node::NodeWaitFailure;
use iceoryx2::prelude::Node;

use super::ports::{NodeError, PublishError, RecvError, TopicPublisher, TopicSubscriber};
use super::{Ipc, WaitStrategy};
use crate::wire::{ControlSample, Role, SampleHeader, Topic, control_kind};

/// The start-up handshake failed.
#[derive(Debug, thiserror::Error)]
pub enum HandshakeError {
    #[error(transparent)]
    Recv(#[from] RecvError),
    /// A peer process failed (reported by whoever supervises it).
    #[error("{0}")]
    Peer(String),
    #[error("orchestrator: roles {missing:?} not ready after {waited:?}")]
    NotReady { missing: Vec<Role>, waited: Duration },
}

static STOP: LazyLock<Arc<AtomicBool>> = LazyLock::new(|| Arc::new(AtomicBool::new(false)));
/// The last stop signal's number (0: none), to name it in the run's ending.
static LAST_SIGNAL: LazyLock<Arc<AtomicUsize>> = LazyLock::new(|| Arc::new(AtomicUsize::new(0)));

/// Set by SIGCONT: the process was stopped (SIGSTOP, SIGTSTP) and runs again.
static CONTINUED: LazyLock<Arc<AtomicBool>> = LazyLock::new(|| Arc::new(AtomicBool::new(false)));

/// Whether a SIGCONT arrived since the last call (after [`RoleNode::create`] or
/// [`stop_on_signals`]): a gap in a loop's time with it was a stop of this process, not a
/// stall of the machine.
pub fn take_continued() -> bool {
    CONTINUED.swap(false, Ordering::Relaxed)
}

/// The signals that stop a run like Ctrl-C. SIGHUP (a closed terminal or ssh session) would
/// otherwise kill the process with nothing written; iceoryx2 takes SIGQUIT and ignores it.
pub const STOP_SIGNALS: [(i32, &str); 4] = [
    (signal_hook::consts::SIGINT, "SIGINT"),
    (signal_hook::consts::SIGTERM, "SIGTERM"),
    (signal_hook::consts::SIGHUP, "SIGHUP"),
    (signal_hook::consts::SIGQUIT, "SIGQUIT"),
];

/// The stop signal that arrived last, by name; `None` before any (or for [`request_stop`]).
pub fn stop_signal() -> Option<&'static str> {
    let n = LAST_SIGNAL.load(Ordering::Relaxed);
    STOP_SIGNALS.iter().find(|(s, _)| usize::try_from(*s).is_ok_and(|s| s == n)).map(|(_, name)| *name)
}

/// True once a stop signal arrived (after [`RoleNode::create`]) or [`request_stop`] was
/// called. Sticky and lock-free: poll it in spinning loops.
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// Makes every wait of this process return [`RecvError::Stopped`] (process-wide: in a test
/// binary it hits every test).
pub fn request_stop() {
    STOP.store(true, Ordering::Relaxed);
}

pub(super) fn install_stop_handler(role: Role, node: &Node<Ipc>) -> Result<(), NodeError> {
    // iceoryx2 installs its handler on the first termination check and would then replace
    // ours, so make that happen first; ours chains to it.
    if let Err(NodeWaitFailure::TerminationRequest) = node.wait(Duration::ZERO) {
        request_stop();
    }
    stop_on_signals().map_err(|source| NodeError::Signal { role, source })
}

/// The stop signals ([`STOP_SIGNALS`]) set [`stop_requested`] instead of ending the process:
/// for a process with no node (`bench load-cell-sim`, a stand-alone esc-sim) that still ends
/// cleanly. Installed once per process.
pub fn stop_on_signals() -> std::io::Result<()> {
    static INSTALLED: OnceLock<Result<(), std::io::ErrorKind>> = OnceLock::new();
    let result = INSTALLED.get_or_init(|| {
        for (sig, _) in STOP_SIGNALS {
            let n = usize::try_from(sig).unwrap_or(0);
            signal_hook::flag::register_usize(sig, Arc::clone(&LAST_SIGNAL), n).map_err(|e| e.kind())?;
            signal_hook::flag::register(sig, Arc::clone(&STOP)).map_err(|e| e.kind())?;
        }
        signal_hook::flag::register(signal_hook::consts::SIGCONT, Arc::clone(&CONTINUED)).map_err(|e| e.kind())?;
        Ok(())
    });
    result.map_err(std::io::Error::from)
}

/// Ready/start/stop messages of a run; every role and the orchestrator hold one.
#[derive(Debug)]
pub struct ControlChannel {
    pub(super) role: Role,
    pub(super) subscriber: TopicSubscriber<ControlSample>,
    pub(super) publisher: TopicPublisher<ControlSample>,
}

impl ControlChannel {
    fn send(&self, kind: u32, code: u32, value: u64) -> Result<(), PublishError> {
        let mut msg = ControlSample {
            header: SampleHeader::default(),
            kind,
            role: self.role as u32,
            pid: std::process::id(),
            code,
            value,
        };
        self.publisher.publish(&mut msg).map(|_| ())
    }

    /// Role: my subscribers and publishers exist.
    pub fn announce_ready(&self) -> Result<(), PublishError> {
        self.send(control_kind::READY, 0, 0)
    }

    /// Orchestrator: let cycle 0 begin; `cycles` = 0 runs until stopped.
    pub fn broadcast_start(&self, cycles: u64) -> Result<(), PublishError> {
        self.send(control_kind::START, 0, cycles)
    }

    /// Orchestrator: stop after `after_cycle` (`u64::MAX` = now), `code` says why.
    pub fn broadcast_stop(&self, after_cycle: u64, code: u32) -> Result<(), PublishError> {
        self.send(control_kind::STOP, code, after_cycle)
    }

    /// Role: leaving with exit `code` after cycle `last_cycle`.
    pub fn announce_exit(&self, code: u32, last_cycle: u64) -> Result<(), PublishError> {
        self.send(control_kind::EXITING, code, last_cycle)
    }

    /// Next control message without waiting (roles poll this for STOP between cycles).
    pub fn poll(&self) -> Result<Option<ControlSample>, RecvError> {
        self.subscriber.try_recv()
    }

    /// Role: blocks until START; returns it (its `value` = cycles to run).
    pub fn wait_for_start(&self, timeout: Duration) -> Result<ControlSample, RecvError> {
        let start = Instant::now();
        loop {
            let left = timeout.saturating_sub(start.elapsed());
            let msg = self.subscriber.recv(WaitStrategy::Block, left)?;
            match msg.kind {
                control_kind::START => return Ok(msg),
                control_kind::STOP => {
                    return Err(RecvError::Stopped { role: self.role, service: ControlSample::SERVICE });
                }
                _ => {}
            }
        }
    }

    /// Orchestrator: blocks until every role in `expected` said READY. `between_polls` runs
    /// at least every 10 ms (check children with `try_wait` there, return an error to abort).
    pub fn wait_for_ready(
        &self,
        expected: &[Role],
        timeout: Duration,
        mut between_polls: impl FnMut() -> Result<(), HandshakeError>,
    ) -> Result<(), HandshakeError> {
        let want: u32 = expected.iter().fold(0, |m, r| m | r.bit());
        let mut have: u32 = 0;
        let start = Instant::now();
        while have & want != want {
            match self.subscriber.recv(WaitStrategy::Block, Duration::from_millis(10)) {
                Ok(msg) if msg.kind == control_kind::READY => {
                    if let Ok(role) = Role::try_from(msg.role) {
                        tracing::debug!(%role, pid = msg.pid, "role ready");
                        have |= role.bit();
                    }
                }
                Ok(_) | Err(RecvError::Timeout { .. }) => {}
                Err(e) => return Err(e.into()),
            }
            between_polls()?;
            if have & want != want && start.elapsed() >= timeout {
                let missing = expected.iter().copied().filter(|r| have & r.bit() == 0).collect();
                return Err(HandshakeError::NotReady { missing, waited: timeout });
            }
        }
        Ok(())
    }
}
