//! Scenario validation: every problem is reported as one line naming the file, the field
//! and what is wrong, so a user can fix a world file without reading code.

use crate::geometry::{Obstacle, ObstacleState, clearance_m};
use crate::scenario::Scenario;

/// Why a scenario could not be loaded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    /// The scenario file could not be read.
    #[error("{file}: cannot read the scenario file: {reason}")]
    Io {
        /// The path as given.
        file: String,
        /// The operating system's message (e.g. no such file, permission denied).
        reason: String,
    },
    /// The text is not TOML of the scenario format: a syntax error, an unknown key, a value
    /// of the wrong type, a missing `name`.
    #[error("{file}{}: {message}", line.map(|l| format!(":{l}")).unwrap_or_default())]
    Parse {
        /// The source as messages name it: the path, or `worlds/NAME.toml (built in)`.
        file: String,
        /// Line of the error, from 1, where the TOML parser gives a position.
        line: Option<usize>,
        /// The parser's message, on one line.
        message: String,
    },
    /// The text parses but breaks a rule of the validator: a number out of range, an
    /// obstacle with no shape or two, or outside the arena somewhere along its motion, a
    /// start pose that is not clear, no free space for goals or random starts, more
    /// obstacles than an expert request carries.
    #[error("{file}: field `{field}`: {problem}")]
    Invalid {
        /// The source: the path, `worlds/NAME.toml (built in)`, or `` scenario `NAME` `` for
        /// a scenario built in code ([`Scenario::validate`](crate::Scenario::validate)).
        file: String,
        /// The offending field's TOML path, e.g. `obstacles[2].circle.radius_m`,
        /// `robot.start`, or `obstacles` for the list as a whole.
        field: String,
        /// What is wrong, with the value found and, where it helps, how to fix it.
        problem: String,
    },
    /// A name-or-path argument that is neither a built-in world nor an existing file
    /// ([`Scenario::by_name_or_path`](crate::Scenario::by_name_or_path),
    /// [`Scenario::builtin`](crate::Scenario::builtin)).
    #[error("unknown world `{name}`: not a built-in world ({builtins}) and no such file")]
    UnknownWorld {
        /// The name or path as given.
        name: String,
        /// The built-in world names, comma-separated, for the message.
        builtins: String,
    },
}

impl ScenarioError {
    /// The offending field, for `Invalid` errors.
    pub fn field(&self) -> Option<&str> {
        match self {
            ScenarioError::Invalid { field, .. } => Some(field),
            _ => None,
        }
    }
}

/// Grid spacing of the free-space check (fine enough to find any usable pocket).
const FREE_SPACE_GRID_M: f64 = 0.02;

pub(crate) fn validate(s: &Scenario, file: &str) -> Result<(), ScenarioError> {
    check_numbers(s, file)?;
    let models = s
        .obstacles
        .iter()
        .enumerate()
        .map(|(i, o)| check_obstacle(i, o, s.arena.half_size_m, file))
        .collect::<Result<Vec<_>, _>>()?;
    check_expert_view(&models, file)?;
    check_start(s, &models, file)?;
    check_free_space(s, &models, file)
}

/// A field of the scenario is wrong: `problem` says how.
fn invalid(file: &str, field: String, problem: String) -> ScenarioError {
    ScenarioError::Invalid {
        file: file.to_string(),
        field,
        problem,
    }
}

