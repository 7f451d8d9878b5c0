//! The evaluation protocol (docs/architecture.md, Evaluation protocol): a fixed, seeded
//! sequence of goals; the controller drives; each goal ends as a success (reached within the
//! step budget), a collision (the robot is then put back at the start pose) or a timeout (the
//! robot stays where it is). The next goal follows either way.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::observation::{Observation, StepOutcome};
use crate::pose::Pose;
use crate::scenario::Scenario;
use crate::sim::{Env, EnvView, sample_free_point};

/// The protocol's seed of the goal sequence, unless a user gives another: every evaluation of
/// the launcher, the plans and `mpc-expert eval` scores on the same 70 goals by default.
pub const EVAL_SEED: u64 = 12345;

/// RNG stream of the evaluation goal sequence (distinct from the env's own streams).
const EVAL_GOAL_STREAM: u64 = 3;

/// One step of a driven run: what observers of an evaluation see and traces record.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TraceStep {
    /// World time after the step.
    pub time_s: f64,
    /// Pose before the step (a respawn makes this differ from the previous step's `pose`).
    pub from: Pose,
    /// Pose after the step.
    pub pose: Pose,
    /// The normalised action applied.
    pub action: [f32; 2],
    /// Goal in force during the step.
    pub goal: (f64, f64),
    /// The robot centre ended the step within `task.goal_tolerance_m` of `goal` (never
    /// together with `collided`).
    pub goal_reached: bool,
    /// The robot disk touched or overlapped a wall or an obstacle at the end of the step. In
    /// an evaluation the robot is then put back at the start pose, so the next step's `from`
    /// is the start.
    pub collided: bool,
    /// The stuck rule fired at this step (the robot centre stayed within
    /// `task.stuck_radius_m` of where its window began for `task.stuck_steps` steps).
    /// Training only: always false in an evaluation.
    pub stuck: bool,
}

impl TraceStep {
    /// The step `env.step` just took: `from` and `goal` as they were before it, `env` after it.
    pub fn new(
        from: Pose,
        goal: (f64, f64),
        action: [f32; 2],
        out: &StepOutcome,
        env: &Env,
    ) -> Self {
        TraceStep {
            time_s: env.time_s(),
            from,
            pose: env.pose(),
            action,
            goal,
            goal_reached: out.goal_reached,
            collided: out.collided,
            stuck: out.stuck,
        }
    }
}

/// Something that drives the robot: the learned policy, the NMPC expert, a heuristic.
pub trait Controller {
    /// The normalised action for this observation; `view` gives privileged state.
    fn act(&mut self, obs: &Observation, view: &EnvView<'_>) -> [f32; 2];
    /// Called at the start of every goal and after every respawn (e.g. to drop an MPC's
    /// warm start).
    fn reset(&mut self) {}
    /// The positions (x, y in m) the controller predicted for itself when it last acted, for
    /// viewers; empty for a controller that does not plan (a policy).
    fn planned_path_m(&self) -> &[[f64; 2]] {
        &[]
    }
}

/// Watches an evaluation as it runs: a recorder of the run ([`crate::EpisodeTrace`]), a Foxglove
/// scene. Called after every step and at the end of every goal, with the env as it is then.
pub trait EvalObserver {
    /// After a step: `step` says what happened (its `from` and `goal` as they were before it),
    /// `env` is the state after it, `plan_m` the controller's
    /// [`Controller::planned_path_m`] for the step.
    fn step(&mut self, step: &TraceStep, env: &Env, plan_m: &[[f64; 2]]);
    /// After the goal `index` (0-based) ended: the robot is where the next goal starts (back
    /// at the start pose after a collision).
    fn goal_ended(&mut self, _index: usize, _outcome: &GoalOutcome, _env: &Env) {}
}

/// The observer of an evaluation nobody watches.
pub struct Unobserved;

impl EvalObserver for Unobserved {
    fn step(&mut self, _: &TraceStep, _: &Env, _: &[[f64; 2]]) {}
}

/// An observer the caller may or may not have (a recording the user did not ask for).
impl<O: EvalObserver> EvalObserver for Option<O> {
    fn step(&mut self, step: &TraceStep, env: &Env, plan_m: &[[f64; 2]]) {
        if let Some(o) = self {
            o.step(step, env, plan_m);
        }
    }
    fn goal_ended(&mut self, index: usize, outcome: &GoalOutcome, env: &Env) {
        if let Some(o) = self {
            o.goal_ended(index, outcome, env);
        }
    }
}

/// Two observers of one run (pictures and a scene), in this order.
impl<A: EvalObserver, B: EvalObserver> EvalObserver for (A, B) {
    fn step(&mut self, step: &TraceStep, env: &Env, plan_m: &[[f64; 2]]) {
        self.0.step(step, env, plan_m);
        self.1.step(step, env, plan_m);
    }
    fn goal_ended(&mut self, index: usize, outcome: &GoalOutcome, env: &Env) {
        self.0.goal_ended(index, outcome, env);
        self.1.goal_ended(index, outcome, env);
    }
}

impl<O: EvalObserver + ?Sized> EvalObserver for &mut O {
    fn step(&mut self, step: &TraceStep, env: &Env, plan_m: &[[f64; 2]]) {
        (**self).step(step, env, plan_m);
    }
    fn goal_ended(&mut self, index: usize, outcome: &GoalOutcome, env: &Env) {
        (**self).goal_ended(index, outcome, env);
    }
}

/// Adapts an observation-only closure (a policy) to [`Controller`].
struct FnController<F>(F);

impl<F: FnMut(&Observation) -> [f32; 2]> Controller for FnController<F> {
    fn act(&mut self, obs: &Observation, _view: &EnvView<'_>) -> [f32; 2] {
        (self.0)(obs)
    }
}

/// How one goal ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Outcome {
    /// The goal was reached within `eval.max_steps_per_goal` steps; the robot drives on to
    /// the next goal from there.
    Success,
    /// The robot collided before reaching the goal; it is put back at the start pose for the
    /// next goal (the world clock runs on).
    Collision,
    /// Neither within `eval.max_steps_per_goal` steps; the robot stays where it is for the
    /// next goal.
    Timeout,
}

