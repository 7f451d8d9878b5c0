//! Gauss-Newton SQP with an l1-merit backtracking line search: the expert's solver.
//!
//! Each iteration linearises the OCP around the current trajectory, solves the sparse QP in
//! increments (`qp.rs`) and backtracks along the step until the exact-penalty merit
//! `J + w_s * violation + mu * |defects|_1` decreases enough (Armijo on the QP's predicted
//! decrease). Real-time iteration (RTI) spends a fixed 1-3 iterations from the shifted previous
//! solution; converged mode iterates to tolerance. Whatever happens, the returned action is
//! finite and within the control bounds.

use std::time::Instant;

use shm_types::ExpertWorld;

use crate::config::{MpcParams, SolveMode};
use crate::dynamics::{Control, State, rk4};
use crate::obstacle::Obstacle;
use crate::ocp::{Ocp, Trajectory, heading_reference};
use crate::planner::Planner;
use crate::qp::{Layout, Linearisation, QpSolver};

/// How a solve ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SolveStatus {
    /// Converged to tolerance, or completed its real-time iterations.
    Solved,
    /// Converged mode stopped at `max_iterations` (or the line search stalled): the action is
    /// the best iterate found and usable.
    IterationLimit,
    /// The first QP failed or produced nothing finite: the action is a safe fallback (the
    /// shifted previous plan's first control, or standing still).
    Failed,
}

/// One solve's input.
#[derive(Clone, Copy, Debug)]
pub struct Problem<'a> {
    /// The requesting actor's arena, robot radius, limits and control period.
    pub world: &'a ExpertWorld,
    /// Current pose (x m, y m, heading rad).
    pub x0: State,
    /// Goal position, metres.
    pub goal: [f64; 2],
    /// Obstacles at the current instant, with constant-velocity predictions.
    pub obstacles: &'a [Obstacle],
    /// The policy's action (physical units) for the GPS deviation term.
    pub policy_action: Option<Control>,
}

/// One solve's output.
#[derive(Clone, Debug)]
pub struct Solution {
    /// How the solve ended; [`SolveStatus::Failed`] means `action` is a fallback.
    pub status: SolveStatus,
    /// First control to apply: finite and within bounds, always.
    pub action: Control,
    /// The optimised trajectory (the guess for failed solves).
    pub trajectory: Trajectory,
    /// The OCP objective (docs/architecture.md, The NMPC expert), plus the GPS term, at
    /// `trajectory`.
    pub cost: f64,
    /// SQP iterations performed (QPs solved).
    pub iterations: usize,
    /// Interior-point iterations over all QPs.
    pub qp_iterations: u32,
    /// Wall time of the solve, planner included, microseconds.
    pub solve_us: u64,
    /// The tracked reference (x, y, heading).
    pub reference: State,
}

/// The previous solution as the initial guess, `elapsed_s` later (the actor's control period;
/// `dt` is the shooting interval): the trajectory advanced by `elapsed_s` along its own time
/// axis, the last control held beyond its end, the new x_0 in front and every heading moved
/// onto x_0's 2-pi branch. When the control period is the shooting interval (the built-in
/// worlds) this drops exactly the first interval.
pub fn shifted(prev: &Trajectory, x0: State, dt: f64, elapsed_s: f64) -> Trajectory {
    let n = prev.controls.len();
    let last_u = *prev.controls.last().unwrap_or(&[0.0, 0.0]);
    let last_x = *prev.states.last().unwrap();
    let (mut states, controls) = if (elapsed_s - dt).abs() <= 1e-9 * dt {
        let mut controls: Vec<Control> = prev.controls[1.min(n)..].to_vec();
        controls.push(last_u);
        controls.truncate(n);
        let mut states: Vec<State> = prev.states[1..].to_vec();
        states.push(rk4(&last_x, &last_u, dt));
        (states, controls)
    } else {
        resampled(prev, dt, elapsed_s)
    };
    let turns = ((x0[2] - states[0][2]) / std::f64::consts::TAU).round();
    for s in &mut states {
        s[2] += turns * std::f64::consts::TAU;
    }
    states[0] = x0;
    Trajectory { states, controls }
}

