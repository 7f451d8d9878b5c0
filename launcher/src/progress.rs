//! What the launcher shows while a run goes on: a progress bar on a terminal, periodic plain
//! lines otherwise (what it records is [`crate::metrics`]).

use std::collections::{BTreeMap, VecDeque};
use std::io::IsTerminal;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};

use crate::actor_steps::ActorSteps;
use shm_types::{ActionSource, EpisodeEnd, EpisodeSummary, LearnerStatus, Rejection};

/// Episodes the "recent" figures average over.
const RECENT_EPISODES: usize = 100;

/// Run-wide counters derived from the actors' episode summaries and the learner's status.
#[derive(Debug, Default)]
pub struct RunStats {
    steps: ActorSteps,
    /// Episodes the run's actors finished (a resumed run's earlier ones included).
    pub episodes: u64,
    /// Episodes finished per actor id, across its restarts.
    episodes_per_actor: BTreeMap<u32, u64>,
    /// Of those, the episodes drawn for the MPC (this launch's only: a resumed run counts
    /// them afresh; the progress line's `mpc`).
    pub mpc_episodes: u64,
    /// Steps of MPC episodes that the policy took because an expert's answer failed or came
    /// too late, summed over this launch's episodes (`expert_fallbacks` of `episodes.csv`;
    /// the line's `fallback steps`).
    pub expert_fallbacks: u64,
    /// MPC episodes the policy finished because their expert died (or none was there).
    pub experts_lost: u64,
    recent: VecDeque<EpisodeSummary>,
    /// The learner's latest status, set by the caller as it arrives; `None` before the first.
    /// Its transition counts feed [`RunStats::env_steps`], its updates the line.
    pub learner: Option<LearnerStatus>,
    /// The latest evaluation during training, as the progress line shows it.
    pub eval: Option<String>,
}

impl RunStats {
    /// The counters of a resumed run: its steps and each actor's episodes so far.
    pub fn resumed(prior: &crate::resume::PriorRun) -> Self {
        Self {
            steps: ActorSteps::starting_at(prior.env_steps),
            episodes: prior.episodes_per_actor.values().sum(),
            episodes_per_actor: prior.episodes_per_actor.clone(),
            ..Self::default()
        }
    }

    /// Counts a finished episode: its actor's step count, its source, its fallbacks and lost
    /// expert, and keeps it among the last 100 that the recent figures average over.
    pub fn on_episode(&mut self, e: &EpisodeSummary) {
        self.steps.record(e.actor_id, e.actor_env_steps);
        self.episodes += 1;
        *self.episodes_per_actor.entry(e.actor_id).or_default() += 1;
        self.mpc_episodes += u64::from(e.action_source() == Some(ActionSource::Mpc));
        self.expert_fallbacks += u64::from(e.expert_fallbacks);
        self.experts_lost += u64::from(e.expert_lost);
        self.recent.push_back(*e);
        if self.recent.len() > RECENT_EPISODES {
            self.recent.pop_front();
        }
    }

    /// Episodes actor `id` has finished, across its restarts.
    pub fn episodes_of(&self, id: u32) -> u64 {
        self.episodes_per_actor.get(&id).copied().unwrap_or(0)
    }

    /// Environment steps of the whole run: what finished episodes tell, or the transitions
    /// the learner has received if that is more (episodes can run for hundreds of steps, so
    /// their counts lag; with a prefill the learner's count includes the recordings, as the
    /// run's budget does).
    pub fn env_steps(&self) -> u64 {
        let from_episodes = self.steps.total();
        let received = self
            .learner
            .map_or(0, |s| s.transitions_accepted + s.transitions_rejected);
        from_episodes.max(received)
    }

    /// Goals reached per episode over the recent episodes.
    pub fn goals_per_episode(&self) -> f64 {
        let goals: u64 = self.recent.iter().map(|e| u64::from(e.goals_reached)).sum();
        goals as f64 / self.recent.len().max(1) as f64
    }

    /// Share of recent goal attempts that succeeded: goals reached over goals reached plus
    /// episodes that ended in a collision, a stall or the step limit. `source` narrows it to the
    /// episodes one source drove (MPC episodes chain many goals and lift the pooled figure far
    /// above what the policy alone achieves).
    pub fn recent_success_rate(&self, source: Option<ActionSource>) -> f64 {
        let episodes = || {
            self.recent
                .iter()
                .filter(move |e| source.is_none() || e.action_source() == source)
        };
        let goals: u64 = episodes().map(|e| u64::from(e.goals_reached)).sum();
        let failures = episodes()
            .filter(|e| e.episode_end() != Some(EpisodeEnd::Interrupted))
            .count() as u64;
        goals as f64 / (goals + failures).max(1) as f64
    }

    /// Policy versions between the learner's newest and the one recent episodes ran with.
    pub fn policy_lag(&self) -> f64 {
        let Some(latest) = self.learner.map(|s| s.policy_version) else {
            return 0.0;
        };
        let Some(last) = self.recent.back() else {
            return 0.0;
        };
        latest.saturating_sub(last.policy_version) as f64
    }

    /// Median of the recent MPC episodes' median expert round trips, milliseconds.
    pub fn expert_latency_ms(&self) -> f64 {
        let mut v: Vec<f32> = self
            .recent
            .iter()
            .filter(|e| e.expert_latency_p50_us > 0.0)
            .map(|e| e.expert_latency_p50_us)
            .collect();
        if v.is_empty() {
            return 0.0;
        }
        v.sort_by(f32::total_cmp);
        f64::from(v[v.len() / 2]) / 1000.0
    }

