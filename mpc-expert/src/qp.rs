//! The sparse multiple-shooting QP of one Gauss-Newton SQP iteration, and the clarabel solver
//! that is built once and refreshed in place.
//!
//! Variables are increments `dz = (dx_0, du_0, ..., dx_{N-1}, du_{N-1}, dx_N)` followed by one
//! slack `s_k >= 0` per stage k = 1..N shared by that stage's constraint rows. Rows:
//! `[ZeroCone: initial state (3), dynamics (3N) | Nonneg: control bounds (4N), half-spaces
//! (M N), slack >= 0 (N)]`. The M half-spaces of a stage are its most urgent among the obstacle
//! clearances and the four arena walls (a wall is a half-space too): far walls never bind, so
//! giving each its own row would only grow the KKT system. The sparsity pattern never changes:
//! unused rows keep explicit zeros for the position and their slack entry, so clarabel's
//! equilibration (computed once, at construction) stays representative, and `update_P/A/q/b`
//! overwrite values in place.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};

use crate::config::MpcParams;
use crate::dynamics::{Mat3, Mat32, rk4_with_sensitivities};
use crate::ocp::{Ocp, Trajectory, clearance_required, obstacle_residual};

/// Right-hand side of an unused half-space row. The row keeps its (explicitly zero) position
/// entries and its slack entry, so it reads `-s <= INACTIVE_RHS_M`: always slack, and with a
/// unit-size entry the row's equilibration scale matches the active rows'. (A unit normal with
/// a far bound, tried first, cost ~4 extra interior-point iterations per QP.)
const INACTIVE_RHS_M: f64 = 1.0;

/// Index arithmetic of the decision vector and the constraint rows.
#[derive(Clone, Copy, Debug)]
pub struct Layout {
    /// Shooting intervals N (`horizon_steps`).
    pub n: usize,
    /// Half-space rows per stage M (`clearance_max_obstacles`).
    pub m_clear: usize,
}

impl Layout {
    /// The layout of `p`'s horizon and per-stage half-space count.
    pub fn new(p: &MpcParams) -> Self {
        Self {
            n: p.horizon_steps,
            m_clear: p.clearance_max_obstacles,
        }
    }
    /// Column of x_k's first component.
    pub fn x(&self, k: usize) -> usize {
        5 * k
    }
    /// Column of u_k's first component.
    pub fn u(&self, k: usize) -> usize {
        5 * k + 3
    }
    /// Column of the slack of stage k (1..=N).
    pub fn s(&self, k: usize) -> usize {
        5 * self.n + 3 + (k - 1)
    }
    /// Number of QP variables, 6N+3: 3(N+1) state increments, 2N control increments and N
    /// slacks.
    pub fn n_vars(&self) -> usize {
        6 * self.n + 3
    }
    /// Number of equality (zero-cone) rows, 3 + 3N: the initial state and the linearised
    /// dynamics of each interval. They come first.
    pub fn n_eq(&self) -> usize {
        3 + 3 * self.n
    }
    /// Number of inequality (non-negative cone) rows, (4 + M + 1) N: four control bounds per
    /// interval, then M half-spaces per stage, then `s_k >= 0` per stage.
    pub fn n_ineq(&self) -> usize {
        (4 + self.m_clear + 1) * self.n
    }
}

