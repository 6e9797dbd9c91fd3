//! The iceoryx2 0.10 wiring: one isolated iceoryx2 instance per run, one node per role, typed
//! publishers/subscribers with a paired wake-up event, lossless backpressure, a ready/start
//! handshake, wait strategies, CPU pinning, signal handling and stale-resource clean-up.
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
//! ```ignore
//! loop {
//!     match est_sub.recv(wait, Duration::from_secs(2)) {
//!         Ok(est) => { /* compute, publish */ if est.header.is_final() { break } }
//!         Err(BusError::Stopped { .. }) => break,          // SIGINT/SIGTERM or STOP
//!         Err(e @ BusError::Timeout { .. }) => return Err(e), // peer silent
//!         Err(e) => return Err(e),
//!     }
//! }
//! ```

use core::fmt::Debug;
use core::time::Duration;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, LazyLock, OnceLock};
use std::time::Instant;

use iceoryx2::config::Config;
use iceoryx2::node::{
    Node, NodeBuilder, NodeCleanupFailure, NodeCreationFailure, NodeListFailure, NodeState, NodeView, NodeWaitFailure,
};
use iceoryx2::port::listener::{Listener, ListenerCreateError, ListenerWaitError};
use iceoryx2::port::notifier::{Notifier, NotifierCreateError, NotifierNotifyError};
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::port::update_connections::{ConnectionFailure, UpdateConnections};
use iceoryx2::port::{BackpressureAction, BackpressureInfo, LoanError, ReceiveError, SendError};
use iceoryx2::prelude::{
    BackpressureStrategy, CallbackProgression, FileName, NodeName, Path, PortFactory as _, SemanticString, ServiceName,
    SignalHandlingMode, WaitSet, WaitSetBuilder,
};
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use iceoryx2::waitset::WaitSetCreateError;

use crate::wire::{ControlSample, Role, SampleHeader, Topic, control_kind};

/// The iceoryx2 service flavour every role uses (inter-process, single-threaded ports).
pub type Ipc = iceoryx2::service::ipc::Service;

/// Environment variable through which `bench run` hands its run id to the roles.
pub const RUN_ID_ENV: &str = "HIL_RUN_ID";
/// Short root path for iceoryx2's files and sockets.
pub const DEFAULT_ROOT: &str = "/tmp/hil/";
pub const MAX_RUN_ID_LEN: usize = 20;
/// Limit for `root path + prefix` so that listener socket paths fit `sun_path`.
pub const MAX_ROOT_PLUS_PREFIX: usize = 62;
/// Where iceoryx2 puts POSIX shared memory on Linux.
pub const SHM_DIR: &str = "/dev/shm";

/// Largest subscriber queue a topic service supports (the recorder uses all of it).
pub const SERVICE_MAX_BUFFER: usize = 1024;
/// Nodes that may open one service: all roles, recorder, tools.
pub const SERVICE_MAX_NODES: usize = 16;
/// Longest single blocking wait: bounds how late a stop request that raced with entering the
/// wait is noticed.
const MAX_BLOCK_SLICE: Duration = Duration::from_millis(100);

