//! The 2D navigation simulator (docs/architecture.md, Environment): a disk robot with
//! unicycle kinematics in a walled arena with static and moving obstacles, a 20-beam lidar, a
//! 24-value observation and the paper's sparse reward.
//!
//! Why a crate of its own: the actors step it, the MPC expert is evaluated in it
//! (`mpc-expert eval`), the launcher evaluates policies and draws pictures with it, and none of
//! them should depend on another's process. It has no shared memory, no libtorch and no
//! processes: a world, a seed and actions in; observations, rewards and reports out.
//!
//! Data in: a [`Scenario`] (built in or a TOML file, see the crate README) and normalised
//! actions in [-1, 1]^2. Data out: [`Observation`]s and [`StepOutcome`]s from [`Env::step`],
//! privileged state for an expert ([`Env::expert_obstacles`]), evaluation reports
//! ([`evaluate`], [`evaluate_with`]) and pictures ([`render_episode`]).

mod eval;
mod font;
mod geometry;
mod heuristic;
mod load;
mod render;
mod scenario;
mod sim;
mod trace;
mod validate;
mod world;

pub use eval::{
    Controller, EVAL_SEED, EvalObserver, EvalReport, GoalOutcome, Outcome, TraceStep, Unobserved,
    eval_goals, evaluate, evaluate_observed, evaluate_with,
};
pub use font::draw_text;
pub use geometry::{Motion, Obstacle, ObstacleState, Shape, wrap_angle_rad};
pub use heuristic::GoToGoal;
pub use render::{PICTURE_SIZE_PX, RenderError, render_episode, render_rgb};
pub use scenario::{
    ArenaConfig, BoxSpec, CircleSpec, EvalConfig, LidarConfig, MotionSpec, NoiseConfig,
    ObstacleSpec, RobotConfig, Scenario, TaskConfig,
};
pub use sim::{Env, EnvView};
pub use trace::{EpisodeTrace, evaluate_recorded};
pub use validate::ScenarioError;

// The dimensions are the shared contract of every process; they come from shm-types.
pub use shm_types::{ACT_DIM, LIDAR_RAYS, OBS_DIM};

use serde::{Deserialize, Serialize};

/// A planar pose: position and heading (counter-clockwise from the world x axis).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    pub x_m: f64,
    pub y_m: f64,
    pub theta_rad: f64,
}

/// The policy input, 24 floats: `[0..20]` lidar ranges / max range (beam i at heading +
/// i * 18 deg); `[20]` goal distance / 8.5 m; `[21]` goal bearing relative to the heading / pi;
/// `[22]` nearest-return distance / max range; `[23]` its bearing relative to the heading / pi.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation(pub [f32; OBS_DIM]);

impl Observation {
    pub fn as_array(&self) -> &[f32; OBS_DIM] {
        &self.0
    }
    /// Normalised lidar ranges.
    pub fn ranges(&self) -> &[f32] {
        &self.0[..LIDAR_RAYS]
    }
    pub fn goal_distance(&self) -> f32 {
        self.0[LIDAR_RAYS]
    }
    pub fn goal_bearing(&self) -> f32 {
        self.0[LIDAR_RAYS + 1]
    }
    pub fn nearest_distance(&self) -> f32 {
        self.0[LIDAR_RAYS + 2]
    }
    pub fn nearest_bearing(&self) -> f32 {
        self.0[LIDAR_RAYS + 3]
    }
}

impl std::ops::Deref for Observation {
    type Target = [f32; OBS_DIM];
    fn deref(&self) -> &Self::Target {
        &self.0
    }
}

/// What one [`Env::step`] produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// Observation after the step.
    pub obs: Observation,
    /// +goal_reward on reaching the goal, failure_reward on collision or stuck, else 0.
    pub reward: f32,
    /// The episode ended by collision or stuck (do not bootstrap).
    pub terminal: bool,
    /// The episode hit the step limit (bootstrap: not a terminal state).
    pub truncated: bool,
    /// The goal was reached this step (a new one has been spawned; the episode goes on).
    pub goal_reached: bool,
    pub collided: bool,
    pub stuck: bool,
}

/// An obstacle now as the NMPC expert consumes it: every point within `radius_m` of a
/// rectangle with half extents (`half_x_m`, `half_y_m`) about (`x_m`, `y_m`), turned by
/// `angle_rad` (a disc has extents 0, a box radius 0), moving as a rigid body with its centre's
/// velocity and turn rate `omega_radps`. One per obstacle of the scenario; arena walls are not
/// included (the expert has the arena as a constraint).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RoundedBox {
    pub x_m: f64,
    pub y_m: f64,
    pub angle_rad: f64,
    pub half_x_m: f64,
    pub half_y_m: f64,
    pub radius_m: f64,
    pub vx_mps: f64,
    pub vy_mps: f64,
    pub omega_radps: f64,
}
