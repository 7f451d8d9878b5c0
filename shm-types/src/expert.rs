//! What an actor and an expert say to each other: the request (the actor's world, the robot,
//! the goal and every obstacle) and the answer. The same rules as in `messages.rs` hold: fixed
//! sizes, `u8` codes with typed accessors, units in the field names.

use iceoryx2::prelude::ZeroCopySend;

use crate::MAX_EXPERT_OBSTACLES;
use crate::codes::wire_codes;

/// An obstacle as the expert predicts it: a rounded rectangle moving as a rigid body.
///
/// The shape is every point within `radius_m` of the rectangle with half extents
/// (`half_x_m`, `half_y_m`) about the centre, turned by `angle_rad`: a disc is a rectangle of
/// zero extent, a box or a wall has radius 0, a capsule has one extent 0. One entry covers
/// one obstacle of the scenario, so a thin wall costs what a pillar costs. The prediction
/// over the horizon is constant velocity (`vx_mps`, `vy_mps`) of the centre and constant turn
/// rate `omega_radps` of the orientation.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("mpcnav.v2.ExpertObstacle")]
#[repr(C)]
pub struct ExpertObstacle {
    /// Centre, x in world coordinates, metres, at the request's `time_s`.
    pub x_m: f32,
    /// Centre, y in world coordinates, metres, at the request's `time_s`.
    pub y_m: f32,
    /// Rounding radius around the rectangle, metres: a disc's radius, 0 for a box or a wall.
    pub radius_m: f32,
    /// Velocity of the centre along x, m/s, held constant over the horizon.
    pub vx_mps: f32,
    /// Velocity of the centre along y, m/s, held constant over the horizon.
    pub vy_mps: f32,
    /// Half extent along the rectangle's own x axis (before the turn by `angle_rad`), metres;
    /// 0 for a disc.
    pub half_x_m: f32,
    /// Half extent along the rectangle's own y axis, metres; 0 for a disc.
    pub half_y_m: f32,
    /// Orientation: the rectangle's x axis, counter-clockwise from the world x axis, radians
    /// (0 for a disc, whose orientation does not matter).
    pub angle_rad: f32,
    /// Turn rate of the orientation, rad/s, counter-clockwise positive, held constant over the
    /// horizon (0 for a disc).
    pub omega_radps: f32,
}

impl ExpertObstacle {
    /// A disc of radius `radius_m` at (`x_m`, `y_m`) moving at (`vx_mps`, `vy_mps`).
    pub fn disc(x_m: f32, y_m: f32, radius_m: f32, vx_mps: f32, vy_mps: f32) -> Self {
        Self {
            x_m,
            y_m,
            radius_m,
            vx_mps,
            vy_mps,
            ..Self::default()
        }
    }
}

/// The requesting actor's world as the expert needs it: where the walls are, how large the robot
/// is, how fast it may go and how often it acts. It travels with every request, so one expert
/// serves actors in different worlds and can never plan for a world other than the one the
/// robot is in. Double precision, so the expert plans with exactly the scenario's numbers.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
#[type_name("mpcnav.v1.ExpertWorld")]
#[repr(C)]
pub struct ExpertWorld {
    /// Arena extent in x, [min, max], metres.
    pub arena_x_m: [f64; 2],
    /// Arena extent in y, [min, max], metres.
    pub arena_y_m: [f64; 2],
    /// Robot disc radius, metres.
    pub robot_radius_m: f64,
    /// Speed limit |v|, m/s (the normalised action 1).
    pub max_linear_mps: f64,
    /// Turn-rate limit |w|, rad/s.
    pub max_angular_radps: f64,
    /// Time between two of the actor's actions (and so between two requests), seconds.
    pub control_period_s: f64,
}

impl ExpertWorld {
    /// Checks that every number is finite, the arena non-empty and the robot fits in it; the
    /// error names the field. Receivers call this: a peer's bytes are never trusted.
    pub fn validate(&self) -> Result<(), String> {
        for (name, [lo, hi]) in [("arena_x_m", self.arena_x_m), ("arena_y_m", self.arena_y_m)] {
            if !lo.is_finite() || !hi.is_finite() || lo >= hi {
                return Err(format!(
                    "world.{name} must be finite [min, max] with min < max, got [{lo}, {hi}]"
                ));
            }
        }
        for (name, v, positive) in [
            ("robot_radius_m", self.robot_radius_m, false),
            ("max_linear_mps", self.max_linear_mps, true),
            ("max_angular_radps", self.max_angular_radps, true),
            ("control_period_s", self.control_period_s, true),
        ] {
            if !v.is_finite() || v < 0.0 || (positive && v == 0.0) {
                let bound = if positive { "> 0" } else { ">= 0" };
                return Err(format!(
                    "world.{name} must be a finite number {bound}, got {v}"
                ));
            }
        }
        let free_x = self.arena_x_m[1] - self.arena_x_m[0] - 2.0 * self.robot_radius_m;
        let free_y = self.arena_y_m[1] - self.arena_y_m[0] - 2.0 * self.robot_radius_m;
        if free_x <= 0.0 || free_y <= 0.0 {
            return Err(format!(
                "world.robot_radius_m = {} leaves no free space in the arena",
                self.robot_radius_m
            ));
        }
        Ok(())
    }

    /// Whether `p` (x, y in metres) lies in the arena, boundary included.
    pub fn contains(&self, p: [f64; 2]) -> bool {
        let inside = |v: f64, r: [f64; 2]| v.is_finite() && v >= r[0] && v <= r[1];
        inside(p[0], self.arena_x_m) && inside(p[1], self.arena_y_m)
    }
}