/// The linearisation of the OCP around one trajectory: every number the QP needs.
#[derive(Clone, Debug, Default)]
pub struct Linearisation {
    /// dF/dx and dF/du per interval.
    pub a: Vec<Mat3>,
    /// dF/du per interval: how the RK4 step's end state moves with the control.
    pub b: Vec<Mat32>,
    /// Right-hand sides of the equality rows: x0 - x̄_0, then x̄_{k+1} - F(x̄_k, ū_k) negated
    /// into the form `A dx + B du - dx_{k+1} = F - x̄_{k+1}`.
    pub eq_rhs: Vec<f64>,
    /// Upper triangle of each stage's state Hessian block: (00, 01, 11, 02, 12, 22).
    pub hx: Vec<[f64; 6]>,
    /// Gradient of each stage's cost (stages 0..=N) with respect to x_k at the trajectory:
    /// tracking `2 Q (x_k - x_ref)` (Qe at k = N) plus the soft obstacle terms.
    pub gx: Vec<[f64; 3]>,
    /// Diagonal of each interval's control Hessian block: `2 R`, plus `2 gps_weight` at
    /// k = 0 when a policy action is given.
    pub hu: Vec<[f64; 2]>,
    /// Gradient of each interval's cost with respect to u_k: `2 R u_k`, plus
    /// `2 gps_weight (u_0 - u_policy)` at k = 0 when a policy action is given.
    pub gu: Vec<[f64; 2]>,
    /// Per stage 1..=N (index k-1) and row: (n_x, n_y, rhs).
    pub clear_rows: Vec<[f64; 3]>,
    /// Per interval: rhs of v <= .., -v <= .., w <= .., -w <= ...
    pub control_rhs: Vec<[f64; 4]>,
}

impl Linearisation {
    /// Linearises `ocp` around `traj` (Gauss-Newton: the obstacle term's Hessian is J^T J).
    pub fn build(&mut self, ocp: &Ocp<'_>, traj: &Trajectory) {
        let p = ocp.params;
        let n = p.horizon_steps;
        let m = p.clearance_max_obstacles;
        let dt = p.dt_s();
        self.a.clear();
        self.b.clear();
        self.eq_rhs.clear();
        self.hx.clear();
        self.gx.clear();
        self.hu.clear();
        self.gu.clear();
        self.clear_rows.clear();
        self.control_rhs.clear();
        for i in 0..3 {
            self.eq_rhs.push(ocp.x0[i] - traj.states[0][i]);
        }
        for k in 0..n {
            let (f, a, b) = rk4_with_sensitivities(&traj.states[k], &traj.controls[k], dt);
            self.a.push(a);
            self.b.push(b);
            for i in 0..3 {
                self.eq_rhs.push(traj.states[k + 1][i] - f[i]);
            }
        }
        for k in 0..=n {
            let x = &traj.states[k];
            let q = if k < n { &p.q_state } else { &p.q_terminal };
            let mut h = [2.0 * q[0], 0.0, 2.0 * q[1], 0.0, 0.0, 2.0 * q[2]];
            let mut g = [0.0; 3];
            for i in 0..3 {
                g[i] = 2.0 * q[i] * (x[i] - ocp.reference[i]);
            }
            let t = k as f64 * dt;
            for o in ocp.soft_obstacles(x, k) {
                let (rho, grad) = obstacle_residual(o.proximity([x[0], x[1]], t), o.r, p);
                g[0] += 2.0 * rho * grad[0];
                g[1] += 2.0 * rho * grad[1];
                h[0] += 2.0 * grad[0] * grad[0];
                h[1] += 2.0 * grad[0] * grad[1];
                h[2] += 2.0 * grad[1] * grad[1];
            }
            self.hx.push(h);
            self.gx.push(g);
            if k < n {
                let u = &traj.controls[k];
                let mut hu = [2.0 * p.r_control[0], 2.0 * p.r_control[1]];
                let mut gu = [2.0 * p.r_control[0] * u[0], 2.0 * p.r_control[1] * u[1]];
                if k == 0
                    && let Some(up) = ocp.policy_action
                {
                    for i in 0..2 {
                        hu[i] += 2.0 * p.gps_weight;
                        gu[i] += 2.0 * p.gps_weight * (u[i] - up[i]);
                    }
                }
                self.hu.push(hu);
                self.gu.push(gu);
                let (vm, wm) = (ocp.world.max_linear_mps, ocp.world.max_angular_radps);
                self.control_rhs
                    .push([vm - u[0], vm + u[0], wm - u[1], wm + u[1]]);
            }
        }
        let world = ocp.world;
        let wall = world.robot_radius_m + p.clearance_margin_m;
        let mut near: Vec<(f64, [f64; 3])> = Vec::with_capacity(ocp.obstacles.len());
        for k in 1..=n {
            let x = &traj.states[k];
            near.clear();
            // Walls as half-spaces n^T p >= c, rhs = signed distance to the boundary.
            for (nrm, rhs) in [
                ([-1.0, 0.0], world.arena_x_m[1] - wall - x[0]),
                ([1.0, 0.0], x[0] - (world.arena_x_m[0] + wall)),
                ([0.0, -1.0], world.arena_y_m[1] - wall - x[1]),
                ([0.0, 1.0], x[1] - (world.arena_y_m[0] + wall)),
            ] {
                if rhs <= p.clearance_radius_m {
                    near.push((rhs, [nrm[0], nrm[1], rhs]));
                }
            }
            if p.clearance {
                let t = k as f64 * dt;
                for o in ocp.obstacles {
                    let near_core = o.proximity([x[0], x[1]], t);
                    let dist = near_core.dist;
                    let need = clearance_required(o, p, world.robot_radius_m, t);
                    if dist - need > p.clearance_radius_m {
                        continue;
                    }
                    // Supporting half-space of the core at its nearest point: the signed distance
                    // to a convex set is convex, so n^T (p - q) >= need implies the true clearance.
                    let nrm = near_core.normal_or([1.0, 0.0]);
                    let [ex, ey] = near_core.offset;
                    let rhs = nrm[0] * ex + nrm[1] * ey - need;
                    near.push((dist - need, [nrm[0], nrm[1], rhs]));
                }
            }
            near.sort_by(|a, b| a.0.total_cmp(&b.0));
            for j in 0..m {
                match near.get(j) {
                    Some((_, row)) => self.clear_rows.push(*row),
                    None => self.clear_rows.push([0.0, 0.0, INACTIVE_RHS_M]),
                }
            }
        }
    }
}

