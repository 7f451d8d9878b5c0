//! Validation of incoming transitions: nothing malformed reaches the replay buffer.
//!
//! Actors are separate processes (and recordings are files), so a transition is untrusted
//! input: a NaN in one observation would poison every network through the critic's targets.
//! Each rejected transition is counted by reason and logged (rate-limited), never stored.

use serde::{Deserialize, Serialize};
pub use shm_types::Rejection;
use shm_types::{ActionSource, REJECTION_REASONS, Transition};

use crate::replay::Replay;

/// Checks one transition against the contracts of `shm_types::Transition`.
pub fn validate(t: &Transition, max_actors: u32) -> Result<(), Rejection> {
    let finite = t
        .observation
        .iter()
        .chain(&t.next_observation)
        .chain(&t.action)
        .chain(std::iter::once(&t.reward))
        .all(|v| v.is_finite());
    if !finite {
        return Err(Rejection::NonFinite);
    }
    if t.action.iter().any(|a| !(-1.0..=1.0).contains(a)) {
        return Err(Rejection::ActionOutOfRange);
    }
    if t.actor_id >= max_actors {
        return Err(Rejection::UnknownActor);
    }
    if t.action_source().is_none() {
        return Err(Rejection::UnknownSource);
    }
    if t.terminal > 1 || t.truncated > 1 {
        return Err(Rejection::BadFlag);
    }
    Ok(())
}

/// Counters of everything offered to the learner, over the whole run (resumes included).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct IngestCounters {
    /// Transitions that passed validation and were stored; also the write-ahead log's next index.
    pub accepted: u64,
    /// Rejections by reason, in the order of [`Rejection::ALL`].
    pub rejected_by_reason: [u64; REJECTION_REASONS],
    /// Of `accepted`, those whose action the MPC chose.
    pub accepted_mpc: u64,
    /// Of `accepted`, those whose action the policy chose.
    pub accepted_policy: u64,
    /// Episodes that ended (terminal or truncated) in accepted transitions.
    pub episodes_finished: u64,
    /// Per actor id: highest episode number seen + 1 (the actors' own episode counters).
    pub episodes_seen: Vec<u64>,
    /// Valid transitions that arrived after `max_transitions` were accepted, and were dropped:
    /// at the end of a run each actor may spend the last of its fair share of the allowance at
    /// once, and once more what it sent just before the last status (see
    /// `shm_types::LearnerStatus`): at most two shares per actor.
    #[serde(default)]
    pub past_budget: u64,
}

impl IngestCounters {
    /// Rejected transitions, summed over every reason.
    pub fn rejected(&self) -> u64 {
        self.rejected_by_reason.iter().sum()
    }
}

/// Validates and stores transitions, keeping the counters.
#[derive(Debug, Clone)]
pub struct Ingest {
    max_actors: u32,
    /// The run's counters, checkpointed in `state.json` and restored by a resume.
    pub counters: IngestCounters,
}

impl Ingest {
    /// Validation for actor ids below `max_actors`, with zeroed counters (`episodes_seen` has one
    /// entry per id).
    pub fn new(max_actors: u32) -> Self {
        Self {
            max_actors,
            counters: IngestCounters {
                episodes_seen: vec![0; max_actors as usize],
                ..IngestCounters::default()
            },
        }
    }

    /// Validates `t` and, if valid, pushes it into `replay`.
    pub fn offer(&mut self, t: &Transition, replay: &mut Replay) -> Result<(), Rejection> {
        if let Err(why) = validate(t, self.max_actors) {
            let c = &mut self.counters.rejected_by_reason[why.index()];
            *c += 1;
            // Log the first few of each kind and then every 1000th, so a broken actor cannot
            // flood the log.
            if *c <= 5 || (*c).is_multiple_of(1000) {
                tracing::warn!(
                    actor = t.actor_id,
                    episode = t.episode,
                    step = t.step,
                    count = *c,
                    "rejected transition: {why}"
                );
            }
            return Err(why);
        }
        replay.push(t);
        let c = &mut self.counters;
        c.accepted += 1;
        match t.action_source() {
            Some(ActionSource::Mpc) => c.accepted_mpc += 1,
            Some(ActionSource::Policy) => c.accepted_policy += 1,
            _ => {}
        }
        if t.is_terminal() || t.is_truncated() {
            c.episodes_finished += 1;
        }
        let seen = &mut c.episodes_seen[t.actor_id as usize];
        *seen = (*seen).max(t.episode + 1);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_types::OBS_DIM;

    fn good() -> Transition {
        Transition::new(
            1,
            3,
            0,
            [0.1; OBS_DIM],
            [1.0, -1.0],
            100.0,
            [0.2; OBS_DIM],
            false,
            true,
            ActionSource::Mpc,
            0,
        )
    }

    #[test]
    fn bad_transitions_are_counted_and_never_stored() {
        let mut replay = Replay::for_config(&crate::LearnerConfig {
            replay_capacity: 16,
            ..crate::LearnerConfig::default()
        });
        let mut ingest = Ingest::new(4);
        let mut nan = good();
        nan.next_observation[5] = f32::NAN;
        let mut inf = good();
        inf.reward = f32::INFINITY;
        let mut wide = good();
        wide.action[1] = -1.0001;
        let mut stranger = good();
        stranger.actor_id = 4;
        let mut source = good();
        source.source = 9;
        let mut flag = good();
        flag.terminal = 2;
        let cases = [
            (nan, Rejection::NonFinite),
            (inf, Rejection::NonFinite),
            (wide, Rejection::ActionOutOfRange),
            (stranger, Rejection::UnknownActor),
            (source, Rejection::UnknownSource),
            (flag, Rejection::BadFlag),
        ];
        for (t, why) in cases {
            assert_eq!(ingest.offer(&t, &mut replay), Err(why));
        }
        assert_eq!(replay.len(), 0);
        assert_eq!(ingest.counters.rejected(), 6);
        assert_eq!(ingest.counters.rejected_by_reason, [2, 1, 1, 1, 1]);

        ingest.offer(&good(), &mut replay).unwrap();
        assert_eq!(replay.len(), 1);
        assert_eq!(replay.get(0).unwrap(), good());
        let c = &ingest.counters;
        assert_eq!((c.accepted, c.accepted_mpc, c.episodes_finished), (1, 1, 1));
        assert_eq!(c.episodes_seen, vec![0, 4, 0, 0]);
    }
}