/// A request for one expert action, sent by an actor to one expert's service.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("mpcnav.v3.ExpertRequest")]
#[repr(C)]
pub struct ExpertRequest {
    /// Echoed in the response, so an actor can discard a late answer to an older request.
    pub request_id: u64,
    /// Requesting actor: experts keep one warm start per actor.
    pub actor_id: u32,
    /// 1 at the first request of an episode or after a goal change: drop the warm start.
    pub reset_warm_start: u8,
    /// 1 when `policy_action` is set (the GPS baseline penalises deviating from it).
    pub has_policy_action: u8,
    /// 1 when `nearest_return_m` holds a lidar return (some beam hit something).
    pub has_nearest_return: u8,
    _reserved: u8,
    /// Robot pose: x, y in metres, heading in radians.
    pub state: [f32; 3],
    /// Goal position in metres.
    pub goal_m: [f32; 2],
    /// The policy's own action in physical units (v m/s, w rad/s), when `has_policy_action`.
    pub policy_action: [f32; 2],
    /// Nearest lidar return in world coordinates (metres), for experts that see only the lidar.
    pub nearest_return_m: [f32; 2],
    /// Simulation time of the request in seconds (obstacle positions are at this instant).
    pub time_s: f32,
    /// Number of valid entries in `obstacles`.
    pub obstacle_count: u32,
    _reserved_tail: u32,
    /// The requesting actor's arena, robot and limits.
    pub world: ExpertWorld,
    /// The obstacles the environment knows, at `time_s`.
    pub obstacles: [ExpertObstacle; MAX_EXPERT_OBSTACLES],
}

impl ExpertRequest {
    /// A request in `world` with no obstacles, no policy action and no lidar return.
    pub fn new(
        request_id: u64,
        actor_id: u32,
        world: ExpertWorld,
        state: [f32; 3],
        goal_m: [f32; 2],
    ) -> Self {
        Self {
            request_id,
            actor_id,
            reset_warm_start: 0,
            has_policy_action: 0,
            has_nearest_return: 0,
            _reserved: 0,
            state,
            goal_m,
            policy_action: [0.0; 2],
            nearest_return_m: [0.0; 2],
            time_s: 0.0,
            obstacle_count: 0,
            _reserved_tail: 0,
            world,
            obstacles: [ExpertObstacle::default(); MAX_EXPERT_OBSTACLES],
        }
    }

    /// Sets the obstacles, keeping the first [`MAX_EXPERT_OBSTACLES`]; returns how many were
    /// dropped so the caller can log it.
    pub fn set_obstacles(&mut self, obstacles: &[ExpertObstacle]) -> usize {
        let n = obstacles.len().min(MAX_EXPERT_OBSTACLES);
        self.obstacles[..n].copy_from_slice(&obstacles[..n]);
        self.obstacle_count = n as u32;
        obstacles.len() - n
    }

    /// The valid obstacles (a corrupt count is clamped, never trusted).
    pub fn obstacles(&self) -> &[ExpertObstacle] {
        &self.obstacles[..(self.obstacle_count as usize).min(MAX_EXPERT_OBSTACLES)]
    }

    /// Sets the policy action (physical units) for the GPS baseline.
    pub fn set_policy_action(&mut self, action: [f32; 2]) {
        self.policy_action = action;
        self.has_policy_action = 1;
    }

    /// Sets the nearest lidar return (world coordinates, metres).
    pub fn set_nearest_return(&mut self, point_m: [f32; 2]) {
        self.nearest_return_m = point_m;
        self.has_nearest_return = 1;
    }
}

wire_codes! {
    /// How an expert's solve went.
    pub enum ExpertStatus {
        /// Converged (or completed its real-time iterations) to a usable action.
        Solved = 0 => "solved",
        /// Stopped at its iteration limit; the action is the best iterate and usable.
        IterationLimit = 1 => "iteration_limit",
        /// The solver failed; the action is a safe fallback (stop), do not imitate it.
        Failed = 2 => "failed",
        /// The request was malformed (non-finite state, goal outside the arena); action is zero.
        Rejected = 3 => "rejected",
    }
}

impl ExpertStatus {
    /// Whether the action may drive the robot and be stored as a demonstration.
    pub fn is_usable(self) -> bool {
        matches!(self, Self::Solved | Self::IterationLimit)
    }
}

/// An expert's answer to one [`ExpertRequest`].
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("mpcnav.v1.ExpertResponse")]
#[repr(C)]
pub struct ExpertResponse {
    /// The request this answers.
    pub request_id: u64,
    /// First control of the solution in physical units: v in m/s, w in rad/s. Always finite.
    pub action: [f32; 2],
    /// Objective value of the returned solution.
    pub cost: f32,
    /// Wall time the solve took, microseconds.
    pub solve_time_us: u32,
    /// SQP iterations performed.
    pub iterations: u32,
    /// The answering expert's id.
    pub expert_id: u32,
    /// [`ExpertStatus`] code.
    pub status: u8,
    _reserved: [u8; 7],
}

impl ExpertResponse {
    /// An answer from expert `expert_id` to request `request_id`: `action` in physical units
    /// (v m/s, w rad/s), the solve's `cost`, wall time `solve_time_us` and SQP `iterations`.
    pub fn new(
        request_id: u64,
        expert_id: u32,
        status: ExpertStatus,
        action: [f32; 2],
        cost: f32,
        solve_time_us: u32,
        iterations: u32,
    ) -> Self {
        Self {
            request_id,
            action,
            cost,
            solve_time_us,
            iterations,
            expert_id,
            status: status as u8,
            _reserved: [0; 7],
        }
    }

    /// The decoded status, `None` for an unknown code.
    pub fn expert_status(&self) -> Option<ExpertStatus> {
        ExpertStatus::from_code(self.status)
    }
}
