//! The `transitions` service: every producer's [`TransitionSender`], the learner's
//! [`TransitionReceiver`].

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;

use super::{PortError, clear, create_err, io_err, listener, notifier, notify};
use crate::services::{PubSubService, TRANSITIONS};
use crate::{RunNamespace, TRANSITION_BUFFER, Transition};

/// One received transition, read in place in shared memory.
pub type TransitionSample = Sample<ipc::Service, Transition, ()>;

/// A producer's port to the learner: actors, the replay feeder and test actors. A producer
/// sends only what the learner's allowance grants ([`AllowanceGate`](crate::AllowanceGate)).
pub struct TransitionSender {
    publisher: Publisher<ipc::Service, Transition, ()>,
    wake: Notifier<ipc::Service>,
}

impl TransitionSender {
    /// Opens a publisher on the `transitions` service and the notifier of its wake event on
    /// `node`. The service has room for [`MAX_ACTORS`](crate::MAX_ACTORS) publishers plus 8
    /// for replay feeders and tools; one more is a [`PortError::Create`].
    pub fn open(ns: &RunNamespace, node: &Node<ipc::Service>) -> Result<Self, PortError> {
        let name = RunNamespace::service_name(TRANSITIONS);
        let publisher = ns
            .transitions(node)?
            .publisher_builder()
            .create()
            .map_err(create_err(&name, "transition publisher"))?;
        let wake = notifier(ns, node, TRANSITIONS)?;
        Ok(Self { publisher, wake })
    }

    /// Publishes one transition without waking the learner (see [`wake`](Self::wake)). Never
    /// blocks: the learner's buffer overwrites its oldest sample, and the allowance keeps its
    /// backlog far below that. Returns how many subscribers got it (0: no learner connected).
    pub fn send(&self, transition: Transition) -> Result<usize, PortError> {
        self.publisher.send_copy(transition).map_err(io_err(
            || RunNamespace::service_name(TRANSITIONS),
            "publishing a transition",
        ))
    }

    /// Wakes the learner for everything sent since the last wake-up (an actor wakes it after
    /// each transition, the replay feeder after each batch).
    pub fn wake(&self) {
        notify(&self.wake, TRANSITIONS);
    }
}

/// The learner's port: every producer's transitions, and the event that says some arrived.
pub struct TransitionReceiver {
    service: PubSubService<Transition>,
    subscriber: Subscriber<ipc::Service, Transition, ()>,
    wake: Listener<ipc::Service>,
}

impl TransitionReceiver {
    /// Subscribes with the service's whole buffer ([`TRANSITION_BUFFER`]).
    pub fn open(ns: &RunNamespace, node: &Node<ipc::Service>) -> Result<Self, PortError> {
        let name = RunNamespace::service_name(TRANSITIONS);
        let service = ns.transitions(node)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(TRANSITION_BUFFER)
            .create()
            .map_err(create_err(&name, "transition subscriber"))?;
        let wake = listener(ns, node, TRANSITIONS)?;
        Ok(Self {
            service,
            subscriber,
            wake,
        })
    }

    /// The next transition, if one is waiting.
    pub fn receive(&self) -> Result<Option<TransitionSample>, PortError> {
        self.subscriber.receive().map_err(io_err(
            || RunNamespace::service_name(TRANSITIONS),
            "receiving transitions",
        ))
    }

    /// The wake event, to attach to a WaitSet.
    pub fn wake_event(&self) -> &Listener<ipc::Service> {
        &self.wake
    }

    /// Resets the wake event after a wake-up.
    pub fn clear_wake(&self) {
        clear(&self.wake);
    }

    /// Producers connected now (actors, feeders): the learner shares its allowance among them.
    pub fn producers(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }
}
