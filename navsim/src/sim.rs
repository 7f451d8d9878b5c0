//! [`Env`]: stepping, reward, goals, observation and the privileged expert view.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::colliders::Colliders;
use crate::geometry::RoundedBox;
use crate::geometry::{ObstacleState, clearance_m, wrap_angle_rad};
use crate::observation::{Observation, StepOutcome};
use crate::pose::Pose;
use crate::scenario::Scenario;
use shm_types::{LIDAR_RAYS, OBS_DIM};

/// RNG streams derived from the one seed, so that e.g. switching noise on does not change
/// the goal sequence.
const GOAL_STREAM: u64 = 1;
const NOISE_STREAM: u64 = 2;
/// Random start poses (not 3: stream 3 of the same seed is the evaluation's goal sequence).
const START_STREAM: u64 = 4;
/// Rejection-sampling budget per goal before relaxing the distance-to-robot rule.
const GOAL_TRIES: usize = 10_000;

/// The simulator. Deterministic: the same scenario, seed and actions give bit-identical
/// observations.
///
/// The world clock (moving obstacles) runs on across [`Env::reset`], so successive
/// episodes meet the moving obstacles in different phases; the start pose is validated to
/// be clear of every obstacle's swept region, so a reset is safe at any time.
pub struct Env {
    scenario: Scenario,
    colliders: Colliders,
    pose: Pose,
    goal: (f64, f64),
    world_steps: u64,
    episode_steps: u32,
    /// Where the current stuck window began, and the steps since in which the robot stayed
    /// within `task.stuck_radius_m` of it.
    stuck_anchor: (f64, f64),
    stuck_count: u32,
    goals_reached: u32,
    goal_rng: ChaCha8Rng,
    start_rng: ChaCha8Rng,
    noise_rng: ChaCha8Rng,
    lidar_noise: Option<Normal<f64>>,
    goal_noise: Option<Normal<f64>>,
    ranges_m: [f64; LIDAR_RAYS],
    obs: Observation,
    /// Evaluation mode: no automatic goal respawn, no stuck rule, no truncation.
    pub(crate) eval_mode: bool,
}

impl Env {
    /// A new environment, already reset (robot at the start pose, first goal sampled).
    /// `scenario` must be valid (the loaders validate; see [`Scenario::validate`]).
    pub fn new(scenario: &Scenario, seed: u64) -> Env {
        let mut goal_rng = ChaCha8Rng::seed_from_u64(seed);
        goal_rng.set_stream(GOAL_STREAM);
        let mut noise_rng = ChaCha8Rng::seed_from_u64(seed);
        noise_rng.set_stream(NOISE_STREAM);
        let mut start_rng = ChaCha8Rng::seed_from_u64(seed);
        start_rng.set_stream(START_STREAM);
        let n = &scenario.noise;
        let normal = |s: f64| {
            (n.enabled && s > 0.0)
                .then(|| Normal::new(0.0, s))
                .and_then(Result::ok)
        };
        let mut env = Env {
            colliders: Colliders::new(scenario),
            pose: scenario.robot.start,
            goal: (0.0, 0.0),
            world_steps: 0,
            episode_steps: 0,
            stuck_anchor: (scenario.robot.start.x_m, scenario.robot.start.y_m),
            stuck_count: 0,
            goals_reached: 0,
            goal_rng,
            noise_rng,
            start_rng,
            lidar_noise: normal(n.lidar_sigma_m),
            goal_noise: normal(n.goal_distance_sigma_m),
            ranges_m: [0.0; LIDAR_RAYS],
            obs: Observation([0.0; OBS_DIM]),
            eval_mode: false,
            scenario: scenario.clone(),
        };
        env.reset();
        env
    }

    /// Starts a new episode: the robot at a random start (or at `robot.start` where the
    /// scenario pins it), a new goal, counters cleared.
    pub fn reset(&mut self) -> Observation {
        self.episode_steps = 0;
        self.goals_reached = 0;
        let start = if self.scenario.robot.random_start {
            self.sample_start()
        } else {
            self.scenario.robot.start
        };
        self.place_robot(start);
        self.goal = self.sample_goal();
        self.sense()
    }

