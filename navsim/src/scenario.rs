//! Scenario (world + task) configuration: the serde model of the TOML format and what the
//! simulator asks of it. Loading (the built-in worlds, files, names) lives in `load.rs`,
//! validation in `validate.rs`.
//!
//! Every default here is a number of the paper's setup (docs/architecture.md, Environment); a
//! TOML file only has to name what differs.

use serde::{Deserialize, Serialize};

use crate::geometry::{Motion, Obstacle, Shape};
use crate::pose::Pose;

/// A complete world and task description. See the crate README for the file format.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name, used in logs and pictures.
    pub name: String,
    /// Free text.
    #[serde(default)]
    pub description: String,
    /// The walled arena (TOML `[arena]`; default 6 m x 6 m).
    #[serde(default)]
    pub arena: ArenaConfig,
    /// The robot's size, start and limits (TOML `[robot]`; defaults: a Kobuki-sized disk,
    /// the paper's velocity limits and control period).
    #[serde(default)]
    pub robot: RobotConfig,
    /// The lidar (TOML `[lidar]`; default the TurtleBot's 3.5 m range).
    #[serde(default)]
    pub lidar: LidarConfig,
    /// Reward, goals and episode limits (TOML `[task]`; default the paper's).
    #[serde(default)]
    pub task: TaskConfig,
    /// Sensor noise (TOML `[noise]`; default off).
    #[serde(default)]
    pub noise: NoiseConfig,
    /// The evaluation protocol (TOML `[eval]`; default 70 goals, 500 steps each).
    #[serde(default)]
    pub eval: EvalConfig,
    /// Obstacles inside the arena (the arena walls are implicit).
    #[serde(default)]
    pub obstacles: Vec<ObstacleSpec>,
}

/// The walled square arena, centred on the origin.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArenaConfig {
    /// Half the side length: the free area is [-h, h]^2 (default 3 m: a 6 m x 6 m arena).
    pub half_size_m: f64,
    /// Thickness of the wall colliders outside the free area (only matters for pictures
    /// and for lidar rays, which stop at the inner face either way).
    pub wall_thickness_m: f64,
}

impl Default for ArenaConfig {
    fn default() -> Self {
        ArenaConfig {
            half_size_m: 3.0,
            wall_thickness_m: 0.1,
        }
    }
}

/// The robot: a disk with unicycle kinematics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotConfig {
    /// Collision radius (default 0.18 m, Kobuki-sized).
    pub radius_m: f64,
    /// The evaluation's start pose (and its respawn after a collision); also every training
    /// reset's when `random_start` is false.
    pub start: Pose,
    /// Training resets draw the start (the paper, Fig. 3: "from a random position"): a
    /// uniform position whose robot disk keeps `task.goal_clearance_m` from the walls and the
    /// obstacles where they are at that moment, and a uniform heading, from the environment's
    /// seeded start stream (default true). False pins every reset to `start`.
    pub random_start: bool,
    /// Linear speed limit: the normalised action 1 maps to this (default 0.5 m/s).
    pub max_linear_mps: f64,
    /// Angular speed limit (default 0.785 rad/s).
    pub max_angular_radps: f64,
    /// Control period (default 0.2 s).
    pub dt_s: f64,
}

impl Default for RobotConfig {
    fn default() -> Self {
        RobotConfig {
            radius_m: 0.18,
            start: Pose {
                x_m: 0.0,
                y_m: 0.0,
                theta_rad: 0.0,
            },
            random_start: true,
            max_linear_mps: 0.5,
            max_angular_radps: 0.785,
            dt_s: 0.2,
        }
    }
}

/// The 360-degree lidar (the beam count is fixed by the observation layout).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LidarConfig {
    /// Range reported when a beam hits nothing, and the normaliser of ranges (default 3.5 m).
    pub max_range_m: f64,
}

impl Default for LidarConfig {
    fn default() -> Self {
        LidarConfig { max_range_m: 3.5 }
    }
}

