//! What the policy sees and what a step returns: the 24-value observation (the paper's state)
//! and the outcome of one [`Env::step`](crate::Env::step).

use shm_types::{LIDAR_RAYS, OBS_DIM};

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

/// What one [`Env::step`](crate::Env::step) produced.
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
