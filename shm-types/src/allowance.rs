//! The producer's half of the learner's rate limiter, once for every producer.
//!
//! The contract (see [`LearnerStatus`]): a producer may publish while
//! `transitions_accepted + its own sends since that status < transitions_allowed`, and sleeps on
//! the status event otherwise. The status doubles as the heartbeat: none for the learner
//! timeout means the learner is gone. What a producer does then is its own choice (an actor goes
//! on unthrottled until a learner is back, the replay feeder stops, a test actor exits), so the
//! gate reports it and leaves the decision to the caller.

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use iceoryx2::prelude::*;

use crate::endpoints::{PortError, StatusReceiver};
use crate::{LearnerStatus, REJECTION_REASONS, RunNamespace};

/// What bounds a producer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Limit {
    /// The learner's allowance: the paper's update-to-data ratio holds.
    Allowance,
    /// At most this many sent transitions the learner has not taken yet (accepted or refused),
    /// whatever its allowance: a prefill that fills the buffer faster than the learner updates.
    InFlight(u64),
}

/// Whether one more transition may be sent now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Allowance {
    /// Send it (then call [`AllowanceGate::sent`]).
    Granted,
    /// Not now: wait for the next status ([`AllowanceGate::wait`]).
    Exhausted,
    /// The learner announced that it has finished: stop.
    LearnerFinished,
    /// No status for the learner timeout (or never one): the learner is gone.
    LearnerSilent,
}

/// One producer's view of the learner's allowance.
pub struct AllowanceGate {
    status: StatusReceiver,
    limit: Limit,
    timeout: Duration,
    latest: Option<LearnerStatus>,
    /// When the newest status arrived (the gate's creation before the first: a learner that is
    /// still starting gets the whole timeout).
    heard_at: Instant,
    sent_since_status: u64,
    /// Sends since the first status, and what the learner had taken (accepted + refused) and
    /// refused by reason at that status: how a producer tells its own transitions' fate.
    sent_since_first: u64,
    taken_at_first: u64,
    rejected_at_first: [u64; REJECTION_REASONS],
}

impl AllowanceGate {
    /// A gate on `ns`'s learner; `timeout` is how long a silent learner is waited for.
    pub fn open(
        ns: &RunNamespace,
        node: &Node<ipc::Service>,
        limit: Limit,
        timeout: Duration,
    ) -> Result<Self, PortError> {
        Ok(Self {
            status: StatusReceiver::open(ns, node)?,
            limit,
            timeout,
            latest: None,
            heard_at: Instant::now(),
            sent_since_status: 0,
            sent_since_first: 0,
            taken_at_first: 0,
            rejected_at_first: [0; REJECTION_REASONS],
        })
    }

    /// Reads every status that arrived and says whether one more transition may be sent.
    pub fn check(&mut self) -> Allowance {
        self.refresh();
        if self.latest.is_some_and(|s| s.finished != 0) {
            Allowance::LearnerFinished
        } else if self.granted() {
            Allowance::Granted
        } else if self.heard_at.elapsed() > self.timeout {
            Allowance::LearnerSilent
        } else {
            Allowance::Exhausted
        }
    }

    /// Counts one sent transition against the allowance.
    pub fn sent(&mut self) {
        self.sent_since_status += 1;
        self.sent_since_first += 1;
    }

    /// Sleeps until the learner publishes a status or `at_most` passes.
    pub fn wait(&self, at_most: Duration) {
        self.status.wait(at_most);
    }

    /// The newest status, if any arrived.
    pub fn latest(&self) -> Option<&LearnerStatus> {
        self.latest.as_ref()
    }

    /// How long since the newest status (or since the gate opened, before the first).
    pub fn silent_for(&self) -> Duration {
        self.heard_at.elapsed()
    }

    /// Transitions sent since the first status.
    pub fn sent_since_first(&self) -> u64 {
        self.sent_since_first
    }

    /// Transitions the learner has taken (accepted or refused) since the first status; `None`
    /// before one arrived. Other producers' transitions count too.
    pub fn taken_since_first(&self) -> Option<u64> {
        let s = self.latest.as_ref()?;
        Some((s.transitions_accepted + s.transitions_rejected).saturating_sub(self.taken_at_first))
    }

    /// The learner's refusals by reason at the first status (a resumed learner counts on).
    pub fn rejected_at_first(&self) -> [u64; REJECTION_REASONS] {
        self.rejected_at_first
    }

    fn refresh(&mut self) {
        self.status.clear_wake();
        while let Ok(Some(status)) = self.status.receive() {
            self.observe(status);
        }
    }

    fn observe(&mut self, status: LearnerStatus) {
        // A status from a learner that died long ago (the service's history) is no heartbeat,
        // and one older than the newest seen (two learners overlapping at a restart) is stale.
        let age_ns = unix_now_ns().saturating_sub(status.published_unix_ns);
        if status.published_unix_ns != 0 && age_ns > self.timeout.as_nanos() as u64 {
            return;
        }
        if self
            .latest
            .is_some_and(|s| status.published_unix_ns < s.published_unix_ns)
        {
            return;
        }
        if self.latest.is_none() {
            self.taken_at_first = status.transitions_accepted + status.transitions_rejected;
            self.rejected_at_first = status.rejected_by_reason;
        }
        self.latest = Some(status);
        self.heard_at = Instant::now();
        self.sent_since_status = 0;
    }

    fn granted(&self) -> bool {
        let Some(s) = &self.latest else {
            return false;
        };
        match self.limit {
            Limit::Allowance => {
                s.transitions_accepted + self.sent_since_status < s.transitions_allowed
            }
            Limit::InFlight(max) => {
                let taken = self.taken_since_first().unwrap_or(0);
                self.sent_since_first.saturating_sub(taken) < max
            }
        }
    }
}

fn unix_now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}
