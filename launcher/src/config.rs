//! The launcher's configuration: what to run, how many of each process, and the budget.
//!
//! A run file (`--config FILE.toml`) has one table per process; the launcher validates its
//! own table and the actor's, and passes the learner's and the expert's tables through
//! verbatim to those processes (each validates its own), so every process keeps exactly one
//! config type.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use actor::process::{ActorConfig, Algorithm, Worlds};
use serde::{Deserialize, Serialize};

/// How the run is laid out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LauncherConfig {
    /// Actor processes.
    pub actors: u32,
    /// MPC expert processes started by the launcher (more can be attached by hand).
    pub experts: u32,
    /// Environment steps of the whole run (all actors together).
    pub env_steps: u64,
    /// Directory under which each run gets its own directory.
    pub runs_root: PathBuf,
    /// Seed of the evaluations' 70-goal sequence (during training and at the end).
    pub eval_seed: u64,
    /// Evaluate the broadcast policy every this many env steps during training (`evals.csv`);
    /// 0 turns it off.
    pub eval_every_env_steps: u64,
    /// Worlds the evaluations run on (None: the training worlds).
    pub eval_world: Option<Worlds>,
    /// Evaluate the final policy at the end of the run.
    pub evaluate_at_end: bool,
    /// Torch device for the learner: cpu, cuda or auto.
    pub device: String,
    /// First restart delay of a crashed child, seconds (doubles up to `restart_backoff_max_s`).
    pub restart_backoff_s: f64,
    pub restart_backoff_max_s: f64,
    /// Restarts of one child after which the run is abandoned.
    pub max_restarts: u32,
    /// Seconds between progress lines when the output is not a terminal.
    pub progress_interval_s: f64,
    /// Seconds a child gets to stop after the Stop command before it is killed.
    pub shutdown_grace_s: f64,
    /// Record every accepted transition to this MCAP file (relative: inside the run directory).
    pub record: Option<PathBuf>,
}

impl Default for LauncherConfig {
    fn default() -> Self {
        Self {
            actors: 2,
            experts: 1,
            env_steps: 30_000,
            runs_root: PathBuf::from("runs"),
            eval_seed: 12345,
            eval_every_env_steps: 10_000,
            eval_world: None,
            evaluate_at_end: true,
            device: "auto".into(),
            restart_backoff_s: 0.5,
            restart_backoff_max_s: 10.0,
            max_restarts: 10,
            progress_interval_s: 10.0,
            shutdown_grace_s: 4.0,
            record: None,
        }
    }
}

/// A whole run file: the launcher's table plus one per process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    pub launcher: LauncherConfig,
    pub actor: ActorConfig,
    /// Passed to `learner --config` as is.
    pub learner: toml::Table,
    /// Passed to `mpc-expert --params` as is.
    pub expert: toml::Table,
}

impl RunConfig {
    /// Loads a run file; errors name the file and the offending key.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(Error::file("read", path))?;
        toml::from_str(&text).map_err(|e: toml::de::Error| Error::content(path)(e.message().trim()))
    }

    /// Checks the tables the launcher owns.
    pub fn validate(&self) -> Result<()> {
        let l = &self.launcher;
        if l.actors as usize > shm_types::MAX_ACTORS {
            return Err(Error::Config(format!(
                "launcher.actors must be at most {}",
                shm_types::MAX_ACTORS
            )));
        }
        if l.experts as usize > shm_types::MAX_EXPERTS {
            return Err(Error::Config(format!(
                "launcher.experts must be at most {}",
                shm_types::MAX_EXPERTS
            )));
        }
        if l.env_steps == 0 {
            return Err(Error::Config("launcher.env_steps must be positive".into()));
        }
        if !matches!(l.device.as_str(), "cpu" | "cuda" | "auto") {
            return Err(Error::Config(format!(
                "launcher.device {:?}: use cpu, cuda or auto",
                l.device
            )));
        }
        if self.learner.contains_key("seed") {
            return Err(Error::Config(
                "learner.seed: the run has one seed, actor.seed (--seed); it also seeds the learner"
                    .into(),
            ));
        }
        self.actor
            .validate()
            .map_err(|e| Error::Config(format!("actor.{e}")))?;
        self.actor.world.load().map_err(Error::Config)?;
        self.eval_worlds().load().map_err(Error::Config)?;
        Ok(())
    }

    /// The worlds evaluations run on: `launcher.eval_world`, else the training worlds.
    pub fn eval_worlds(&self) -> Worlds {
        self.launcher
            .eval_world
            .clone()
            .unwrap_or_else(|| self.actor.world.clone())
    }

    /// The policy's name as the paper's tables write it: `SAC`, `MPC_SAC`, `TD3`, `MPC_TD3`,
    /// `GPS`; `replay SAC` for a policy trained offline from recordings.
    pub fn policy_label(&self, offline_replay: bool) -> String {
        let algo = self.algorithm();
        let name = algo.name().to_uppercase();
        if offline_replay {
            format!("replay {name}")
        } else if algo != Algorithm::Gps && self.actor.eps0 > 0.0 {
            format!("MPC_{name}")
        } else {
            name
        }
    }

    /// The algorithm every process of the run agrees on.
    pub fn algorithm(&self) -> Algorithm {
        self.actor.algorithm
    }
}
