//! The JSON instance format of `mpc-expert solve`: one OCP in, one converged solution out.
//!
//! Input `{"x0":[x,y,theta], "goal":[x,y], "obstacles":[{"x","y","r","vx","vy",
//! "half_x","half_y","angle","omega"}],
//! "policy_action":[v,w] (optional), "world":{...} (optional, over the built-in `static`
//! world), "params":{...}}`. Every error names the field it is about, so a user can fix the
//! file from the one line printed.

use serde::Serialize;
use serde_json::{Map, Value};

use crate::config::{MpcParams, SolveMode};
use crate::expert_world::{self, ExpertWorld};
use crate::obstacle::Obstacle;
use crate::sqp::{Expert, Problem, Solution, SolveStatus};

/// A parsed, validated instance.
#[derive(Clone, Debug)]
pub struct Instance {
    /// `"x0"`: the robot's pose x_0 = (x m, y m, theta rad), the OCP's initial state.
    pub x0: [f64; 3],
    /// `"goal"`: the goal position (x, y) in metres; inside the world's arena.
    pub goal: [f64; 2],
    /// `"obstacles"` (empty when absent): rounded rectangles at t = 0 with their
    /// constant-velocity predictions; keys other than `x`, `y`, `r` default to 0, sizes are
    /// non-negative.
    pub obstacles: Vec<Obstacle>,
    /// `"policy_action"`: the policy's action (v m/s, w rad/s) that the GPS deviation term
    /// `gps_weight * |u_0 - u_policy|^2` pulls u_0 towards; `None` leaves the term out.
    pub policy_action: Option<[f64; 2]>,
    /// `"world"`: arena, robot radius, velocity limits and control period; the keys given
    /// override the built-in `static` world's, and the result is checked against `params`.
    pub world: ExpertWorld,
    /// `"params"`: every effective parameter, the keys given applied over the base (the
    /// defaults, or what `--params` and `--preset`/`--plain` made of them) and validated.
    pub params: MpcParams,
}

/// What `solve` prints.
#[derive(Clone, Debug, Serialize)]
pub struct SolveOutput {
    /// How the solve ended (`"solved"`, `"iteration_limit"` or `"failed"`).
    pub status: SolveStatus,
    /// OCP objective (docs/architecture.md, The NMPC expert) at the returned states and
    /// controls (plus the GPS term).
    pub cost: f64,
    /// The N controls u_0..u_{N-1} (v m/s, w rad/s), each held over one interval dt = T/N;
    /// u_0 is the action the expert would apply. When the first QP failed, the unimproved
    /// cold start (all zero).
    pub controls: Vec<[f64; 2]>,
    /// The N+1 predicted states x_0..x_N (x m, y m, theta rad; the heading is not wrapped,
    /// so it stays continuous along the horizon).
    pub states: Vec<[f64; 3]>,
    /// The tracked reference (look-ahead point or goal, and heading).
    pub reference: [f64; 3],
    /// SQP iterations that solved their QP (converged mode from a cold start, at most
    /// `max_iterations`).
    pub iterations: usize,
    /// clarabel interior-point iterations summed over those QPs.
    pub qp_iterations: u32,
    /// Wall time of the solve in microseconds: the planner's path field and, as this is the
    /// expert's first solve, building the clarabel solver included; parsing not.
    pub solve_us: u64,
    /// Every effective parameter value.
    pub params: MpcParams,
    /// The world it planned in.
    pub world: Value,
}

fn numbers<const K: usize>(v: &Value, field: &str) -> Result<[f64; K], String> {
    let arr = v
        .as_array()
        .ok_or_else(|| format!("{field} must be an array of {K} numbers"))?;
    if arr.len() != K {
        return Err(format!("{field} must have {K} numbers, got {}", arr.len()));
    }
    let mut out = [0.0; K];
    for (i, x) in arr.iter().enumerate() {
        out[i] = x
            .as_f64()
            .filter(|f| f.is_finite())
            .ok_or_else(|| format!("{field}[{i}] must be a finite number, got {x}"))?;
    }
    Ok(out)
}

/// An obstacle's keys: centre, rounding radius and velocity; a box adds its core's half
/// extents, orientation and turn rate (all but x, y, r default to 0).
const OBSTACLE_KEYS: [&str; 9] = [
    "x", "y", "r", "vx", "vy", "half_x", "half_y", "angle", "omega",
];

fn parse_obstacle(v: &Value, field: &str) -> Result<Obstacle, String> {
    let obj = v
        .as_object()
        .ok_or_else(|| format!("{field} must be an object {{{}}}", OBSTACLE_KEYS.join(", ")))?;
    for k in obj.keys() {
        if !OBSTACLE_KEYS.contains(&k.as_str()) {
            return Err(format!(
                "{field}.{k} is not a known key ({})",
                OBSTACLE_KEYS.join(", ")
            ));
        }
    }
    let get = |k: &str, required: bool| -> Result<f64, String> {
        match obj.get(k) {
            None if required => Err(format!("{field}.{k} is missing")),
            None => Ok(0.0),
            Some(x) => x
                .as_f64()
                .filter(|f| f.is_finite())
                .ok_or_else(|| format!("{field}.{k} must be a finite number, got {x}")),
        }
    };
    let o = Obstacle {
        x: get("x", true)?,
        y: get("y", true)?,
        r: get("r", true)?,
        vx: get("vx", false)?,
        vy: get("vy", false)?,
        half_x: get("half_x", false)?,
        half_y: get("half_y", false)?,
        angle: get("angle", false)?,
        omega: get("omega", false)?,
    };
    for (k, v) in [("r", o.r), ("half_x", o.half_x), ("half_y", o.half_y)] {
        if v < 0.0 {
            return Err(format!("{field}.{k} must be >= 0, got {v}"));
        }
    }
    Ok(o)
}

