//! A driven evaluation recorded to an MCAP file as it runs.
//!
//! Resources: one Foxglove [`Context`] per recorder (not the SDK's global one, so two
//! recorders in one process never see each other's channels), its channels, and the MCAP
//! writer that subscribes to them. The file is written next to its final name and renamed
//! into place by [`SceneRecorder::finish`]: an interrupted recording never leaves a cut-off
//! file under the name the user asked for.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use foxglove::{Context, McapWriterHandle};
use navsim::{Env, EvalObserver, GoalOutcome, Scenario, TraceStep};

use crate::channels::Channels;
use crate::scene::{outcome_log, time_ns};

/// Why a scene could not be recorded.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// A file operation failed: clearing an old partial file, or moving the finished
    /// recording to its name.
    #[error(
        "cannot write the scene {path}: {source}: check that its directory exists and is writable"
    )]
    Io {
        /// The recording's path as the user gave it (not the `.partial` file beside it).
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The Foxglove SDK's MCAP writer failed: creating the file, or closing it (writing its
    /// summary and index).
    #[error("cannot write the scene {path}: {source}")]
    Mcap {
        /// The recording's path as the user gave it.
        path: PathBuf,
        /// The SDK's error.
        source: foxglove::FoxgloveError,
    },
}

/// Records an evaluation as a Foxglove scene: pass it to [`navsim::evaluate_observed`], then
/// call [`SceneRecorder::finish`].
pub struct SceneRecorder {
    // Field order is drop order: the channels go before the context that holds them.
    channels: Channels,
    mcap: Option<McapWriterHandle<BufWriter<File>>>,
    context: Arc<Context>,
    goals: usize,
    path: PathBuf,
    partial: PathBuf,
}

impl SceneRecorder {
    /// Starts recording an evaluation of `scenario` into `path` (replaced if it exists, once
    /// the recording is finished).
    pub fn create(path: &Path, scenario: &Scenario) -> Result<Self, SceneError> {
        let partial = partial_path(path);
        let io = |source| SceneError::Io {
            path: path.to_path_buf(),
            source,
        };
        match std::fs::remove_file(&partial) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(io(e)),
            _ => {}
        }
        let context = Context::new();
        let mcap = context
            .mcap_writer()
            .create_new_buffered_file(&partial)
            .map_err(|source| SceneError::Mcap {
                path: path.to_path_buf(),
                source,
            })?;
        Ok(Self {
            channels: Channels::new(&context),
            mcap: Some(mcap),
            context,
            goals: scenario.eval.goals as usize,
            path: path.to_path_buf(),
            partial,
        })
    }

    /// Ends the file (its summary and index, which Foxglove seeks with) and moves it to the
    /// path [`SceneRecorder::create`] was given.
    pub fn finish(mut self) -> Result<PathBuf, SceneError> {
        if let Some(mcap) = self.mcap.take() {
            mcap.close().map_err(|source| SceneError::Mcap {
                path: self.path.clone(),
                source,
            })?;
        }
        std::fs::rename(&self.partial, &self.path).map_err(|source| SceneError::Io {
            path: self.path.clone(),
            source,
        })?;
        Ok(self.path.clone())
    }
}

impl Drop for SceneRecorder {
    /// A recorder dropped without [`SceneRecorder::finish`] (an error, an interrupt) leaves
    /// no file behind.
    fn drop(&mut self) {
        if let Some(mcap) = self.mcap.take() {
            let _ = mcap.close();
            let _ = std::fs::remove_file(&self.partial);
        }
    }
}

/// Log times are the simulator's clock: the same evaluation gives the same file.
impl EvalObserver for SceneRecorder {
    fn step(&mut self, step: &TraceStep, env: &Env, plan_m: &[[f64; 2]]) {
        let t = time_ns(step.time_s);
        self.channels.step(&self.context, step, env, plan_m, t);
    }

    fn goal_ended(&mut self, index: usize, outcome: &GoalOutcome, env: &Env) {
        let t = time_ns(env.time_s());
        self.channels
            .outcomes
            .log_with_time(&outcome_log(index, self.goals, outcome, t), t);
    }
}

/// `scene.mcap` -> `scene.mcap.partial`, in the same directory (so the rename is atomic).
fn partial_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".partial");
    path.with_file_name(name)
}