/// One goal of the sequence.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GoalOutcome {
    /// The goal's position (x, y) in the world frame, metres.
    pub goal: (f64, f64),
    /// How the goal ended.
    pub outcome: Outcome,
    /// Steps driven for this goal.
    pub steps: u32,
}

/// Rates over the sequence, and every goal's outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Name of the evaluated scenario ([`Scenario::name`](crate::Scenario::name)).
    pub scenario_name: String,
    /// The seed of the goal sequence ([`eval_goals`]) and of the env's own streams (sensor
    /// noise); [`EVAL_SEED`] unless the caller gave another.
    pub seed: u64,
    /// Fraction of the goals ending as [`Outcome::Success`], in [0, 1] (not per cent). The
    /// three rates sum to 1 (all three are 0 for an empty sequence).
    pub success_rate: f64,
    /// Fraction of the goals ending as [`Outcome::Collision`], in [0, 1].
    pub collision_rate: f64,
    /// Fraction of the goals ending as [`Outcome::Timeout`], in [0, 1].
    pub timeout_rate: f64,
    /// Every goal's outcome, in the order of the sequence (`eval.goals` entries).
    pub goals: Vec<GoalOutcome>,
}

impl std::fmt::Display for EvalReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} (seed {}, {} goals): success {:.1} % / collision {:.1} % / timeout {:.1} %",
            self.scenario_name,
            self.seed,
            self.goals.len(),
            100.0 * self.success_rate,
            100.0 * self.collision_rate,
            100.0 * self.timeout_rate
        )
    }
}

/// The fixed goal sequence for (scenario, seed): uniform in the free space of the walls
/// and the static obstacles (moving ones pass), each goal at least
/// `task.goal_min_robot_distance_m` from the previous one and from the start pose.
pub fn eval_goals(scenario: &Scenario, seed: u64) -> Vec<(f64, f64)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(EVAL_GOAL_STREAM);
    let statics: Vec<_> = scenario
        .obstacle_models()
        .iter()
        .filter(|m| !m.is_moving())
        .map(|m| m.state_at(0.0))
        .collect();
    let start = (scenario.robot.start.x_m, scenario.robot.start.y_m);
    let mut goals = Vec::with_capacity(scenario.eval.goals as usize);
    let mut prev = start;
    for _ in 0..scenario.eval.goals {
        let g = sample_free_point(
            &mut rng,
            scenario.arena.half_size_m,
            &statics,
            scenario.task.goal_clearance_m,
            &[prev, start],
            scenario.task.goal_min_robot_distance_m,
        );
        goals.push(g);
        prev = g;
    }
    goals
}

/// Evaluates an observation-only policy (e.g. the learned policy's mean action).
pub fn evaluate(
    scenario: &Scenario,
    seed: u64,
    policy: &mut impl FnMut(&Observation) -> [f32; 2],
) -> EvalReport {
    evaluate_with(scenario, seed, &mut FnController(policy))
}

/// Evaluates a controller that may use privileged state.
pub fn evaluate_with(
    scenario: &Scenario,
    seed: u64,
    controller: &mut impl Controller,
) -> EvalReport {
    evaluate_observed(scenario, seed, controller, &mut Unobserved)
}

/// Like [`evaluate_with`], showing every step and goal to `observer` as the run goes.
pub fn evaluate_observed(
    scenario: &Scenario,
    seed: u64,
    controller: &mut impl Controller,
    observer: &mut impl EvalObserver,
) -> EvalReport {
    let mut env = Env::new(scenario, seed);
    env.eval_mode = true;
    let env = &mut env;
    let start = scenario.robot.start;
    env.set_pose(start);
    let mut goals = Vec::new();
    for (index, goal) in eval_goals(scenario, seed).into_iter().enumerate() {
        let mut obs = env.set_goal(goal.0, goal.1);
        controller.reset();
        let mut outcome = Outcome::Timeout;
        let mut steps = 0;
        while steps < scenario.eval.max_steps_per_goal {
            let from = env.pose();
            let action = controller.act(&obs, &EnvView::new(env));
            let out = env.step(action);
            steps += 1;
            observer.step(
                &TraceStep::new(from, goal, action, &out, env),
                env,
                controller.planned_path_m(),
            );
            obs = out.obs;
            if out.collided {
                outcome = Outcome::Collision;
                env.set_pose(start);
                break;
            }
            if out.goal_reached {
                outcome = Outcome::Success;
                break;
            }
        }
        tracing::debug!(?goal, ?outcome, steps, "evaluation goal done");
        let done = GoalOutcome {
            goal,
            outcome,
            steps,
        };
        observer.goal_ended(index, &done, env);
        goals.push(done);
    }
    let n = goals.len().max(1) as f64;
    let rate = |o: Outcome| goals.iter().filter(|g| g.outcome == o).count() as f64 / n;
    EvalReport {
        scenario_name: scenario.name.clone(),
        seed,
        success_rate: rate(Outcome::Success),
        collision_rate: rate(Outcome::Collision),
        timeout_rate: rate(Outcome::Timeout),
        goals,
    }
}