    /// Advances one control period with a normalised action in [-1, 1]^2 (values outside
    /// are clamped, NaN counts as 0): `[0]` scales to the linear, `[1]` to the angular limit.
    pub fn step(&mut self, action_normalised: [f32; 2]) -> StepOutcome {
        let r = self.scenario.robot;
        let t = self.scenario.task;
        let a = action_normalised.map(|u| {
            if u.is_nan() {
                0.0
            } else {
                u.clamp(-1.0, 1.0) as f64
            }
        });
        let (v, w, dt) = (a[0] * r.max_linear_mps, a[1] * r.max_angular_radps, r.dt_s);
        let after = unicycle_arc(self.pose, v, w, dt);
        self.world_steps += 1;
        self.episode_steps += 1;
        self.colliders.set_time(self.world_steps as f64 * dt);
        self.pose = after;
        self.colliders
            .set_robot(after.x_m, after.y_m, after.theta_rad);

        let collided = self
            .colliders
            .robot_collides(after.x_m, after.y_m, r.radius_m);
        let goal_reached = !collided && self.goal_distance_m() <= t.goal_tolerance_m;
        // The window restarts where the robot left the radius, so a stay anywhere counts.
        let (ax, ay) = self.stuck_anchor;
        if (after.x_m - ax).hypot(after.y_m - ay) < t.stuck_radius_m {
            self.stuck_count += 1;
        } else {
            self.stuck_anchor = (after.x_m, after.y_m);
            self.stuck_count = 0;
        }
        let stuck =
            !collided && !goal_reached && !self.eval_mode && self.stuck_count >= t.stuck_steps;
        if goal_reached {
            self.goals_reached += 1;
            if !self.eval_mode {
                self.goal = self.sample_goal();
            }
        }
        let reward = if collided || stuck {
            t.failure_reward
        } else if goal_reached {
            t.goal_reward
        } else {
            0.0
        };
        let terminal = collided || stuck;
        let truncated = !terminal && !self.eval_mode && self.episode_steps >= t.max_episode_steps;
        if collided {
            tracing::trace!(x = after.x_m, y = after.y_m, "collision");
        }
        let obs = self.sense();
        StepOutcome {
            obs,
            reward,
            terminal,
            truncated,
            goal_reached,
            collided,
            stuck,
        }
    }

    /// Puts the robot at `pose` without advancing time (for tests, tools and evaluation
    /// respawns); returns the observation there.
    pub fn set_pose(&mut self, pose: Pose) -> Observation {
        self.place_robot(pose);
        self.sense()
    }

    /// Replaces the current goal (evaluation sequences, tests); returns the new observation.
    pub fn set_goal(&mut self, x_m: f64, y_m: f64) -> Observation {
        self.goal = (x_m, y_m);
        self.sense()
    }

    fn place_robot(&mut self, pose: Pose) {
        self.pose = Pose {
            theta_rad: wrap_angle_rad(pose.theta_rad),
            ..pose
        };
        self.stuck_anchor = (pose.x_m, pose.y_m);
        self.stuck_count = 0;
        self.colliders.set_robot(pose.x_m, pose.y_m, pose.theta_rad);
    }

    /// A uniform position whose robot disk keeps the goals' clearance from walls and
    /// obstacles as they are now, and a uniform heading.
    fn sample_start(&mut self) -> Pose {
        let s = &self.scenario;
        let (x_m, y_m) = sample_free_point(
            &mut self.start_rng,
            s.arena.half_size_m,
            self.colliders.states(),
            s.random_start_clearance_m(),
            &[],
            0.0,
        );
        let pi = std::f64::consts::PI;
        let theta_rad = self.start_rng.random_range(-pi..pi);
        Pose {
            x_m,
            y_m,
            theta_rad,
        }
    }

    fn sample_goal(&mut self) -> (f64, f64) {
        let s = &self.scenario;
        let robot = [(self.pose.x_m, self.pose.y_m)];
        sample_free_point(
            &mut self.goal_rng,
            s.arena.half_size_m,
            self.colliders.states(),
            s.task.goal_clearance_m,
            &robot,
            s.task.goal_min_robot_distance_m,
        )
    }

    fn goal_distance_m(&self) -> f64 {
        (self.goal.0 - self.pose.x_m).hypot(self.goal.1 - self.pose.y_m)
    }

