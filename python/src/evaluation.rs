//! `evaluate`: the 70-goal protocol of `launcher eval` with any Python callable as the driver.

use numpy::PyArray1;
use pyo3::prelude::*;

use navsim::{Controller, EnvView, Observation};

use crate::policy::Policy;
use crate::{action_from, load_scenario, value_error};

/// A Python callable as a controller: the first exception it raises stops it calling again and
/// is raised once the protocol is through (the simulator cannot be stopped mid-goal).
struct PyController<'py> {
    policy: Bound<'py, PyAny>,
    error: Option<PyErr>,
}

impl Controller for PyController<'_> {
    fn act(&mut self, obs: &Observation, _view: &EnvView<'_>) -> [f32; 2] {
        if self.error.is_some() {
            return [0.0, 0.0];
        }
        let py = self.policy.py();
        let result = self
            .policy
            .call1((PyArray1::from_slice(py, &obs.0),))
            .and_then(|a| action_from(&a));
        result.unwrap_or_else(|e| {
            self.error = Some(e);
            [0.0, 0.0]
        })
    }
}

/// Runs the evaluation protocol on `world` with `policy` (a `Policy` from `load_policy`, or
/// any callable taking an observation array and returning 2 action values); the report as
/// JSON text (`success_rate`, `collision_rate`, `timeout_rate`, and every goal's outcome).
#[pyfunction]
#[pyo3(signature = (policy, world, seed=navsim::EVAL_SEED))]
pub fn evaluate(
    py: Python<'_>,
    policy: &Bound<'_, PyAny>,
    world: &str,
    seed: u64,
) -> PyResult<String> {
    let scenario = load_scenario(world)?;
    let report = if let Ok(native) = policy.cast::<Policy>() {
        let mut network = native.borrow().network.clone();
        py.detach(|| {
            navsim::evaluate(&scenario, seed, &mut |obs: &Observation| {
                network.act_deterministic(&obs.0)
            })
        })
    } else {
        if !policy.is_callable() {
            return Err(value_error(
                "policy must be a Policy (mpcnav.load_policy) or a callable obs -> action",
            ));
        }
        let mut controller = PyController {
            policy: policy.clone(),
            error: None,
        };
        let report = navsim::evaluate_with(&scenario, seed, &mut controller);
        if let Some(e) = controller.error {
            return Err(e);
        }
        report
    };
    serde_json::to_string(&report).map_err(value_error)
}
