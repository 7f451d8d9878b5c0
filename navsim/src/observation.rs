//! What the policy sees and what a step returns: the 24-value observation (the paper's state)
//! and the outcome of one [`Env::step`](crate::Env::step).

use shm_types::{LIDAR_RAYS, OBS_DIM};

/// The policy input, 24 floats: `[0..20]` lidar ranges / max range (beam i at heading +
/// i * 18 deg); `[20]` goal distance / 8.5 m; `[21]` goal bearing relative to the heading / pi;
/// `[22]` nearest-return distance / max range; `[23]` its bearing relative to the heading / pi.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation(pub [f32; OBS_DIM]);

impl Observation {
    /// All 24 values, in the layout above (what the policy network takes).
    pub fn as_array(&self) -> &[f32; OBS_DIM] {
        &self.0
    }
    /// `[0..20]`: the lidar ranges / `lidar.max_range_m`, each in [0, 1] (1: nothing within
    /// range); beam i points at heading + i * 18 deg, counter-clockwise.
    pub fn ranges(&self) -> &[f32] {
        &self.0[..LIDAR_RAYS]
    }
    /// `[20]`: the distance from the robot centre to the goal / `task.goal_distance_scale_m`
    /// (default 8.5 m, about the arena's diagonal), >= 0; with sensor noise on, of the noisy
    /// distance.
    pub fn goal_distance(&self) -> f32 {
        self.0[LIDAR_RAYS]
    }
    /// `[21]`: the direction of the goal relative to the heading / π, in (-1, 1]: positive to
    /// the left (counter-clockwise), 0 straight ahead, 1 straight behind.
    pub fn goal_bearing(&self) -> f32 {
        self.0[LIDAR_RAYS + 1]
    }
    /// `[22]`: the shortest of the 20 lidar ranges / `lidar.max_range_m`, in [0, 1] (1 when
    /// no beam hits anything within range).
    pub fn nearest_distance(&self) -> f32 {
        self.0[LIDAR_RAYS + 2]
    }
    /// `[23]`: the direction of that shortest beam relative to the heading / π, in (-1, 1]:
    /// a multiple of 18 deg / 180 deg, positive to the left. On ties the lowest-numbered beam
    /// counts, so it is 0 when every beam is at max range.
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
    /// The robot disk touches or overlaps a wall or an obstacle after the step: `terminal`,
    /// and `reward` is `task.failure_reward`.
    pub collided: bool,
    /// The stuck rule fired (the paper, section IV-A; training only): the robot centre stayed
    /// within `task.stuck_radius_m` of where its window began for `task.stuck_steps`
    /// consecutive steps. Then `terminal`, and `reward` is `task.failure_reward`; never
    /// together with `collided` or `goal_reached`.
    pub stuck: bool,
}