/// Emits the upper triangle of P entry by entry, in one fixed order.
fn emit_p(l: &Layout, lin: &Linearisation, put: &mut dyn FnMut(usize, usize, f64)) {
    for k in 0..=l.n {
        let c = l.x(k);
        let h = &lin.hx[k];
        put(c, c, h[0]);
        put(c, c + 1, h[1]);
        put(c + 1, c + 1, h[2]);
        put(c, c + 2, h[3]);
        put(c + 1, c + 2, h[4]);
        put(c + 2, c + 2, h[5]);
        if k < l.n {
            let cu = l.u(k);
            put(cu, cu, lin.hu[k][0]);
            put(cu + 1, cu + 1, lin.hu[k][1]);
        }
    }
}

/// Emits A entry by entry, in one fixed order; rows as in the module doc.
fn emit_a(l: &Layout, lin: &Linearisation, put: &mut dyn FnMut(usize, usize, f64)) {
    for i in 0..3 {
        put(i, l.x(0) + i, 1.0);
    }
    for k in 0..l.n {
        for i in 0..3 {
            let row = 3 + 3 * k + i;
            for j in 0..3 {
                put(row, l.x(k) + j, lin.a[k][i][j]);
            }
            for j in 0..2 {
                put(row, l.u(k) + j, lin.b[k][i][j]);
            }
            put(row, l.x(k + 1) + i, -1.0);
        }
    }
    let mut row = l.n_eq();
    for k in 0..l.n {
        for (j, sign) in [(0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0)] {
            put(row, l.u(k) + j, sign);
            row += 1;
        }
    }
    for k in 1..=l.n {
        for m in 0..l.m_clear {
            let r = &lin.clear_rows[(k - 1) * l.m_clear + m];
            put(row, l.x(k), -r[0]);
            put(row, l.x(k) + 1, -r[1]);
            put(row, l.s(k), -1.0);
            row += 1;
        }
    }
    for k in 1..=l.n {
        put(row, l.s(k), -1.0);
        row += 1;
    }
}

/// A CSC pattern recorded from an emitter, with the position in `nzval` of each emitted entry.
struct Pattern {
    rows: usize,
    cols: usize,
    colptr: Vec<usize>,
    rowval: Vec<usize>,
    pos: Vec<usize>,
}

