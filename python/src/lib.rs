//! The native core of the Python package `mpcnav` (`mpcnav._core`): the simulator
//! (`navsim::Env`), the NMPC expert (`mpc_expert::eval::MpcDriver`, the solver and parameters
//! of the expert process) and the learner's policy files, exposed to Python with PyO3.
//!
//! Why a crate of its own: Python users get the worlds, the sparse reward, the teacher and the
//! 70-goal protocol without a second implementation of any of them. This crate only converts:
//! every rule lives in the crates it wraps. The Gymnasium environment, its registration and
//! the documented API are the thin Python layer in `python/mpcnav/`.
//!
//! Errors: bad input raises `ValueError` (a missing file `OSError`) with the one-line message
//! the command-line tools print for the same mistake; nothing here panics on user input.

use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;

mod evaluation;
mod expert;
mod policy;
mod sim;

/// `ValueError` with the message a CLI would print.
pub(crate) fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// `OSError` for a file that cannot be read.
pub(crate) fn os_error(e: impl std::fmt::Display) -> PyErr {
    PyOSError::new_err(e.to_string())
}

/// A built-in world name or a scenario file, loaded and validated.
pub(crate) fn load_scenario(world: &str) -> PyResult<navsim::Scenario> {
    navsim::Scenario::by_name_or_path(world).map_err(value_error)
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<sim::Sim>()?;
    m.add_class::<expert::Expert>()?;
    m.add_class::<policy::Policy>()?;
    m.add_function(wrap_pyfunction!(policy::load_policy, m)?)?;
    m.add_function(wrap_pyfunction!(evaluation::evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(builtin_worlds, m)?)?;
    m.add("EVAL_SEED", navsim::EVAL_SEED)?;
    m.add("OBS_DIM", navsim::OBS_DIM)?;
    m.add("ACT_DIM", navsim::ACT_DIM)?;
    Ok(())
}

/// Names of the built-in worlds, in the simulator's order.
#[pyfunction]
fn builtin_worlds() -> Vec<&'static str> {
    navsim::Scenario::builtin_names().collect()
}

/// Two finite action values from a numpy array or any sequence of numbers.
pub(crate) fn action_from(obj: &Bound<'_, PyAny>) -> PyResult<[f32; 2]> {
    let values: Vec<f64> = obj.extract().map_err(|_| {
        value_error(format!(
            "action must be 2 numbers (linear, angular in [-1, 1]), got {}",
            describe(obj)
        ))
    })?;
    let [a0, a1] = values[..] else {
        return Err(value_error(format!(
            "action must be 2 numbers (linear, angular in [-1, 1]), got {} values",
            values.len()
        )));
    };
    for (i, v) in [a0, a1].iter().enumerate() {
        if !v.is_finite() {
            return Err(value_error(format!(
                "action[{i}] is {v}: actions must be finite numbers in [-1, 1]"
            )));
        }
    }
    Ok([a0 as f32, a1 as f32])
}

fn describe(obj: &Bound<'_, PyAny>) -> String {
    match obj.getattr("shape") {
        Ok(shape) => format!("an array of shape {shape}"),
        Err(_) => obj
            .get_type()
            .name()
            .map_or_else(|_| "something else".into(), |n| format!("a {n}")),
    }
}
