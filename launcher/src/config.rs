//! The launcher's configuration: what to run, how many of each process, and the budget.
//!
//! A run file (`--config FILE.toml`) has one table per process; the launcher validates its
//! own table and the actor's, and passes the learner's and the expert's tables through
//! verbatim to those processes (each validates its own), so every process keeps exactly one
//! config type.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use actor::{ActorConfig, Algorithm};
use navsim::Worlds;
use serde::{Deserialize, Serialize};
use shm_types::Device;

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
    /// Torch device for the learner (auto: CUDA when libtorch sees a GPU).
    pub device: Device,
    /// First restart delay of a crashed child, seconds (doubles up to `restart_backoff_max_s`).
    pub restart_backoff_s: f64,
    /// Longest restart delay, seconds: the doubling backoff stops growing here (default 10).
    pub restart_backoff_max_s: f64,
    /// Restarts of one child after which the run is abandoned.
    pub max_restarts: u32,
    /// Seconds between progress lines when the output is not a terminal.
    pub progress_interval_s: f64,
    /// Seconds a child gets to stop after the Stop command before it is killed.
    pub shutdown_grace_s: f64,
    /// Record every accepted transition to this MCAP file (relative: inside the run directory).
    pub record: Option<PathBuf>,
    /// Accept actor hosts on this Zenoh endpoint (`tcp/HOST:PORT`; `launcher --join` on the
    /// actor hosts). A non-loopback address needs `secret_file`.
    pub listen: Option<String>,
    /// File whose first line is the shared secret of `listen` / `--join` (the same file on
    /// every host).
    pub secret_file: Option<PathBuf>,
    /// Serve actor 0's episodes to the Foxglove app on this address (`HOST:PORT`) as they
    /// happen; None: off.
    pub live: Option<String>,
}

impl Default for LauncherConfig {
    fn default() -> Self {
        Self {
            actors: 2,
            experts: 1,
            env_steps: 30_000,
            runs_root: PathBuf::from("runs"),
            eval_seed: navsim::EVAL_SEED,
            eval_every_env_steps: 10_000,
            eval_world: None,
            evaluate_at_end: true,
            device: Device::Auto,
            restart_backoff_s: 0.5,
            restart_backoff_max_s: 10.0,
            max_restarts: 10,
            progress_interval_s: 10.0,
            shutdown_grace_s: 4.0,
            record: None,
            listen: None,
            secret_file: None,
            live: None,
        }
    }
}

/// A whole run file: the launcher's table plus one per process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// The `[launcher]` table: the run's layout, budget and supervision, validated here.
    pub launcher: LauncherConfig,
    /// The `[actor]` table, written to the run's `actor.toml` for every actor; the launcher
    /// validates it (world, algorithm, MPC-rate schedule, expert waits).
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
        match &l.listen {
            // The gateway would refuse it too, but only after the learner started.
            Some(endpoint) => gateway::LinkConfig::new(endpoint, l.secret_file.as_deref())
                .and_then(|link| link.check_listen())
                .map_err(|e| Error::Config(format!("launcher.listen: {e}")))?,
            None if l.secret_file.is_some() => {
                return Err(Error::Config(
                    "launcher.secret_file is the secret of launcher.listen (--listen), which is not set"
                        .into(),
                ));
            }
            None => {}
        }
        if let Some(addr) = &l.live {
            addr.parse::<std::net::SocketAddr>().map_err(|e| {
                Error::Config(format!(
                    "launcher.live = {addr:?}: {e}: give HOST:PORT, e.g. {}",
                    foxglove_scene::live::DEFAULT_ADDR
                ))
            })?;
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

    /// The learner's `max_actors` (its table's, else the learner's default): remote actors'
    /// ids stay below it.
    pub fn learner_max_actors(&self) -> u32 {
        self.learner
            .get("max_actors")
            .and_then(toml::Value::as_integer)
            .map_or(shm_types::MAX_ACTORS as u32, |n| n as u32)
    }

    /// The algorithm every process of the run agrees on.
    pub fn algorithm(&self) -> Algorithm {
        self.actor.algorithm
    }
}

