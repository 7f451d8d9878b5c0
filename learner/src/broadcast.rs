//! Publishing the actor's weights and the learner's status over the run's services.

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use shm_types::policy::ActorLayout;
use shm_types::{LearnerStatus, RunNamespace, WeightsHeader};

/// The weights publisher (`[f32]` in `ActorLayout::v1()` with a [`WeightsHeader`]) and its
/// wake-up event. The service keeps the latest sample as history, so a late actor gets it.
pub struct WeightsBroadcaster {
    publisher: Publisher<ipc::Service, [f32], WeightsHeader>,
    notifier: Notifier<ipc::Service>,
    layout: ActorLayout,
}

impl WeightsBroadcaster {
    pub fn open(ns: &RunNamespace, node: &Node<ipc::Service>) -> anyhow::Result<Self> {
        let service = ns.weights(node)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(shm_types::weights_slice_len())
            .create()
            .map_err(|e| anyhow::anyhow!("cannot create the weights publisher: {e:?}"))?;
        let notifier = ns
            .event(node, "weights")?
            .notifier_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("cannot create the weights notifier: {e:?}"))?;
        Ok(Self {
            publisher,
            notifier,
            layout: ActorLayout::v1(),
        })
    }

    /// Sends one version of the weights, then wakes the actors.
    pub fn publish(&self, version: u64, updates: u64, weights: &[f32]) -> anyhow::Result<()> {
        anyhow::ensure!(
            weights.len() == self.layout.param_count(),
            "actor has {} parameters, layout needs {}",
            weights.len(),
            self.layout.param_count()
        );
        let mut sample = self
            .publisher
            .loan_slice_uninit(weights.len())
            .map_err(|e| anyhow::anyhow!("cannot loan a weights sample: {e:?}"))?;
        *sample.user_header_mut() = WeightsHeader::new(version, updates, &self.layout);
        sample
            .write_from_slice(weights)
            .send()
            .map_err(|e| anyhow::anyhow!("cannot send weights: {e:?}"))?;
        notify(&self.notifier);
        Ok(())
    }
}

/// The learner-status publisher and its wake-up event.
pub struct StatusPublisher {
    publisher: Publisher<ipc::Service, LearnerStatus, ()>,
    notifier: Notifier<ipc::Service>,
}

impl StatusPublisher {
    pub fn open(ns: &RunNamespace, node: &Node<ipc::Service>) -> anyhow::Result<Self> {
        let publisher = ns
            .learner_status(node)?
            .publisher_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("cannot create the status publisher: {e:?}"))?;
        let notifier = ns
            .event(node, "learner-status")?
            .notifier_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("cannot create the status notifier: {e:?}"))?;
        Ok(Self {
            publisher,
            notifier,
        })
    }

    pub fn publish(&self, status: &LearnerStatus) -> anyhow::Result<()> {
        self.publisher
            .send_copy(*status)
            .map_err(|e| anyhow::anyhow!("cannot send the learner status: {e:?}"))?;
        notify(&self.notifier);
        Ok(())
    }
}

/// A failed wake-up is not fatal: receivers also wake on their own timeouts.
fn notify(notifier: &Notifier<ipc::Service>) {
    if let Err(e) = notifier.notify() {
        tracing::debug!("notify failed: {e:?}");
    }
}