/// Reward, goals, episode limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TaskConfig {
    /// A goal counts as reached when the robot centre is this close (default 0.2 m).
    pub goal_tolerance_m: f64,
    /// Goals keep this clearance from obstacles and walls (default 0.2 m).
    pub goal_clearance_m: f64,
    /// Goals are sampled at least this far from the robot (default 1 m).
    pub goal_min_robot_distance_m: f64,
    /// Normaliser of the goal distance in the observation (default 8.5 m, ~ the diagonal).
    pub goal_distance_scale_m: f64,
    /// Reward on reaching a goal (default +100).
    pub goal_reward: f32,
    /// Reward on collision or being stuck (default -100).
    pub failure_reward: f32,
    /// Episode length before truncation (default 1000 steps).
    pub max_episode_steps: u32,
    /// Stuck (the paper, section IV-A: "stuck in place for 20 consecutive steps", rewarded
    /// as a collision): the episode ends after this many consecutive steps (default 20) ...
    pub stuck_steps: u32,
    /// ... in which the robot centre stayed within this distance of where the window began
    /// (default 0.05 m: a quarter of the goal tolerance, 2.5 % of the 2 m that 20 steps at
    /// full speed cover). Turning on the spot is staying in place. Training only.
    pub stuck_radius_m: f64,
}

impl Default for TaskConfig {
    fn default() -> Self {
        TaskConfig {
            goal_tolerance_m: 0.2,
            goal_clearance_m: 0.2,
            goal_min_robot_distance_m: 1.0,
            goal_distance_scale_m: 8.5,
            goal_reward: 100.0,
            failure_reward: -100.0,
            max_episode_steps: 1000,
            stuck_steps: 20,
            stuck_radius_m: 0.05,
        }
    }
}

/// Gaussian sensor noise for sim-to-real experiments (off by default).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    /// Whether any noise is added (default false); while false the sigmas are ignored.
    pub enabled: bool,
    /// Standard deviation of the zero-mean Gaussian added to each lidar range, metres
    /// (default 0.15 m; the noisy range is clamped to [0, max range]).
    pub lidar_sigma_m: f64,
    /// Standard deviation of the zero-mean Gaussian added to the goal distance in the
    /// observation, metres (default 0.05 m, as the authors' code; clamped to >= 0). Whether
    /// the goal is reached is decided on the exact distance.
    pub goal_distance_sigma_m: f64,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        NoiseConfig {
            enabled: false,
            lidar_sigma_m: 0.15,
            goal_distance_sigma_m: 0.05,
        }
    }
}

/// The evaluation protocol's parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// Length of the fixed goal sequence (default 70).
    pub goals: u32,
    /// Steps allowed per goal before it counts as a timeout (default 500).
    pub max_steps_per_goal: u32,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            goals: 70,
            max_steps_per_goal: 500,
        }
    }
}

/// One obstacle: exactly one of `circle` or `box`, plus a motion (default static).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSpec {
    /// A cylinder (TOML `circle = { .. }`); exactly one of this and `rect` is present in a
    /// valid scenario.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub circle: Option<CircleSpec>,
    /// A rectangle (TOML key `box`, a Rust keyword); exactly one of this and `circle`.
    #[serde(default, rename = "box", skip_serializing_if = "Option::is_none")]
    pub rect: Option<BoxSpec>,
    /// How the obstacle moves (TOML `motion`; default static).
    #[serde(default)]
    pub motion: MotionSpec,
}

