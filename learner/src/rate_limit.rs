//! The samples-per-insert rate limiter (Reverb's idea), as counts.
//!
//! Two sides hold the update-to-data ratio `r` whatever the number of actors:
//! - the learner updates only while `updates < r * (accepted - learning_starts)`;
//! - the actors publish only while `accepted + own_sends < allowed`, where the learner
//!   publishes `allowed = learning_starts + ceil(updates / r) + lead` in its `LearnerStatus`.
//!
//! So the learner never runs ahead of the data. Each actor only knows its own sends, so with N
//! actors a published headroom `allowed - accepted` could be used N times over (at start-up the
//! headroom is `learning_starts + lead`). The learner therefore publishes one actor's fair
//! share of the headroom ([`fair_share`]: `accepted + ceil(headroom / shares)`) and re-publishes
//! whenever `accepted` or `updates` change. Each status counts what arrived before it is
//! published (the learner ingests again after its update burst and checkpoint, just before it
//! publishes), and an actor restarts counting its own sends at every status, so what it sent in
//! the moment between that ingest and the status is counted by neither and may be spent twice:
//! the whole fleet stays within two shares per actor of the target. `shares` is the number of
//! connected publishers + 1, because the status service keeps its last sample as history and
//! an actor that joins gets a share computed before it was counted; during warm-up, when
//! actors typically all join at once, it is `max_actors`. Neither side spins: the learner
//! sleeps on the transitions event, the actors on the status event. The learner can always
//! make progress because `lead >= ceil(1 / r)` (checked): the actors may always bring
//! `accepted` to the next update's threshold.

use crate::config::ConfigError;

/// The ratio arithmetic, free of IPC so it can be tested exactly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateLimiter {
    ratio: f64,
    learning_starts: u64,
    lead: u64,
}

impl RateLimiter {
    /// Fails when `lead` is too small for `ratio` (the pipeline could stall).
    pub fn new(ratio: f64, learning_starts: u64, lead: u64) -> Result<Self, ConfigError> {
        if !(ratio > 0.0 && ratio.is_finite()) {
            return Err(ConfigError::Invalid {
                key: "update_to_data_ratio",
                allowed: "a positive number".to_string(),
            });
        }
        let min_lead = (1.0 / ratio).ceil() as u64;
        if lead < min_lead {
            return Err(ConfigError::LeadTooSmall { lead, min_lead });
        }
        Ok(Self {
            ratio,
            learning_starts,
            lead,
        })
    }

    /// Updates the data so far entitles the learner to.
    pub fn updates_allowed(&self, accepted: u64) -> u64 {
        let data = accepted.saturating_sub(self.learning_starts);
        // The epsilon keeps e.g. 0.1 * 30 from flooring to 2.
        (self.ratio * data as f64 + 1e-9).floor() as u64
    }

    /// Whether, after `updates` updates, the `accepted` transitions allow one more:
    /// `updates < updates_allowed(accepted)`.
    pub fn may_update(&self, updates: u64, accepted: u64) -> bool {
        updates < self.updates_allowed(accepted)
    }

    /// The `transitions_allowed` to publish after `updates` updates.
    pub fn transitions_allowed(&self, updates: u64) -> u64 {
        self.learning_starts
            + (updates as f64 / self.ratio - 1e-9).ceil().max(0.0) as u64
            + self.lead
    }
}

/// The `transitions_allowed` to publish so that `shares` actors, each spending the whole
/// headroom it sees, together stay within `target`. Always leaves at least one transition of
/// headroom while `target > accepted`, so the pipeline cannot stall.
pub fn fair_share(target: u64, accepted: u64, shares: usize) -> u64 {
    if target <= accepted {
        return target;
    }
    let n = shares.max(1) as u64;
    accepted + (target - accepted).div_ceil(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fair_share_splits_the_headroom() {
        assert_eq!(fair_share(216, 0, 4), 54);
        assert_eq!(fair_share(216, 0, 0), 216);
        assert_eq!(fair_share(100, 97, 4), 98);
        assert_eq!(fair_share(100, 120, 4), 100);
        // Four actors each spending their share never pass the target.
        let (mut accepted, target) = (10u64, 1_000u64);
        while accepted < target {
            let allowed = fair_share(target, accepted, 4);
            accepted += 4 * (allowed - accepted);
            assert!(accepted <= target + 3);
        }
    }

    #[test]
    fn learner_never_exceeds_the_ratio_and_actors_can_always_unblock_it() {
        for &(ratio, lead) in &[(1.0, 1), (1.0, 64), (0.25, 4), (4.0, 1), (0.1, 10)] {
            let rl = RateLimiter::new(ratio, 100, lead).unwrap();
            let (mut updates, mut accepted) = (0u64, 0u64);
            // A greedy actor and a greedy learner, alternating.
            for _ in 0..5_000 {
                while accepted < rl.transitions_allowed(updates) {
                    accepted += 1;
                }
                assert!(
                    rl.may_update(updates, accepted),
                    "stall at {updates}/{accepted} (r {ratio}, lead {lead})"
                );
                while rl.may_update(updates, accepted) {
                    updates += 1;
                }
                let data = (accepted - 100) as f64;
                assert!(updates as f64 <= ratio * data + 1e-6);
                assert!(updates as f64 >= ratio * (data - lead as f64) - 1.0);
            }
        }
        assert_eq!(RateLimiter::new(1.0, 10, 5).unwrap().updates_allowed(9), 0);
        assert!(RateLimiter::new(0.25, 0, 3).is_err());
    }
}
