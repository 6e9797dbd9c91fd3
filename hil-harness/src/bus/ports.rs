//! One node per role, and typed publishers and subscribers, each paired with the wake-up
//! event of its topic. Lossless backpressure with a bound; no allocation per sample.

use core::time::Duration;
use std::cell::Cell;
use std::time::Instant;

use iceoryx2::node::NodeCreationFailure;
use iceoryx2::port::listener::{Listener, ListenerCreateError, ListenerWaitError};
use iceoryx2::port::notifier::{Notifier, NotifierCreateError, NotifierNotifyError};
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::port::update_connections::{ConnectionFailure, UpdateConnections};
use iceoryx2::port::{BackpressureAction, BackpressureInfo, LoanError, ReceiveError, SendError};
use iceoryx2::prelude::{
    BackpressureStrategy, Node, NodeBuilder, NodeName, PortFactory as _, ServiceName, SignalHandlingMode, WaitSet,
    WaitSetBuilder,
};
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use iceoryx2::waitset::WaitSetCreateError;

use super::control::{ControlChannel, install_stop_handler, stop_requested};
use super::{BusConfig, Ipc, WaitStrategy, monotonic_ns};
use crate::wire::{Role, Topic};

/// Largest subscriber queue a topic service supports (the recorder uses all of it).
pub const SERVICE_MAX_BUFFER: usize = 1024;
/// Nodes that may open one service: all roles, recorder, tools.
pub const SERVICE_MAX_NODES: usize = 16;
/// Longest single blocking wait: bounds how late a stop request that raced with entering the
/// wait is noticed.
const MAX_BLOCK_SLICE: Duration = Duration::from_millis(100);

/// [`RoleNode::create`] failed.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error("node name {value:?} is not a valid iceoryx2 name")]
    InvalidName { value: String },
    #[error("{role}: cannot create node: {source}")]
    Create { role: Role, source: NodeCreationFailure },
    #[error("{role}: cannot install the SIGINT/SIGTERM handler: {source}")]
    Signal { role: Role, source: std::io::Error },
}

