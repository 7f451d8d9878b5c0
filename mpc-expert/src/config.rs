//! The one parameter struct of the expert, with the defaults of docs/architecture.md (The
//! NMPC expert).
//!
//! Every number of the optimal control problem, the planner and the solver lives here so that a
//! JSON `"params"` object (or a TOML/JSON file) can override any of it; unknown keys are
//! rejected so a typo never silently falls back to a default.
//!
//! What belongs to the world (arena, robot radius, velocity limits, control period) is not
//! here: it arrives with every request ([`crate::expert_world`]), so there is nothing to keep in step
//! with the actors' scenarios.

use serde::{Deserialize, Serialize};

/// How many SQP iterations a solve may spend.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SolveMode {
    /// Real-time iteration: a fixed `rti_iterations` Gauss-Newton steps from the shifted
    /// previous solution (a cold start still iterates to convergence, because two steps from
    /// a standing trajectory are a poor first action).
    Rti,
    /// Iterate until the step and the dynamics defect are below `tolerance`.
    Converged,
}

/// What the expert process takes as obstacles from a request.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sensing {
    /// The obstacles the environment knows, with velocities (privileged state, the default).
    Obstacles,
    /// Only the nearest lidar return, as a static disc of `lidar_point_radius_m` (what the
    /// paper's code did).
    NearestReturn,
}

/// Which obstacles the soft cost `D exp(-2 (d / sigma)^2)` of a stage counts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SoftObstacles {
    /// Every obstacle (a smooth sum; the default).
    Every,
    /// Only the one nearest the stage's position (the paper's literal cost; the choice switches
    /// between iterations, so the cost is only piecewise smooth).
    Nearest,
}

/// A named set of parameter values for ablations; applied over whatever came before it, so the
/// parameters it does not name keep their values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// The paper's OCP as first calibrated here: bare goal as the target, no hard clearance, a
    /// wide bump (sigma 0.3) summed over every obstacle. Deadlocks behind obstacles.
    Plain,
    /// The paper's cost as written: `D exp(-2 d^2)` (sigma 1 m) to the nearest obstacle only,
    /// bare goal, no hard clearance.
    Literal,
}

impl Preset {
    /// Sets the fields this preset names.
    pub fn apply(self, p: &mut MpcParams) {
        p.planner = false;
        p.clearance = false;
        match self {
            Preset::Plain => {
                p.obstacle_sigma_m = 0.3;
                p.soft_obstacles = SoftObstacles::Every;
            }
            Preset::Literal => {
                p.obstacle_sigma_m = 1.0;
                p.soft_obstacles = SoftObstacles::Nearest;
            }
        }
    }
}

/// Parameters of the NMPC expert. Units are in the field names (`_m`, `_s`, `_mps`, `_radps`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MpcParams {
    /// Shooting intervals N.
    pub horizon_steps: usize,
    /// Horizon length T in seconds; the interval is dt = T / N (one RK4 step each).
    pub horizon_s: f64,
    /// Stage weight Q on (x, y, theta) - reference.
    pub q_state: [f64; 3],
    /// Terminal weight Qe on (x, y, theta) - reference.
    pub q_terminal: [f64; 3],
    /// Control weight R on (v, w).
    pub r_control: [f64; 2],
    /// Soft obstacle weight D in D * exp(-2 (d / sigma)^2).
    pub obstacle_weight: f64,
    /// Which obstacles the soft cost counts at each stage.
    pub soft_obstacles: SoftObstacles,
    /// Width sigma of the soft obstacle bump, metres. Narrow by default because the hard
    /// clearance constraint, not the bump, keeps the robot off obstacles (docs/architecture.md,
    /// Calibration).
    pub obstacle_sigma_m: f64,
    /// Track a look-ahead point on a grid shortest path instead of the bare goal.
    pub planner: bool,
    /// Arc length along the planned path to the tracked point.
    pub lookahead_m: f64,
    /// Cell size of the planner's occupancy grid.
    pub planner_resolution_m: f64,
    /// Band beyond the inflated obstacles where the planner pays extra, so paths keep some
    /// distance without closing narrow gaps.
    pub planner_margin_m: f64,
    /// Put moving obstacles (non-zero velocity) into the planner's grid too. Off by default:
    /// where a moving disc is now says little about the path, the MPC's predicted clearance
    /// constraint handles it, and the grid then changes only with the goal (cache hits
    /// instead of a Dijkstra every step).
    pub plan_around_moving: bool,
    /// Hard linearised clearance constraint (half-spaces with a penalised slack) on/off.
    pub clearance: bool,
    /// Extra distance the clearance constraint keeps beyond touching.
    pub clearance_margin_m: f64,
    /// Linear (exact-penalty) weight on the clearance/arena slack, per metre and stage.
    pub slack_weight: f64,
    /// Half-space rows per stage: the most urgent this many among the obstacle clearances and
    /// the four arena walls (1..=16; walls always count, obstacles only with `clearance`).
    pub clearance_max_obstacles: usize,
    /// Extra clearance from a moving obstacle per (m/s of its speed x s of prediction time):
    /// covers the error of the constant-velocity prediction of obstacles that turn.
    pub prediction_growth: f64,
    /// Only obstacles whose surface is within this distance of a stage's nominal position get
    /// a clearance row.
    pub clearance_radius_m: f64,
    /// GPS term weight on |u_0 - u_policy|^2 (u in m/s and rad/s), used when a policy action
    /// is supplied. The default is calibrated: pulled towards an untrained policy's stop
    /// action, the MPC still reaches every goal of the `static` protocol, in 1.5x its
    /// unpenalised steps; ten times the weight takes 10x and times out on 10 % (`cargo run
    /// --release -p mpc-expert --example gps_weight`; table in the expert's README).
    pub gps_weight: f64,
    /// Real-time iteration or converged SQP.
    pub mode: SolveMode,
    /// SQP iterations per solve in RTI mode (1-3 is the useful range).
    pub rti_iterations: usize,
    /// SQP iteration cap in converged mode and for cold starts.
    pub max_iterations: usize,
    /// Convergence: infinity norm of the SQP step and of the dynamics defect.
    pub tolerance: f64,
    /// Interior-point iteration cap of each QP.
    pub qp_max_iterations: u32,
    /// What the expert process treats as obstacles.
    pub sensing: Sensing,
    /// Radius of the disc a lidar return stands for in `nearest_return` sensing.
    pub lidar_point_radius_m: f64,
}

