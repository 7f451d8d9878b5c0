//! The run's env-step count from the actors' episode summaries, once for the progress line,
//! `--resume` and the experiment report.

use std::collections::BTreeMap;

/// The run's env steps as the actors' episodes tell them: each actor reports its own step
/// count, which starts over when the actor is restarted, so a count that drops adds the one
/// before it. The progress line, the resume and the report's return curves all count so.
#[derive(Debug, Default, Clone)]
pub struct ActorSteps {
    /// Latest step count per actor (a restarted actor counts from its restart).
    latest: BTreeMap<u32, u64>,
    before_restarts: u64,
}

impl ActorSteps {
    /// Counts on from `env_steps` steps of a run before (a resumed run).
    pub fn starting_at(env_steps: u64) -> Self {
        Self {
            before_restarts: env_steps,
            ..Self::default()
        }
    }

    /// Actor `actor` has reported `steps` steps at the end of an episode.
    pub fn record(&mut self, actor: u32, steps: u64) {
        let entry = self.latest.entry(actor).or_default();
        if steps < *entry {
            // The actor was restarted and counts from zero again.
            self.before_restarts += *entry;
        }
        *entry = steps;
    }

    /// The run's env steps so far: the steps before the count started (a resumed run's), the
    /// counts that restarted actors dropped, and every actor's latest count.
    pub fn total(&self) -> u64 {
        self.before_restarts + self.latest.values().sum::<u64>()
    }
}
