//! One episode, step by step: the allowance, the action (expert, policy or warm-up noise), the
//! environment step, the transition.

use std::time::{Duration, Instant};

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use shm_types::{ActionSource, EpisodeEnd, ExpertObstacle, ExpertRequest, OBS_DIM, Transition};

use crate::config::{ActorConfig, Algorithm};
use crate::expert_client::ExpertError;
use crate::policy::PolicyRunner;
use crate::ports::Ports;
use crate::report::ActorReport;
use crate::throttle::StopReason;
use navsim::{Env, Scenario, StepOutcome, TraceStep};

/// What was decided before the episode's first step.
pub(super) struct EpisodePlan {
    pub actor_id: u32,
    /// The MPC rate of the schedule at this episode.
    pub mpc_rate: f64,
    /// Who drives the episode (the policy may still take steps of an MPC episode).
    pub source: ActionSource,
    /// Index into the actor's worlds.
    pub world: usize,
    /// Policy episodes act uniformly at random until the warm-up is over.
    pub warming_up: bool,
    /// The draw chose MPC but no expert was known: the policy drives, and the episode counts
    /// as one whose expert was lost.
    pub expert_missing: bool,
}

/// Running totals of one episode.
#[derive(Default)]
pub(super) struct EpisodeTotals {
    pub steps: u32,
    pub goals: u32,
    pub episode_return: f32,
}

impl EpisodeTotals {
    fn record(&mut self, outcome: &StepOutcome) {
        self.steps += 1;
        self.goals += u32::from(outcome.goal_reached);
        self.episode_return += outcome.reward;
    }
}

/// How an episode went.
pub(super) struct EpisodeOutcome {
    pub end: EpisodeEnd,
    pub totals: EpisodeTotals,
    /// Steps of an episode drawn for the MPC that the policy took (failed or late answers,
    /// and every step after a hand-over).
    pub fallbacks: u32,
    /// The expert died during this MPC episode (or none was there when it was drawn), and
    /// the policy finished it.
    pub expert_lost: bool,
    pub expert_latency_p50_us: f32,
}

/// The expert's side of an episode: whether it still drives, and its warm start.
struct ExpertDrive {
    source: ActionSource,
    reset_warm_start: bool,
    failures_in_a_row: u32,
    fallbacks: u32,
    lost: bool,
    latencies_us: Vec<f32>,
}

/// Runs one episode until it ends or the actor must stop (then `EpisodeEnd::Interrupted`,
/// with the reason in `report.stop_reason`).
#[allow(clippy::too_many_arguments)]
pub(super) fn run(
    plan: &EpisodePlan,
    config: &ActorConfig,
    ports: &mut Ports,
    env: &mut Env,
    scenario: &Scenario,
    rng: &mut ChaCha8Rng,
    report: &mut ActorReport,
    request_id: &mut u64,
) -> EpisodeOutcome {
    let mut obs = env.reset();
    let mut expert = ExpertDrive {
        source: plan.source,
        reset_warm_start: true,
        failures_in_a_row: 0,
        fallbacks: 0,
        lost: plan.expert_missing,
        latencies_us: Vec::new(),
    };
    let mut totals = EpisodeTotals::default();
    let end = loop {
        if let Some(reason) = must_stop(config, ports, report) {
            report.stop_reason = reason;
            break EpisodeEnd::Interrupted;
        }
        ports.policy.refresh();

        let (action, step_source) = if expert.source == ActionSource::Mpc {
            *request_id += 1;
            let request = expert_request(
                env,
                &mut ports.policy,
                config,
                *request_id,
                plan.actor_id,
                expert.reset_warm_start,
                &obs.0,
            );
            match expert_action(&request, &mut expert, config, ports, scenario, rng, &obs.0) {
                Ok(step) => step,
                Err(reason) => {
                    report.stop_reason = reason;
                    break EpisodeEnd::Interrupted;
                }
            }
        } else if plan.warming_up {
            let a = std::array::from_fn(|_| rng.random_range(-1.0f32..=1.0));
            (a, ActionSource::Policy)
        } else {
            (
                ports.policy.act_exploring(&obs.0, rng),
                ActionSource::Policy,
            )
        };

        let drawn_for_mpc = plan.source == ActionSource::Mpc || plan.expert_missing;
        expert.fallbacks += u32::from(drawn_for_mpc && step_source == ActionSource::Policy);
        let (from, goal) = (env.pose(), env.goal());
        let outcome = env.step(action);
        if let Some(live) = ports.live.as_mut().filter(|l| l.watched()) {
            live.step(&TraceStep::new(from, goal, action, &outcome, env), env);
            if outcome.goal_reached {
                live.note(
                    format!("goal reached at ({:.2}, {:.2})", goal.0, goal.1),
                    false,
                );
            }
        }
        let transition = Transition::new(
            plan.actor_id,
            report.episodes,
            totals.steps,
            obs.0,
            action,
            outcome.reward,
            outcome.obs.0,
            outcome.terminal,
            outcome.truncated,
            step_source,
            ports.policy.version(),
        );
        if ports.transitions.send(transition).is_ok() {
            report.transitions_published += 1;
            ports.transitions.wake();
        }
        ports.throttle.record_send();
        report.env_steps += 1;
        totals.record(&outcome);
        if outcome.goal_reached {
            expert.reset_warm_start = true;
        }
        obs = outcome.obs;
        if let Some(end) = episode_end(&outcome) {
            break end;
        }
    };
    EpisodeOutcome {
        end,
        totals,
        fallbacks: expert.fallbacks,
        expert_lost: expert.lost,
        expert_latency_p50_us: median(&mut expert.latencies_us),
    }
}