impl Default for MpcParams {
    fn default() -> Self {
        Self {
            horizon_steps: 30,
            horizon_s: 6.0,
            q_state: [0.1, 0.1, 0.05],
            q_terminal: [1.0, 1.0, 0.1],
            r_control: [0.001, 0.01],
            obstacle_weight: 20.0,
            obstacle_sigma_m: 0.1,
            soft_obstacles: SoftObstacles::Every,
            planner: true,
            lookahead_m: 1.2,
            planner_resolution_m: 0.05,
            planner_margin_m: 0.15,
            plan_around_moving: false,
            clearance: true,
            clearance_margin_m: 0.05,
            slack_weight: 1000.0,
            clearance_max_obstacles: 3,
            clearance_radius_m: 1.0,
            prediction_growth: 0.3,
            gps_weight: 0.1,
            mode: SolveMode::Rti,
            rti_iterations: 1,
            max_iterations: 50,
            tolerance: 1e-5,
            qp_max_iterations: 100,
            sensing: Sensing::Obstacles,
            lidar_point_radius_m: 0.05,
        }
    }
}

impl MpcParams {
    /// The defaults with `preset` applied.
    pub fn with_preset(preset: Preset) -> Self {
        let mut p = Self::default();
        preset.apply(&mut p);
        p
    }

    /// The paper's plain OCP (first row of the calibration table in docs/architecture.md),
    /// [`Preset::Plain`]. For ablations only: it deadlocks behind obstacles.
    pub fn paper_plain() -> Self {
        Self::with_preset(Preset::Plain)
    }

    /// Shooting interval dt = T / N in seconds.
    pub fn dt_s(&self) -> f64 {
        self.horizon_s / self.horizon_steps as f64
    }

    /// Checks every value; the error names the offending field and says what is allowed.
    pub fn validate(&self) -> Result<(), String> {
        fn finite_nonneg(name: &str, v: f64) -> Result<(), String> {
            if !v.is_finite() || v < 0.0 {
                return Err(format!(
                    "params.{name} must be a finite number >= 0, got {v}"
                ));
            }
            Ok(())
        }
        fn finite_pos(name: &str, v: f64) -> Result<(), String> {
            if !v.is_finite() || v <= 0.0 {
                return Err(format!(
                    "params.{name} must be a finite number > 0, got {v}"
                ));
            }
            Ok(())
        }
        if self.horizon_steps < 1 || self.horizon_steps > 1000 {
            return Err(format!(
                "params.horizon_steps must be in 1..=1000, got {}",
                self.horizon_steps
            ));
        }
        finite_pos("horizon_s", self.horizon_s)?;
        for (i, v) in self.q_state.iter().enumerate() {
            finite_nonneg(&format!("q_state[{i}]"), *v)?;
        }
        for (i, v) in self.q_terminal.iter().enumerate() {
            finite_nonneg(&format!("q_terminal[{i}]"), *v)?;
        }
        for (i, v) in self.r_control.iter().enumerate() {
            finite_nonneg(&format!("r_control[{i}]"), *v)?;
        }
        finite_nonneg("obstacle_weight", self.obstacle_weight)?;
        finite_pos("obstacle_sigma_m", self.obstacle_sigma_m)?;
        finite_pos("lookahead_m", self.lookahead_m)?;
        finite_pos("planner_resolution_m", self.planner_resolution_m)?;
        finite_nonneg("planner_margin_m", self.planner_margin_m)?;
        finite_nonneg("clearance_margin_m", self.clearance_margin_m)?;
        finite_nonneg("slack_weight", self.slack_weight)?;
        if !(1..=16).contains(&self.clearance_max_obstacles) {
            return Err(format!(
                "params.clearance_max_obstacles must be in 1..=16, got {}",
                self.clearance_max_obstacles
            ));
        }
        finite_nonneg("clearance_radius_m", self.clearance_radius_m)?;
        finite_nonneg("prediction_growth", self.prediction_growth)?;
        finite_nonneg("gps_weight", self.gps_weight)?;
        if self.rti_iterations < 1 || self.rti_iterations > 20 {
            return Err(format!(
                "params.rti_iterations must be in 1..=20, got {}",
                self.rti_iterations
            ));
        }
        if self.max_iterations < 1 {
            return Err("params.max_iterations must be >= 1".into());
        }
        finite_pos("tolerance", self.tolerance)?;
        finite_nonneg("lidar_point_radius_m", self.lidar_point_radius_m)?;
        if self.qp_max_iterations < 1 {
            return Err("params.qp_max_iterations must be >= 1".into());
        }
        Ok(())
    }
}
