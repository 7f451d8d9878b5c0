//! `Policy`: a policy file written by the Rust learner (`policy.bin`), run without libtorch.

use numpy::PyArray1;
use pyo3::prelude::*;

use shm_types::policy::ActorNetwork;
use shm_types::policy_file::{PolicyFile, PolicyFileError};

use crate::{os_error, value_error};

/// The learner's actor network; calling it gives the deterministic (mean) action, as the
/// evaluation protocol prescribes.
#[pyclass(module = "mpcnav._core", unsendable)]
pub struct Policy {
    pub(crate) network: ActorNetwork,
    /// Where it was read from.
    #[pyo3(get)]
    path: String,
    /// The learner's weight version (how many broadcasts preceded it).
    #[pyo3(get)]
    version: u64,
    /// Gradient updates behind these weights.
    #[pyo3(get)]
    updates: u64,
}

#[pymethods]
impl Policy {
    /// The mean action `tanh(mean(obs))` for one observation of 24 values.
    fn __call__<'py>(
        &mut self,
        py: Python<'py>,
        obs: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let obs = observation_from(obs)?;
        Ok(PyArray1::from_slice(
            py,
            &self.network.act_deterministic(&obs),
        ))
    }

    fn __repr__(&self) -> String {
        format!(
            "Policy(path={:?}, version={}, updates={})",
            self.path, self.version, self.updates
        )
    }
}

/// Reads a policy file: a `policy.bin` or a checkpoint directory holding one.
#[pyfunction]
pub fn load_policy(path: std::path::PathBuf) -> PyResult<Policy> {
    let file = PolicyFile::read(&path).map_err(|e| match e {
        PolicyFileError::Io { .. } => os_error(e),
        _ => value_error(e),
    })?;
    let network = file
        .network()
        .map_err(|e| value_error(format!("{}: {e}", path.display())))?;
    Ok(Policy {
        network,
        path: path.display().to_string(),
        version: file.version,
        updates: file.updates,
    })
}

/// 24 finite observation values from a numpy array or any sequence.
fn observation_from(obj: &Bound<'_, PyAny>) -> PyResult<[f32; navsim::OBS_DIM]> {
    let values: Vec<f32> = obj.extract().map_err(|_| {
        value_error(format!(
            "an observation must be {} numbers",
            navsim::OBS_DIM
        ))
    })?;
    let n = values.len();
    values.try_into().map_err(|_| {
        value_error(format!(
            "an observation must be {} numbers, got {n}",
            navsim::OBS_DIM
        ))
    })
}
