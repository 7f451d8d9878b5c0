//! Gauss-Newton SQP with an l1-merit backtracking line search: the expert's solver.
//!
//! Each iteration linearises the OCP around the current trajectory, solves the sparse QP in
//! increments (`qp.rs`) and backtracks along the step until the exact-penalty merit
//! `J + w_s * violation + mu * |defects|_1` decreases enough (Armijo on the QP's predicted
//! decrease). Real-time iteration (RTI) spends a fixed 1-3 iterations from the shifted previous
//! solution; converged mode iterates to tolerance. Whatever happens, the returned action is
//! finite and within the control bounds.

use std::time::Instant;

use crate::config::{MpcParams, SolveMode};
use crate::dynamics::{Control, State, rk4};
use crate::ocp::{Obstacle, Ocp, Trajectory, heading_reference};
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

/// The previous solution as the initial guess: drop the first interval, repeat the last
/// control, put the new x_0 in front and move every heading onto x_0's 2-pi branch.
pub fn shifted(prev: &Trajectory, x0: State, dt: f64) -> Trajectory {
    let n = prev.controls.len();
    let mut controls: Vec<Control> = prev.controls[1.min(n)..].to_vec();
    let last_u = *prev.controls.last().unwrap_or(&[0.0, 0.0]);
    controls.push(last_u);
    controls.truncate(n);
    let mut states: Vec<State> = prev.states[1..].to_vec();
    let last_x = *prev.states.last().unwrap();
    states.push(rk4(&last_x, &last_u, dt));
    let turns = ((x0[2] - states[0][2]) / std::f64::consts::TAU).round();
    for s in &mut states {
        s[2] += turns * std::f64::consts::TAU;
    }
    states[0] = x0;
    Trajectory { states, controls }
}

/// Per-client warm start: the last solution and the goal it was for.
#[derive(Clone, Debug, Default)]
pub struct WarmStart {
    last: Option<(Trajectory, [f64; 2])>,
}

impl WarmStart {
    /// Forgets the previous solution (new episode).
    pub fn reset(&mut self) {
        self.last = None;
    }

    /// The shifted previous solution, if there is one for this goal and horizon.
    pub fn guess(&self, x0: State, goal: [f64; 2], p: &MpcParams) -> Option<Trajectory> {
        let (t, g) = self.last.as_ref()?;
        // A plan toward another goal is a poor guess for two real-time iterations.
        if *g != goal || t.controls.len() != p.horizon_steps {
            return None;
        }
        Some(shifted(t, x0, p.dt_s()))
    }

    /// Remembers a solution (failed ones are dropped so the next solve starts cold).
    pub fn update(&mut self, sol: &Solution, goal: [f64; 2]) {
        self.last = match sol.status {
            SolveStatus::Failed => None,
            _ => Some((sol.trajectory.clone(), goal)),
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

    pub fn params(&self) -> &MpcParams {
        &self.params
    }

    /// Fields built by the planner so far (cache misses).
    pub fn planner_builds(&self) -> u64 {
        self.planner.builds()
    }

    /// The reference the OCP tracks: the look-ahead point on the planned path (or the goal),
    /// with the heading reference of docs/architecture.md (The NMPC expert).
    pub fn reference(&mut self, x0: State, goal: [f64; 2], obstacles: &[Obstacle]) -> State {
        let target = if self.params.planner {
            // A moving disc's current position says little about the path, and keeping it in
            // the grid would rebuild the field at every step: the constraint handles it.
            let planned: Vec<Obstacle>;
            let grid_obstacles = if self.params.plan_around_moving {
                obstacles
            } else {
                planned = obstacles
                    .iter()
                    .filter(|o| o.vx == 0.0 && o.vy == 0.0)
                    .copied()
                    .collect();
                &planned
            };
            self.planner
                .field(&self.params, goal, grid_obstacles)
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
            Some(g) if warm => self.clamp(g.controls[0]),
            _ => [0.0, 0.0],
        };
        let mut traj = match guess {
            Some(g) if warm => g,
            _ => Trajectory::standing(pb.x0, n),
        };
        let reference = self.reference(pb.x0, pb.goal, pb.obstacles);
        let params = self.params.clone();
        let ocp = Ocp {
            params: &params,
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
            self.clamp(traj.controls[0])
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

    fn clamp(&self, u: Control) -> Control {
        let p = &self.params;
        let c = |v: f64, m: f64| if v.is_finite() { v.clamp(-m, m) } else { 0.0 };
        [c(u[0], p.v_max_mps), c(u[1], p.w_max_radps)]
    }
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
