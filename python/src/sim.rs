//! `Sim`: one `navsim::Env` with the training rules, as the Gymnasium environment steps it.

use numpy::{PyArray1, PyArray3, PyArrayMethods};
use pyo3::prelude::*;

use mpc_expert::config::MpcParams;
use mpc_expert::eval::MpcDriver;
use navsim::{EnvView, EpisodeTrace, Observation, Pose, Scenario};

use crate::{action_from, load_scenario, value_error};

type Pose3 = (f64, f64, f64);

fn pose3(p: Pose) -> Pose3 {
    (p.x_m, p.y_m, p.theta_rad)
}

fn obs_array<'py>(py: Python<'py>, obs: &Observation) -> Bound<'py, PyArray1<f32>> {
    PyArray1::from_slice(py, &obs.0)
}

/// The simulator of one world. `step` applies the training rules: goal respawn, the stuck
/// rule, collision and truncation at the episode length, exactly as the actors step it.
#[pyclass(module = "mpcnav._core", unsendable)]
pub struct Sim {
    scenario: Scenario,
    env: navsim::Env,
    /// The NMPC expert, built on the first `expert_action` (building it costs a planner grid).
    expert: Option<MpcDriver>,
    expert_params: MpcParams,
    /// The current episode, kept only when pictures are wanted.
    trace: Option<EpisodeTrace>,
}

#[pymethods]
impl Sim {
    /// A simulator of `world` (a built-in name or a scenario file), seeded with `seed`.
    /// `expert_params` (JSON object text) overrides the expert's parameters as an instance's
    /// `"params"` does; `record` keeps the episode for `render`.
    #[new]
    #[pyo3(signature = (world, seed=0, expert_params=None, record=false))]
    fn new(world: &str, seed: u64, expert_params: Option<&str>, record: bool) -> PyResult<Self> {
        let scenario = load_scenario(world)?;
        let expert_params = parse_expert_params(expert_params)?;
        mpc_expert::expert_world::check(&scenario.expert_world(), &expert_params)
            .map_err(value_error)?;
        let env = navsim::Env::new(&scenario, seed);
        let trace = record.then(|| EpisodeTrace::begin(&env));
        Ok(Self {
            scenario,
            env,
            expert: None,
            expert_params,
            trace,
        })
    }