    /// ` | rejected N (reason n, ...)` when the learner refused transitions, else nothing: a
    /// broken actor or a bad recording must not go unnoticed.
    pub fn rejections(&self) -> String {
        let Some(s) = self.learner.filter(|s| s.transitions_rejected > 0) else {
            return String::new();
        };
        format!(
            " | rejected {} ({})",
            s.transitions_rejected,
            Rejection::breakdown(&s.rejected_by_reason)
        )
    }

    /// One line with every figure, for logs and the progress bar.
    pub fn line(&self) -> String {
        let (updates, ups) = self
            .learner
            .map(|s| (s.updates, s.updates_per_s))
            .unwrap_or((0, 0.0));
        format!(
            "episodes {} (mpc {}) | goals/ep {:.2} | success {:.0} % (policy {:.0} %) | updates {} ({:.0}/s) | policy lag {:.0} | expert {:.2} ms | fallback steps {} | experts lost {}",
            self.episodes,
            self.mpc_episodes,
            self.goals_per_episode(),
            100.0 * self.recent_success_rate(None),
            100.0 * self.recent_success_rate(Some(ActionSource::Policy)),
            updates,
            ups,
            self.policy_lag(),
            self.expert_latency_ms(),
            self.expert_fallbacks,
            self.experts_lost,
        ) + &self.rejections()
            + &self
                .eval
                .as_ref()
                .map(|e| format!(" | {e}"))
                .unwrap_or_default()
    }
}

/// A progress bar on a terminal, or a plain log line every `interval` elsewhere.
pub struct ProgressView {
    bar: Option<ProgressBar>,
    interval: Duration,
    last_line: Instant,
    started: Instant,
}

impl ProgressView {
    /// A bar over `total_env_steps` (the run's budget) when stderr is a terminal; otherwise
    /// nothing is drawn and [`ProgressView::update`] logs a line at most every `interval`
    /// (`progress_interval_s`).
    pub fn new(total_env_steps: u64, interval: Duration) -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let bar = ProgressBar::new(total_env_steps);
            bar.set_style(
                ProgressStyle::with_template(
                    "{elapsed_precise} [{bar:30}] {pos}/{len} env steps ({per_sec}, eta {eta})\n{msg}",
                )
                .expect("static template")
                .progress_chars("=> "),
            );
            bar
        });
        Self {
            bar,
            interval,
            last_line: Instant::now(),
            started: Instant::now(),
        }
    }

    /// Shows `stats`: moves the bar and replaces its line, or logs `env steps N (R/s) | ...`
    /// when the interval has passed (R over this launch's wall time).
    pub fn update(&mut self, stats: &RunStats) {
        let steps = stats.env_steps();
        match &self.bar {
            Some(bar) => {
                bar.set_position(steps);
                bar.set_message(stats.line());
            }
            None if self.last_line.elapsed() >= self.interval => {
                self.last_line = Instant::now();
                let rate = steps as f64 / self.started.elapsed().as_secs_f64().max(1e-9);
                tracing::info!("env steps {steps} ({rate:.0}/s) | {}", stats.line());
            }
            None => {}
        }
    }

    /// Leaves the bar drawn at its last position (the run is over); no-op without a bar.
    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(source: ActionSource, end: EpisodeEnd, goals: u32) -> EpisodeSummary {
        EpisodeSummary::new(0, 0, source, end, 100, goals, 0.0, 100, 1)
    }

    #[test]
    fn success_pools_all_episodes_or_counts_one_source() {
        let mut stats = RunStats::default();
        // Policy: 1 goal then a collision, 0 goals then a timeout -> 1 success in 3 attempts.
        stats.on_episode(&episode(ActionSource::Policy, EpisodeEnd::Collision, 1));
        stats.on_episode(&episode(ActionSource::Policy, EpisodeEnd::Truncated, 0));
        // MPC: 8 goals then the step limit -> 8 in 9. An interrupted episode has no failure.
        stats.on_episode(&episode(ActionSource::Mpc, EpisodeEnd::Truncated, 8));
        stats.on_episode(&episode(ActionSource::Mpc, EpisodeEnd::Interrupted, 0));
        assert!((stats.recent_success_rate(None) - 9.0 / 12.0).abs() < 1e-12);
        let policy = stats.recent_success_rate(Some(ActionSource::Policy));
        assert!((policy - 1.0 / 3.0).abs() < 1e-12);
        let mpc = stats.recent_success_rate(Some(ActionSource::Mpc));
        assert!((mpc - 8.0 / 9.0).abs() < 1e-12);
        assert!(
            stats.line().contains("success 75 % (policy 33 %)"),
            "{}",
            stats.line()
        );
    }

    #[test]
    fn rejections_are_shown_with_their_reasons_only_when_there_are_any() {
        let mut stats = RunStats::default();
        let mut status = LearnerStatus::default();
        stats.learner = Some(status);
        assert!(!stats.line().contains("rejected"), "{}", stats.line());
        status.transitions_rejected = 502;
        status.rejected_by_reason[Rejection::NonFinite.index()] = 500;
        status.rejected_by_reason[Rejection::BadFlag.index()] = 2;
        stats.learner = Some(status);
        assert!(
            stats
                .line()
                .ends_with(" | rejected 502 (non-finite 500, bad flag 2)"),
            "{}",
            stats.line()
        );
    }
}
