//! The actor's policy on top of the learner's rate limiter ([`shm_types::AllowanceGate`]).
//!
//! The actor publishes only while the allowance is not used up and otherwise sleeps on the
//! status event (no spinning). When the learner stops publishing for longer than the timeout
//! it is considered gone, and the actor goes on unthrottled instead of waiting forever (its
//! samples are then lost until a new learner takes over, which the launcher's supervision
//! provides); the first status of a new learner throttles it again.

use std::time::Duration;

use iceoryx2::prelude::*;
use shm_types::{Allowance, AllowanceGate, LearnerStatus};

/// Longest sleep between two looks at the allowance, so that a signal or a dead learner is
/// noticed while the allowance is spent.
const WAIT: Duration = Duration::from_millis(50);

/// Why the actor should stop instead of publishing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// SIGINT or SIGTERM.
    Signal,
    /// The learner announced it has finished.
    LearnerFinished,
}

/// The allowance gate and whether the actor is running unthrottled.
pub struct Throttle {
    gate: AllowanceGate,
    learner_gone: bool,
}

impl Throttle {
    /// Throttles by `gate` (its timeout is the actor's `learner_timeout_s`); the learner
    /// counts as present until the gate first reports it silent.
    pub fn new(gate: AllowanceGate) -> Self {
        Self {
            gate,
            learner_gone: false,
        }
    }

    /// The newest status seen, if any.
    pub fn latest(&self) -> Option<&LearnerStatus> {
        self.gate.latest()
    }

    /// Counts one published transition against the allowance.
    pub fn record_send(&mut self) {
        self.gate.sent();
    }

    /// Returns once the actor may publish one transition, or why it must stop.
    pub fn wait_for_allowance(&mut self, node: &Node<ipc::Service>) -> Result<(), StopReason> {
        loop {
            let allowance = self.gate.check();
            if allowance != Allowance::LearnerSilent && self.learner_gone {
                tracing::info!("learner is back");
                self.learner_gone = false;
            }
            match allowance {
                Allowance::Granted => return Ok(()),
                Allowance::LearnerFinished => return Err(StopReason::LearnerFinished),
                Allowance::LearnerSilent => {
                    if !self.learner_gone {
                        tracing::warn!(
                            silent_s = self.gate.silent_for().as_secs_f64(),
                            "no learner status within the timeout: going on without rate limiting"
                        );
                        self.learner_gone = true;
                    }
                    return Ok(());
                }
                Allowance::Exhausted => {
                    self.gate.wait(WAIT);
                    if node.wait(Duration::ZERO).is_err() {
                        return Err(StopReason::Signal);
                    }
                }
            }
        }
    }
}
