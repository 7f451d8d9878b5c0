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

#![warn(missing_docs)]

mod colliders;
mod eval;
mod font;
mod geometry;
mod heuristic;
mod load;
mod observation;
mod pose;
mod render;
mod scenario;
mod sim;
mod trace;
mod validate;
mod worlds;

pub use eval::{
    Controller, EVAL_SEED, EvalObserver, EvalReport, GoalOutcome, Outcome, TraceStep, Unobserved,
    eval_goals, evaluate, evaluate_observed, evaluate_with,
};
pub use font::draw_text;
pub use geometry::{Motion, Obstacle, ObstacleState, RoundedBox, Shape, wrap_angle_rad};
pub use heuristic::GoToGoal;
pub use observation::{Observation, StepOutcome};
pub use pose::Pose;
pub use render::{PICTURE_SIZE_PX, RenderError, render_episode, render_rgb};
pub use scenario::{
    ArenaConfig, BoxSpec, CircleSpec, EvalConfig, LidarConfig, MotionSpec, NoiseConfig,
    ObstacleSpec, RobotConfig, Scenario, TaskConfig,
};
pub use sim::{Env, EnvView};
pub use trace::{EpisodeTrace, evaluate_recorded};
pub use validate::ScenarioError;
pub use worlds::{MAX_WORLDS, Worlds};

// The dimensions are the shared contract of every process; they come from shm-types.
pub use shm_types::{ACT_DIM, LIDAR_RAYS, OBS_DIM};