/// Why the actor must stop before its next step, if it must: a signal, a Stop command, the
/// step budget, or the learner finished; otherwise waits for the learner's allowance.
fn must_stop(
    config: &ActorConfig,
    ports: &mut Ports,
    report: &ActorReport,
) -> Option<&'static str> {
    if ports.node.wait(Duration::ZERO).is_err() {
        return Some("signal");
    }
    if ports.control.stop_requested() {
        return Some("control stop");
    }
    if config
        .max_env_steps
        .is_some_and(|max| report.env_steps >= max)
    {
        return Some("step budget");
    }
    match ports.throttle.wait_for_allowance(&ports.node) {
        Ok(()) => None,
        Err(StopReason::Signal) => Some("signal"),
        Err(StopReason::LearnerFinished) => Some("learner finished"),
    }
}

/// Asks the experts for this step's action, waiting as `config.expert_wait` says; `Err` is
/// the reason the actor must stop, which came while it waited.
///
/// A dead expert (none serving, the request dropped unanswered, or, when answers are waited
/// for, silence past the limit) hands the rest of the episode to the policy at once. A failed
/// answer (and, against a deadline, a late one) is usually one hard state or a moment of CPU
/// contention, not a lost expert: the policy takes this step and the next one asks again,
/// cold (the expert's warm start is stale). Only a streak of
/// `expert_max_consecutive_failures` hands the rest of the episode over.
fn expert_action(
    request: &ExpertRequest,
    expert: &mut ExpertDrive,
    config: &ActorConfig,
    ports: &mut Ports,
    scenario: &Scenario,
    rng: &mut ChaCha8Rng,
    obs: &[f32; OBS_DIM],
) -> Result<([f32; 2], ActionSource), &'static str> {
    let started = Instant::now();
    let (node, control) = (&ports.node, &ports.control);
    let mut stop = || {
        if node.wait(Duration::ZERO).is_err() {
            Some("signal")
        } else if control.stop_requested() {
            Some("control stop")
        } else {
            None
        }
    };
    let e = match ports.experts.request(request, &mut stop) {
        Ok(response) => {
            expert
                .latencies_us
                .push(started.elapsed().as_secs_f32() * 1e6);
            expert.reset_warm_start = false;
            expert.failures_in_a_row = 0;
            return Ok((
                normalise_action(scenario, response.action),
                ActionSource::Mpc,
            ));
        }
        Err(ExpertError::Interrupted(reason)) => return Err(reason),
        Err(e) => e,
    };
    expert.failures_in_a_row += 1;
    expert.reset_warm_start = true;
    let actor_id = request.actor_id;
    let dead = e.expert_is_gone()
        || (config.expert_wait.late_means_dead() && matches!(e, ExpertError::Timeout { .. }));
    if dead {
        tracing::warn!(
            actor_id,
            "expert lost, the policy finishes the episode: {e}"
        );
        expert.lost = true;
        expert.source = ActionSource::Policy;
    } else if expert.failures_in_a_row >= config.expert_max_consecutive_failures {
        let failures_in_a_row = expert.failures_in_a_row;
        tracing::info!(
            actor_id,
            failures_in_a_row,
            "expert failing, the policy finishes the episode: {e}"
        );
        expert.source = ActionSource::Policy;
    } else {
        let failures_in_a_row = expert.failures_in_a_row;
        tracing::debug!(
            actor_id,
            failures_in_a_row,
            "expert failed once, the policy takes this step: {e}"
        );
    }
    Ok((ports.policy.act_exploring(obs, rng), ActionSource::Policy))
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