/// Every number in range: lengths and rates positive, tolerances non-negative, rewards finite,
/// counts at least 1, and the robot smaller than the arena.
fn check_numbers(s: &Scenario, file: &str) -> Result<(), ScenarioError> {
    let err = |field: String, problem: String| invalid(file, field, problem);
    // Strictly positive, finite numbers.
    let positive: [(&str, f64); 10] = [
        ("arena.half_size_m", s.arena.half_size_m),
        ("arena.wall_thickness_m", s.arena.wall_thickness_m),
        ("robot.radius_m", s.robot.radius_m),
        ("robot.max_linear_mps", s.robot.max_linear_mps),
        ("robot.max_angular_radps", s.robot.max_angular_radps),
        ("robot.dt_s", s.robot.dt_s),
        ("lidar.max_range_m", s.lidar.max_range_m),
        ("task.goal_tolerance_m", s.task.goal_tolerance_m),
        ("task.goal_distance_scale_m", s.task.goal_distance_scale_m),
        ("task.stuck_radius_m", s.task.stuck_radius_m),
    ];
    for (field, v) in positive {
        if !(v.is_finite() && v > 0.0) {
            return Err(err(
                field.into(),
                format!("must be a finite number > 0 (got {v})"),
            ));
        }
    }
    let non_negative: [(&str, f64); 4] = [
        ("task.goal_clearance_m", s.task.goal_clearance_m),
        (
            "task.goal_min_robot_distance_m",
            s.task.goal_min_robot_distance_m,
        ),
        ("noise.lidar_sigma_m", s.noise.lidar_sigma_m),
        ("noise.goal_distance_sigma_m", s.noise.goal_distance_sigma_m),
    ];
    for (field, v) in non_negative {
        if !(v.is_finite() && v >= 0.0) {
            return Err(err(
                field.into(),
                format!("must be a finite number >= 0 (got {v})"),
            ));
        }
    }
    for (field, v) in [
        ("task.goal_reward", s.task.goal_reward),
        ("task.failure_reward", s.task.failure_reward),
    ] {
        if !v.is_finite() {
            return Err(err(field.into(), format!("must be finite (got {v})")));
        }
    }
    let counts = [
        ("task.max_episode_steps", s.task.max_episode_steps),
        ("task.stuck_steps", s.task.stuck_steps),
        ("eval.goals", s.eval.goals),
        ("eval.max_steps_per_goal", s.eval.max_steps_per_goal),
    ];
    for (field, v) in counts {
        if v == 0 {
            return Err(err(field.into(), "must be at least 1".into()));
        }
    }
    let half = s.arena.half_size_m;
    if s.robot.radius_m >= half {
        return Err(err(
            "robot.radius_m".into(),
            format!(
                "{} m does not fit in an arena of half size {half} m",
                s.robot.radius_m
            ),
        ));
    }

    Ok(())
}

/// One obstacle: exactly one finite shape, a finite motion, inside the arena wherever it moves.
fn check_obstacle(
    i: usize,
    o: &crate::scenario::ObstacleSpec,
    half: f64,
    file: &str,
) -> Result<Obstacle, ScenarioError> {
    let err = |field: String, problem: String| invalid(file, field, problem);
    let at = |f: &str| format!("obstacles[{i}].{f}");
    let (pre, center) = match (&o.circle, &o.rect) {
        (Some(c), None) => {
            if !(c.radius_m.is_finite() && c.radius_m > 0.0) {
                return Err(err(
                    at("circle.radius_m"),
                    format!("must be a finite number > 0 (got {})", c.radius_m),
                ));
            }
            ("circle", c.center_m)
        }
        (None, Some(b)) => {
            for (k, h) in b.half_extents_m.iter().enumerate() {
                if !(h.is_finite() && *h > 0.0) {
                    return Err(err(
                        at(&format!("box.half_extents_m[{k}]")),
                        format!("must be a finite number > 0 (got {h})"),
                    ));
                }
            }
            if !b.angle_rad.is_finite() {
                return Err(err(at("box.angle_rad"), "must be finite".into()));
            }
            ("box", b.center_m)
        }
        (Some(_), Some(_)) => {
            return Err(err(
                format!("obstacles[{i}]"),
                "has both `circle` and `box`: give exactly one".into(),
            ));
        }
        (None, None) => {
            return Err(err(
                format!("obstacles[{i}]"),
                "has no shape: give `circle = {..}` or `box = {..}`".into(),
            ));
        }
    };
    if !(center[0].is_finite() && center[1].is_finite()) {
        return Err(err(at(&format!("{pre}.center_m")), "must be finite".into()));
    }
    match o.motion {
        crate::scenario::MotionSpec::Static => {}
        crate::scenario::MotionSpec::Rotate {
            pivot_m,
            angular_speed_radps,
        } => {
            if !(pivot_m.iter().all(|v| v.is_finite()) && angular_speed_radps.is_finite()) {
                return Err(err(
                    at("motion.rotate"),
                    "pivot_m and angular_speed_radps must be finite".into(),
                ));
            }
        }
        crate::scenario::MotionSpec::Shuttle {
            to_m,
            speed_mps,
            phase_s,
        } => {
            if !(to_m.iter().all(|v| v.is_finite()) && phase_s.is_finite()) {
                return Err(err(
                    at("motion.shuttle"),
                    "to_m and phase_s must be finite".into(),
                ));
            }
            if !(speed_mps.is_finite() && speed_mps >= 0.0) {
                return Err(err(
                    at("motion.shuttle.speed_mps"),
                    format!("must be a finite number >= 0 (got {speed_mps})"),
                ));
            }
        }
    }
    let model = o.model().expect("exactly one shape was checked above");
    let (x0, y0, x1, y1) = model.swept_bounds_m();
    // Small tolerance so an obstacle placed flush against a wall is accepted.
    let tol = 1e-9;
    if x0 < -half - tol || y0 < -half - tol || x1 > half + tol || y1 > half + tol {
        let when = if model.is_moving() {
            " somewhere along its motion"
        } else {
            ""
        };
        return Err(err(
            at(&format!("{pre}.center_m")),
            format!(
                "obstacle lies outside the arena{when}: it spans x [{x0:.3}, {x1:.3}], y [{y0:.3}, {y1:.3}] but the arena is [-{half}, {half}]^2"
            ),
        ));
    }
    Ok(model)
}

