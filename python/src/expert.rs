//! `Expert`: the NMPC teacher for a world and a state given by the caller (no simulator).

use numpy::PyArray1;
use pyo3::prelude::*;

use mpc_expert::config::Sensing;
use mpc_expert::eval::MpcDriver;
use navsim::{Obstacle, Pose, RoundedBox};
use shm_types::ExpertWorld;

use crate::sim::parse_expert_params;
use crate::{load_scenario, value_error};

/// The expert of one world, with the expert process's solver and parameters. Like the process
/// serving one actor, it carries a warm start from call to call: call `reset` when the robot
/// jumps (a new episode).
#[pyclass(module = "mpcnav._core", unsendable)]
pub struct Expert {
    /// The world's obstacles (shape, initial pose, motion law), placed at each call's time.
    models: Vec<Obstacle>,
    world: ExpertWorld,
    driver: MpcDriver,
}

#[pymethods]
impl Expert {
    /// The expert of `world` (a built-in name or a scenario file); `params` (JSON object text)
    /// overrides parameters as an `mpc-expert solve` instance's `"params"` does.
    #[new]
    #[pyo3(signature = (world, params=None))]
    fn new(world: &str, params: Option<&str>) -> PyResult<Self> {
        let scenario = load_scenario(world)?;
        let params = parse_expert_params(params)?;
        if params.sensing == Sensing::NearestReturn {
            return Err(value_error(
                "params.sensing = \"nearest_return\" needs the lidar: use the environment's \
                 expert_action() instead of Expert",
            ));
        }
        let driver = MpcDriver::new(params, &scenario).map_err(value_error)?;
        Ok(Self {
            models: scenario.obstacle_models(),
            world: scenario.expert_world(),
            driver,
        })
    }

    /// The normalised action for the robot at `pose` (x, y, theta) heading for `goal` (x, y),
    /// with the world's obstacles where they are at world time `time_s` (moving ones move).
    #[pyo3(signature = (pose, goal, time_s=0.0))]
    fn action<'py>(
        &mut self,
        py: Python<'py>,
        pose: (f64, f64, f64),
        goal: (f64, f64),
        time_s: f64,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let values = [pose.0, pose.1, pose.2, goal.0, goal.1, time_s];
        if values.iter().any(|v| !v.is_finite()) {
            return Err(value_error(format!(
                "pose, goal and time_s must be finite numbers, got pose {pose:?}, goal {goal:?}, time_s {time_s}"
            )));
        }
        if !self.world.contains([goal.0, goal.1]) {
            return Err(value_error(format!(
                "goal {goal:?} is outside the arena (x in {:?}, y in {:?})",
                self.world.arena_x_m, self.world.arena_y_m
            )));
        }
        let obstacles: Vec<RoundedBox> = self
            .models
            .iter()
            .map(|m| m.state_at(time_s).expert_view())
            .collect();
        let pose = Pose {
            x_m: pose.0,
            y_m: pose.1,
            theta_rad: pose.2,
        };
        let action = self.driver.act_on(pose, [goal.0, goal.1], &obstacles, None);
        Ok(PyArray1::from_slice(py, &action))
    }

    /// Drops the warm start: the next `action` solves from a cold start to convergence, as
    /// `mpc-expert solve` does.
    fn reset(&mut self) {
        navsim::Controller::reset(&mut self.driver);
    }

    /// The effective parameters (JSON text).
    #[getter]
    fn params(&self) -> String {
        serde_json::to_string(self.driver.params()).unwrap_or_default()
    }

    /// Microseconds each solve took, in call order.
    #[getter]
    fn solve_us(&self) -> Vec<u64> {
        self.driver.solve_us.clone()
    }
}
