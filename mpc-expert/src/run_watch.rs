//! How an expert notices that the run it serves is over, so that an expert attached by hand
//! (`mpc-expert --run PREFIX`) never outlives its run.
//!
//! Two signs, checked every [`CHECK_EVERY`]: the launcher's `Stop` on the control service (a run
//! that ends normally or by SIGINT), and the launcher's iceoryx2 node no longer alive after it
//! was once seen (a launcher killed with `kill -9` sends nothing, but iceoryx2 sees its node die
//! with its process). Only the launcher counts: a learner, actor or expert that crashes is
//! restarted by the launcher and is no sign of the run's end.

use std::time::{Duration, Instant};

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use shm_types::endpoints::{ControlReceiver, PortError};
use shm_types::{LAUNCHER_NODE, RunNamespace};

/// How often the signs are looked at (a look lists the run's few nodes).
pub const CHECK_EVERY: Duration = Duration::from_millis(200);

/// Watches one run for its end.
pub struct RunWatch {
    config: iceoryx2::config::Config,
    control: ControlReceiver,
    launcher_seen: bool,
    last_check: Instant,
}

impl RunWatch {
    /// Watches `ns`'s run, subscribing with `node` to the control service for the launcher's
    /// `Stop`. The launcher's node counts as gone only after it was once seen alive.
    pub fn new(ns: &RunNamespace, node: &Node<ipc::Service>) -> Result<Self, PortError> {
        let control = ControlReceiver::open(ns, node)?;
        Ok(Self {
            config: ns.config().clone(),
            control,
            launcher_seen: false,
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
        if self.control.stop_requested() {
            return Some("the launcher stopped the run");
        }
        let alive = self.launcher_alive()?;
        if alive {
            self.launcher_seen = true;
            return None;
        }
        self.launcher_seen.then_some("its launcher is gone")
    }

    /// Whether a node named [`LAUNCHER_NODE`] is alive in the run; `None` when the nodes could
    /// not be listed (no verdict, look again next time).
    fn launcher_alive(&self) -> Option<bool> {
        let is_launcher = |details: &Option<iceoryx2::node::NodeDetails>| {
            details
                .as_ref()
                .is_some_and(|d| d.name().as_str() == LAUNCHER_NODE)
        };
        let mut alive = false;
        Node::<ipc::Service>::list(&self.config, |state| {
            if let NodeState::Alive(view) = &state
                && is_launcher(view.details())
            {
                alive = true;
                return CallbackProgression::Stop;
            }
            CallbackProgression::Continue
        })
        .ok()?;
        Some(alive)
    }
}