/// `prev` on the grid `elapsed_s + k dt`: states interpolated linearly between nodes (and
/// propagated with the last control past the end), controls piecewise constant like the
/// trajectory's own.
fn resampled(prev: &Trajectory, dt: f64, elapsed_s: f64) -> (Vec<State>, Vec<Control>) {
    let n = prev.controls.len();
    let last_u = *prev.controls.last().unwrap_or(&[0.0, 0.0]);
    let last_x = *prev.states.last().unwrap();
    let state_at = |t: f64| -> State {
        let i = (t / dt).floor();
        if i >= n as f64 {
            return rk4(&last_x, &last_u, t - n as f64 * dt);
        }
        let (i, frac) = (i as usize, t / dt - i);
        let (a, b) = (prev.states[i], prev.states[i + 1]);
        [0, 1, 2].map(|j| a[j] + frac * (b[j] - a[j]))
    };
    let states = (0..=n)
        .map(|k| state_at(elapsed_s + k as f64 * dt))
        .collect();
    let controls = (0..n)
        .map(|k| {
            let i = ((elapsed_s + k as f64 * dt) / dt).floor() as usize;
            *prev.controls.get(i).unwrap_or(&last_u)
        })
        .collect();
    (states, controls)
}

/// Per-client warm start: the last solution, and the goal and world it was for.
#[derive(Clone, Debug, Default)]
pub struct WarmStart {
    last: Option<(Trajectory, [f64; 2], ExpertWorld)>,
}

impl WarmStart {
    /// Forgets the previous solution (new episode).
    pub fn reset(&mut self) {
        self.last = None;
    }

    /// The previous solution one control period later, if there is one for this goal, world
    /// and horizon.
    pub fn guess(
        &self,
        x0: State,
        goal: [f64; 2],
        world: &ExpertWorld,
        p: &MpcParams,
    ) -> Option<Trajectory> {
        let (t, g, w) = self.last.as_ref()?;
        // A plan toward another goal (or in another world) is a poor guess for two real-time
        // iterations.
        if *g != goal || w != world || t.controls.len() != p.horizon_steps {
            return None;
        }
        Some(shifted(t, x0, p.dt_s(), world.control_period_s))
    }

    /// Remembers a solution (failed ones are dropped so the next solve starts cold).
    pub fn update(&mut self, sol: &Solution, goal: [f64; 2], world: &ExpertWorld) {
        self.last = match sol.status {
            SolveStatus::Failed => None,
            _ => Some((sol.trajectory.clone(), goal, *world)),
        };
    }
}

/// The NMPC expert: parameters, the one QP solver, and the planner's cache.
pub struct Expert {
    params: MpcParams,
    qp: QpSolver,
    lin: Linearisation,
    planner: Planner,
}

/// Armijo fraction of the predicted merit decrease a step must achieve.
const ARMIJO: f64 = 1e-4;
/// Smallest step fraction the line search tries before giving up.
const MIN_STEP: f64 = 1.0 / 64.0;

impl Expert {
    /// A new expert; fails with the offending field when a parameter is invalid.
    pub fn new(params: MpcParams) -> Result<Self, String> {
        params.validate()?;
        Ok(Self {
            qp: QpSolver::new(&params),
            lin: Linearisation::default(),
            planner: Planner::default(),
            params,
        })
    }

    /// The validated parameters this expert solves with.
    pub fn params(&self) -> &MpcParams {
        &self.params
    }

    /// The reference the OCP tracks: the look-ahead point on the planned path (or the goal),
    /// with the heading reference of docs/architecture.md (The NMPC expert).
    pub fn reference(
        &mut self,
        world: &ExpertWorld,
        x0: State,
        goal: [f64; 2],
        obstacles: &[Obstacle],
    ) -> State {
        let target = if self.params.planner {
            // A moving obstacle's current pose says little about the path, and keeping it in
            // the grid would rebuild the field at every step: the constraint handles it.
            let planned: Vec<Obstacle>;
            let grid_obstacles = if self.params.plan_around_moving {
                obstacles
            } else {
                planned = obstacles
                    .iter()
                    .filter(|o| !o.is_moving())
                    .copied()
                    .collect();
                &planned
            };
            self.planner
                .field(&self.params, world, goal, grid_obstacles)
                .lookahead([x0[0], x0[1]], self.params.lookahead_m)
        } else {
            goal
        };
        [target[0], target[1], heading_reference(&x0, target)]
    }