/// The expert view (one entry per obstacle) must fit one expert request.
fn check_expert_view(models: &[Obstacle], file: &str) -> Result<(), ScenarioError> {
    if models.len() > shm_types::MAX_EXPERT_OBSTACLES {
        return Err(invalid(
            file,
            "obstacles".into(),
            format!(
                "{} obstacles, more than the {} an expert request carries: merge boxes that touch into one",
                models.len(),
                shm_types::MAX_EXPERT_OBSTACLES
            ),
        ));
    }
    Ok(())
}

/// The start pose: finite, inside the walls and clear of every obstacle's swept region.
fn check_start(s: &Scenario, models: &[Obstacle], file: &str) -> Result<(), ScenarioError> {
    let err = |field: String, problem: String| invalid(file, field, problem);
    let half = s.arena.half_size_m;
    let st = s.robot.start;
    if !(st.x_m.is_finite() && st.y_m.is_finite() && st.theta_rad.is_finite()) {
        return Err(err("robot.start".into(), "must be finite".into()));
    }
    let r = s.robot.radius_m;
    if st.x_m.abs() + r > half || st.y_m.abs() + r > half {
        return Err(err(
            "robot.start".into(),
            format!(
                "the robot disk (radius {r} m) at ({}, {}) crosses the arena wall",
                st.x_m, st.y_m
            ),
        ));
    }
    for (i, m) in models.iter().enumerate() {
        let c = m.swept_clearance_m(st.x_m, st.y_m);
        if c <= r {
            let how = if m.is_moving() {
                "the region swept by the moving obstacles"
            } else {
                "obstacles"
            };
            return Err(err(
                "robot.start".into(),
                format!(
                    "start pose ({}, {}) is inside {how}[{i}] (clearance {c:.3} m, robot radius {r} m)",
                    st.x_m, st.y_m
                ),
            ));
        }
    }

    Ok(())
}

/// Whether some point of a grid over the arena keeps `need` from the walls and `states`.
fn grid_has_clearance(half: f64, states: &[ObstacleState], need: f64) -> bool {
    let n = (2.0 * half / FREE_SPACE_GRID_M).ceil() as usize;
    (0..=n).any(|ix| {
        let x = -half + ix as f64 * FREE_SPACE_GRID_M;
        (0..=n).any(|iy| {
            let y = -half + iy as f64 * FREE_SPACE_GRID_M;
            clearance_m(half, states, x, y) >= need
        })
    })
}

/// Free space for goals (and, with random starts, for the robot): some grid point must keep the goal clearance from the walls and the
/// obstacles (at t = 0; moving ones move away, static ones never do).
fn check_free_space(s: &Scenario, models: &[Obstacle], file: &str) -> Result<(), ScenarioError> {
    let half = s.arena.half_size_m;
    let states: Vec<_> = models.iter().map(|m| m.state_at(0.0)).collect();
    let need = s.task.goal_clearance_m;
    if !grid_has_clearance(half, &states, need) {
        return Err(invalid(
            file,
            "obstacles".into(),
            format!(
                "no free space left for goals: no point keeps task.goal_clearance_m = {} m from the walls and obstacles",
                s.task.goal_clearance_m
            ),
        ));
    }
    if s.robot.random_start && !grid_has_clearance(half, &states, s.random_start_clearance_m()) {
        return Err(invalid(
            file,
            "robot.random_start".into(),
            format!(
                "no free space left for random starts: no point keeps robot.radius_m + task.goal_clearance_m = {} m from the walls and obstacles; set random_start = false to start at robot.start",
                s.random_start_clearance_m()
            ),
        ));
    }
    Ok(())
}
