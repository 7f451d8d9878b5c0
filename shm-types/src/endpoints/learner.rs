//! What the learner publishes: its status (the allowance and heartbeat) and the policy weights.

use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;

use super::{PortError, clear, create_err, io_err, listener, notifier, notify};
use crate::policy::ActorLayout;
use crate::services::{LEARNER_STATUS, WEIGHTS};
use crate::{LearnerStatus, RunNamespace, WeightsHeader};

/// One received version of the weights, read in place in shared memory.
pub type WeightsSample = Sample<ipc::Service, [f32], WeightsHeader>;

/// The learner's status publisher. The status is the rate limiter's allowance and the
/// learner's heartbeat at once (contract in [`LearnerStatus`]).
pub struct StatusPublisher {
    publisher: Publisher<ipc::Service, LearnerStatus, ()>,
    wake: Notifier<ipc::Service>,
}

impl StatusPublisher {
    /// Opens the `learner-status` service's publisher and the notifier of its wake event on
    /// `node` (the learner's; a run has one learner).
    pub fn open(ns: &RunNamespace, node: &Node<ipc::Service>) -> Result<Self, PortError> {
        let name = RunNamespace::service_name(LEARNER_STATUS);
        let publisher = ns
            .learner_status(node)?
            .publisher_builder()
            .create()
            .map_err(create_err(&name, "status publisher"))?;
        let wake = notifier(ns, node, LEARNER_STATUS)?;
        Ok(Self { publisher, wake })
    }

    /// Publishes one status, then wakes every producer waiting for its allowance.
    pub fn publish(&self, status: &LearnerStatus) -> Result<(), PortError> {
        self.publisher.send_copy(*status).map_err(io_err(
            || RunNamespace::service_name(LEARNER_STATUS),
            "sending the learner status",
        ))?;
        notify(&self.wake, LEARNER_STATUS);
        Ok(())
    }
}

/// A reader of the learner's status. Producers read it through
/// [`AllowanceGate`](crate::AllowanceGate); the launcher reads it for progress. The service keeps
/// the newest status as history, so a late subscriber gets it at once.
pub struct StatusReceiver {
    subscriber: Subscriber<ipc::Service, LearnerStatus, ()>,
    wake: Listener<ipc::Service>,
}

impl StatusReceiver {
    /// Subscribes to the `learner-status` service and opens the listener of its wake event on
    /// `node`.
    pub fn open(ns: &RunNamespace, node: &Node<ipc::Service>) -> Result<Self, PortError> {
        let name = RunNamespace::service_name(LEARNER_STATUS);
        let subscriber = ns
            .learner_status(node)?
            .subscriber_builder()
            .create()
            .map_err(create_err(&name, "status subscriber"))?;
        let wake = listener(ns, node, LEARNER_STATUS)?;
        Ok(Self { subscriber, wake })
    }

    /// The next status in arrival order, if one is waiting.
    pub fn receive(&self) -> Result<Option<LearnerStatus>, PortError> {
        self.subscriber
            .receive()
            .map(|sample| sample.map(|s| *s))
            .map_err(io_err(
                || RunNamespace::service_name(LEARNER_STATUS),
                "receiving the learner status",
            ))
    }

    /// Sleeps until the learner publishes a status or `at_most` passes.
    pub fn wait(&self, at_most: Duration) {
        let _ = self.wake.timed_wait(|_| {}, at_most);
    }

    /// The wake event, to attach to a WaitSet.
    pub fn wake_event(&self) -> &Listener<ipc::Service> {
        &self.wake
    }

    /// Resets the wake event after a WaitSet wake-up.
    pub fn clear_wake(&self) {
        clear(&self.wake);
    }
}

/// The learner's weights publisher: the actor network flat in [`ActorLayout::v1`] order with a
/// [`WeightsHeader`]. The service keeps the latest version as history, so a late actor gets it.
pub struct WeightsPublisher {
    publisher: Publisher<ipc::Service, [f32], WeightsHeader>,
    wake: Notifier<ipc::Service>,
    layout: ActorLayout,
}

impl WeightsPublisher {
    /// Opens the `weights` service's publisher on `node`, its samples sized for
    /// [`ActorLayout::v1`] ([`ActorLayout::param_count`] values), and the notifier of its wake
    /// event.
    pub fn open(ns: &RunNamespace, node: &Node<ipc::Service>) -> Result<Self, PortError> {
        let name = RunNamespace::service_name(WEIGHTS);
        let layout = ActorLayout::v1();
        let publisher = ns
            .weights(node)?
            .publisher_builder()
            .initial_max_slice_len(layout.param_count())
            .create()
            .map_err(create_err(&name, "weights publisher"))?;
        let wake = notifier(ns, node, WEIGHTS)?;
        Ok(Self {
            publisher,
            wake,
            layout,
        })
    }

    /// Sends one version of the weights, then wakes the actors.
    pub fn publish(&self, version: u64, updates: u64, weights: &[f32]) -> Result<(), PortError> {
        let name = RunNamespace::service_name(WEIGHTS);
        if weights.len() != self.layout.param_count() {
            return Err(PortError::Io {
                service: name,
                action: "publishing the weights",
                reason: format!(
                    "the actor has {} parameters, layout v1 needs {}",
                    weights.len(),
                    self.layout.param_count()
                ),
            });
        }
        let mut sample = self
            .publisher
            .loan_slice_uninit(weights.len())
            .map_err(io_err(|| name.clone(), "loaning a weights sample"))?;
        *sample.user_header_mut() = WeightsHeader::new(version, updates, &self.layout);
        sample
            .write_from_slice(weights)
            .send()
            .map_err(io_err(|| name.clone(), "sending the weights"))?;
        notify(&self.wake, WEIGHTS);
        Ok(())
    }
}

/// A reader of the policy weights (actors, the launcher's evaluator); it never waits for them.
pub struct WeightsReceiver {
    subscriber: Subscriber<ipc::Service, [f32], WeightsHeader>,
}

impl WeightsReceiver {
    /// Subscribes to the `weights` service on `node`. No wake event: the reader polls with
    /// [`receive`](Self::receive) between its steps.
    pub fn open(ns: &RunNamespace, node: &Node<ipc::Service>) -> Result<Self, PortError> {
        let subscriber = ns
            .weights(node)?
            .subscriber_builder()
            .create()
            .map_err(create_err(
                &RunNamespace::service_name(WEIGHTS),
                "weights subscriber",
            ))?;
        Ok(Self { subscriber })
    }

    /// The next version in arrival order, if one is waiting.
    pub fn receive(&self) -> Result<Option<WeightsSample>, PortError> {
        self.subscriber.receive().map_err(io_err(
            || RunNamespace::service_name(WEIGHTS),
            "receiving weights",
        ))
    }
}