    /// Solves in the configured mode. `guess` is the initial trajectory (e.g. from
    /// [`WarmStart::guess`]); `None` starts from standing still at x_0.
    pub fn solve(&mut self, pb: &Problem<'_>, guess: Option<Trajectory>) -> Solution {
        let mode = self.params.mode;
        self.solve_with_mode(pb, guess, mode)
    }

    /// Solves in `mode`. In RTI mode a cold start (no guess) still iterates to convergence.
    pub fn solve_with_mode(
        &mut self,
        pb: &Problem<'_>,
        guess: Option<Trajectory>,
        mode: SolveMode,
    ) -> Solution {
        let t0 = Instant::now();
        let n = self.params.horizon_steps;
        let warm = guess
            .as_ref()
            .is_some_and(|g| g.controls.len() == n && g.states.len() == n + 1 && g.is_finite());
        let fallback_u = match &guess {
            Some(g) if warm => clamp(pb.world, g.controls[0]),
            _ => [0.0, 0.0],
        };
        let mut traj = match guess {
            Some(g) if warm => g,
            _ => Trajectory::standing(pb.x0, n),
        };
        let reference = self.reference(pb.world, pb.x0, pb.goal, pb.obstacles);
        let params = self.params.clone();
        let ocp = Ocp {
            params: &params,
            world: pb.world,
            x0: pb.x0,
            reference,
            obstacles: pb.obstacles,
            policy_action: pb.policy_action,
        };
        let (max_it, fixed) = match mode {
            SolveMode::Rti if warm => (params.rti_iterations, true),
            _ => (params.max_iterations, false),
        };
        let mut status = SolveStatus::IterationLimit;
        let mut iterations = 0;
        let mut qp_iterations = 0;
        let mut mu = 1.0;
        for it in 0..max_it {
            self.lin.build(&ocp, &traj);
            let step = match self.qp.solve(&self.lin, params.slack_weight) {
                Ok(s) => s,
                Err(e) => {
                    tracing::debug!(iteration = it, error = %e, "QP failed");
                    status = if it == 0 {
                        SolveStatus::Failed
                    } else {
                        SolveStatus::IterationLimit
                    };
                    break;
                }
            };
            iterations += 1;
            qp_iterations += step.ipm_iterations;
            let layout = *self.qp.layout();
            let step_inf = step.dz[..layout.s(1)]
                .iter()
                .fold(0.0f64, |m, v| m.max(v.abs()));
            if step_inf < params.tolerance && ocp.defect_inf(&traj) < params.tolerance {
                status = SolveStatus::Solved;
                break;
            }
            // The penalty must exceed the multipliers for the l1 merit to be exact.
            mu = f64::max(mu, 1.5 * step.eq_dual_inf + 1e-3);
            let phi0 = ocp.merit(&traj, mu);
            let pred = predicted_decrease(&layout, &self.lin, &step.dz, &ocp, &traj, mu);
            let mut alpha = 1.0;
            let mut accepted = None;
            while alpha >= MIN_STEP {
                let cand = apply(&layout, &traj, &step.dz, alpha);
                let phi = ocp.merit(&cand, mu);
                if phi.is_finite() && phi <= phi0 - ARMIJO * alpha * pred.max(0.0) {
                    accepted = Some(cand);
                    break;
                }
                alpha *= 0.5;
            }
            let Some(cand) = accepted else {
                tracing::debug!(iteration = it, step_inf, pred, "line search stalled");
                break;
            };
            traj = cand;
            if alpha * step_inf < params.tolerance && ocp.defect_inf(&traj) < params.tolerance {
                status = SolveStatus::Solved;
                break;
            }
            if fixed && it + 1 == max_it {
                status = SolveStatus::Solved;
            }
        }
        if status != SolveStatus::Failed && !traj.is_finite() {
            status = SolveStatus::Failed;
        }
        let action = if status == SolveStatus::Failed {
            fallback_u
        } else {
            clamp(pb.world, traj.controls[0])
        };
        let cost = ocp.cost(&traj);
        Solution {
            status,
            action,
            cost: if cost.is_finite() { cost } else { f64::MAX },
            trajectory: traj,
            iterations,
            qp_iterations,
            solve_us: t0.elapsed().as_micros() as u64,
            reference,
        }
    }
}