    /// Casts the lidar, applies the configured noise and builds the observation.
    fn sense(&mut self) -> Observation {
        let max = self.scenario.lidar.max_range_m;
        let p = self.pose;
        self.colliders
            .lidar(p.x_m, p.y_m, p.theta_rad, max, &mut self.ranges_m);
        if let Some(n) = self.lidar_noise {
            for r in &mut self.ranges_m {
                *r = (*r + n.sample(&mut self.noise_rng)).clamp(0.0, max);
            }
        }
        let mut gd = self.goal_distance_m();
        if let Some(n) = self.goal_noise {
            gd = (gd + n.sample(&mut self.noise_rng)).max(0.0);
        }
        let bearing =
            wrap_angle_rad((self.goal.1 - p.y_m).atan2(self.goal.0 - p.x_m) - p.theta_rad);
        let (imin, rmin) = self.nearest_beam();
        let pi = std::f64::consts::PI;
        let mut o = [0.0f32; OBS_DIM];
        for (oi, r) in o.iter_mut().zip(&self.ranges_m) {
            *oi = (r / max) as f32;
        }
        o[LIDAR_RAYS] = (gd / self.scenario.task.goal_distance_scale_m) as f32;
        o[LIDAR_RAYS + 1] = (bearing / pi) as f32;
        o[LIDAR_RAYS + 2] = (rmin / max) as f32;
        o[LIDAR_RAYS + 3] = (wrap_angle_rad(beam_offset_rad(imin)) / pi) as f32;
        self.obs = Observation(o);
        self.obs
    }

    /// (index, range) of the shortest beam (the first one on ties).
    fn nearest_beam(&self) -> (usize, f64) {
        self.ranges_m
            .iter()
            .copied()
            .enumerate()
            .fold(
                (0, f64::INFINITY),
                |best, (i, r)| if r < best.1 { (i, r) } else { best },
            )
    }

    /// The robot's pose now: world frame, heading wrapped to (-π, π].
    pub fn pose(&self) -> Pose {
        self.pose
    }
    /// Current goal position (x, y).
    pub fn goal(&self) -> (f64, f64) {
        self.goal
    }
    /// World time: steps since construction times dt (runs on across resets).
    pub fn time_s(&self) -> f64 {
        self.colliders.time_s()
    }
    /// Steps taken since the last [`Env::reset`] (the count that truncates an episode at
    /// `task.max_episode_steps`; [`Env::set_pose`] does not clear it).
    pub fn episode_steps(&self) -> u32 {
        self.episode_steps
    }
    /// Goals reached in the current episode.
    pub fn goals_reached(&self) -> u32 {
        self.goals_reached
    }
    /// The observation of the current state: what the last [`Env::reset`], [`Env::step`],
    /// [`Env::set_pose`] or [`Env::set_goal`] returned.
    pub fn observation(&self) -> Observation {
        self.obs
    }
    /// The scenario the env was built from (its own copy, as passed to [`Env::new`]).
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }
    /// The lidar ranges as measured (with noise when enabled), metres.
    pub fn lidar_ranges_m(&self) -> &[f64; LIDAR_RAYS] {
        &self.ranges_m
    }
    /// Exact pose and velocity of every obstacle now (scenario order).
    pub fn obstacle_states(&self) -> &[ObstacleState] {
        self.colliders.states()
    }
    /// Whether a robot disk centred at (x, y) would collide now (the env's own rule).
    pub fn collides_at(&self, x_m: f64, y_m: f64) -> bool {
        self.colliders
            .robot_collides(x_m, y_m, self.scenario.robot.radius_m)
    }
    /// Distance from (x, y) to the nearest wall or obstacle surface now.
    pub fn clearance_at_m(&self, x_m: f64, y_m: f64) -> f64 {
        clearance_m(
            self.scenario.arena.half_size_m,
            self.colliders.states(),
            x_m,
            y_m,
        )
    }
    /// A rapier query pipeline over walls and obstacles (robot excluded), for callers that
    /// want their own ray or shape casts.
    pub fn query_pipeline(&self) -> rapier2d::prelude::QueryPipeline<'_> {
        self.colliders.query()
    }

    /// The nearest lidar return in world coordinates, None if every beam is at max range.
    pub fn nearest_return_world(&self) -> Option<(f64, f64)> {
        let (i, r) = self.nearest_beam();
        if r >= self.scenario.lidar.max_range_m {
            return None;
        }
        let a = self.pose.theta_rad + beam_offset_rad(i);
        Some((self.pose.x_m + r * a.cos(), self.pose.y_m + r * a.sin()))
    }

    /// Every obstacle now, with its current velocity, in the expert's form (privileged state
    /// for the MPC expert); arena walls are left out (the MPC has the arena as a constraint).
    pub fn expert_obstacles(&self) -> Vec<RoundedBox> {
        self.colliders
            .states()
            .iter()
            .map(ObstacleState::expert_view)
            .collect()
    }
}

