//! The actor's half of the learner's rate limiter (contract in [`shm_types::LearnerStatus`]).
//!
//! The learner publishes how many transitions it accepts so far; the actor publishes only while
//! that allowance is not used up and otherwise sleeps on the status event (no spinning). When
//! the learner stops publishing for longer than the timeout it is considered gone, and the
//! actor goes on instead of waiting forever (its samples are then lost until a new learner
//! takes over, which the launcher's supervision provides).

use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use shm_types::LearnerStatus;

/// Why the actor should stop instead of publishing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// SIGINT or SIGTERM.
    Signal,
    /// The learner announced it has finished.
    LearnerFinished,
}

/// Tracks the learner's latest allowance.
pub struct Throttle {
    subscriber: Subscriber<ipc::Service, LearnerStatus, ()>,
    listener: Listener<ipc::Service>,
    latest: Option<LearnerStatus>,
    latest_at: Instant,
    sent_since_status: u64,
    timeout: Duration,
    learner_gone: bool,
}

impl Throttle {
    pub fn new(
        subscriber: Subscriber<ipc::Service, LearnerStatus, ()>,
        listener: Listener<ipc::Service>,
        timeout: Duration,
    ) -> Self {
        Self {
            subscriber,
            listener,
            latest: None,
            // Give a learner that is still starting the full timeout.
            latest_at: Instant::now(),
            sent_since_status: 0,
            timeout,
            learner_gone: false,
        }
    }

    /// The newest status seen, if any.
    pub fn latest(&self) -> Option<&LearnerStatus> {
        self.latest.as_ref()
    }

    /// Counts one published transition against the allowance.
    pub fn record_send(&mut self) {
        self.sent_since_status += 1;
    }

    fn refresh(&mut self) {
        while let Ok(Some(sample)) = self.subscriber.receive() {
            let status = *sample;
            let newer = self
                .latest
                .is_none_or(|s| status.published_unix_ns >= s.published_unix_ns);
            if newer {
                self.latest = Some(status);
                self.latest_at = Instant::now();
                self.sent_since_status = 0;
                if self.learner_gone {
                    tracing::info!("learner is back");
                    self.learner_gone = false;
                }
            }
        }
    }

    fn allowed(&self) -> bool {
        self.latest.is_some_and(|s| {
            s.transitions_accepted + self.sent_since_status < s.transitions_allowed
        })
    }

    /// Returns once the actor may publish one transition, or why it must stop.
    pub fn wait_for_allowance(&mut self, node: &Node<ipc::Service>) -> Result<(), StopReason> {
        loop {
            self.refresh();
            if self.latest.is_some_and(|s| s.finished != 0) {
                return Err(StopReason::LearnerFinished);
            }
            if self.allowed() {
                return Ok(());
            }
            if self.latest_at.elapsed() > self.timeout {
                if !self.learner_gone {
                    tracing::warn!(
                        timeout_s = self.timeout.as_secs_f64(),
                        "no learner status within the timeout: going on without rate limiting"
                    );
                    self.learner_gone = true;
                }
                return Ok(());
            }
            // Sleep until the learner announces a new status (or a short timeout, to notice
            // signals and a dead learner).
            let _ = self.listener.timed_wait(|_| {}, Duration::from_millis(50));
            if node.wait(Duration::ZERO).is_err() {
                return Err(StopReason::Signal);
            }
        }
    }
}