/// `u` within the world's control bounds (non-finite components become 0).
fn clamp(world: &ExpertWorld, u: Control) -> Control {
    let c = |v: f64, m: f64| if v.is_finite() { v.clamp(-m, m) } else { 0.0 };
    [
        c(u[0], world.max_linear_mps),
        c(u[1], world.max_angular_radps),
    ]
}

/// `traj + alpha * dz` (slacks are QP-only variables and are not applied).
fn apply(l: &Layout, traj: &Trajectory, dz: &[f64], alpha: f64) -> Trajectory {
    let mut t = traj.clone();
    for k in 0..=l.n {
        for i in 0..3 {
            t.states[k][i] += alpha * dz[l.x(k) + i];
        }
        if k < l.n {
            for i in 0..2 {
                t.controls[k][i] += alpha * dz[l.u(k) + i];
            }
        }
    }
    t
}

/// Merit decrease the QP model predicts for the full step: current penalties minus the model's
/// objective change and the slack penalty (the linearised defects are zero after the step).
fn predicted_decrease(
    l: &Layout,
    lin: &Linearisation,
    dz: &[f64],
    ocp: &Ocp<'_>,
    traj: &Trajectory,
    mu: f64,
) -> f64 {
    let mut model = 0.0;
    for k in 0..=l.n {
        let d = &dz[l.x(k)..l.x(k) + 3];
        let (h, g) = (&lin.hx[k], &lin.gx[k]);
        model += g[0] * d[0] + g[1] * d[1] + g[2] * d[2];
        model += 0.5 * (h[0] * d[0] * d[0] + h[2] * d[1] * d[1] + h[5] * d[2] * d[2]);
        model += h[1] * d[0] * d[1] + h[3] * d[0] * d[2] + h[4] * d[1] * d[2];
        if k < l.n {
            let du = &dz[l.u(k)..l.u(k) + 2];
            for i in 0..2 {
                model += lin.gu[k][i] * du[i] + 0.5 * lin.hu[k][i] * du[i] * du[i];
            }
        }
    }
    let w = ocp.params.slack_weight;
    let slack: f64 = (1..=l.n).map(|k| dz[l.s(k)].max(0.0)).sum();
    w * ocp.total_violation(traj) + mu * ocp.defect_l1(traj) - model - w * slack
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A straight run at constant speed: every state is linear in time, so resampling it is
    /// exact and can be compared with the closed form.
    fn straight(n: usize, dt: f64, v: f64) -> Trajectory {
        Trajectory {
            states: (0..=n).map(|k| [v * k as f64 * dt, 0.0, 0.0]).collect(),
            controls: vec![[v, 0.0]; n],
        }
    }

    #[test]
    fn a_shift_by_the_interval_drops_the_first_interval() {
        let (n, dt) = (5, 0.2);
        let mut prev = straight(n, dt, 0.5);
        prev.controls[1] = [0.4, 0.1];
        let x0 = prev.states[1];
        let s = shifted(&prev, x0, dt, dt);
        assert_eq!(s.states[..n], prev.states[1..]);
        assert_eq!(s.controls[..n - 1], prev.controls[1..]);
        assert_eq!(s.controls[n - 1], prev.controls[n - 1]);
    }

    #[test]
    fn a_shorter_or_longer_control_period_advances_along_the_trajectory() {
        let (n, dt, v) = (6, 0.2, 0.5);
        let prev = straight(n, dt, v);
        for elapsed in [0.1, 0.3, 0.2 * 7.5] {
            let x0 = [v * elapsed, 0.0, 0.0];
            let s = shifted(&prev, x0, dt, elapsed);
            assert_eq!(s.states.len(), n + 1);
            assert_eq!(s.controls.len(), n);
            for (k, x) in s.states.iter().enumerate() {
                let exact = v * (elapsed + k as f64 * dt);
                assert!(
                    (x[0] - exact).abs() < 1e-12,
                    "{elapsed} {k}: {x:?} vs {exact}"
                );
            }
        }
        // Controls are read at each new node's time: a change at interval 2 moves to where
        // that time now falls.
        let mut turning = straight(n, dt, v);
        turning.controls[2] = [0.1, 0.3];
        let s = shifted(&turning, turning.states[0], dt, 0.3);
        assert_eq!(s.controls[0], [v, 0.0]); // t = 0.3: interval 1
        assert_eq!(s.controls[1], [0.1, 0.3]); // t = 0.5: interval 2
        assert_eq!(s.controls[2], [v, 0.0]);
    }
}
