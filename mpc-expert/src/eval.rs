//! The MPC alone as the controller of the simulator (`navsim`), over the 70-goal
//! evaluation protocol (docs/architecture.md, Evaluation protocol): how good a teacher the
//! expert is.

use navsim::{
    Controller, EnvView, EvalObserver, EvalReport, Observation, Pose, RoundedBox, Scenario,
    evaluate_observed,
};
use shm_types::ExpertWorld;

use crate::config::{MpcParams, Sensing};
use crate::obstacle::Obstacle;
use crate::sqp::{Expert, Problem, SolveStatus, WarmStart};

/// Drives the robot with the expert: privileged obstacles (or the nearest lidar return) in,
/// normalised action out, one warm start carried from step to step.
pub struct MpcDriver {
    expert: Expert,
    /// The driven scenario's arena, robot and limits, as an actor's requests carry them.
    world: ExpertWorld,
    warm: WarmStart,
    obstacles: Vec<Obstacle>,
    /// Solve times of every step, microseconds.
    pub solve_us: Vec<u64>,
    /// Steps whose solve failed (a safe fallback drove).
    pub failures: u64,
    /// A fixed "policy action" (m/s, rad/s) the GPS term pulls towards, as a GPS run's
    /// requests carry the policy's; None: no GPS term.
    pub policy_hint: Option<[f64; 2]>,
    /// The positions of the last solve's predicted trajectory, m (for viewers).
    plan_m: Vec<[f64; 2]>,
}

impl MpcDriver {
    /// A driver for `scenario`: it plans in the scenario's world, as the expert process does for
    /// an actor in that scenario.
    pub fn new(params: MpcParams, scenario: &Scenario) -> Result<Self, String> {
        let world = scenario.expert_world();
        crate::expert_world::check(&world, &params)?;
        Ok(Self {
            expert: Expert::new(params)?,
            world,
            warm: WarmStart::default(),
            obstacles: Vec::new(),
            solve_us: Vec::new(),
            failures: 0,
            policy_hint: None,
            plan_m: Vec::new(),
        })
    }
}

impl MpcDriver {
    /// The normalised action for the robot at `pose` heading for `goal`, with the world's
    /// obstacles now (`obstacles`, with velocities) or, where the parameters sense only the
    /// lidar, its nearest return (`nearest_return`, world coordinates). Carries the warm start
    /// on to the next call, as the expert process does for one actor.
    pub fn act_on(
        &mut self,
        pose: Pose,
        goal: [f64; 2],
        obstacles: &[RoundedBox],
        nearest_return: Option<(f64, f64)>,
    ) -> [f32; 2] {
        let p = self.expert.params().clone();
        let x0 = [pose.x_m, pose.y_m, pose.theta_rad];
        self.obstacles.clear();
        match p.sensing {
            Sensing::Obstacles => self.obstacles.extend(obstacles.iter().map(Obstacle::from)),
            Sensing::NearestReturn => {
                if let Some((x, y)) = nearest_return {
                    self.obstacles
                        .push(Obstacle::fixed(x, y, p.lidar_point_radius_m));
                }
            }
        }
        let world = self.world;
        let guess = self.warm.guess(x0, goal, &world, &p);
        let pb = Problem {
            world: &world,
            x0,
            goal,
            obstacles: &self.obstacles,
            policy_action: self.policy_hint,
        };
        let sol = self.expert.solve(&pb, guess);
        self.warm.update(&sol, goal, &world);
        self.plan_m.clear();
        self.plan_m
            .extend(sol.trajectory.states.iter().map(|x| [x[0], x[1]]));
        self.solve_us.push(sol.solve_us);
        if sol.status == SolveStatus::Failed {
            self.failures += 1;
        }
        let n = |v: f64, m: f64| ((v / m) as f32).clamp(-1.0, 1.0);
        [
            n(sol.action[0], world.max_linear_mps),
            n(sol.action[1], world.max_angular_radps),
        ]
    }

    /// The parameters it plans with.
    pub fn params(&self) -> &MpcParams {
        self.expert.params()
    }
}

impl Controller for MpcDriver {
    fn act(&mut self, _obs: &Observation, view: &EnvView<'_>) -> [f32; 2] {
        let (gx, gy) = view.goal();
        let obstacles = match self.expert.params().sensing {
            Sensing::Obstacles => view.expert_obstacles(),
            Sensing::NearestReturn => Vec::new(),
        };
        self.act_on(
            view.pose(),
            [gx, gy],
            &obstacles,
            view.nearest_return_world(),
        )
    }

    fn reset(&mut self) {
        self.warm.reset();
    }

    fn planned_path_m(&self) -> &[[f64; 2]] {
        &self.plan_m
    }
}

/// Percentile (0..=100) of a sample, nearest rank.
pub fn percentile(sorted: &[u64], q: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    let i = ((q / 100.0) * (sorted.len() - 1) as f64).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Runs the evaluation protocol, shown to `observer` as it goes ([`navsim::Unobserved`]: to
/// nobody); returns the report and the driver (for its timing).
pub fn evaluate_mpc(
    scenario: &Scenario,
    seed: u64,
    params: MpcParams,
    observer: &mut impl EvalObserver,
) -> Result<(EvalReport, MpcDriver), String> {
    let mut driver = MpcDriver::new(params, scenario)?;
    let report = evaluate_observed(scenario, seed, &mut driver, observer);
    Ok((report, driver))
}