impl ObstacleSpec {
    /// The model of a validated spec (exactly one shape present): its shape, initial pose and
    /// motion law.
    pub(crate) fn model(&self) -> Option<Obstacle> {
        let spec = self;
        let (shape, [x, y], angle) = match (&spec.circle, &spec.rect) {
            (Some(c), None) => (
                Shape::Circle {
                    radius_m: c.radius_m,
                },
                c.center_m,
                0.0,
            ),
            (None, Some(b)) => (
                Shape::Rect {
                    half_x_m: b.half_extents_m[0],
                    half_y_m: b.half_extents_m[1],
                },
                b.center_m,
                b.angle_rad,
            ),
            _ => return None,
        };
        let motion = match spec.motion {
            MotionSpec::Static => Motion::Static,
            MotionSpec::Rotate {
                pivot_m,
                angular_speed_radps,
            } => Motion::Rotate {
                pivot_x_m: pivot_m[0],
                pivot_y_m: pivot_m[1],
                omega_radps: angular_speed_radps,
            },
            MotionSpec::Shuttle {
                to_m,
                speed_mps,
                phase_s,
            } => Motion::Shuttle {
                to_x_m: to_m[0],
                to_y_m: to_m[1],
                speed_mps,
                phase_s,
            },
        };
        Some(Obstacle {
            shape,
            x0_m: x,
            y0_m: y,
            angle0_rad: angle,
            motion,
        })
    }
}

/// A cylinder.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CircleSpec {
    /// Centre at t = 0, [x, y].
    pub center_m: [f64; 2],
    /// Radius, metres (finite, > 0).
    pub radius_m: f64,
}

/// A rectangle (wall segment, block).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxSpec {
    /// Centre at t = 0, [x, y].
    pub center_m: [f64; 2],
    /// Half side lengths along the box's own x and y axes.
    pub half_extents_m: [f64; 2],
    /// Orientation at t = 0 (counter-clockwise from the world x axis).
    #[serde(default)]
    pub angle_rad: f64,
}

/// How an obstacle moves.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum MotionSpec {
    /// Does not move (the default; TOML `motion = "static"`).
    #[default]
    Static,
    /// Rigid rotation about `pivot_m` (positive speed = counter-clockwise).
    Rotate {
        /// The pivot [x, y], world frame, metres.
        pivot_m: [f64; 2],
        /// Angular speed, rad/s, positive counter-clockwise (finite; 0 is static). A box's
        /// orientation turns with it.
        angular_speed_radps: f64,
    },
    /// Back and forth between the initial centre and `to_m`; `phase_s` shifts the cycle.
    Shuttle {
        /// The lane's far end [x, y], world frame, metres; the near end is the initial
        /// centre. The orientation stays fixed.
        to_m: [f64; 2],
        /// Speed along the lane, m/s (finite, >= 0; 0 is static).
        speed_mps: f64,
        /// Seconds into the cycle at t = 0 (default 0: at the initial centre, setting off
        /// towards `to_m`).
        #[serde(default)]
        phase_s: f64,
    },
}

impl Scenario {
    /// What an expert must know of this world to plan in it: the one conversion from a
    /// scenario to the expert's view, used by actors (in every request) and by
    /// `mpc-expert eval` alike.
    pub fn expert_world(&self) -> shm_types::ExpertWorld {
        let h = self.arena.half_size_m;
        shm_types::ExpertWorld {
            arena_x_m: [-h, h],
            arena_y_m: [-h, h],
            robot_radius_m: self.robot.radius_m,
            max_linear_mps: self.robot.max_linear_mps,
            max_angular_radps: self.robot.max_angular_radps,
            control_period_s: self.robot.dt_s,
        }
    }

    /// The scenario as TOML (round-trips through `from_toml_str`).
    pub fn to_toml_string(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# cannot serialise: {e}"))
    }

    /// The clearance a random start keeps for the robot's centre: its disk keeps the goals'
    /// clearance from the walls and the obstacles.
    pub fn random_start_clearance_m(&self) -> f64 {
        self.robot.radius_m + self.task.goal_clearance_m
    }

    /// Half the arena side: positions lie in [-h, h]^2.
    pub fn arena_half_size_m(&self) -> f64 {
        self.arena.half_size_m
    }

    /// The obstacle models (shape, initial pose, motion law), in file order.
    pub fn obstacle_models(&self) -> Vec<Obstacle> {
        self.obstacles
            .iter()
            .filter_map(ObstacleSpec::model)
            .collect()
    }

    /// Whether any obstacle moves.
    pub fn has_moving_obstacles(&self) -> bool {
        self.obstacle_models().iter().any(Obstacle::is_moving)
    }
}
