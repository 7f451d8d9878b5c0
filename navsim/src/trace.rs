//! Recording of driven episodes, for pictures and for inspecting an evaluation.

use serde::{Deserialize, Serialize};

use crate::eval::{Controller, EvalObserver, EvalReport, TraceStep, evaluate_observed};
use crate::observation::StepOutcome;
use crate::pose::Pose;
use crate::scenario::Scenario;
use crate::sim::{Env, EnvView};

/// A driven run: start, every step, and the goals in the order they were in force.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct EpisodeTrace {
    /// Name of the scenario the run was driven in (the picture's title).
    pub scenario_name: String,
    /// World time when the trace began, seconds (0 for an evaluation); moving obstacles are
    /// drawn at instants between this and [`EpisodeTrace::end_time_s`].
    pub start_time_s: f64,
    /// The robot's pose when the trace began (world frame): the start pose of the picture.
    pub start: Pose,
    /// Every step, in the order driven.
    pub steps: Vec<TraceStep>,
    /// The goals (x, y in the world frame, metres) in the order they were in force, a goal
    /// held over consecutive steps listed once. A trace of a training episode also ends with
    /// the goal in force when it stopped, reached or not.
    pub goals: Vec<(f64, f64)>,
}

impl EpisodeTrace {
    /// Starts a trace from the env's current state.
    pub fn begin(env: &Env) -> EpisodeTrace {
        EpisodeTrace {
            scenario_name: env.scenario().name.clone(),
            start_time_s: env.time_s(),
            start: env.pose(),
            steps: Vec::new(),
            goals: vec![env.goal()],
        }
    }

    /// An empty trace for an evaluation of `scenario`, to pass to
    /// [`crate::evaluate_observed`]: evaluations start at t = 0 at the scenario's start pose
    /// (random starts are training's).
    pub fn of_evaluation(scenario: &Scenario) -> EpisodeTrace {
        EpisodeTrace {
            scenario_name: scenario.name.clone(),
            start: scenario.robot.start,
            ..EpisodeTrace::default()
        }
    }

    /// Appends a step: `from` and `goal` as they were before `env.step`, `env` after it.
    pub fn record(
        &mut self,
        from: Pose,
        goal: (f64, f64),
        action: [f32; 2],
        out: &StepOutcome,
        env: &Env,
    ) {
        self.push(TraceStep::new(from, goal, action, out, env), env);
    }

    fn push(&mut self, step: TraceStep, env: &Env) {
        if self.goals.last() != Some(&step.goal) {
            self.goals.push(step.goal);
        }
        self.steps.push(step);
        if self.goals.last() != Some(&env.goal()) {
            self.goals.push(env.goal());
        }
    }

    /// Drives one episode from the env's current state until it ends (terminal or
    /// truncated) or `max_steps` pass, recording every step.
    pub fn run(env: &mut Env, controller: &mut impl Controller, max_steps: usize) -> EpisodeTrace {
        let mut trace = EpisodeTrace::begin(env);
        controller.reset();
        let mut obs = env.observation();
        for _ in 0..max_steps {
            let (from, goal) = (env.pose(), env.goal());
            let action = controller.act(&obs, &EnvView::new(env));
            let out = env.step(action);
            trace.record(from, goal, action, &out, env);
            obs = out.obs;
            if out.goal_reached {
                controller.reset();
            }
            if out.terminal || out.truncated {
                break;
            }
        }
        trace
    }

    /// Time at the end of the trace.
    pub fn end_time_s(&self) -> f64 {
        self.steps.last().map_or(self.start_time_s, |s| s.time_s)
    }
}

/// An evaluation recorded for pictures: every step, and the goals in the order they were set.
impl EvalObserver for EpisodeTrace {
    fn step(&mut self, step: &TraceStep, env: &Env, _plan_m: &[[f64; 2]]) {
        self.push(*step, env);
    }
}

/// Like [`crate::evaluate_with`], also recording the whole run (for pictures).
pub fn evaluate_recorded(
    scenario: &Scenario,
    seed: u64,
    controller: &mut impl Controller,
) -> (EvalReport, EpisodeTrace) {
    let mut trace = EpisodeTrace::of_evaluation(scenario);
    let report = evaluate_observed(scenario, seed, controller, &mut trace);
    (report, trace)
}