impl Pattern {
    fn record(
        rows: usize,
        cols: usize,
        emit: impl FnOnce(&mut dyn FnMut(usize, usize, f64)),
    ) -> (Self, Vec<f64>) {
        let mut entries: Vec<(usize, usize, f64)> = Vec::new();
        emit(&mut |r, c, v| entries.push((r, c, v)));
        let mut order: Vec<usize> = (0..entries.len()).collect();
        order.sort_by_key(|&i| (entries[i].1, entries[i].0));
        let mut colptr = vec![0usize; cols + 1];
        let mut rowval = Vec::with_capacity(entries.len());
        let mut pos = vec![0usize; entries.len()];
        let mut nz = Vec::with_capacity(entries.len());
        for (p, &i) in order.iter().enumerate() {
            let (r, c, v) = entries[i];
            colptr[c + 1] += 1;
            rowval.push(r);
            nz.push(v);
            pos[i] = p;
        }
        for c in 0..cols {
            colptr[c + 1] += colptr[c];
        }
        (
            Self {
                rows,
                cols,
                colptr,
                rowval,
                pos,
            },
            nz,
        )
    }

    fn matrix(&self, nz: Vec<f64>) -> CscMatrix<f64> {
        CscMatrix::new(
            self.rows,
            self.cols,
            self.colptr.clone(),
            self.rowval.clone(),
            nz,
        )
    }

    /// Scatters emitted values into CSC order.
    fn scatter(&self, nz: &mut [f64], emit: impl FnOnce(&mut dyn FnMut(usize, usize, f64))) {
        let mut i = 0;
        emit(&mut |_, _, v| {
            nz[self.pos[i]] = v;
            i += 1;
        });
        debug_assert_eq!(i, self.pos.len());
    }
}

/// Outcome of one QP solve.
#[derive(Debug)]
pub struct QpStep {
    /// The increments and the slacks, in the layout's order.
    pub dz: Vec<f64>,
    /// Largest |multiplier| of the equality rows (sets the merit's penalty parameter).
    pub eq_dual_inf: f64,
    /// Interior-point iterations used.
    pub ipm_iterations: u32,
}

/// Why a QP gave no usable step.
#[derive(Debug, thiserror::Error)]
pub enum QpError {
    /// clarabel ended with a status other than solved or almost solved (given): e.g.
    /// infeasible, or `qp_max_iterations` reached. The slacks keep the QP feasible in exact
    /// arithmetic, so this usually points at numerical trouble.
    #[error("QP solver returned {0:?}")]
    Status(SolverStatus),
    /// Building the clarabel solver, or updating its data in place, was refused (the message
    /// says why); the fixed sparsity pattern makes this unexpected in normal operation.
    #[error("QP setup failed: {0}")]
    Setup(String),
    /// clarabel reported success but the step holds NaN or an infinity.
    #[error("QP solution is not finite")]
    NonFinite,
}

/// The QP workspace: layout, patterns, value buffers and the one clarabel solver.
pub struct QpSolver {
    layout: Layout,
    max_iter: u32,
    p_pat: Option<Pattern>,
    a_pat: Option<Pattern>,
    p_nz: Vec<f64>,
    a_nz: Vec<f64>,
    q: Vec<f64>,
    b: Vec<f64>,
    solver: Option<DefaultSolver<f64>>,
}

impl QpSolver {
    /// An empty workspace for `params`' horizon, half-space count and `qp_max_iterations`;
    /// the clarabel solver itself is built by the first [`solve`](Self::solve).
    pub fn new(params: &MpcParams) -> Self {
        Self {
            layout: Layout::new(params),
            max_iter: params.qp_max_iterations,
            p_pat: None,
            a_pat: None,
            p_nz: Vec::new(),
            a_nz: Vec::new(),
            q: Vec::new(),
            b: Vec::new(),
            solver: None,
        }
    }