/// Former parameters that the world carries now (with their new names in `world`).
const MOVED_TO_WORLD: [&str; 5] = [
    "arena_x_m",
    "arena_y_m",
    "robot_radius_m",
    "v_max_mps",
    "w_max_radps",
];

/// Parses parameter overrides key by key, so a type error names its key.
pub fn parse_params(v: &Value, field: &str) -> Result<MpcParams, String> {
    parse_params_over(&MpcParams::default(), v, field)
}

/// Applies the overrides in `v` on top of `base`, key by key.
pub fn parse_params_over(base: &MpcParams, v: &Value, field: &str) -> Result<MpcParams, String> {
    let obj = v
        .as_object()
        .ok_or_else(|| format!("{field} must be an object"))?;
    let mut merged = serde_json::to_value(base).map_err(|e| e.to_string())?;
    let base = merged
        .as_object_mut()
        .expect("params serialise to an object");
    for (k, val) in obj {
        if !base.contains_key(k) {
            if MOVED_TO_WORLD.contains(&k.as_str()) {
                return Err(format!(
                    "{field}.{k} is a property of the world now, not of the expert: actors send \
                     their scenario's with every request; in an instance, set it under \"world\""
                ));
            }
            return Err(format!("{field}.{k} is not a known parameter"));
        }
        let mut one = Map::new();
        one.insert(k.clone(), val.clone());
        serde_json::from_value::<MpcParams>(Value::Object(one))
            .map_err(|e| format!("{field}.{k}: {e}"))?;
        base.insert(k.clone(), val.clone());
    }
    let params: MpcParams = serde_json::from_value(merged).map_err(|e| format!("{field}: {e}"))?;
    params.validate()?;
    Ok(params)
}

impl Instance {
    /// Parses and validates an instance from JSON text, its `params` over the defaults.
    pub fn from_json(text: &str) -> Result<Self, String> {
        Self::from_json_over(text, &MpcParams::default())
    }

    /// Parses and validates an instance, its `params` applied on top of `base` (what the
    /// command line's `--params` and `--plain` made of the defaults).
    pub fn from_json_over(text: &str, base: &MpcParams) -> Result<Self, String> {
        let v: Value =
            serde_json::from_str(text).map_err(|e| format!("instance is not valid JSON: {e}"))?;
        let obj = v.as_object().ok_or("instance must be a JSON object")?;
        for k in obj.keys() {
            if ![
                "x0",
                "goal",
                "obstacles",
                "policy_action",
                "world",
                "params",
            ]
            .contains(&k.as_str())
            {
                return Err(format!(
                    "{k} is not a known key (x0, goal, obstacles, policy_action, world, params)"
                ));
            }
        }
        let x0 = numbers::<3>(obj.get("x0").ok_or("x0 is missing")?, "x0")?;
        let goal = numbers::<2>(obj.get("goal").ok_or("goal is missing")?, "goal")?;
        let obstacles = match obj.get("obstacles") {
            None => Vec::new(),
            Some(Value::Array(a)) => a
                .iter()
                .enumerate()
                .map(|(i, o)| parse_obstacle(o, &format!("obstacles[{i}]")))
                .collect::<Result<_, _>>()?,
            Some(_) => return Err("obstacles must be an array".into()),
        };
        let policy_action = obj
            .get("policy_action")
            .map(|a| numbers::<2>(a, "policy_action"))
            .transpose()?;
        let params = match obj.get("params") {
            None => base.clone(),
            Some(p) => parse_params_over(base, p, "params")?,
        };
        let world = match obj.get("world") {
            None => expert_world::static_world(),
            Some(w) => expert_world::from_json(w, expert_world::static_world(), "world")?,
        };
        expert_world::check(&world, &params)?;
        if !world.contains(goal) {
            return Err(format!(
                "goal {goal:?} is outside the arena (world.arena_x_m {:?}, world.arena_y_m {:?})",
                world.arena_x_m, world.arena_y_m
            ));
        }
        Ok(Self {
            x0,
            goal,
            obstacles,
            policy_action,
            world,
            params,
        })
    }

    /// Solves from a cold start to convergence.
    pub fn solve(&self) -> Result<SolveOutput, String> {
        let mut e = Expert::new(self.params.clone())?;
        let pb = Problem {
            world: &self.world,
            x0: self.x0,
            goal: self.goal,
            obstacles: &self.obstacles,
            policy_action: self.policy_action,
        };
        let s: Solution = e.solve_with_mode(&pb, None, SolveMode::Converged);
        Ok(SolveOutput {
            status: s.status,
            cost: s.cost,
            controls: s.trajectory.controls,
            states: s.trajectory.states,
            reference: s.reference,
            iterations: s.iterations,
            qp_iterations: s.qp_iterations,
            solve_us: s.solve_us,
            params: self.params.clone(),
            world: expert_world::to_json(&self.world),
        })
    }
}