/// A publisher, subscriber or WaitSet cannot be made.
#[derive(Debug, thiserror::Error)]
pub enum PortError {
    #[error("{role}: service name {service:?} is not a valid iceoryx2 name")]
    InvalidName { role: Role, service: &'static str },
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
    #[error("{role}: waitset: {source}")]
    WaitSet { role: Role, source: WaitSetCreateError },
}

/// [`TopicPublisher::publish`] failed.
#[derive(Debug, thiserror::Error)]
pub enum PublishError {
    #[error("{role}: cannot loan a sample on {service}: {source}")]
    Loan { role: Role, service: &'static str, source: LoanError },
    #[error("{role}: send on {service} failed: {source}")]
    Send { role: Role, service: &'static str, source: SendError },
    #[error("{role}: a subscriber of {service} did not take a sample for {waited:?} (full queue)")]
    Backpressure { role: Role, service: &'static str, waited: Duration },
    #[error("{role}: wake-up on {service} failed: {source}")]
    Notify { role: Role, service: &'static str, source: NotifierNotifyError },
}

/// Receiving, or waiting for peers, failed or ended.
#[derive(Debug, thiserror::Error)]
pub enum RecvError {
    #[error("{role}: receive on {service} failed: {source}")]
    Receive { role: Role, service: &'static str, source: ReceiveError },
    #[error("{role}: connection update on {service} failed: {source}")]
    Connection { role: Role, service: &'static str, source: ConnectionFailure },
    #[error("{role}: waiting on {service} failed: {source}")]
    Wait { role: Role, service: &'static str, source: ListenerWaitError },
    #[error("{role}: nothing on {service} for {waited:?}")]
    Timeout { role: Role, service: &'static str, waited: Duration },
    #[error("{role}: on {service}, expected cycle {expected}, got {got}")]
    CycleMismatch { role: Role, service: &'static str, expected: u64, got: u64 },
    #[error("{role}: stop requested while waiting on {service}")]
    Stopped { role: Role, service: &'static str },
}

impl RecvError {
    /// SIGINT/SIGTERM or a STOP: the caller should leave, not report a failure.
    pub fn is_stop(&self) -> bool {
        matches!(self, RecvError::Stopped { .. })
    }
}

/// What a publisher does when a subscriber's queue is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backpressure {
    /// Wait until the subscriber takes a sample (lossless), but fail with
    /// [`RecvError::Backpressure`] after the given time (a dead or hung subscriber).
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
    pub fn create(bus: &BusConfig, role: Role) -> Result<Self, NodeError> {
        let name = NodeName::new(role.as_str()).map_err(|_| NodeError::InvalidName { value: role.to_string() })?;
        bus.make_process_wide();
        let node = NodeBuilder::new()
            .config(bus.config())
            .name(&name)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<Ipc>()
            .map_err(|source| NodeError::Create { role, source })?;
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

    fn service_name(&self, service: &'static str) -> Result<ServiceName, PortError> {
        ServiceName::new(service).map_err(|_| PortError::InvalidName { role: self.role, service })
    }

    /// Every process must open a topic with identical settings: the creator's settings win
    /// and an opener that asks for more fails.
    fn open_topic<T: Topic>(&self) -> Result<TopicServices<T>, PortError> {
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
            .map_err(|source| PortError::ServiceOpen { role, service: T::SERVICE, source })?;
        let wake = self
            .node
            .service_builder(&name)
            .event()
            .max_notifiers(T::MAX_PUBLISHERS)
            .max_listeners(T::MAX_SUBSCRIBERS)
            .max_nodes(SERVICE_MAX_NODES)
            .open_or_create()
            .map_err(|source| PortError::EventOpen { role, service: T::SERVICE, source })?;
        Ok((pubsub, wake))
    }

    pub fn publisher<T: Topic>(&self, backpressure: Backpressure) -> Result<TopicPublisher<T>, PortError> {
        let role = self.role;
        let service = T::SERVICE;
        let (pubsub, wake) = self.open_topic::<T>()?;
        let builder = pubsub.publisher_builder().max_loaned_samples(1);
        let builder = match backpressure {
            Backpressure::Discard => builder.backpressure_strategy(BackpressureStrategy::DiscardData),
            Backpressure::Block { give_up_after } => builder
                .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                .set_backpressure_handler(move |info: &BackpressureInfo| {
                    // A role told to stop leaves, whatever the reader does: a full queue whose
                    // reader has stopped (the orchestrator's taps once the run ends) held a
                    // lockstep plant past the 5-s SIGKILL grace. iceoryx2's own give-up on
                    // SIGTERM misses SIGHUP and SIGQUIT, and the SIGCONT that follows each
                    // SIGTERM (spawn.rs) replaces the signal it checks.
                    if info.elapsed_time >= give_up_after || stop_requested() {
                        BackpressureAction::DiscardDataAndFail
                    } else {
                        BackpressureAction::Retry
                    }
                }),
        };
        let publisher = builder.create().map_err(|source| PortError::PublisherCreate { role, service, source })?;
        let notifier =
            wake.notifier_builder().create().map_err(|source| PortError::NotifierCreate { role, service, source })?;
        let give_up_after = match backpressure {
            Backpressure::Block { give_up_after } => give_up_after,
            Backpressure::Discard => Duration::ZERO,
        };
        Ok(TopicPublisher { role, give_up_after, publisher, notifier, pubsub, wake })
    }

    pub fn subscriber<T: Topic>(&self, options: SubscriberOptions) -> Result<TopicSubscriber<T>, PortError> {
        let (tap, wake) = self.tap_of::<T>(options.buffer)?;
        let listener = wake.listener_builder().create().map_err(|source| PortError::ListenerCreate {
            role: self.role,
            service: T::SERVICE,
            source,
        })?;
        Ok(TopicSubscriber { tap, listener, _wake: wake, last_pub_ns: Cell::new(0), period_ns: Cell::new(0) })
    }

    /// A subscriber with no wake-up listener, for a process that only polls (the recorder's
    /// taps): every publish notifies each listener of its topic with a system call, so a
    /// listener nobody sleeps on costs the publisher for nothing.
    pub fn tap<T: Topic>(&self, buffer: usize) -> Result<TopicTap<T>, PortError> {
        Ok(self.tap_of::<T>(buffer)?.0)
    }

    /// The subscriber of topic `T` with a queue of `buffer`, and the topic's wake-up event.
    fn tap_of<T: Topic>(&self, buffer: usize) -> Result<(TopicTap<T>, event::PortFactory<Ipc>), PortError> {
        let (role, service) = (self.role, T::SERVICE);
        let (pubsub, wake) = self.open_topic::<T>()?;
        let subscriber = pubsub
            .subscriber_builder()
            .buffer_size(buffer.clamp(1, SERVICE_MAX_BUFFER))
            .create()
            .map_err(|source| PortError::SubscriberCreate { role, service, source })?;
        Ok((TopicTap { role, subscriber, pubsub }, wake))
    }

    /// Control channel of the run (ready/start/stop). Create it after the role's data ports.
    pub fn control(&self) -> Result<ControlChannel, PortError> {
        Ok(ControlChannel {
            role: self.role,
            subscriber: self.subscriber(SubscriberOptions { buffer: SERVICE_MAX_BUFFER })?,
            publisher: self.publisher(Backpressure::default())?,
        })
    }

    /// A WaitSet that reports SIGINT/SIGTERM as `WaitSetRunResult::TerminationRequest` /
    /// `Interrupt`. Attach [`TopicSubscriber::listener`]s with `attach_notification` or
    /// `attach_deadline`, and call [`TopicSubscriber::drain_wakeups`] in the callback.
    pub fn waitset(&self) -> Result<WaitSet<Ipc>, PortError> {
        WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<Ipc>()
            .map_err(|source| PortError::WaitSet { role: self.role, source })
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
    wake: event::PortFactory<Ipc>,
}

impl<T: Topic> TopicPublisher<T> {
    /// Stamps `source` and `t_pub_ns` into `sample`, sends it and wakes the subscribers.
    /// Returns how many subscribers got it. No allocation.
    pub fn publish(&self, sample: &mut T) -> Result<usize, PublishError> {
        let (role, service) = (self.role, T::SERVICE);
        let header = sample.header_mut();
        header.source = role as u32;
        header.t_pub_ns = monotonic_ns();
        let slot = self.publisher.loan_uninit().map_err(|source| PublishError::Loan { role, service, source })?;
        let delivered = slot.write_payload(*sample).send().map_err(|source| match source {
            SendError::UnableToDeliver => PublishError::Backpressure { role, service, waited: self.give_up_after },
            source => PublishError::Send { role, service, source },
        })?;
        self.notifier.notify().map_err(|source| PublishError::Notify { role, service, source })?;
        Ok(delivered)
    }

    /// Subscribers attached to the topic right now (all processes).
    pub fn subscriber_count(&self) -> usize {
        self.pubsub.dynamic_config().number_of_subscribers()
    }

    /// Listeners of the topic's wake-up event right now (all processes): what each publish
    /// notifies. A [`TopicTap`] has none.
    pub fn listener_count(&self) -> usize {
        self.wake.dynamic_config().number_of_listeners()
    }

    /// Connects to subscribers that appeared since the last send (send does this itself).
    pub fn update_connections(&self) -> Result<(), RecvError> {
        self.publisher.update_connections().map_err(|source| RecvError::Connection {
            role: self.role,
            service: T::SERVICE,
            source,
        })
    }

    /// Polls until at least `n` subscribers are attached (alternative to the control
    /// handshake when the count is known).
    pub fn wait_for_subscribers(&self, n: usize, timeout: Duration) -> Result<(), RecvError> {
        let start = Instant::now();
        while self.subscriber_count() < n {
            if stop_requested() {
                return Err(RecvError::Stopped { role: self.role, service: T::SERVICE });
            }
            if start.elapsed() >= timeout {
                return Err(RecvError::Timeout { role: self.role, service: T::SERVICE, waited: timeout });
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        self.update_connections()
    }
}

/// A subscriber that is only polled ([`RoleNode::tap`]).
#[derive(Debug)]
pub struct TopicTap<T: Topic> {
    role: Role,
    subscriber: Subscriber<Ipc, T, ()>,
    pubsub: publish_subscribe::PortFactory<Ipc, T, ()>,
}

impl<T: Topic> TopicTap<T> {
    /// Attaches the connections of the publishers there are now (receive does this itself).
    /// Until it has, a publisher that finds the tap full drops the sample instead of blocking.
    pub fn update_connections(&self) -> Result<(), RecvError> {
        let (role, service) = (self.role, T::SERVICE);
        self.subscriber.update_connections().map_err(|source| RecvError::Connection { role, service, source })
    }

    /// The next sample queued, without waiting.
    pub fn try_recv(&self) -> Result<Option<T>, RecvError> {
        match self.subscriber.receive() {
            Ok(s) => Ok(s.map(|s| *s.payload())),
            Err(source) => Err(RecvError::Receive { role: self.role, service: T::SERVICE, source }),
        }
    }
}

/// Typed subscriber (a [`TopicTap`]) plus the wake-up listener of its topic.
#[derive(Debug)]
pub struct TopicSubscriber<T: Topic> {
    tap: TopicTap<T>,
    listener: Listener<Ipc>,
    _wake: event::PortFactory<Ipc>,
    /// `t_pub_ns` of the last sample taken, and the publisher's period (0: unknown), for
    /// [`WaitStrategy::Paced`].
    last_pub_ns: Cell<u64>,
    period_ns: Cell<u64>,
}

impl<T: Topic> TopicSubscriber<T> {
    /// The publisher sends one sample every `period` (a real-time plant's cycle), so a
    /// [`WaitStrategy::Paced`] wait knows when the next is due.
    pub fn pace(&self, period: Duration) {
        self.period_ns.set(u64::try_from(period.as_nanos()).unwrap_or(u64::MAX));
    }

    /// Next queued sample, copied out, or `None`. Does not touch the wake-up event.
    pub fn try_recv(&self) -> Result<Option<T>, RecvError> {
        let s = self.tap.try_recv()?;
        if let Some(s) = &s {
            self.last_pub_ns.set(s.header().t_pub_ns);
        }
        Ok(s)
    }

    /// Drains the queue and returns the newest sample (real-time mode: "latest verdict").
    pub fn recv_latest(&self) -> Result<Option<T>, RecvError> {
        let mut latest = None;
        while let Some(s) = self.try_recv()? {
            latest = Some(s);
        }
        Ok(latest)
    }

    /// Next sample, waiting with `wait` for at most `timeout`.
    pub fn recv(&self, wait: WaitStrategy, timeout: Duration) -> Result<T, RecvError> {
        // First, even with a sample waiting: in lockstep a sample is often there at once or
        // within a few polls, and a role told to stop would then never reach a check.
        if stop_requested() {
            return Err(RecvError::Stopped { role: self.tap.role, service: T::SERVICE });
        }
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
            WaitStrategy::Paced { lead } => return self.paced(start, lead, timeout),
            WaitStrategy::Block => {}
        }
        self.block(start, timeout)
    }

    /// [`WaitStrategy::Paced`]: sleep until `lead` before the next sample is due, then
    /// yield-poll.
    fn paced(&self, start: Instant, lead: Duration, timeout: Duration) -> Result<T, RecvError> {
        let (last, period) = (self.last_pub_ns.get(), self.period_ns.get());
        if last > 0 && period > 0 {
            let lead_ns = u64::try_from(lead.as_nanos()).unwrap_or(u64::MAX);
            // From the last sample's publish time: a late sample moves the next window too.
            let wake = last.saturating_add(period).saturating_sub(lead_ns);
            let early = wake.saturating_sub(monotonic_ns());
            if early > 0 && Duration::from_nanos(early) < timeout {
                // clock_nanosleep, not the listener: its socket timeout counts in jiffies
                // (4 ms here), so it cannot end a 0.1-ms sleep on time. A sample that comes
                // earlier than `lead` before due waits for the end of the sleep.
                super::sleep_until(wake, 0);
                if stop_requested() {
                    return Err(RecvError::Stopped { role: self.tap.role, service: T::SERVICE });
                }
            }
        }
        match self.spin(start, timeout, true)? {
            Some(s) => Ok(s),
            None => Err(self.timeout(timeout)),
        }
    }

    /// Lockstep receive: the sample of cycle `cycle`. Older samples are skipped (a role that
    /// restarted may see them); a newer one means a cycle was lost, which is an error.
    pub fn recv_cycle(&self, cycle: u64, wait: WaitStrategy, timeout: Duration) -> Result<T, RecvError> {
        loop {
            let s = self.recv(wait, timeout)?;
            let got = s.header().cycle;
            if got == cycle {
                return Ok(s);
            }
            if got > cycle {
                return Err(RecvError::CycleMismatch {
                    role: self.tap.role,
                    service: T::SERVICE,
                    expected: cycle,
                    got,
                });
            }
        }
    }

    fn timeout(&self, waited: Duration) -> RecvError {
        RecvError::Timeout { role: self.tap.role, service: T::SERVICE, waited }
    }

    fn spin(&self, start: Instant, limit: Duration, yield_cpu: bool) -> Result<Option<T>, RecvError> {
        let mut polls: u32 = 0;
        loop {
            if let Some(s) = self.try_recv()? {
                return Ok(Some(s));
            }
            polls = polls.wrapping_add(1);
            if polls.is_multiple_of(32) {
                if stop_requested() {
                    return Err(RecvError::Stopped { role: self.tap.role, service: T::SERVICE });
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

    fn block(&self, start: Instant, timeout: Duration) -> Result<T, RecvError> {
        loop {
            if stop_requested() {
                return Err(RecvError::Stopped { role: self.tap.role, service: T::SERVICE });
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
                    return Err(RecvError::Wait { role: self.tap.role, service: T::SERVICE, source });
                }
            }
            if let Some(s) = self.try_recv()? {
                return Ok(s);
            }
        }
    }

    /// Consumes pending wake-ups without blocking. Call it in a WaitSet callback, or the
    /// WaitSet keeps firing.
    pub fn drain_wakeups(&self) -> Result<u64, RecvError> {
        self.listener.try_wait(|_| {}).map_err(|source| RecvError::Wait {
            role: self.tap.role,
            service: T::SERVICE,
            source,
        })
    }

    /// Attaches the subscriber side of new connections (receive does this itself). Until it
    /// has, a publisher that finds this queue full drops the sample instead of blocking.
    pub fn update_connections(&self) -> Result<(), RecvError> {
        self.tap.update_connections()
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
        self.tap.pubsub.dynamic_config().number_of_publishers()
    }
}