    /// The index arithmetic of this workspace's variables and rows.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    fn fill_vectors(&mut self, lin: &Linearisation, slack_weight: f64) {
        let l = self.layout;
        self.q.clear();
        self.q.resize(l.n_vars(), 0.0);
        for k in 0..=l.n {
            self.q[l.x(k)..l.x(k) + 3].copy_from_slice(&lin.gx[k]);
            if k < l.n {
                self.q[l.u(k)..l.u(k) + 2].copy_from_slice(&lin.gu[k]);
            }
        }
        for k in 1..=l.n {
            self.q[l.s(k)] = slack_weight;
        }
        self.b.clear();
        self.b.extend_from_slice(&lin.eq_rhs);
        for r in &lin.control_rhs {
            self.b.extend_from_slice(r);
        }
        self.b.extend(lin.clear_rows.iter().map(|r| r[2]));
        self.b.extend(std::iter::repeat_n(0.0, l.n));
    }

    /// Solves the QP of `lin`. The first call builds the clarabel solver (pattern and
    /// equilibration from this data); later calls only overwrite values.
    pub fn solve(&mut self, lin: &Linearisation, slack_weight: f64) -> Result<QpStep, QpError> {
        let l = self.layout;
        self.fill_vectors(lin, slack_weight);
        match self.solver.as_mut() {
            None => {
                let (pp, pnz) = Pattern::record(l.n_vars(), l.n_vars(), |put| emit_p(&l, lin, put));
                let (ap, anz) = Pattern::record(l.n_eq() + l.n_ineq(), l.n_vars(), |put| {
                    emit_a(&l, lin, put)
                });
                let pm = pp.matrix(pnz.clone());
                let am = ap.matrix(anz.clone());
                let cones = [
                    SupportedConeT::ZeroConeT(l.n_eq()),
                    SupportedConeT::NonnegativeConeT(l.n_ineq()),
                ];
                let settings = DefaultSettingsBuilder::default()
                    .verbose(false)
                    .presolve_enable(false)
                    .input_sparse_dropzeros(false)
                    .max_iter(self.max_iter)
                    // An SQP step feeds a line search, so a 1e-6 duality gap is plenty; the
                    // default 1e-8 costs ~4 more interior-point iterations per QP. Feasibility
                    // keeps its 1e-8: the linearised dynamics must hold tightly.
                    .tol_gap_abs(1e-6)
                    .tol_gap_rel(1e-6)
                    .build()
                    .map_err(|e| QpError::Setup(e.to_string()))?;
                let solver = DefaultSolver::new(&pm, &self.q, &am, &self.b, &cones, settings)
                    .map_err(|e| QpError::Setup(e.to_string()))?;
                if !solver.is_data_update_allowed() {
                    return Err(QpError::Setup(
                        "clarabel refuses in-place data updates".into(),
                    ));
                }
                self.p_nz = pnz;
                self.a_nz = anz;
                self.p_pat = Some(pp);
                self.a_pat = Some(ap);
                self.solver = Some(solver);
            }
            Some(solver) => {
                let (pp, ap) = (self.p_pat.as_ref().unwrap(), self.a_pat.as_ref().unwrap());
                pp.scatter(&mut self.p_nz, |put| emit_p(&l, lin, put));
                ap.scatter(&mut self.a_nz, |put| emit_a(&l, lin, put));
                let upd = |r: Result<(), clarabel::solver::DataUpdateError>| {
                    r.map_err(|e| QpError::Setup(e.to_string()))
                };
                upd(solver.update_P(&self.p_nz))?;
                upd(solver.update_A(&self.a_nz))?;
                upd(solver.update_q(&self.q))?;
                upd(solver.update_b(&self.b))?;
            }
        }
        let solver = self.solver.as_mut().unwrap();
        solver.solve();
        let sol = &solver.solution;
        match sol.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {}
            s => return Err(QpError::Status(s)),
        }
        if !sol.x.iter().all(|v| v.is_finite()) {
            return Err(QpError::NonFinite);
        }
        let eq_dual_inf = sol.z[..l.n_eq()].iter().fold(0.0f64, |m, v| m.max(v.abs()));
        Ok(QpStep {
            dz: sol.x.clone(),
            eq_dual_inf,
            ipm_iterations: sol.iterations,
        })
    }
}
