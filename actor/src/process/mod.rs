//! The actor process: steps one environment, draws MPC or policy per episode, and publishes
//! every transition to the learner.
//!
//! Data in: policy weights (pub-sub, never waited for), the learner's status (the rate
//! limiter's allowance), expert answers (request-response) and launcher commands. Data out:
//! [`Transition`]s (with their source and policy version) and one [`EpisodeSummary`] per episode.
//! Nothing here blocks without a timeout: a dead expert means the policy takes over the
//! episode, a dead learner means the actor stops waiting for its allowance.

pub mod config;
pub mod expert_client;
pub mod policy;
pub mod throttle;
pub mod worlds;

use std::time::{Duration, Instant};

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shm_types::{
    ActionSource, ControlCommand, ControlMessage, EpisodeEnd, EpisodeSummary, ExpertObstacle,
    ExpertRequest, NamespaceError, RunNamespace, Transition,
};

pub use config::{ActorConfig, Algorithm, Worlds};
use expert_client::ExpertPool;
use navsim::{Env, Scenario, ScenarioError, StepOutcome};
use policy::PolicyRunner;
use throttle::{StopReason, Throttle};

/// Why an actor could not run.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    #[error("{0}")]
    Scenario(#[from] ScenarioError),
    #[error("{0}")]
    Namespace(#[from] NamespaceError),
    #[error("invalid actor configuration: {0}")]
    Config(String),
    #[error("iceoryx2 port setup failed for {what}: {reason}")]
    Port { what: &'static str, reason: String },
}

fn port_err(what: &'static str) -> impl FnOnce(String) -> ActorError {
    move |reason| ActorError::Port { what, reason }
}

/// What an actor did, reported when it stops.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ActorReport {
    pub env_steps: u64,
    pub episodes: u64,
    pub mpc_episodes: u64,
    pub goals_reached: u64,
    pub expert_fallbacks: u64,
    pub transitions_published: u64,
    pub final_policy_version: u64,
    /// Why the actor stopped: "signal", "learner finished", "control stop", "step budget".
    pub stop_reason: &'static str,
}

/// The actor's iceoryx2 ports.
struct Ports {
    transitions: Publisher<ipc::Service, Transition, ()>,
    wake_learner: Notifier<ipc::Service>,
    episodes: Publisher<ipc::Service, EpisodeSummary, ()>,
    control: Subscriber<ipc::Service, ControlMessage, ()>,
}

impl Ports {
    fn stop_requested(&self) -> bool {
        let mut stop = false;
        while let Ok(Some(msg)) = self.control.receive() {
            stop |= msg.control_command() == Some(ControlCommand::Stop);
        }
        stop
    }
}

/// Runs actor `actor_id` of the run until a signal, a Stop command, the learner finishing or
/// the step budget.
pub fn run_actor(
    namespace: &RunNamespace,
    actor_id: u32,
    config: &ActorConfig,
) -> Result<ActorReport, ActorError> {
    config.validate().map_err(ActorError::Config)?;
    let scenarios = config.world.load().map_err(ActorError::Config)?;
    let node = namespace.node(&format!("actor-{actor_id}"))?;

    let ports = Ports {
        transitions: namespace
            .transitions(&node)?
            .publisher_builder()
            .create()
            .map_err(|e| port_err("transitions publisher")(format!("{e:?}")))?,
        wake_learner: namespace
            .event(&node, "transitions")?
            .notifier_builder()
            .create()
            .map_err(|e| port_err("transitions notifier")(format!("{e:?}")))?,
        episodes: namespace
            .episodes(&node)?
            .publisher_builder()
            .create()
            .map_err(|e| port_err("episodes publisher")(format!("{e:?}")))?,
        control: namespace
            .control(&node)?
            .subscriber_builder()
            .create()
            .map_err(|e| port_err("control subscriber")(format!("{e:?}")))?,
    };
    let weights = namespace
        .weights(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| port_err("weights subscriber")(format!("{e:?}")))?;
    let mut policy = PolicyRunner::new(weights, config.algorithm, config.exploration_noise);
    let status = namespace
        .learner_status(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| port_err("status subscriber")(format!("{e:?}")))?;
    let status_listener = namespace
        .event(&node, "learner-status")?
        .listener_builder()
        .create()
        .map_err(|e| port_err("status listener")(format!("{e:?}")))?;
    let mut throttle = Throttle::new(
        status,
        status_listener,
        Duration::from_secs_f64(config.learner_timeout_s),
    );
    let mut experts = ExpertPool::new(
        namespace.clone(),
        Duration::from_millis(config.expert_timeout_ms),
        Duration::from_millis(config.expert_cold_timeout_ms),
        Duration::from_millis(config.expert_rescan_ms),
    );

    // A replacement actor (start_run_episode > 0) draws new episodes instead of replaying the
    // ones its predecessor already ran; a fresh run (0) keeps the plain per-actor seed.
    let seed = config
        .seed
        .wrapping_add(u64::from(actor_id).wrapping_mul(0x9E37_79B9))
        .wrapping_add(config.start_run_episode.wrapping_mul(0xD1B5_4A32_D192_ED03));
    // One environment per world; world k's streams are offset by k so that a single-world
    // run is exactly what it was before several worlds existed.
    let mut envs: Vec<Env> = scenarios
        .iter()
        .enumerate()
        .map(|(k, s)| Env::new(s, seed.wrapping_add(k as u64)))
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xAC70_0000);
    // The world draw has its own stream: adding worlds changes nothing else an actor draws.
    let mut world_rng = ChaCha8Rng::seed_from_u64(seed ^ 0x3071_D500);
    // Worlds in rounds: each round visits every world once in a fresh random order, so every
    // actor's data is balanced over the worlds at any time, not just on average.
    let mut world_order: Vec<usize> = Vec::with_capacity(envs.len());
    let mut report = ActorReport::default();
    let mut request_id = 0u64;
    tracing::info!(actor_id, world = %config.world, algorithm = config.algorithm.name(), "actor started");

    'run: loop {
        let run_episode = config.start_run_episode
            + report.episodes * u64::from(config.run_actors)
            + u64::from(actor_id);
        let mpc_rate = config.mpc_rate(run_episode);
        experts.rescan(&node);
        let mut fallbacks = 0u32;
        let mut source = ActionSource::Policy;
        if rng.random::<f64>() < mpc_rate {
            if experts.known_experts() > 0 {
                source = ActionSource::Mpc;
            } else {
                fallbacks += 1;
            }
        }
        let episode_source = source;
        if world_order.is_empty() {
            world_order.extend(0..envs.len());
            world_order.shuffle(&mut world_rng);
        }
        let world = world_order.pop().expect("refilled above");
        let env = &mut envs[world];
        let scenario = &scenarios[world];
        // Before the warm-up is over, policy episodes act uniformly at random (the run's
        // steps estimated from this actor's, as the MPC-rate schedule does with episodes).
        let warming_up =
            report.env_steps * u64::from(config.run_actors) < config.uniform_warmup_env_steps;
        let mut obs = env.reset();
        let mut reset_warm_start = true;
        let mut failures_in_a_row = 0u32;
        let mut latencies_us: Vec<f32> = Vec::new();
        let mut episode = Episode::default();

        let end = loop {
            if node.wait(Duration::ZERO).is_err() {
                report.stop_reason = "signal";
                break EpisodeEnd::Interrupted;
            }
            if ports.stop_requested() {
                report.stop_reason = "control stop";
                break EpisodeEnd::Interrupted;
            }
            if config
                .max_env_steps
                .is_some_and(|max| report.env_steps >= max)
            {
                report.stop_reason = "step budget";
                break EpisodeEnd::Interrupted;
            }
            match throttle.wait_for_allowance(&node) {
                Ok(()) => {}
                Err(reason) => {
                    report.stop_reason = match reason {
                        StopReason::Signal => "signal",
                        StopReason::LearnerFinished => "learner finished",
                    };
                    break EpisodeEnd::Interrupted;
                }
            }
            policy.refresh();

            let mut step_source = source;
            let action = if source == ActionSource::Mpc {
                request_id += 1;
                let request = expert_request(
                    env,
                    &mut policy,
                    config,
                    request_id,
                    actor_id,
                    reset_warm_start,
                    &obs.0,
                );
                let started = Instant::now();
                match experts.request(&request) {
                    Ok(response) => {
                        latencies_us.push(started.elapsed().as_secs_f32() * 1e6);
                        reset_warm_start = false;
                        failures_in_a_row = 0;
                        normalise_action(scenario, response.action)
                    }
                    Err(e) => {
                        // A late or unusable answer is usually a moment of CPU contention or
                        // one hard state, not a lost expert: the policy takes this step and
                        // the next one asks again, cold (the expert's warm start is stale).
                        // Only a streak of failures hands the rest of the episode over.
                        fallbacks += 1;
                        failures_in_a_row += 1;
                        reset_warm_start = true;
                        step_source = ActionSource::Policy;
                        if failures_in_a_row >= config.expert_max_consecutive_failures {
                            tracing::info!(
                                actor_id,
                                failures_in_a_row,
                                "expert unavailable, the policy finishes the episode: {e}"
                            );
                            source = ActionSource::Policy;
                        } else {
                            tracing::debug!(
                                actor_id,
                                failures_in_a_row,
                                "expert failed once, the policy takes this step: {e}"
                            );
                        }
                        policy.act_exploring(&obs.0, &mut rng)
                    }
                }
            } else if warming_up {
                std::array::from_fn(|_| rng.random_range(-1.0f32..=1.0))
            } else {
                policy.act_exploring(&obs.0, &mut rng)
            };

            let outcome = env.step(action);
            let transition = Transition::new(
                actor_id,
                report.episodes,
                episode.steps,
                obs.0,
                action,
                outcome.reward,
                outcome.obs.0,
                outcome.terminal,
                outcome.truncated,
                step_source,
                policy.version(),
            );
            // Publishing never blocks: the subscriber buffer overwrites its oldest sample, and
            // the rate limiter keeps the learner's backlog far below that.
            if ports.transitions.send_copy(transition).is_ok() {
                report.transitions_published += 1;
                let _ = ports.wake_learner.notify();
            }
            throttle.record_send();
            report.env_steps += 1;
            episode.record(&outcome);
            if outcome.goal_reached {
                reset_warm_start = true;
            }
            obs = outcome.obs;
            if let Some(end) = episode_end(&outcome) {
                break end;
            }
        };

        if episode.steps > 0 {
            let mut summary = EpisodeSummary::new(
                actor_id,
                report.episodes,
                episode_source,
                end,
                episode.steps,
                episode.goals,
                episode.episode_return,
                report.env_steps,
                policy.version(),
            );
            summary.expert_fallbacks = fallbacks;
            summary.expert_latency_p50_us = median(&mut latencies_us);
            summary.mpc_rate = mpc_rate as f32;
            summary.world = world as u8;
            let _ = ports.episodes.send_copy(summary);
            report.episodes += 1;
            report.goals_reached += u64::from(episode.goals);
            report.mpc_episodes += u64::from(episode_source == ActionSource::Mpc);
        }
        report.expert_fallbacks += u64::from(fallbacks);
        if end == EpisodeEnd::Interrupted {
            break 'run;
        }
    }
    report.final_policy_version = policy.version();
    tracing::info!(actor_id, ?report, "actor stopped");
    Ok(report)
}

