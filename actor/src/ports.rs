//! Everything an actor talks to, opened once at start: its iceoryx2 node, the run's
//! transition, episode, control, status and weights ports, and the pool of experts.

use std::time::Duration;

use foxglove_scene::LiveScene;
use iceoryx2::prelude::*;
use shm_types::endpoints::{ControlReceiver, EpisodePublisher, TransitionSender, WeightsReceiver};
use shm_types::{AllowanceGate, Limit, RunNamespace};

use crate::config::ActorConfig;
use crate::error::ActorError;
use crate::expert_client::ExpertPool;
use crate::policy::PolicyRunner;
use crate::throttle::Throttle;

/// Everything the actor talks to: the run's services and the experts.
pub(crate) struct Ports {
    pub(crate) node: Node<ipc::Service>,
    pub(crate) transitions: TransitionSender,
    pub(crate) episodes: EpisodePublisher,
    pub(crate) control: ControlReceiver,
    pub(crate) throttle: Throttle,
    pub(crate) policy: PolicyRunner,
    pub(crate) experts: ExpertPool,
    /// This actor's episodes served to the Foxglove app (`launcher --live`), if asked.
    pub(crate) live: Option<LiveScene>,
}

impl Ports {
    /// Opens every port of actor `actor_id` in the run's namespace (its node is
    /// `actor-<id>`); the experts are found later, by their pool.
    pub(crate) fn open(
        namespace: &RunNamespace,
        actor_id: u32,
        config: &ActorConfig,
        live: Option<LiveScene>,
    ) -> Result<Self, ActorError> {
        let node = namespace.node(&format!("actor-{actor_id}"))?;
        let gate = AllowanceGate::open(
            namespace,
            &node,
            Limit::Allowance,
            Duration::from_secs_f64(config.learner_timeout_s),
        )?;
        Ok(Self {
            transitions: TransitionSender::open(namespace, &node)?,
            episodes: EpisodePublisher::open(namespace, &node)?,
            control: ControlReceiver::open(namespace, &node)?,
            throttle: Throttle::new(gate),
            policy: PolicyRunner::new(
                WeightsReceiver::open(namespace, &node)?,
                config.algorithm,
                config.exploration_noise,
            ),
            experts: {
                let (timeout, cold_timeout) = config.expert_wait.limits();
                ExpertPool::new(
                    namespace.clone(),
                    timeout,
                    cold_timeout,
                    Duration::from_millis(config.expert_rescan_ms),
                )
            },
            node,
            live,
        })
    }
}
