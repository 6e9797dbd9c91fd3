//! Live copies of a run's topics for onlookers (`bench watch`, the Foxglove server): the
//! orchestrator republishes each sample it records on `<service>/live`. Those services
//! overwrite a full queue's oldest sample and have no wake-up event, so a slow or stalled
//! onlooker loses samples (and counts them from cycle gaps) but never holds up the chain or
//! the recorder, and a watcher adds no wake-up to anyone.

use std::time::{Duration, Instant};

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{PortFactory as _, ServiceName};
use iceoryx2::service::port_factory::publish_subscribe;

use super::Ipc;
use super::ports::{PortError, PublishError, RecvError, RoleNode};
use crate::wire::Topic;

/// Queue of one onlooker: 1 s at 1 kHz between two polls before it loses samples.
pub const LIVE_BUFFER: usize = 1024;
/// Onlookers per run: a watcher, a Foxglove server, a gateway and a spare.
pub const LIVE_MAX_SUBSCRIBERS: usize = 4;
/// How often the publisher re-reads whether anyone is attached.
const SUBSCRIBER_CHECK: Duration = Duration::from_millis(100);

fn live_name<T: Topic>() -> Result<ServiceName, String> {
    ServiceName::new(&format!("{}/live", T::SERVICE)).map_err(|_| T::SERVICE.to_string())
}

fn open_live<T: Topic>(node: &RoleNode) -> Result<publish_subscribe::PortFactory<Ipc, T, ()>, PortError> {
    let role = node.role();
    let name = live_name::<T>().map_err(|_| PortError::InvalidName { role, service: T::SERVICE })?;
    node.node()
        .service_builder(&name)
        .publish_subscribe::<T>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(LIVE_BUFFER)
        .subscriber_max_borrowed_samples(2)
        .history_size(0)
        .max_publishers(1)
        .max_subscribers(LIVE_MAX_SUBSCRIBERS)
        .max_nodes(super::SERVICE_MAX_NODES)
        .open_or_create()
        .map_err(|source| PortError::ServiceOpen { role, service: T::SERVICE, source })
}

/// The orchestrator's side: copies samples out as they were published (their header, the
/// publish clock included, is kept), and skips the copy while nobody watches.
#[derive(Debug)]
pub struct LivePublisher<T: Topic> {
    role: crate::wire::Role,
    publisher: Publisher<Ipc, T, ()>,
    pubsub: publish_subscribe::PortFactory<Ipc, T, ()>,
    watched: bool,
    checked: Instant,
}

impl<T: Topic> LivePublisher<T> {
    pub fn create(node: &RoleNode) -> Result<Self, PortError> {
        let pubsub = open_live::<T>(node)?;
        let publisher = pubsub
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(|source| PortError::PublisherCreate { role: node.role(), service: T::SERVICE, source })?;
        Ok(Self { role: node.role(), publisher, pubsub, watched: false, checked: Instant::now() - SUBSCRIBER_CHECK })
    }

    /// Sends a copy of `sample` to every onlooker. Never waits: a full queue loses its oldest.
    pub fn publish(&mut self, sample: &T) -> Result<(), PublishError> {
        if self.checked.elapsed() >= SUBSCRIBER_CHECK {
            self.checked = Instant::now();
            self.watched = self.pubsub.dynamic_config().number_of_subscribers() > 0;
        }
        if !self.watched {
            return Ok(());
        }
        let (role, service) = (self.role, T::SERVICE);
        let slot = self.publisher.loan_uninit().map_err(|source| PublishError::Loan { role, service, source })?;
        slot.write_payload(*sample).send().map_err(|source| PublishError::Send { role, service, source })?;
        Ok(())
    }
}

/// An onlooker's side of one live topic. Poll it; it never blocks.
#[derive(Debug)]
pub struct LiveSubscriber<T: Topic> {
    role: crate::wire::Role,
    subscriber: Subscriber<Ipc, T, ()>,
    last_cycle: Option<u64>,
    lost: u64,
    received: u64,
}

impl<T: Topic> LiveSubscriber<T> {
    pub fn create(node: &RoleNode) -> Result<Self, PortError> {
        let subscriber = open_live::<T>(node)?
            .subscriber_builder()
            .buffer_size(LIVE_BUFFER)
            .create()
            .map_err(|source| PortError::SubscriberCreate { role: node.role(), service: T::SERVICE, source })?;
        Ok(Self { role: node.role(), subscriber, last_cycle: None, lost: 0, received: 0 })
    }

    /// Next sample, or `None` when the queue is empty.
    pub fn try_recv(&mut self) -> Result<Option<T>, RecvError> {
        match self.subscriber.receive() {
            Ok(Some(s)) => {
                self.received += 1;
                Ok(Some(*s.payload()))
            }
            Ok(None) => Ok(None),
            Err(source) => Err(RecvError::Receive { role: self.role, service: T::SERVICE, source }),
        }
    }

    /// Like [`Self::try_recv`] for a topic with one sample per plant cycle: a gap in the
    /// cycles is counted as lost (overwritten while this onlooker was slow).
    pub fn try_recv_cycle(&mut self) -> Result<Option<T>, RecvError> {
        let s = self.try_recv()?;
        if let Some(s) = &s {
            let k = s.header().cycle;
            if let Some(last) = self.last_cycle {
                self.lost += k.saturating_sub(last + 1);
            }
            self.last_cycle = Some(k);
        }
        Ok(s)
    }

    /// Samples lost to overwriting, as far as [`Self::try_recv_cycle`] could tell.
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// Samples received so far.
    pub fn received(&self) -> u64 {
        self.received
    }
}