/// Running totals of one episode.
#[derive(Default)]
struct Episode {
    steps: u32,
    goals: u32,
    episode_return: f32,
}

impl Episode {
    fn record(&mut self, outcome: &StepOutcome) {
        self.steps += 1;
        self.goals += u32::from(outcome.goal_reached);
        self.episode_return += outcome.reward;
    }
}

fn episode_end(outcome: &StepOutcome) -> Option<EpisodeEnd> {
    if outcome.collided {
        Some(EpisodeEnd::Collision)
    } else if outcome.stuck {
        Some(EpisodeEnd::Stuck)
    } else if outcome.terminal {
        Some(EpisodeEnd::Collision)
    } else if outcome.truncated {
        Some(EpisodeEnd::Truncated)
    } else {
        None
    }
}

/// The expert's view of the current state: privileged obstacle list plus the nearest return.
fn expert_request(
    env: &Env,
    policy: &mut PolicyRunner,
    config: &ActorConfig,
    request_id: u64,
    actor_id: u32,
    reset_warm_start: bool,
    obs: &[f32; shm_types::OBS_DIM],
) -> ExpertRequest {
    let pose = env.pose();
    let (gx, gy) = env.goal();
    let mut request = ExpertRequest::new(
        request_id,
        actor_id,
        env.scenario().expert_world(),
        [pose.x_m as f32, pose.y_m as f32, pose.theta_rad as f32],
        [gx as f32, gy as f32],
    );
    request.reset_warm_start = u8::from(reset_warm_start);
    request.time_s = env.time_s() as f32;
    let obstacles: Vec<ExpertObstacle> = env
        .expert_obstacles()
        .iter()
        .map(|o| ExpertObstacle {
            x_m: o.x_m as f32,
            y_m: o.y_m as f32,
            radius_m: o.radius_m as f32,
            vx_mps: o.vx_mps as f32,
            vy_mps: o.vy_mps as f32,
            half_x_m: o.half_x_m as f32,
            half_y_m: o.half_y_m as f32,
            angle_rad: o.angle_rad as f32,
            omega_radps: o.omega_radps as f32,
        })
        .collect();
    let dropped = request.set_obstacles(&obstacles);
    if dropped > 0 {
        tracing::warn!(dropped, "more obstacles than an expert request carries");
    }
    if let Some((x, y)) = env.nearest_return_world() {
        request.set_nearest_return([x as f32, y as f32]);
    }
    if config.algorithm == Algorithm::Gps {
        let a = policy.act_deterministic(obs);
        let robot = &env.scenario().robot;
        request.set_policy_action([
            a[0] * robot.max_linear_mps as f32,
            a[1] * robot.max_angular_radps as f32,
        ]);
    }
    request
}

/// Physical (m/s, rad/s) to normalised [-1, 1]^2, clamped: the expert respects the same limits,
/// so clamping only removes rounding.
pub fn normalise_action(scenario: &Scenario, action: [f32; 2]) -> [f32; 2] {
    let robot = &scenario.robot;
    [
        (action[0] / robot.max_linear_mps as f32).clamp(-1.0, 1.0),
        (action[1] / robot.max_angular_radps as f32).clamp(-1.0, 1.0),
    ]
}

fn median(values: &mut [f32]) -> f32 {
    if values.is_empty() {
        return 0.0;
    }
    values.sort_by(f32::total_cmp);
    values[values.len() / 2]
}
