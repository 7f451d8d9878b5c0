//! One actor's run: steps one environment, draws MPC or policy per episode, and publishes
//! every transition to the learner.
//!
//! Data in: policy weights (pub-sub, never waited for), the learner's status (the rate
//! limiter's allowance), expert answers (request-response) and launcher commands. Data out:
//! [`Transition`](shm_types::Transition)s (with their source and policy version) and one
//! [`EpisodeSummary`] per episode. An MPC episode waits for every expert answer (by default;
//! see [`crate::config::ExpertWait`]), but nothing blocks without a limit: a dead expert means the
//! policy takes over the episode, a dead learner means the actor stops waiting for its
//! allowance, and a signal or Stop ends any wait.
//!
//! [`run_actor`] reads as its phases: open the ports, seed the worlds, then episode after
//! episode: plan it (MPC or policy, which world), run it step by step (`episode.rs`), report it.

use std::time::Duration;

use foxglove_scene::{LiveScene, Progress};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shm_types::{ActionSource, EpisodeEnd, EpisodeSummary, RunNamespace};

use crate::config::ActorConfig;
use crate::episode::{self, EpisodeOutcome, EpisodePlan};
use crate::error::ActorError;
use crate::ports::Ports;
use crate::report::ActorReport;
use navsim::{Env, Scenario};

/// The actor's worlds and random streams, seeded once.
struct Environments {
    envs: Vec<Env>,
    /// Episode draws (MPC or policy) and policy exploration.
    rng: ChaCha8Rng,
    /// The world draw has its own stream: adding worlds changes nothing else an actor draws.
    world_rng: ChaCha8Rng,
    /// Worlds in rounds: each round visits every world once in a fresh random order, so every
    /// actor's data is balanced over the worlds at any time, not just on average.
    world_order: Vec<usize>,
}

impl Environments {
    fn seed(actor_id: u32, config: &ActorConfig, scenarios: &[Scenario]) -> Self {
        // A replacement actor (start_run_episode > 0) draws new episodes instead of replaying
        // the ones its predecessor already ran; a fresh run (0) keeps the plain per-actor seed.
        let seed = config
            .seed
            .wrapping_add(u64::from(actor_id).wrapping_mul(0x9E37_79B9))
            .wrapping_add(config.start_run_episode.wrapping_mul(0xD1B5_4A32_D192_ED03));
        // One environment per world; world k's streams are offset by k so that a single-world
        // run is exactly what it was before several worlds existed.
        let envs = scenarios
            .iter()
            .enumerate()
            .map(|(k, s)| Env::new(s, seed.wrapping_add(k as u64)))
            .collect::<Vec<_>>();
        Self {
            world_order: Vec::with_capacity(envs.len()),
            envs,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0xAC70_0000),
            world_rng: ChaCha8Rng::seed_from_u64(seed ^ 0x3071_D500),
        }
    }

    /// The next world of the current round (a new round, shuffled, when this one is done).
    fn next_world(&mut self) -> usize {
        if self.world_order.is_empty() {
            self.world_order.extend(0..self.envs.len());
            self.world_order.shuffle(&mut self.world_rng);
        }
        self.world_order.pop().expect("refilled above")
    }
}

/// Runs actor `actor_id` of the run until a signal, a Stop command, the learner finishing or
/// the step budget; shows its steps on `live` while a Foxglove client watches.
pub fn run_actor(
    namespace: &RunNamespace,
    actor_id: u32,
    config: &ActorConfig,
    live: Option<LiveScene>,
) -> Result<ActorReport, ActorError> {
    config.validate().map_err(ActorError::Config)?;
    let scenarios = config.world.load().map_err(ActorError::Config)?;
    let mut ports = Ports::open(namespace, actor_id, config, live)?;
    let mut worlds = Environments::seed(actor_id, config, &scenarios);
    let mut report = ActorReport::default();
    let mut request_id = 0u64;
    tracing::info!(actor_id, world = %config.world, algorithm = config.algorithm.name(), "actor started");

    loop {
        let plan = plan_episode(actor_id, config, &report, &mut ports, &mut worlds);
        let world = plan.world;
        let outcome = episode::run(
            &plan,
            config,
            &mut ports,
            &mut worlds.envs[world],
            &scenarios[world],
            &mut worlds.rng,
            &mut report,
            &mut request_id,
        );
        report_episode(actor_id, &plan, &outcome, &mut ports, &mut report);
        if outcome.end == EpisodeEnd::Interrupted {
            break;
        }
    }
    report.final_policy_version = ports.policy.version();
    tracing::info!(actor_id, ?report, "actor stopped");
    Ok(report)
}