#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// A peer process failed (reported by whoever supervises it).
    #[error("{0}")]
    Peer(String),
    #[error("run id {run_id:?} is invalid: {reason}")]
    InvalidRunId { run_id: String, reason: &'static str },
    #[error("environment variable {RUN_ID_ENV} is not set")]
    NoRunId,
    #[error(
        "iceoryx2 root path {root:?} + prefix {prefix:?} is {len} characters, at most {MAX_ROOT_PLUS_PREFIX} fit a unix socket path"
    )]
    PathTooLong { root: String, prefix: String, len: usize },
    #[error("{what} {value:?} is not a valid iceoryx2 name")]
    InvalidName { what: &'static str, value: String },
    #[error("{role}: cannot create node: {source}")]
    NodeCreate { role: Role, source: NodeCreationFailure },
    #[error("run {prefix}: cannot list nodes: {source}")]
    NodeList { prefix: String, source: NodeListFailure },
    #[error("{role}: cannot open publish-subscribe service {service}: {source}")]
    ServiceOpen { role: Role, service: &'static str, source: PublishSubscribeOpenOrCreateError },
    #[error("{role}: cannot open event service {service}: {source}")]
    EventOpen { role: Role, service: &'static str, source: EventOpenOrCreateError },
    #[error("{role}: cannot create publisher on {service}: {source}")]
    PublisherCreate { role: Role, service: &'static str, source: PublisherCreateError },
    #[error("{role}: cannot create subscriber on {service}: {source}")]
    SubscriberCreate { role: Role, service: &'static str, source: SubscriberCreateError },
    #[error("{role}: cannot create notifier on {service}: {source}")]
    NotifierCreate { role: Role, service: &'static str, source: NotifierCreateError },
    #[error("{role}: cannot create listener on {service}: {source}")]
    ListenerCreate { role: Role, service: &'static str, source: ListenerCreateError },
    #[error("{role}: cannot loan a sample on {service}: {source}")]
    Loan { role: Role, service: &'static str, source: LoanError },
    #[error("{role}: send on {service} failed: {source}")]
    Send { role: Role, service: &'static str, source: SendError },
    #[error("{role}: a subscriber of {service} did not take a sample for {waited:?} (full queue)")]
    Backpressure { role: Role, service: &'static str, waited: Duration },
    #[error("{role}: wake-up on {service} failed: {source}")]
    Notify { role: Role, service: &'static str, source: NotifierNotifyError },
    #[error("{role}: receive on {service} failed: {source}")]
    Receive { role: Role, service: &'static str, source: ReceiveError },
    #[error("{role}: connection update on {service} failed: {source}")]
    Connection { role: Role, service: &'static str, source: ConnectionFailure },
    #[error("{role}: waiting on {service} failed: {source}")]
    Wait { role: Role, service: &'static str, source: ListenerWaitError },
    #[error("{role}: waitset: {source}")]
    WaitSet { role: Role, source: WaitSetCreateError },
    #[error("{role}: nothing on {service} for {waited:?}")]
    Timeout { role: Role, service: &'static str, waited: Duration },
    #[error("{role}: on {service}, expected cycle {expected}, got {got}")]
    CycleMismatch { role: Role, service: &'static str, expected: u64, got: u64 },
    #[error("{role}: stop requested while waiting on {service}")]
    Stopped { role: Role, service: &'static str },
    #[error("{role}: cannot install the SIGINT/SIGTERM handler: {source}")]
    Signal { role: Role, source: std::io::Error },
    #[error("cannot pin to CPU {cpu}: {source}")]
    Affinity { cpu: usize, source: std::io::Error },
    #[error("run {prefix}: {alive} node(s) still alive, not removing its files")]
    RunStillAlive { prefix: String, alive: usize },
    #[error("run {prefix}: cannot remove {path}: {source}")]
    Cleanup { prefix: String, path: String, source: std::io::Error },
    #[error("orchestrator: roles {missing:?} not ready after {waited:?}")]
    NotReady { missing: Vec<Role>, waited: Duration },
}

// ---------------------------------------------------------------------------------------------
// Clock

/// CLOCK_MONOTONIC in ns: the clock of `SampleHeader::t_pub_ns`, equal in every process.
pub fn monotonic_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    (t.tv_sec as u64) * 1_000_000_000 + t.tv_nsec as u64
}

// ---------------------------------------------------------------------------------------------
// Configuration

/// An isolated iceoryx2 instance for one run (or one test).
#[derive(Debug, Clone)]
pub struct BusConfig {
    run_id: String,
    prefix: String,
    root: String,
    config: Config,
}

impl BusConfig {
    /// Config for `run_id` under [`DEFAULT_ROOT`].
    pub fn for_run(run_id: &str) -> Result<Self, BusError> {
        Self::for_run_in(run_id, DEFAULT_ROOT)
    }

    /// Config for `run_id` under another root path (absolute; a `/` is appended if missing).
    pub fn for_run_in(run_id: &str, root: &str) -> Result<Self, BusError> {
        let bad = |reason| BusError::InvalidRunId { run_id: run_id.to_owned(), reason };
        if run_id.is_empty() || run_id.len() > MAX_RUN_ID_LEN {
            return Err(bad("must have 1 to 20 characters"));
        }
        if !run_id.bytes().all(|b| b.is_ascii_alphanumeric()) {
            return Err(bad("only ASCII letters and digits are allowed"));
        }
        let prefix = format!("hil_{run_id}_");
        let mut root = root.to_owned();
        if !root.ends_with('/') {
            root.push('/');
        }
        if root.len() + prefix.len() > MAX_ROOT_PLUS_PREFIX {
            return Err(BusError::PathTooLong { len: root.len() + prefix.len(), root, prefix });
        }
        let mut config = Config::default();
        config.global.prefix = FileName::new(prefix.as_bytes())
            .map_err(|_| BusError::InvalidName { what: "prefix", value: prefix.clone() })?;
        config.global.set_root_path(
            &Path::new(root.as_bytes())
                .map_err(|_| BusError::InvalidName { what: "root path", value: root.clone() })?,
        );
        // A role that dies leaves its node behind; whoever creates or drops a node next
        // cleans it up (the iceoryx2 defaults, stated here because the bench relies on them).
        config.global.node.cleanup_dead_nodes_on_creation = true;
        config.global.node.cleanup_dead_nodes_on_destruction = true;
        config.global.service.cleanup_dead_nodes_on_open = true;
        Ok(Self { run_id: run_id.to_owned(), prefix, root, config })
    }

    /// Config for the run id in [`RUN_ID_ENV`] (set by `bench run` for its roles).
    pub fn from_env() -> Result<Self, BusError> {
        match std::env::var(RUN_ID_ENV) {
            Ok(id) => Self::for_run(&id),
            Err(_) => Err(BusError::NoRunId),
        }
    }

    /// A fresh run id: `tag` (≤ 8 letters/digits) + pid + counter + clock bits.
    pub fn new_run_id(tag: &str) -> String {
        static SEQ: AtomicU32 = AtomicU32::new(0);
        let tag: String = tag.chars().filter(char::is_ascii_alphanumeric).take(8).collect();
        let seq = SEQ.fetch_add(1, Ordering::Relaxed) & 0xff;
        let clock = (monotonic_ns() >> 10) & 0xffff;
        format!("{tag}{:06x}{seq:02x}{clock:04x}", std::process::id() & 0xff_ffff)
    }

    pub fn run_id(&self) -> &str {
        &self.run_id
    }
    pub fn prefix(&self) -> &str {
        &self.prefix
    }
    pub fn root(&self) -> &str {
        &self.root
    }
    pub fn config(&self) -> &Config {
        &self.config
    }
}

// ---------------------------------------------------------------------------------------------
// Stop flag and signals

static STOP: LazyLock<Arc<AtomicBool>> = LazyLock::new(|| Arc::new(AtomicBool::new(false)));

/// True once SIGINT/SIGTERM arrived (after [`RoleNode::create`]) or [`request_stop`] was
/// called. Sticky and lock-free: poll it in spinning loops.
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// Makes every wait of this process return [`BusError::Stopped`] (process-wide: in a test
/// binary it hits every test).
pub fn request_stop() {
    STOP.store(true, Ordering::Relaxed);
}

fn install_stop_handler(role: Role, node: &Node<Ipc>) -> Result<(), BusError> {
    static INSTALLED: OnceLock<Result<(), std::io::ErrorKind>> = OnceLock::new();
    // iceoryx2 installs its handler on the first termination check and would then replace
    // ours, so make that happen first; ours chains to it.
    if let Err(NodeWaitFailure::TerminationRequest) = node.wait(Duration::ZERO) {
        request_stop();
    }
    let result = INSTALLED.get_or_init(|| {
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register(sig, Arc::clone(&STOP)).map_err(|e| e.kind())?;
        }
        Ok(())
    });
    result.map_err(|kind| BusError::Signal { role, source: kind.into() })
}

// ---------------------------------------------------------------------------------------------
// CPU placement

/// Pins the calling thread (call it first thing in `main`, threads inherit it) to `cpu`.
pub fn pin_to_cpu(cpu: usize) -> Result<(), BusError> {
    let mut set = rustix::thread::CpuSet::new();
    set.set(cpu);
    rustix::thread::sched_setaffinity(None, &set).map_err(|e| BusError::Affinity { cpu, source: e.into() })
}

/// CPU the calling thread runs on now.
pub fn current_cpu() -> usize {
    rustix::thread::sched_getcpu()
}

// ---------------------------------------------------------------------------------------------
// Wait strategies

/// How a subscriber waits for its next sample. Round trips measured on the 2-core VM
/// (256-B sample, `examples/latency.rs`): see each variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitStrategy {
    /// Sleep in the kernel until the publisher's wake-up event arrives. Cheap when the
    /// peers share a core (≈ 4–5 µs per hop); a wake-up across cores costs ≈ 40 µs per hop
    /// here (IPI to a halted vCPU). The default: pin a lockstep chain to one core.
    Block,
    /// Busy-poll for up to `spin`, then block. Only pays off when the waiter has a core of its
    /// own; on a shared core the peer cannot run while we spin (+2·`spin` per round trip).
    SpinThenBlock { spin: Duration },
    /// Busy-poll only (1.7 µs round trip on two cores). Needs a core per spinner: with more
    /// spinners than cores a waiter holds the CPU its peer needs until the next tick
    /// (HZ = 250, ≈ 4 ms per hop).
    Spin,
    /// Poll, `sched_yield` between polls. For a chain that shares one core: the peer runs
    /// as soon as we yield, without the wake-up path (≈ 2 µs per hop), but the core stays
    /// 100 % busy, so give the chain a core of its own.
    Yield,
}

impl core::str::FromStr for WaitStrategy {
    type Err = String;
    /// `block`, `spin`, `yield` or `spin-then-block:<µs>`.
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "block" => Ok(Self::Block),
            "spin" => Ok(Self::Spin),
            "yield" => Ok(Self::Yield),
            _ => s
                .strip_prefix("spin-then-block:")
                .and_then(|us| us.parse::<u64>().ok())
                .map(|us| Self::SpinThenBlock { spin: Duration::from_micros(us) })
                .ok_or_else(|| format!("unknown wait strategy {s:?}: use block, spin, yield or spin-then-block:<µs>")),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Ports

/// What a publisher does when a subscriber's queue is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backpressure {
    /// Wait until the subscriber takes a sample (lossless), but fail with
    /// [`BusError::Backpressure`] after the given time (a dead or hung subscriber).
    Block { give_up_after: Duration },
    /// Drop the new sample for that subscriber.
    Discard,
}

impl Default for Backpressure {
    fn default() -> Self {
        Backpressure::Block { give_up_after: Duration::from_secs(5) }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SubscriberOptions {
    /// Queue length, ≤ [`SERVICE_MAX_BUFFER`]. Lockstep peers need few; the recorder many.
    pub buffer: usize,
}

impl Default for SubscriberOptions {
    fn default() -> Self {
        Self { buffer: 64 }
    }
}

/// The publish-subscribe service of a topic and its wake-up event service.
type TopicServices<T> = (publish_subscribe::PortFactory<Ipc, T, ()>, event::PortFactory<Ipc>);

/// One role's iceoryx2 node.
#[derive(Debug)]
pub struct RoleNode {
    role: Role,
    bus: BusConfig,
    node: Node<Ipc>,
}

impl RoleNode {
    /// Creates the node `role.as_str()` in the run's iceoryx2 instance, removes stale
    /// resources of dead nodes of this run, and installs the stop handler.
    pub fn create(bus: &BusConfig, role: Role) -> Result<Self, BusError> {
        let name = NodeName::new(role.as_str())
            .map_err(|_| BusError::InvalidName { what: "node name", value: role.to_string() })?;
        let node = NodeBuilder::new()
            .config(bus.config())
            .name(&name)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<Ipc>()
            .map_err(|source| BusError::NodeCreate { role, source })?;
        let cleaned = node.try_cleanup_dead_nodes();
        if cleaned.cleanups + cleaned.failed_cleanups > 0 {
            tracing::warn!(
                role = %role, prefix = bus.prefix(), cleaned = cleaned.cleanups,
                failed = cleaned.failed_cleanups, "removed stale resources of dead nodes"
            );
        }
        install_stop_handler(role, &node)?;
        Ok(Self { role, bus: bus.clone(), node })
    }

    pub fn role(&self) -> Role {
        self.role
    }
    pub fn bus(&self) -> &BusConfig {
        &self.bus
    }
    pub fn node(&self) -> &Node<Ipc> {
        &self.node
    }

    fn service_name(&self, service: &'static str) -> Result<ServiceName, BusError> {
        ServiceName::new(service).map_err(|_| BusError::InvalidName { what: "service name", value: service.to_owned() })
    }

    /// Every process must open a topic with identical settings: the creator's settings win
    /// and an opener that asks for more fails.
    fn open_topic<T: Topic>(&self) -> Result<TopicServices<T>, BusError> {
        let role = self.role;
        let name = self.service_name(T::SERVICE)?;
        let pubsub = self
            .node
            .service_builder(&name)
            .publish_subscribe::<T>()
            .enable_safe_overflow(false)
            .subscriber_max_buffer_size(SERVICE_MAX_BUFFER)
            .subscriber_max_borrowed_samples(2)
            .history_size(0)
            .max_publishers(T::MAX_PUBLISHERS)
            .max_subscribers(T::MAX_SUBSCRIBERS)
            .max_nodes(SERVICE_MAX_NODES)
            .open_or_create()
            .map_err(|source| BusError::ServiceOpen { role, service: T::SERVICE, source })?;
        let wake = self
            .node
            .service_builder(&name)
            .event()
            .max_notifiers(T::MAX_PUBLISHERS)
            .max_listeners(T::MAX_SUBSCRIBERS)
            .max_nodes(SERVICE_MAX_NODES)
            .open_or_create()
            .map_err(|source| BusError::EventOpen { role, service: T::SERVICE, source })?;
        Ok((pubsub, wake))
    }

    pub fn publisher<T: Topic>(&self, backpressure: Backpressure) -> Result<TopicPublisher<T>, BusError> {
        let role = self.role;
        let service = T::SERVICE;
        let (pubsub, wake) = self.open_topic::<T>()?;
        let builder = pubsub.publisher_builder().max_loaned_samples(1);
        let builder = match backpressure {
            Backpressure::Discard => builder.backpressure_strategy(BackpressureStrategy::DiscardData),
            Backpressure::Block { give_up_after } => builder
                .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                .set_backpressure_handler(move |info: &BackpressureInfo| {
                    if info.elapsed_time >= give_up_after {
                        BackpressureAction::DiscardDataAndFail
                    } else {
                        BackpressureAction::Retry
                    }
                }),
        };
        let publisher = builder.create().map_err(|source| BusError::PublisherCreate { role, service, source })?;
        let notifier =
            wake.notifier_builder().create().map_err(|source| BusError::NotifierCreate { role, service, source })?;
        let give_up_after = match backpressure {
            Backpressure::Block { give_up_after } => give_up_after,
            Backpressure::Discard => Duration::ZERO,
        };
        Ok(TopicPublisher { role, give_up_after, publisher, notifier, pubsub, _wake: wake })
    }

    pub fn subscriber<T: Topic>(&self, options: SubscriberOptions) -> Result<TopicSubscriber<T>, BusError> {
        let role = self.role;
        let service = T::SERVICE;
        let (pubsub, wake) = self.open_topic::<T>()?;
        let subscriber = pubsub
            .subscriber_builder()
            .buffer_size(options.buffer.clamp(1, SERVICE_MAX_BUFFER))
            .create()
            .map_err(|source| BusError::SubscriberCreate { role, service, source })?;
        let listener =
            wake.listener_builder().create().map_err(|source| BusError::ListenerCreate { role, service, source })?;
        Ok(TopicSubscriber { role, subscriber, listener, pubsub, _wake: wake })
    }

    /// Control channel of the run (ready/start/stop). Create it after the role's data ports.
    pub fn control(&self) -> Result<ControlChannel, BusError> {
        Ok(ControlChannel {
            role: self.role,
            subscriber: self.subscriber(SubscriberOptions { buffer: SERVICE_MAX_BUFFER })?,
            publisher: self.publisher(Backpressure::default())?,
        })
    }

    /// A WaitSet that reports SIGINT/SIGTERM as `WaitSetRunResult::TerminationRequest` /
    /// `Interrupt`. Attach [`TopicSubscriber::listener`]s with `attach_notification` or
    /// `attach_deadline`, and call [`TopicSubscriber::drain_wakeups`] in the callback.
    pub fn waitset(&self) -> Result<WaitSet<Ipc>, BusError> {
        WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<Ipc>()
            .map_err(|source| BusError::WaitSet { role: self.role, source })
    }
}

/// Typed publisher plus the wake-up notifier of its topic.
#[derive(Debug)]
pub struct TopicPublisher<T: Topic> {
    role: Role,
    give_up_after: Duration,
    publisher: Publisher<Ipc, T, ()>,
    notifier: Notifier<Ipc>,
    pubsub: publish_subscribe::PortFactory<Ipc, T, ()>,
    _wake: event::PortFactory<Ipc>,
}

impl<T: Topic> TopicPublisher<T> {
    /// Stamps `source` and `t_pub_ns` into `sample`, sends it and wakes the subscribers.
    /// Returns how many subscribers got it. No allocation.
    pub fn publish(&self, sample: &mut T) -> Result<usize, BusError> {
        let (role, service) = (self.role, T::SERVICE);
        let header = sample.header_mut();
        header.source = role as u32;
        header.t_pub_ns = monotonic_ns();
        let slot = self.publisher.loan_uninit().map_err(|source| BusError::Loan { role, service, source })?;
        let delivered = slot.write_payload(*sample).send().map_err(|source| match source {
            SendError::UnableToDeliver => BusError::Backpressure { role, service, waited: self.give_up_after },
            source => BusError::Send { role, service, source },
        })?;
        self.notifier.notify().map_err(|source| BusError::Notify { role, service, source })?;
        Ok(delivered)
    }

    /// Subscribers attached to the topic right now (all processes).
    pub fn subscriber_count(&self) -> usize {
        self.pubsub.dynamic_config().number_of_subscribers()
    }

    /// Connects to subscribers that appeared since the last send (send does this itself).
    pub fn update_connections(&self) -> Result<(), BusError> {
        self.publisher.update_connections().map_err(|source| BusError::Connection {
            role: self.role,
            service: T::SERVICE,
            source,
        })
    }

    /// Polls until at least `n` subscribers are attached (alternative to the control
    /// handshake when the count is known).
    pub fn wait_for_subscribers(&self, n: usize, timeout: Duration) -> Result<(), BusError> {
        let start = Instant::now();
        while self.subscriber_count() < n {
            if stop_requested() {
                return Err(BusError::Stopped { role: self.role, service: T::SERVICE });
            }
            if start.elapsed() >= timeout {
                return Err(BusError::Timeout { role: self.role, service: T::SERVICE, waited: timeout });
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        self.update_connections()
    }
}

/// Typed subscriber plus the wake-up listener of its topic.
#[derive(Debug)]
pub struct TopicSubscriber<T: Topic> {
    role: Role,
    subscriber: Subscriber<Ipc, T, ()>,
    listener: Listener<Ipc>,
    pubsub: publish_subscribe::PortFactory<Ipc, T, ()>,
    _wake: event::PortFactory<Ipc>,
}

impl<T: Topic> TopicSubscriber<T> {
    /// Next queued sample, copied out, or `None`. Does not touch the wake-up event.
    pub fn try_recv(&self) -> Result<Option<T>, BusError> {
        match self.subscriber.receive() {
            Ok(Some(sample)) => Ok(Some(*sample.payload())),
            Ok(None) => Ok(None),
            Err(source) => Err(BusError::Receive { role: self.role, service: T::SERVICE, source }),
        }
    }

    /// Drains the queue and returns the newest sample (real-time mode: "latest verdict").
    pub fn recv_latest(&self) -> Result<Option<T>, BusError> {
        let mut latest = None;
        while let Some(s) = self.try_recv()? {
            latest = Some(s);
        }
        Ok(latest)
    }

    /// Next sample, waiting with `wait` for at most `timeout`.
    pub fn recv(&self, wait: WaitStrategy, timeout: Duration) -> Result<T, BusError> {
        if let Some(s) = self.try_recv()? {
            return Ok(s);
        }
        let start = Instant::now();
        match wait {
            WaitStrategy::Spin | WaitStrategy::Yield => {
                return match self.spin(start, timeout, wait == WaitStrategy::Yield)? {
                    Some(s) => Ok(s),
                    None => Err(self.timeout(timeout)),
                };
            }
            WaitStrategy::SpinThenBlock { spin } => {
                if let Some(s) = self.spin(start, spin.min(timeout), false)? {
                    return Ok(s);
                }
            }
            WaitStrategy::Block => {}
        }
        self.block(start, timeout)
    }

    /// Lockstep receive: the sample of cycle `cycle`. Older samples are skipped (a role that
    /// restarted may see them); a newer one means a cycle was lost, which is an error.
    pub fn recv_cycle(&self, cycle: u64, wait: WaitStrategy, timeout: Duration) -> Result<T, BusError> {
        loop {
            let s = self.recv(wait, timeout)?;
            let got = s.header().cycle;
            if got == cycle {
                return Ok(s);
            }
            if got > cycle {
                return Err(BusError::CycleMismatch { role: self.role, service: T::SERVICE, expected: cycle, got });
            }
        }
    }

    fn timeout(&self, waited: Duration) -> BusError {
        BusError::Timeout { role: self.role, service: T::SERVICE, waited }
    }

    fn spin(&self, start: Instant, limit: Duration, yield_cpu: bool) -> Result<Option<T>, BusError> {
        let mut polls: u32 = 0;
        loop {
            if let Some(s) = self.try_recv()? {
                return Ok(Some(s));
            }
            polls = polls.wrapping_add(1);
            if polls.is_multiple_of(32) {
                if stop_requested() {
                    return Err(BusError::Stopped { role: self.role, service: T::SERVICE });
                }
                if start.elapsed() >= limit {
                    return Ok(None);
                }
            }
            if yield_cpu {
                rustix::thread::sched_yield();
            } else {
                core::hint::spin_loop();
            }
        }
    }

    fn block(&self, start: Instant, timeout: Duration) -> Result<T, BusError> {
        loop {
            if stop_requested() {
                return Err(BusError::Stopped { role: self.role, service: T::SERVICE });
            }
            let elapsed = start.elapsed();
            if elapsed >= timeout {
                return Err(self.timeout(timeout));
            }
            // Returns at once if a wake-up is pending (e.g. from samples taken while
            // spinning); the loop then re-checks the queue, so a stale wake-up costs one turn.
            match self.listener.timed_wait(|_| {}, (timeout - elapsed).min(MAX_BLOCK_SLICE)) {
                Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                Err(source) => {
                    return Err(BusError::Wait { role: self.role, service: T::SERVICE, source });
                }
            }
            if let Some(s) = self.try_recv()? {
                return Ok(s);
            }
        }
    }

    /// Consumes pending wake-ups without blocking. Call it in a WaitSet callback, or the
    /// WaitSet keeps firing.
    pub fn drain_wakeups(&self) -> Result<u64, BusError> {
        self.listener.try_wait(|_| {}).map_err(|source| BusError::Wait { role: self.role, service: T::SERVICE, source })
    }

    /// Attaches the subscriber side of new connections (receive does this itself). Until it
    /// has, a publisher that finds this queue full drops the sample instead of blocking.
    pub fn update_connections(&self) -> Result<(), BusError> {
        self.subscriber.update_connections().map_err(|source| BusError::Connection {
            role: self.role,
            service: T::SERVICE,
            source,
        })
    }

    /// The wake-up listener, to attach to a WaitSet.
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }

    /// The wake-up listener's descriptor, to poll(2) it together with other descriptors (a
    /// CAN socket). Readable when a wake-up is pending; drain it with [`Self::drain_wakeups`].
    pub fn wakeup_fd(&self) -> std::os::fd::BorrowedFd<'_> {
        use iceoryx2::prelude::FileDescriptorBased;
        // The descriptor lives as long as the listener, which the borrow is tied to, and is
        // never closed through it.
        #[allow(unsafe_code)]
        unsafe {
            std::os::fd::BorrowedFd::borrow_raw(self.listener.file_descriptor().native_handle())
        }
    }

    /// Publishers attached to the topic right now (all processes).
    pub fn publisher_count(&self) -> usize {
        self.pubsub.dynamic_config().number_of_publishers()
    }
}

// ---------------------------------------------------------------------------------------------
// Run control handshake

/// Ready/start/stop messages of a run; every role and the orchestrator hold one.
#[derive(Debug)]
pub struct ControlChannel {
    role: Role,
    subscriber: TopicSubscriber<ControlSample>,
    publisher: TopicPublisher<ControlSample>,
}

impl ControlChannel {
    fn send(&self, kind: u32, code: u32, value: u64) -> Result<(), BusError> {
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
    pub fn announce_ready(&self) -> Result<(), BusError> {
        self.send(control_kind::READY, 0, 0)
    }

    /// Orchestrator: let cycle 0 begin; `cycles` = 0 runs until stopped.
    pub fn broadcast_start(&self, cycles: u64) -> Result<(), BusError> {
        self.send(control_kind::START, 0, cycles)
    }

    /// Orchestrator: stop after `after_cycle` (`u64::MAX` = now), `code` says why.
    pub fn broadcast_stop(&self, after_cycle: u64, code: u32) -> Result<(), BusError> {
        self.send(control_kind::STOP, code, after_cycle)
    }

    /// Role: leaving with exit `code` after cycle `last_cycle`.
    pub fn announce_exit(&self, code: u32, last_cycle: u64) -> Result<(), BusError> {
        self.send(control_kind::EXITING, code, last_cycle)
    }

    /// Next control message without waiting (roles poll this for STOP between cycles).
    pub fn poll(&self) -> Result<Option<ControlSample>, BusError> {
        self.subscriber.try_recv()
    }

    /// Role: blocks until START; returns it (its `value` = cycles to run).
    pub fn wait_for_start(&self, timeout: Duration) -> Result<ControlSample, BusError> {
        let start = Instant::now();
        loop {
            let left = timeout.saturating_sub(start.elapsed());
            let msg = self.subscriber.recv(WaitStrategy::Block, left)?;
            match msg.kind {
                control_kind::START => return Ok(msg),
                control_kind::STOP => {
                    return Err(BusError::Stopped { role: self.role, service: ControlSample::SERVICE });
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
        mut between_polls: impl FnMut() -> Result<(), BusError>,
    ) -> Result<(), BusError> {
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
                Ok(_) | Err(BusError::Timeout { .. }) => {}
                Err(e) => return Err(e),
            }
            between_polls()?;
            if have & want != want && start.elapsed() >= timeout {
                let missing = expected.iter().copied().filter(|r| have & r.bit() == 0).collect();
                return Err(BusError::NotReady { missing, waited: timeout });
            }
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------
// Clean-up

/// What [`cleanup_dead_nodes`] found.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CleanupReport {
    pub alive: usize,
    pub cleaned: usize,
    pub failed: usize,
    /// Nodes whose state could not be read (another user's, or half-created).
    pub unknown: usize,
}

/// Removes the shm, sockets and files of every dead node of the run (`kill -9`, crash).
/// Safe while other nodes of the run are alive. Run it at start-up and after a role died.
pub fn cleanup_dead_nodes(bus: &BusConfig) -> Result<CleanupReport, BusError> {
    let mut report = CleanupReport::default();
    Node::<Ipc>::list(bus.config(), |state| {
        match state {
            NodeState::Alive(_) => report.alive += 1,
            NodeState::Dead(view) => {
                let pid = view.details().as_ref().map(|d| d.process_id().value());
                match view.try_remove_stale_resources() {
                    Ok(()) | Err(NodeCleanupFailure::ResourcesAlreadyCleanedUp) => {
                        tracing::info!(prefix = bus.prefix(), ?pid, "removed dead node");
                        report.cleaned += 1;
                    }
                    Err(e) => {
                        tracing::warn!(prefix = bus.prefix(), ?pid, error = ?e, "dead node not removed");
                        report.failed += 1;
                    }
                }
            }
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => report.unknown += 1,
        }
        CallbackProgression::Continue
    })
    .map_err(|source| BusError::NodeList { prefix: bus.prefix().to_owned(), source })?;
    Ok(report)
}

/// Nodes of the run that are alive now (no clean-up).
pub fn alive_nodes(bus: &BusConfig) -> Result<usize, BusError> {
    let mut alive = 0;
    Node::<Ipc>::list(bus.config(), |state| {
        if matches!(state, NodeState::Alive(_)) {
            alive += 1;
        }
        CallbackProgression::Continue
    })
    .map_err(|source| BusError::NodeList { prefix: bus.prefix().to_owned(), source })?;
    Ok(alive)
}

/// After every node of the run has exited: removes what iceoryx2 leaves behind even after a
/// clean exit (`/dev/shm/<prefix>…global_mgmt`) plus anything of dead nodes. Refuses while a
/// node of the run is alive. Returns the number of files removed.
pub fn remove_run_files(bus: &BusConfig) -> Result<usize, BusError> {
    // Look before touching anything: a live run is left exactly as it is.
    let alive = alive_nodes(bus)?;
    if alive > 0 {
        return Err(BusError::RunStillAlive { prefix: bus.prefix().to_owned(), alive });
    }
    cleanup_dead_nodes(bus)?;
    let root = bus.root().trim_end_matches('/');
    let mut removed = 0;
    for dir in [SHM_DIR.to_owned(), root.to_owned(), format!("{root}/services"), format!("{root}/nodes")] {
        removed += remove_prefixed(bus.prefix(), std::path::Path::new(&dir))?;
    }
    // Per-node directories `<root>/nodes/<node id>/` of dead nodes hold prefixed tags.
    if let Ok(entries) = std::fs::read_dir(format!("{root}/nodes")) {
        for entry in entries.flatten() {
            let path = entry.path();
            if path.is_dir() {
                let n = remove_prefixed(bus.prefix(), &path)?;
                removed += n;
                if n > 0 {
                    // Only empty once every tag is gone; another run's tags keep it.
                    let _ = std::fs::remove_dir(&path);
                }
            }
        }
    }
    Ok(removed)
}

/// Finds runs under `root` that left nodes behind (a whole run `kill -9`'d, a CI job
/// cancelled) and removes every such run whose nodes are all dead. Runs with a live node are
/// left alone. Returns the run ids removed. Only runs that use this root are seen.
pub fn sweep_dead_runs(root: &str) -> Result<Vec<String>, BusError> {
    let nodes = format!("{}/nodes", root.trim_end_matches('/'));
    let mut run_ids: Vec<String> = std::fs::read_dir(&nodes)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let rest = name.strip_prefix("hil_")?;
            name.ends_with(".node_monitor").then(|| rest.split('_').next().unwrap_or_default().to_owned())
        })
        .filter(|id| !id.is_empty())
        .collect();
    run_ids.sort();
    run_ids.dedup();
    let mut removed = Vec::new();
    for id in run_ids {
        let Ok(bus) = BusConfig::for_run_in(&id, root) else { continue };
        match remove_run_files(&bus) {
            Ok(_) => removed.push(id),
            Err(BusError::RunStillAlive { .. }) => {}
            Err(e) => return Err(e),
        }
    }
    Ok(removed)
}

fn remove_prefixed(prefix: &str, dir: &std::path::Path) -> Result<usize, BusError> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(0);
    };
    let mut removed = 0;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let is_ours = name.to_str().is_some_and(|n| n.starts_with(prefix));
        if !is_ours || entry.path().is_dir() {
            continue;
        }
        match std::fs::remove_file(entry.path()) {
            Ok(()) => removed += 1,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(source) => {
                return Err(BusError::Cleanup {
                    prefix: prefix.to_owned(),
                    path: entry.path().display().to_string(),
                    source,
                });
            }
        }
    }
    Ok(removed)
}

/// Files of the run still present (tests assert this is empty after clean-up).
pub fn run_files(bus: &BusConfig) -> Vec<std::path::PathBuf> {
    let root = bus.root().trim_end_matches('/');
    let mut found = Vec::new();
    let mut scan = |dir: &std::path::Path| {
        if let Ok(entries) = std::fs::read_dir(dir) {
            for e in entries.flatten() {
                if e.file_name().to_str().is_some_and(|n| n.starts_with(bus.prefix())) {
                    found.push(e.path());
                }
            }
        }
    };
    scan(std::path::Path::new(SHM_DIR));
    scan(std::path::Path::new(root));
    scan(&std::path::Path::new(root).join("services"));
    scan(&std::path::Path::new(root).join("nodes"));
    if let Ok(entries) = std::fs::read_dir(std::path::Path::new(root).join("nodes")) {
        for e in entries.flatten() {
            if e.path().is_dir() {
                scan(&e.path());
            }
        }
    }
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_ids_are_checked() {
        assert!(BusConfig::for_run("abc123").is_ok());
        assert!(matches!(BusConfig::for_run(""), Err(BusError::InvalidRunId { .. })));
        assert!(matches!(BusConfig::for_run("a_b"), Err(BusError::InvalidRunId { .. })));
        assert!(matches!(BusConfig::for_run("a".repeat(21).as_str()), Err(BusError::InvalidRunId { .. })));
        let long_root = format!("/tmp/{}/", "r".repeat(50));
        assert!(matches!(BusConfig::for_run_in("abcdefghij", &long_root), Err(BusError::PathTooLong { .. })));
        let id = BusConfig::new_run_id("t");
        assert!(BusConfig::for_run(&id).is_ok(), "{id}");
        assert_ne!(id, BusConfig::new_run_id("t"));
    }

    #[test]
    fn prefix_and_root_land_in_the_config() {
        let bus = BusConfig::for_run_in("r1", "/tmp/x").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(bus.prefix(), "hil_r1_");
        assert_eq!(bus.root(), "/tmp/x/");
        assert_eq!(bus.config().global.prefix.as_bytes(), b"hil_r1_");
        assert_eq!(bus.config().global.root_path().as_bytes(), b"/tmp/x/");
    }

    #[test]
    fn wait_strategy_parses() {
        assert_eq!("block".parse(), Ok(WaitStrategy::Block));
        assert_eq!("spin".parse(), Ok(WaitStrategy::Spin));
        assert_eq!("yield".parse(), Ok(WaitStrategy::Yield));
        assert_eq!("spin-then-block:50".parse(), Ok(WaitStrategy::SpinThenBlock { spin: Duration::from_micros(50) }));
        assert!("sometimes".parse::<WaitStrategy>().is_err());
    }
}
