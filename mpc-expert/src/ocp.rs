//! The optimal control problem (docs/architecture.md, The NMPC expert): its data, its
//! objective and its constraints, evaluated on a trajectory.
//!
//! The SQP (`sqp.rs`) needs three things from here: the objective value (for the merit
//! function and the reported cost), its Gauss-Newton model (gradient and Hessian blocks per
//! stage) and the constraint violations (dynamics defects, clearance, arena).

use shm_types::ExpertWorld;

use crate::config::{MpcParams, SoftObstacles};
use crate::dynamics::{Control, State, rk4, wrap_angle};
use crate::obstacle::{Obstacle, Proximity};

/// A state/control trajectory of the multiple-shooting problem: N+1 states, N controls.
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    /// x_0..x_N, (x m, y m, theta rad) at the shooting nodes t = k dt. The heading is not
    /// wrapped, so it stays continuous along the horizon.
    pub states: Vec<State>,
    /// u_0..u_{N-1}, (v m/s, w rad/s), each held constant over its interval
    /// [k dt, (k+1) dt].
    pub controls: Vec<Control>,
}

impl Trajectory {
    /// Every state at `x0`, every control zero: the cold start.
    pub fn standing(x0: State, n: usize) -> Self {
        Self {
            states: vec![x0; n + 1],
            controls: vec![[0.0; 2]; n],
        }
    }

    /// Whether every number is finite.
    pub fn is_finite(&self) -> bool {
        self.states
            .iter()
            .flatten()
            .chain(self.controls.iter().flatten())
            .all(|v| v.is_finite())
    }
}

/// One OCP instance: the data that changes from solve to solve.
#[derive(Clone, Debug)]
pub struct Ocp<'a> {
    /// Horizon, weights, soft-obstacle and clearance settings of the problem.
    pub params: &'a MpcParams,
    /// The requesting actor's arena, robot radius and limits.
    pub world: &'a ExpertWorld,
    /// Current state x_0.
    pub x0: State,
    /// Tracked reference (x_ref, y_ref, th_ref).
    pub reference: State,
    /// The obstacles at t = 0; stage k sees each at its prediction for t = k dt.
    pub obstacles: &'a [Obstacle],
    /// The policy's action for the GPS deviation term, physical units.
    pub policy_action: Option<Control>,
}

/// The heading reference (docs/architecture.md, The NMPC expert): the heading that points
/// from x_0 at the target, unwrapped to the branch nearest the current heading so the tracking
/// term never asks for a full turn.
pub fn heading_reference(x0: &State, target: [f64; 2]) -> f64 {
    let (dx, dy) = (target[0] - x0[0], target[1] - x0[1]);
    if dx.hypot(dy) < 1e-9 {
        return x0[2];
    }
    x0[2] + wrap_angle(dy.atan2(dx) - x0[2])
}

/// Soft-obstacle residual rho = sqrt(D) exp(-(d / sigma)^2) of the surface distance
/// d = `near.dist - r` and its gradient with respect to the position (so that obs = rho^2 =
/// D exp(-2 (d / sigma)^2)).
pub fn obstacle_residual(near: Proximity, r: f64, prm: &MpcParams) -> (f64, [f64; 2]) {
    let [ex, ey] = near.offset;
    let dist = near.dist;
    let d = dist - r;
    let s2 = prm.obstacle_sigma_m * prm.obstacle_sigma_m;
    let rho = prm.obstacle_weight.sqrt() * (-(d * d) / s2).exp();
    if dist.abs() < 1e-12 {
        // The gradient direction is undefined at a disc's centre; a zero gradient there is
        // the subgradient of the symmetric bump and keeps the Jacobian finite.
        return (rho, [0.0, 0.0]);
    }
    let scale = rho * (-2.0 * d / s2) / dist;
    (rho, [scale * ex, scale * ey])
}

/// Required distance from the robot's centre to the core of obstacle `o`, `t` seconds ahead,
/// for the hard clearance constraint. A moving obstacle's constant-velocity prediction drifts
/// from its real path (the `dynamic` world's discs turn), so its clearance grows with speed x
/// prediction time.
pub fn clearance_required(o: &Obstacle, prm: &MpcParams, robot_radius_m: f64, t: f64) -> f64 {
    let speed = o.vx.hypot(o.vy);
    o.r + robot_radius_m + prm.clearance_margin_m + prm.prediction_growth * speed * t
}