/// Draws the next episode: who drives it (the MPC-rate schedule, if an expert is known) and
/// in which world.
fn plan_episode(
    actor_id: u32,
    config: &ActorConfig,
    report: &ActorReport,
    ports: &mut Ports,
    worlds: &mut Environments,
) -> EpisodePlan {
    let run_episode = config.start_run_episode
        + report.episodes * u64::from(config.run_actors)
        + u64::from(actor_id);
    let mpc_rate = config.mpc_rate(run_episode);
    ports.experts.rescan(&ports.node);
    let mut expert_missing = false;
    let mut source = ActionSource::Policy;
    if worlds.rng.random::<f64>() < mpc_rate {
        // When answers are waited for, so is an expert that is not up yet (the run's start).
        if ports.experts.known_experts() == 0 && config.expert_wait.late_means_dead() {
            // Only a signal cuts this wait short: a Stop command read here would be lost to
            // `must_stop`, which ends the episode before its first step either way.
            let (limit, _) = config.expert_wait.limits();
            let node = &ports.node;
            let mut signalled = || node.wait(Duration::ZERO).is_err().then_some("signal");
            ports
                .experts
                .wait_for_an_expert(node, limit, &mut signalled);
        }
        if ports.experts.known_experts() > 0 {
            source = ActionSource::Mpc;
        } else {
            expert_missing = true;
        }
    }
    let world = worlds.next_world();
    // Before the warm-up is over, policy episodes act uniformly at random (the run's steps
    // estimated from this actor's, as the MPC-rate schedule does with episodes).
    let warming_up =
        report.env_steps * u64::from(config.run_actors) < config.uniform_warmup_env_steps;
    EpisodePlan {
        actor_id,
        mpc_rate,
        source,
        world,
        warming_up,
        expert_missing,
    }
}

/// Publishes the episode's summary (if it took a step) and adds it to the actor's report.
fn report_episode(
    actor_id: u32,
    plan: &EpisodePlan,
    outcome: &EpisodeOutcome,
    ports: &mut Ports,
    report: &mut ActorReport,
) {
    let totals = &outcome.totals;
    if totals.steps > 0 {
        let mut summary = EpisodeSummary::new(
            actor_id,
            report.episodes,
            plan.source,
            outcome.end,
            totals.steps,
            totals.goals,
            totals.episode_return,
            report.env_steps,
            ports.policy.version(),
        );
        summary.expert_fallbacks = outcome.fallbacks;
        summary.expert_lost = u8::from(outcome.expert_lost);
        summary.expert_latency_p50_us = outcome.expert_latency_p50_us;
        summary.mpc_rate = plan.mpc_rate as f32;
        summary.world = plan.world as u8;
        let _ = ports.episodes.send(summary);
        report.episodes += 1;
        report.goals_reached += u64::from(totals.goals);
        report.mpc_episodes += u64::from(plan.source == ActionSource::Mpc);
        if let Some(live) = &mut ports.live {
            let end = outcome.end.name();
            live.note(
                format!(
                    "episode {} ({}) ended: {end} after {} steps, {} goals",
                    report.episodes,
                    plan.source.name(),
                    totals.steps,
                    totals.goals
                ),
                outcome.end != EpisodeEnd::Truncated,
            );
            live.progress(&Progress {
                actor_id,
                episodes: report.episodes,
                env_steps: report.env_steps,
                source: plan.source.name().to_string(),
                end: end.to_string(),
                goals: totals.goals,
                episode_return: totals.episode_return,
                mpc_rate: plan.mpc_rate as f32,
                policy_version: ports.policy.version(),
            });
        }
    }
    report.expert_fallbacks += u64::from(outcome.fallbacks);
    report.experts_lost += u64::from(outcome.expert_lost);
}
