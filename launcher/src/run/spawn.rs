//! Starting the run's children: the learner, the feeder, the experts and the actors, each with
//! the command line it gets at its first start and at a restart.

use std::path::Path;
use std::time::Duration;

use super::FeedPlan;
use super::REPLAY_SUMMARY_FILE;
use super::setup::RunDir;
use crate::actor_args::ActorArgs;
use crate::binaries;
use crate::children::{ChildSpec, Role, Supervisor};
use crate::config::{LauncherConfig, RunConfig};
use crate::error::{Error, Result};
use crate::progress::RunStats;
use crate::resume::PriorRun;

/// `--run <prefix>` and then `extra`: what every child's command line starts with.
fn common(prefix: &str, extra: &[&str]) -> Vec<String> {
    ["--run", prefix]
        .iter()
        .chain(extra)
        .map(|s| s.to_string())
        .collect()
}

/// A supervisor with the run's restart policy.
pub(super) fn supervisor(l: &LauncherConfig) -> Supervisor {
    Supervisor::new(
        Duration::from_secs_f64(l.restart_backoff_s),
        Duration::from_secs_f64(l.restart_backoff_max_s),
        l.max_restarts,
    )
}

fn start(sup: &mut Supervisor, spec: ChildSpec) -> Result<()> {
    let name = spec.role.name();
    sup.start(spec)
        .map(|_| ())
        .map_err(|e| Error::Child(format!("cannot start {name}: {e}")))
}

/// The learner: fresh, or from its checkpoint when the run resumes; a restart always comes
/// back from the checkpoint.
pub(super) fn learner(
    sup: &mut Supervisor,
    config: &RunConfig,
    dir: &RunDir,
    resume: Option<&PriorRun>,
    bins: &Path,
) -> Result<()> {
    let l = &config.launcher;
    let common = |extra: &[&str]| common(&dir.prefix, extra);
    let max_transitions = l.env_steps.to_string();
    let learner_dir_s = dir.learner_dir.display().to_string();
    // The run's one seed also fixes the learner's network initialisation and sampling.
    let seed = config.actor.seed.to_string();
    let mut learner_args = common(&[
        "--run-dir",
        &learner_dir_s,
        "--seed",
        &seed,
        "--algo",
        config.algorithm().name(),
        "--device",
        l.device.name(),
        "--max-transitions",
        &max_transitions,
    ]);
    let mut resume_args = common(&[
        "--run-dir",
        &learner_dir_s,
        "--resume",
        &learner_dir_s,
        "--device",
        l.device.name(),
        "--max-transitions",
        &max_transitions,
    ]);
    if let Some(path) = &dir.files.learner {
        learner_args.extend(["--config".to_string(), path.display().to_string()]);
    }
    if let Some(record) = &l.record {
        let path = dir.path.join(record);
        let record_args = [
            "--record".to_string(),
            path.display().to_string(),
            "--record-meta".to_string(),
            format!("world={}", config.actor.world),
            "--record-meta".to_string(),
            format!("eps0={}", config.actor.eps0),
        ];
        // A restarted learner records on, into the next segment (`<stem>.1.mcap`, ...).
        learner_args.extend(record_args.clone());
        resume_args.extend(record_args);
    }
    // A resumed run's learner comes back from its checkpoint (and its write-ahead log); one
    // that never wrote a checkpoint starts as it did and takes the log alone.
    let checkpoints = dir.learner_dir.join("checkpoints");
    if resume.is_some() && crate::children::holds_a_checkpoint(&checkpoints) {
        learner_args = resume_args.clone();
    }
    start(
        sup,
        ChildSpec {
            role: Role::Learner,
            program: bins.join(binaries::LEARNER),
            args: learner_args,
            restart_args: Some((checkpoints, resume_args)),
            log: dir.logs.join("learner.log"),
            restartable: true,
        },
    )
}

/// The feeder: this very binary's hidden `feed` subcommand, run once.
pub(super) fn feeder(sup: &mut Supervisor, plan: &FeedPlan, dir: &RunDir) -> Result<()> {
    let mut args = common(&dir.prefix, &[]);
    args.insert(0, "feed".to_string());
    if plan.prefill {
        args.push("--prefill".to_string());
    }
    for f in &plan.files {
        args.extend(["--mcap".to_string(), f.display().to_string()]);
    }
    args.extend([
        "--summary".to_string(),
        dir.path.join(REPLAY_SUMMARY_FILE).display().to_string(),
    ]);
    start(
        sup,
        ChildSpec {
            role: Role::Feeder,
            program: std::env::current_exe()
                .map_err(|e| Error::Run(format!("cannot find the launcher binary: {e}")))?,
            args,
            restart_args: None,
            log: dir.logs.join("feeder.log"),
            restartable: false,
        },
    )
}

/// The learner host's gateway, which accepts actor hosts on `endpoint` and hands them the
/// run's actor and expert configs.
pub(super) fn listening_gateway(
    sup: &mut Supervisor,
    config: &RunConfig,
    endpoint: &str,
    dir: &RunDir,
    bins: &Path,
) -> Result<()> {
    let l = &config.launcher;
    let mut args = common(&dir.prefix, &[]);
    args.insert(0, "listen".to_string());
    args.extend([
        "--endpoint".to_string(),
        endpoint.to_string(),
        "--run-dir".to_string(),
        dir.path.display().to_string(),
        "--local-actors".to_string(),
        l.actors.to_string(),
        "--max-actors".to_string(),
        config.learner_max_actors().to_string(),
        "--actor-config".to_string(),
        dir.files.actor.display().to_string(),
    ]);
    if let Some(path) = &dir.files.expert {
        args.extend(["--expert-config".to_string(), path.display().to_string()]);
    }
    if let Some(path) = &l.secret_file {
        args.extend(["--secret-file".to_string(), path.display().to_string()]);
    }
    start(
        sup,
        ChildSpec {
            role: Role::Gateway,
            program: bins.join(binaries::GATEWAY),
            args,
            restart_args: None,
            log: dir.logs.join("gateway.log"),
            restartable: true,
        },
    )
}

/// The MPC experts the launcher starts itself.
pub(super) fn experts(
    sup: &mut Supervisor,
    l: &LauncherConfig,
    dir: &RunDir,
    bins: &Path,
) -> Result<()> {
    for id in 0..l.experts {
        let mut args = common(&dir.prefix, &["--id", &id.to_string()]);
        if let Some(path) = &dir.files.expert {
            args.extend(["--params".to_string(), path.display().to_string()]);
        }
        start(
            sup,
            ChildSpec {
                role: Role::Expert(id),
                program: bins.join(binaries::MPC_EXPERT),
                args,
                restart_args: None,
                log: dir.logs.join(format!("expert-{id}.log")),
                restartable: true,
            },
        )?;
    }
    Ok(())
}

/// The actors, each resuming its own episode count.
pub(super) fn actors(
    sup: &mut Supervisor,
    actors: u32,
    actor_args: &ActorArgs,
    stats: &RunStats,
    dir: &RunDir,
    bins: &Path,
) -> Result<()> {
    for id in 0..actors {
        let args = actor_args.of(id, stats.episodes_of(id));
        start(
            sup,
            ChildSpec {
                role: Role::Actor(id),
                program: bins.join(binaries::ACTOR),
                args,
                restart_args: None,
                log: dir.logs.join(format!("actor-{id}.log")),
                restartable: true,
            },
        )?;
    }
    Ok(())
}