    /// A fresh simulator from `seed` (every random stream restarts): the first observation and
    /// pose.
    fn reseed<'py>(&mut self, py: Python<'py>, seed: u64) -> (Bound<'py, PyArray1<f32>>, Pose3) {
        self.env = navsim::Env::new(&self.scenario, seed);
        self.begin_episode();
        (
            obs_array(py, &self.env.observation()),
            pose3(self.env.pose()),
        )
    }

    /// A new episode (random start, new goal; the world clock runs on).
    fn reset<'py>(&mut self, py: Python<'py>) -> (Bound<'py, PyArray1<f32>>, Pose3) {
        let obs = self.env.reset();
        self.begin_episode();
        (obs_array(py, &obs), pose3(self.env.pose()))
    }

    /// One control period: `(obs, reward, terminated, truncated, outcome, goals, pose)`, the
    /// outcome `"goal"`, `"collision"`, `"stuck"`, `"timeout"` or None.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<(
        Bound<'py, PyArray1<f32>>,
        f32,
        bool,
        bool,
        Option<&'static str>,
        u32,
        Pose3,
    )> {
        let action = action_from(action)?;
        let (from, goal) = (self.env.pose(), self.env.goal());
        let out = self.env.step(action);
        if let Some(t) = self.trace.as_mut() {
            t.record(from, goal, action, &out, &self.env);
        }
        let outcome = if out.collided {
            Some("collision")
        } else if out.stuck {
            Some("stuck")
        } else if out.goal_reached {
            Some("goal")
        } else if out.truncated {
            Some("timeout")
        } else {
            None
        };
        Ok((
            obs_array(py, &out.obs),
            out.reward,
            out.terminal,
            out.truncated,
            outcome,
            self.env.goals_reached(),
            pose3(self.env.pose()),
        ))
    }

    /// The NMPC expert's normalised action for the current state, with the privileged
    /// obstacles an actor sends the expert process; the warm start carries over within an
    /// episode.
    fn expert_action<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f32>>> {
        if self.expert.is_none() {
            let driver =
                MpcDriver::new(self.expert_params.clone(), &self.scenario).map_err(value_error)?;
            self.expert = Some(driver);
        }
        let expert = self.expert.as_mut().expect("built above");
        let obs = self.env.observation();
        let action = navsim::Controller::act(expert, &obs, &EnvView::new(&self.env));
        Ok(PyArray1::from_slice(py, &action))
    }

    /// The current state as an `mpc-expert solve` instance (JSON text): pose, goal, the
    /// obstacles now with their velocities, the world and the expert's parameters.
    fn expert_instance(&self) -> String {
        let p = self.env.pose();
        let (gx, gy) = self.env.goal();
        let obstacles: Vec<serde_json::Value> = self
            .env
            .expert_obstacles()
            .iter()
            .map(|o| {
                serde_json::json!({
                    "x": o.x_m, "y": o.y_m, "r": o.radius_m, "vx": o.vx_mps, "vy": o.vy_mps,
                    "half_x": o.half_x_m, "half_y": o.half_y_m, "angle": o.angle_rad,
                    "omega": o.omega_radps,
                })
            })
            .collect();
        serde_json::json!({
            "x0": [p.x_m, p.y_m, p.theta_rad],
            "goal": [gx, gy],
            "obstacles": obstacles,
            "world": mpc_expert::expert_world::to_json(&self.scenario.expert_world()),
            "params": self.expert_params,
        })
        .to_string()
    }

    /// The simulator's picture of the episode so far (as `launcher eval --render` draws it):
    /// an RGB array of shape (640, 640, 3). Needs `record=True`.
    fn render<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let trace = self.trace.as_ref().ok_or_else(|| {
            value_error("this Sim keeps no episode: create it with record=True to render")
        })?;
        let rgb = navsim::render_rgb(trace, &self.scenario).map_err(value_error)?;
        let n = navsim::PICTURE_SIZE_PX as usize;
        PyArray1::from_vec(py, rgb).reshape([n, n, 3])
    }

    /// The scenario's name (`static`, ..., or the file's `name`).
    #[getter]
    fn world_name(&self) -> String {
        self.scenario.name.clone()
    }
    /// Steps after which a training episode is truncated.
    #[getter]
    fn max_episode_steps(&self) -> u32 {
        self.scenario.task.max_episode_steps
    }
    /// Control period, seconds.
    #[getter]
    fn dt_s(&self) -> f64 {
        self.scenario.robot.dt_s
    }
    /// Upper bound of the normalised goal distance (observation 20): the arena's diagonal
    /// over the distance scale.
    #[getter]
    fn max_goal_distance(&self) -> f64 {
        2.0 * std::f64::consts::SQRT_2 * self.scenario.arena.half_size_m
            / self.scenario.task.goal_distance_scale_m
    }
    #[getter]
    fn pose(&self) -> Pose3 {
        pose3(self.env.pose())
    }
    #[getter]
    fn goal(&self) -> (f64, f64) {
        self.env.goal()
    }
    /// World time, seconds (runs on across resets, as the moving obstacles do).
    #[getter]
    fn time_s(&self) -> f64 {
        self.env.time_s()
    }
    /// The scenario as TOML (every key, defaults included).
    #[getter]
    fn scenario_toml(&self) -> String {
        self.scenario.to_toml_string()
    }
}

impl Sim {
    fn begin_episode(&mut self) {
        if let Some(e) = self.expert.as_mut() {
            navsim::Controller::reset(e);
        }
        if self.trace.is_some() {
            self.trace = Some(EpisodeTrace::begin(&self.env));
        }
    }
}

/// The expert's parameters: the defaults, with a JSON object's keys over them.
pub(crate) fn parse_expert_params(json: Option<&str>) -> PyResult<MpcParams> {
    let Some(text) = json else {
        return Ok(MpcParams::default());
    };
    let v: serde_json::Value = serde_json::from_str(text)
        .map_err(|e| value_error(format!("expert params are not valid JSON: {e}")))?;
    mpc_expert::instance::parse_params(&v, "params").map_err(value_error)
}