shm_types::overrides! {
    /// The training flags that override the run file (or the defaults); a flag left out leaves
    /// the config as it is. The help texts take their defaults from [`LauncherConfig::default`],
    /// so they cannot drift from what runs. Applied in this order: the algorithm goes before
    /// eps0, since choosing gps sets eps0.
    #[derive(Debug, Clone, Default, clap::Args)]
    pub struct RunOverrides for RunConfig {
        #[arg(long, help = format!("Actor processes (default {})", LauncherConfig::default().actors))]
        /// Sets `launcher.actors` (`--actors`); its `--help` line is the
        /// `help` attribute, with the default.
        actors: Option<u32> => set (launcher.actors),
        #[arg(long, help = format!(
            "MPC expert processes (default {}; attach more by hand while the run goes on)",
            LauncherConfig::default().experts
        ))]
        /// Sets `launcher.experts` (`--experts`); its `--help` line is the
        /// `help` attribute, with the default.
        experts: Option<u32> => set (launcher.experts),
        /// World: static, dynamic, train1..train5, unseen, or a scenario TOML path; several,
        /// comma-separated, taken in shuffled rounds of one episode each (multi-world training).
        #[arg(long)]
        world: Option<Worlds> => set (actor.world),
        /// World(s) the evaluations run on (default: the training worlds).
        #[arg(long, value_name = "WORLD,...")]
        eval_world: Option<Worlds> => some (launcher.eval_world),
        #[arg(long, value_name = "STEPS", help = format!(
            "Evaluate the current policy every this many env steps (default {}; 0: only at the end)",
            LauncherConfig::default().eval_every_env_steps
        ))]
        /// Sets `launcher.eval_every_env_steps` (`--eval-every`); its `--help` line is the
        /// `help` attribute, with the default.
        eval_every: Option<u64> => set (launcher.eval_every_env_steps),
        /// sac, td3 or gps (gps: the MPC drives every episode, so eps0 = 1).
        #[arg(long)]
        algo: Option<Algorithm> => call (actor.set_algorithm),
        /// Initial MPC rate (share of episodes driven by the expert).
        #[arg(long)]
        eps0: Option<f64> => set (actor.eps0),
        #[arg(long, help = format!(
            "Environment steps of the whole run (default {})",
            LauncherConfig::default().env_steps
        ))]
        /// Sets `launcher.env_steps` (`--steps`); its `--help` line is the
        /// `help` attribute, with the default.
        steps: Option<u64> => set (launcher.env_steps),
        /// Base seed of the run (networks, actors' streams, training goals).
        #[arg(long)]
        seed: Option<u64> => set (actor.seed),
        /// Learner device (auto: CUDA when libtorch sees a GPU).
        #[arg(long, value_enum)]
        device: Option<Device> => set (launcher.device),
        #[arg(long, value_name = "DIR", help = format!(
            "Directory under which the run directory is created (default ./{})",
            LauncherConfig::default().runs_root.display()
        ))]
        /// Sets `launcher.runs_root` (`--runs-root`); its `--help` line is the
        /// `help` attribute, with the default.
        runs_root: Option<PathBuf> => set (launcher.runs_root),
        /// Skip the final evaluation.
        #[arg(long)]
        no_eval: bool => flag (launcher.evaluate_at_end = false),
        /// Record every transition the learner accepts to this MCAP file (relative paths land in
        /// the run directory).
        #[arg(long, value_name = "FILE.mcap")]
        record: Option<PathBuf> => some (launcher.record),
        /// Accept actor hosts (`launcher --join`) on this Zenoh endpoint, e.g. tcp/127.0.0.1:7447;
        /// a non-loopback address needs --secret-file. With --actors 0 this host only learns.
        #[arg(long, value_name = "tcp/HOST:PORT")]
        listen: Option<String> => some (launcher.listen),
        /// File whose first line is the shared secret of --listen / --join (the same on every host).
        #[arg(long, value_name = "FILE")]
        secret_file: Option<PathBuf> => some (launcher.secret_file),
        /// Serve actor 0's episodes live to the Foxglove app (a Foxglove WebSocket connection to
        /// this address; loopback unless you give another).
        #[arg(
            long,
            value_name = "HOST:PORT",
            num_args = 0..=1,
            default_missing_value = foxglove_scene::live::DEFAULT_ADDR
        )]
        live: Option<String> => some (launcher.live),
    }
}

shm_types::overrides! {
    /// The flags of `launcher replay` that override its run file.
    #[derive(Debug, Clone, Default, clap::Args)]
    pub struct ReplayOverrides for RunConfig {
        /// sac, td3 or gps.
        #[arg(long)]
        algo: Option<Algorithm> => call (actor.set_algorithm),
        /// Directory under which the run directory is created.
        #[arg(long, value_name = "DIR")]
        runs_root: Option<PathBuf> => set (launcher.runs_root),
        /// Skip the final evaluation.
        #[arg(long)]
        no_eval: bool => flag (launcher.evaluate_at_end = false),
    }
}

/// One valid use of every training flag, each changing the default config (the tests check
/// both, and that no flag is missing).
#[cfg(test)]
pub(crate) const TRAINING_FLAG_SAMPLES: &[&[&str]] = &[
    &["--actors", "3"],
    &["--experts", "2"],
    &["--world", "dynamic"],
    &["--eval-world", "unseen"],
    &["--eval-every", "7"],
    &["--algo", "td3"],
    &["--eps0", "0.123"],
    &["--steps", "7"],
    &["--seed", "98765"],
    &["--device", "cpu"],
    &["--runs-root", "/elsewhere"],
    &["--no-eval"],
    &["--record", "rec.mcap"],
    &["--listen", "tcp/127.0.0.1:7447"],
    &["--secret-file", "secret.txt"],
    &["--live", "127.0.0.1:9876"],
];

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser)]
    struct Train {
        #[command(flatten)]
        overrides: RunOverrides,
    }

    #[test]
    fn every_training_flag_changes_the_config() {
        shm_types::cli::assert_each_flag_changes::<RunOverrides>(
            &RunConfig::default(),
            TRAINING_FLAG_SAMPLES,
        );
    }

    #[test]
    fn every_replay_flag_changes_the_config() {
        shm_types::cli::assert_each_flag_changes::<ReplayOverrides>(
            &RunConfig::default(),
            &[
                &["--algo", "td3"],
                &["--runs-root", "/elsewhere"],
                &["--no-eval"],
            ],
        );
    }

    #[test]
    fn help_texts_show_the_defaults_in_use() {
        use clap::CommandFactory;
        let help = Train::command().render_help().to_string();
        let d = LauncherConfig::default();
        for text in [
            format!("Actor processes (default {})", d.actors),
            format!("(default {}; attach more", d.experts),
            format!("whole run (default {})", d.env_steps),
        ] {
            assert!(help.contains(&text), "{text:?} not in {help}");
        }
    }
}