impl Ocp<'_> {
    fn dt(&self) -> f64 {
        self.params.dt_s()
    }

    /// The obstacles the soft cost counts at stage `k` from position `x`: every one, or the
    /// nearest (surface distance) with [`SoftObstacles::Nearest`]. The cost and its
    /// linearisation both take them from here.
    pub fn soft_obstacles(&self, x: &State, k: usize) -> &[Obstacle] {
        match self.params.soft_obstacles {
            SoftObstacles::Every => self.obstacles,
            SoftObstacles::Nearest => {
                let t = k as f64 * self.dt();
                let gap = |o: &Obstacle| o.surface_distance([x[0], x[1]], t);
                let nearest = (0..self.obstacles.len())
                    .min_by(|&a, &b| gap(&self.obstacles[a]).total_cmp(&gap(&self.obstacles[b])));
                match nearest {
                    Some(i) => std::slice::from_ref(&self.obstacles[i]),
                    None => &[],
                }
            }
        }
    }

    /// The soft obstacle cost at stage `k` (summed over [`Ocp::soft_obstacles`]).
    pub fn obstacle_cost(&self, x: &State, k: usize) -> f64 {
        let t = k as f64 * self.dt();
        self.soft_obstacles(x, k)
            .iter()
            .map(|o| {
                obstacle_residual(o.proximity([x[0], x[1]], t), o.r, self.params)
                    .0
                    .powi(2)
            })
            .sum()
    }

    /// The OCP objective (docs/architecture.md, The NMPC expert), plus the GPS term when a
    /// policy action is given.
    pub fn cost(&self, traj: &Trajectory) -> f64 {
        let p = self.params;
        let n = p.horizon_steps;
        let mut j = 0.0;
        for k in 0..=n {
            let x = &traj.states[k];
            let q = if k < n { &p.q_state } else { &p.q_terminal };
            for i in 0..3 {
                j += q[i] * (x[i] - self.reference[i]).powi(2);
            }
            j += self.obstacle_cost(x, k);
            if k < n {
                let u = &traj.controls[k];
                j += p.r_control[0] * u[0] * u[0] + p.r_control[1] * u[1] * u[1];
            }
        }
        if let Some(up) = self.policy_action {
            let u0 = traj.controls[0];
            j += p.gps_weight * ((u0[0] - up[0]).powi(2) + (u0[1] - up[1]).powi(2));
        }
        j
    }

    /// Worst violation at stage `k` of the clearance (when enabled) and arena constraints, in
    /// metres; 0 when the stage is feasible. This is what one slack variable covers.
    pub fn stage_violation(&self, x: &State, k: usize) -> f64 {
        let (p, w) = (self.params, self.world);
        let wall = w.robot_radius_m + p.clearance_margin_m;
        let mut v: f64 = 0.0;
        v = v
            .max(w.arena_x_m[0] + wall - x[0])
            .max(x[0] - (w.arena_x_m[1] - wall));
        v = v
            .max(w.arena_y_m[0] + wall - x[1])
            .max(x[1] - (w.arena_y_m[1] - wall));
        if p.clearance {
            let t = k as f64 * self.dt();
            for o in self.obstacles {
                let dist = o.proximity([x[0], x[1]], t).dist;
                v = v.max(clearance_required(o, p, w.robot_radius_m, t) - dist);
            }
        }
        v
    }

    /// Sum of the stage violations over stages 1..=N (x_0 is given, not decided).
    pub fn total_violation(&self, traj: &Trajectory) -> f64 {
        (1..=self.params.horizon_steps)
            .map(|k| self.stage_violation(&traj.states[k], k))
            .sum()
    }

    /// l1 norm of the multiple-shooting defects, the initial-state defect included.
    pub fn defect_l1(&self, traj: &Trajectory) -> f64 {
        let dt = self.dt();
        let mut s: f64 = (0..3).map(|i| (traj.states[0][i] - self.x0[i]).abs()).sum();
        for k in 0..self.params.horizon_steps {
            let f = rk4(&traj.states[k], &traj.controls[k], dt);
            s += (0..3)
                .map(|i| (traj.states[k + 1][i] - f[i]).abs())
                .sum::<f64>();
        }
        s
    }

    /// Infinity norm of the defects.
    pub fn defect_inf(&self, traj: &Trajectory) -> f64 {
        let dt = self.dt();
        let mut s: f64 = (0..3)
            .map(|i| (traj.states[0][i] - self.x0[i]).abs())
            .fold(0.0, f64::max);
        for k in 0..self.params.horizon_steps {
            let f = rk4(&traj.states[k], &traj.controls[k], dt);
            s = (0..3)
                .map(|i| (traj.states[k + 1][i] - f[i]).abs())
                .fold(s, f64::max);
        }
        s
    }

    /// l1 exact-penalty merit: objective + slack weight x violations + mu x defects.
    pub fn merit(&self, traj: &Trajectory, mu: f64) -> f64 {
        self.cost(traj)
            + self.params.slack_weight * self.total_violation(traj)
            + mu * self.defect_l1(traj)
    }
}