/// Beam i's direction relative to the heading.
fn beam_offset_rad(i: usize) -> f64 {
    i as f64 * std::f64::consts::TAU / LIDAR_RAYS as f64
}

/// Exact integration of the unicycle over `dt` with constant (v, w): a circular arc.
pub fn unicycle_arc(p: Pose, v: f64, w: f64, dt: f64) -> Pose {
    let th1 = p.theta_rad + w * dt;
    let (dx, dy) = if w.abs() < 1e-9 {
        // Straight line (the arc formula's limit; avoids 0/0).
        (v * dt * p.theta_rad.cos(), v * dt * p.theta_rad.sin())
    } else {
        (
            (v / w) * (th1.sin() - p.theta_rad.sin()),
            -(v / w) * (th1.cos() - p.theta_rad.cos()),
        )
    };
    Pose {
        x_m: p.x_m + dx,
        y_m: p.y_m + dy,
        theta_rad: wrap_angle_rad(th1),
    }
}

/// Uniform sample over the free space: clearance >= `clearance_m` from walls and
/// `obstacles`, and >= `min_dist_m` from every point in `avoid`. After `GOAL_TRIES`
/// rejections the distance rule is dropped (tiny arenas), then the best point seen is used.
pub(crate) fn sample_free_point(
    rng: &mut ChaCha8Rng,
    half: f64,
    obstacles: &[ObstacleState],
    clearance: f64,
    avoid: &[(f64, f64)],
    min_dist_m: f64,
) -> (f64, f64) {
    let lo = -half + clearance;
    let hi = half - clearance;
    if !(lo.is_finite() && hi.is_finite()) || lo > hi {
        // Only reachable with an unvalidated scenario (validation guarantees free space).
        tracing::warn!(
            half,
            clearance,
            "no room for goals in this arena; using its centre"
        );
        return (0.0, 0.0);
    }
    let mut best = ((0.0, 0.0), f64::NEG_INFINITY);
    for pass in 0..2 {
        for _ in 0..GOAL_TRIES {
            let p = (rng.random_range(lo..=hi), rng.random_range(lo..=hi));
            let c = clearance_m(half, obstacles, p.0, p.1);
            if c < clearance {
                if c > best.1 {
                    best = (p, c);
                }
                continue;
            }
            if pass == 1
                || avoid
                    .iter()
                    .all(|a| (p.0 - a.0).hypot(p.1 - a.1) >= min_dist_m)
            {
                return p;
            }
        }
        tracing::warn!(
            min_dist_m,
            "no goal found far enough from the robot; relaxing that rule"
        );
    }
    tracing::warn!("no free goal position found; using the clearest point sampled");
    best.0
}

/// A read-only view of the environment for controllers that need privileged state
/// (the NMPC expert): pose, goal, time, obstacles with velocities.
#[derive(Clone, Copy)]
pub struct EnvView<'a>(pub(crate) &'a Env);

impl<'a> EnvView<'a> {
    /// A view of `env` as it is now.
    pub fn new(env: &'a Env) -> Self {
        EnvView(env)
    }
    /// The robot's pose now, world frame ([`Env::pose`]).
    pub fn pose(&self) -> Pose {
        self.0.pose()
    }
    /// The goal in force (x, y), world frame, metres ([`Env::goal`]).
    pub fn goal(&self) -> (f64, f64) {
        self.0.goal()
    }
    /// World time, seconds ([`Env::time_s`]): where the moving obstacles are.
    pub fn time_s(&self) -> f64 {
        self.0.time_s()
    }
    /// Every obstacle now with its velocity, in the expert's form
    /// ([`Env::expert_obstacles`]).
    pub fn expert_obstacles(&self) -> Vec<RoundedBox> {
        self.0.expert_obstacles()
    }
    /// The nearest lidar return in world coordinates, metres, or None when every beam is at
    /// max range ([`Env::nearest_return_world`]).
    pub fn nearest_return_world(&self) -> Option<(f64, f64)> {
        self.0.nearest_return_world()
    }
    /// The env's scenario ([`Env::scenario`]), borrowed for the view's whole lifetime.
    pub fn scenario(&self) -> &'a Scenario {
        &self.0.scenario
    }
    /// The whole env, read-only, for what the view does not forward.
    pub fn env(&self) -> &'a Env {
        self.0
    }
}
