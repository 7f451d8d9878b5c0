//! How an expert notices that the run it serves is over, so that an expert attached by hand
//! (`mpc-expert --run PREFIX`) never outlives its run.
//!
//! Two signs, checked every [`CHECK_EVERY`]: the launcher's `Stop` on the control service (a run
//! that ends normally or by SIGINT), and the learner's status publisher gone for
//! [`LEARNER_GONE`] after it was once seen (a launcher killed with `kill -9` sends nothing, but
//! its children, the learner among them, get SIGTERM from the kernel and close their ports). A
//! learner that crashes and is restarted by the launcher leaves its stale port registered until
//! the restart, so it never looks gone.

use std::time::{Duration, Instant};

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use shm_types::{ControlCommand, ControlMessage, LearnerStatus, PubSubService, RunNamespace};

/// How often the signs are looked at (each look is a few atomic loads).
pub const CHECK_EVERY: Duration = Duration::from_millis(100);
/// How long the learner may be absent before the run counts as ended.
pub const LEARNER_GONE: Duration = Duration::from_millis(1500);

/// Watches one run for its end.
pub struct RunWatch {
    control: Subscriber<ipc::Service, ControlMessage, ()>,
    learner_status: PubSubService<LearnerStatus>,
    learner_seen: bool,
    learner_gone_since: Option<Instant>,
    last_check: Instant,
}

impl RunWatch {
    pub fn new(ns: &RunNamespace, node: &Node<ipc::Service>) -> anyhow::Result<Self> {
        let control = ns
            .control(node)?
            .subscriber_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("creating the control subscriber: {e:?}"))?;
        Ok(Self {
            control,
            learner_status: ns.learner_status(node)?,
            learner_seen: false,
            learner_gone_since: None,
            last_check: Instant::now(),
        })
    }

    /// Why the run is over, if it is; cheap to call at any rate.
    pub fn ended(&mut self) -> Option<&'static str> {
        let now = Instant::now();
        if now.duration_since(self.last_check) < CHECK_EVERY {
            return None;
        }
        self.last_check = now;
        while let Ok(Some(msg)) = self.control.receive() {
            if msg.control_command() == Some(ControlCommand::Stop) {
                return Some("the launcher stopped the run");
            }
        }
        let learners = self.learner_status.dynamic_config().number_of_publishers();
        if learners > 0 {
            self.learner_seen = true;
            self.learner_gone_since = None;
            return None;
        }
        if !self.learner_seen {
            return None;
        }
        let since = *self.learner_gone_since.get_or_insert(now);
        (now.duration_since(since) >= LEARNER_GONE).then_some("the run's learner is gone")
    }
}
