//! One training run, start to end: namespace and run directory, children, progress, shutdown,
//! cleanup and the final evaluation.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant, SystemTime};

use iceoryx2::prelude::*;
use navsim::EvalReport;
use shm_types::cleanup::leftover_files;
use shm_types::{ControlCommand, ControlMessage, RunNamespace};

use crate::children::{ChildEvent, ChildSpec, Role, Supervisor};
use crate::config::RunConfig;
use crate::evaluation;
use crate::progress::{MetricsWriter, ProgressView, RunStats};
use crate::resume::{self, PriorRun, RunDirLock};
use crate::training_eval::{EvalRow, TrainingEvaluator};

/// How a run ended.
#[derive(Debug)]
pub struct RunOutcome {
    pub run_dir: PathBuf,
    pub prefix: String,
    /// True when a signal cut the run short.
    pub interrupted: bool,
    pub stats_line: String,
    pub env_steps: u64,
    /// The final evaluation, one report per evaluation world.
    pub evaluation: Vec<EvalReport>,
}

/// SIGINT/SIGTERM counter shared with the signal thread.
#[derive(Clone, Default)]
pub struct Signals(Arc<AtomicUsize>);

impl Signals {
    /// Installs the handler: every SIGINT or SIGTERM increments the counter.
    pub fn install() -> std::io::Result<Self> {
        let counter = Self::default();
        let mut signals = signal_hook::iterator::Signals::new([
            signal_hook::consts::SIGINT,
            signal_hook::consts::SIGTERM,
        ])?;
        let count = counter.0.clone();
        std::thread::spawn(move || {
            for _ in signals.forever() {
                count.fetch_add(1, Ordering::SeqCst);
            }
        });
        Ok(counter)
    }

    pub fn count(&self) -> usize {
        self.0.load(Ordering::SeqCst)
    }
}

/// Where the run's binaries are: beside the launcher unless `MPCNAV_BIN_DIR` says otherwise.
pub fn bin_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("MPCNAV_BIN_DIR") {
        return PathBuf::from(dir);
    }
    std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
        .unwrap_or_else(|| PathBuf::from("."))
}

fn err(context: &str) -> impl FnOnce(String) -> String + '_ {
    move |e| format!("{context}: {e}")
}

/// The feeder's per-file lines (published, cut short, refused), in the run directory.
pub const REPLAY_SUMMARY_FILE: &str = "replay.txt";

/// Recorded transitions to feed into the run's learner, by a feeder process that publishes
/// them exactly as an actor does.
#[derive(Debug, Clone)]
pub struct FeedPlan {
    pub files: Vec<PathBuf>,
    /// Publish as fast as the learner drains (prefill) instead of at its update rate.
    pub prefill: bool,
}

/// Runs a whole training and returns when it ended (budget, signal, or a child that could not
/// be kept alive). With `feed`, a feeder process replays recorded transitions too. With
/// `resume`, the stopped run in `resume.run_dir` goes on (see [`crate::resume`]).
pub fn run_training(
    config: &RunConfig,
    feed: Option<&FeedPlan>,
    resume: Option<&PriorRun>,
    signals: &Signals,
) -> Result<RunOutcome, String> {
    config.validate()?;
    if config.launcher.actors == 0 && feed.is_none() {
        return Err("launcher.actors must be at least 1 (or replay recordings)".into());
    }
    // Everything the run creates (run directory, shared memory) is for its owner only.
    // SAFETY: umask(2) only changes this process's file-mode creation mask.
    unsafe {
        libc::umask(0o077);
    }
    let l = &config.launcher;
    match crate::clean::sweep_dead_runs() {
        Ok(swept) if !swept.prefixes.is_empty() => tracing::info!("{swept}"),
        Ok(_) => {}
        // Leftovers of other runs never stop this one.
        Err(e) => tracing::warn!("{e}"),
    }
    let namespace = RunNamespace::unique("run");
    let run_dir = match resume {
        Some(prior) => prior.run_dir.clone(),
        None => create_run_dir(config)?,
    };
    let _lock = RunDirLock::acquire(&run_dir)?;
    let wall_offset_s = resume.map_or(0.0, |p| p.wall_s);
    let logs = run_dir.join("logs");
    std::fs::create_dir_all(&logs).map_err(|e| err("cannot create logs")(e.to_string()))?;
    let files = write_child_configs(config, &run_dir)?;
    let prefix = namespace.prefix().to_string();
    let bins = bin_dir();
    let learner_dir = run_dir.join("learner");

    let node = namespace
        .node_with_signals(shm_types::LAUNCHER_NODE, SignalHandlingMode::Disabled)
        .map_err(|e| e.to_string())?;
    let port = |e: String| format!("launcher port: {e}");
    let control = namespace
        .control(&node)
        .map_err(|e| e.to_string())?
        .publisher_builder()
        .create()
        .map_err(|e| port(format!("{e:?}")))?;
    let episodes = namespace
        .episodes(&node)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .create()
        .map_err(|e| port(format!("{e:?}")))?;
    let status = namespace
        .learner_status(&node)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .create()
        .map_err(|e| port(format!("{e:?}")))?;

    let mut supervisor = Supervisor::new(
        Duration::from_secs_f64(l.restart_backoff_s),
        Duration::from_secs_f64(l.restart_backoff_max_s),
        l.max_restarts,
    );
    let start = |sup: &mut Supervisor, spec: ChildSpec| {
        let name = spec.role.name();
        sup.start(spec)
            .map_err(|e| format!("cannot start {name}: {e}"))
    };
    let common = |extra: &[&str]| -> Vec<String> {
        ["--run", prefix.as_str()]
            .iter()
            .chain(extra)
            .map(|s| s.to_string())
            .collect()
    };
    let max_transitions = l.env_steps.to_string();
    let learner_dir_s = learner_dir.display().to_string();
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
        &l.device,
        "--max-transitions",
        &max_transitions,
    ]);
    let mut resume_args = common(&[
        "--run-dir",
        &learner_dir_s,
        "--resume",
        &learner_dir_s,
        "--device",
        &l.device,
        "--max-transitions",
        &max_transitions,
    ]);
    if let Some(path) = &files.learner {
        learner_args.extend(["--config".to_string(), path.display().to_string()]);
    }
    if let Some(record) = &l.record {
        let path = run_dir.join(record);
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
    let checkpoints = learner_dir.join("checkpoints");
    if resume.is_some() && checkpoints.exists() {
        learner_args = resume_args.clone();
    }
    start(
        &mut supervisor,
        ChildSpec {
            role: Role::Learner,
            program: bins.join("learner"),
            args: learner_args,
            restart_args: Some((checkpoints, resume_args)),
            log: logs.join("learner.log"),
            restartable: true,
        },
    )?;
    if let Some(plan) = feed {
        let mut args = common(&[]);
        args.insert(0, "feed".to_string());
        if plan.prefill {
            args.push("--prefill".to_string());
        }
        for f in &plan.files {
            args.extend(["--mcap".to_string(), f.display().to_string()]);
        }
        args.extend([
            "--summary".to_string(),
            run_dir.join(REPLAY_SUMMARY_FILE).display().to_string(),
        ]);
        start(
            &mut supervisor,
            ChildSpec {
                role: Role::Feeder,
                program: std::env::current_exe().map_err(|e| e.to_string())?,
                args,
                restart_args: None,
                log: logs.join("feeder.log"),
                restartable: false,
            },
        )?;
    }
    for id in 0..l.experts {
        let mut args = common(&["--id", &id.to_string()]);
        if let Some(path) = &files.expert {
            args.extend(["--params".to_string(), path.display().to_string()]);
        }
        start(
            &mut supervisor,
            ChildSpec {
                role: Role::Expert(id),
                program: bins.join("mpc-expert"),
                args,
                restart_args: None,
                log: logs.join(format!("expert-{id}.log")),
                restartable: true,
            },
        )?;
    }
    // An actor continues the run's episode count (n = N k + i) instead of starting the
    // MPC-rate schedule over at eps_0: after its own restart, and when the run resumes.
    let actor_args = |id: u32, episodes_done: u64| {
        let mut args = common(&[
            "--id",
            &id.to_string(),
            "--config",
            &files.actor.display().to_string(),
            "--actors",
            &l.actors.to_string(),
        ]);
        if episodes_done > 0 {
            let done = episodes_done * u64::from(l.actors);
            args.extend(["--start-run-episode".to_string(), done.to_string()]);
        }
        args
    };
    let mut stats = resume.map_or_else(RunStats::default, RunStats::resumed);
    for id in 0..l.actors {
        let args = actor_args(id, stats.episodes_of(id));
        start(
            &mut supervisor,
            ChildSpec {
                role: Role::Actor(id),
                program: bins.join("actor"),
                args,
                restart_args: None,
                log: logs.join(format!("actor-{id}.log")),
                restartable: true,
            },
        )?;
    }
    let eval_scenarios = config.eval_worlds().load()?;
    let mut evaluator = if l.eval_every_env_steps > 0 {
        let weights = namespace
            .weights(&node)
            .map_err(|e| e.to_string())?
            .subscriber_builder()
            .create()
            .map_err(|e| port(format!("{e:?}")))?;
        Some(
            TrainingEvaluator::new(
                weights,
                eval_scenarios.clone(),
                l.eval_seed,
                l.eval_every_env_steps,
                stats.env_steps(),
                &run_dir,
            )
            .map_err(|e| err("cannot write evals.csv")(e.to_string()))?,
        )
    } else {
        None
    };
    let started = Instant::now();
    let wall_s = || wall_offset_s + started.elapsed().as_secs_f64();
    if let Some(prior) = resume {
        println!(
            "resuming {} after {} env steps",
            run_dir.display(),
            prior.env_steps
        );
    }
    println!("run {prefix}");
    println!("  directory: {}", run_dir.display());
    if l.actors > 0 {
        println!("  attach another expert: mpc-expert --run {prefix}");
    }

    let world_names = config
        .actor
        .world
        .load()?
        .into_iter()
        .map(|s| s.name)
        .collect();
    let mut metrics = MetricsWriter::open(&run_dir, world_names, wall_offset_s)
        .map_err(|e| err("metrics")(e.to_string()))?;
    let mut view = ProgressView::new(l.env_steps, Duration::from_secs_f64(l.progress_interval_s));
    let mut interrupted = false;
    let mut failed: Option<String> = None;
    // Offline replay: when the feeder is done, the learner may never reach its budget if it
    // rejected some transitions; stop once its update count has not moved for 10 s.
    let mut feeder_done_at: Option<(Instant, u64)> = None;
    loop {
        for event in supervisor.poll() {
            match event {
                ChildEvent::Died {
                    role,
                    status,
                    after,
                } => tracing::warn!(
                    "{} died ({status}); restarting in {:.1} s (log: {})",
                    role.name(),
                    after.as_secs_f64(),
                    logs.join(format!("{}.log", role.name())).display()
                ),
                ChildEvent::Restarted { role, pid } => {
                    tracing::info!("{} restarted (pid {pid})", role.name())
                }
                ChildEvent::GaveUp(role) => {
                    failed = Some(format!(
                        "{} keeps dying; see {}",
                        role.name(),
                        logs.join(format!("{}.log", role.name())).display()
                    ))
                }
                ChildEvent::Finished(Role::Feeder) => {
                    feeder_done_at = Some((Instant::now(), stats.learner.map_or(0, |s| s.updates)));
                }
                ChildEvent::Finished(role) => tracing::debug!("{} finished", role.name()),
            }
        }
        while let Ok(Some(sample)) = episodes.receive() {
            stats.on_episode(&sample);
            let _ = metrics.episode(&sample);
            let id = sample.actor_id;
            supervisor.set_args(Role::Actor(id), actor_args(id, stats.episodes_of(id)));
        }
        while let Ok(Some(sample)) = status.receive() {
            stats.learner = Some(*sample);
            let _ = metrics.learner(&sample);
        }
        if let Some(evaluator) = &mut evaluator {
            match evaluator.poll(stats.env_steps(), wall_s()) {
                Ok(rows) if !rows.is_empty() => {
                    stats.eval = crate::training_eval::summary(&rows);
                }
                Ok(_) => {}
                Err(e) => tracing::warn!("cannot append to evals.csv: {e}"),
            }
        }
        view.update(&stats);
        let learner_done = stats.learner.is_some_and(|s| s.finished != 0)
            || supervisor.pid(Role::Learner).is_none() && !learner_restarting(&supervisor);
        let updates = stats.learner.map_or(0, |s| s.updates);
        if let Some((at, last)) = &mut feeder_done_at
            && updates != *last
        {
            (*at, *last) = (Instant::now(), updates);
        }
        let replay_drained = l.actors == 0
            && feeder_done_at.is_some_and(|(at, _)| at.elapsed() > Duration::from_secs(10));
        if learner_done || failed.is_some() || replay_drained {
            break;
        }
        if signals.count() > 0 {
            interrupted = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    view.finish();

    // Shutdown: tell everyone, then SIGTERM (the learner writes its final checkpoint), then
    // kill what is left after the grace period. A second signal skips the waiting.
    supervisor.stop_restarting();
    let _ = control.send_copy(ControlMessage::new(1, ControlCommand::Stop));
    let signals_at_stop = signals.count();
    let grace = Duration::from_secs_f64(l.shutdown_grace_s);
    let stopping = Instant::now();
    let second_signal = || signals.count() > signals_at_stop.max(1);
    let mut left = supervisor.wait_all(Duration::from_millis(500).min(grace), second_signal);
    if !left.is_empty() {
        supervisor.signal_all(libc::SIGTERM);
        left = supervisor.wait_all(grace.saturating_sub(stopping.elapsed()), second_signal);
    }
    if !left.is_empty() {
        let names: Vec<String> = left.iter().map(|r| r.name()).collect();
        tracing::warn!("killing {} after the grace period", names.join(", "));
    }
    supervisor.kill_all();
    // Evaluations still queued belong to the curve: let them finish.
    let finished = match evaluator.map(TrainingEvaluator::finish) {
        Some(done) => done,
        None => crate::training_eval::EvalsCsv::open(&run_dir),
    };
    let mut evals_csv = finished
        .inspect_err(|e| tracing::warn!("cannot append to evals.csv: {e}"))
        .ok();
    drop((control, episodes, status, node));
    let _ = metrics.flush();
    if let Err(e) = namespace.remove_files() {
        tracing::warn!("could not remove the run's shared-memory files: {e}");
    }
    let leftover = leftover_files(&prefix, &namespace.root_dir());
    if !leftover.is_empty() {
        tracing::warn!("files of the run left behind: {leftover:?}");
    }
    if let Some(reason) = failed {
        return Err(reason);
    }

    let mut outcome = RunOutcome {
        run_dir: run_dir.clone(),
        prefix,
        interrupted,
        stats_line: stats.line(),
        env_steps: stats.env_steps(),
        evaluation: Vec::new(),
    };
    if !interrupted && l.evaluate_at_end {
        let policy = evaluation::latest_policy(&learner_dir)?;
        let file = shm_types::policy_file::PolicyFile::read(&policy).map_err(|e| e.to_string())?;
        println!(
            "evaluating {} on {} (70-goal protocol)",
            policy.display(),
            config.eval_worlds()
        );
        let mut rows = Vec::new();
        for scenario in &eval_scenarios {
            let report = evaluation::evaluate_network(&file, &policy, scenario, l.eval_seed)?;
            rows.push(EvalRow {
                env_steps: outcome.env_steps,
                wall_s: wall_s(),
                policy_version: file.version,
                world: scenario.name.clone(),
                report: report.clone(),
            });
            outcome.evaluation.push(report);
        }
        let json = serde_json::to_string_pretty(&outcome.evaluation).map_err(|e| e.to_string())?;
        std::fs::write(run_dir.join("eval.json"), json)
            .map_err(|e| err("cannot write eval.json")(e.to_string()))?;
        // The final policy's evaluation closes the learning curve.
        if let Some(csv) = &mut evals_csv
            && let Err(e) = csv.append(&rows)
        {
            tracing::warn!("cannot append to evals.csv: {e}");
        }
    }
    if !interrupted {
        resume::mark_finished(&run_dir, outcome.env_steps, wall_s())?;
    }
    Ok(outcome)
}

fn learner_restarting(supervisor: &Supervisor) -> bool {
    supervisor.restart_pending(Role::Learner)
}

/// `runs/<UTC time>-<world>-<algo>/`, readable by the owner only.
fn create_run_dir(config: &RunConfig) -> Result<PathBuf, String> {
    let stamp = humantime::format_rfc3339_seconds(SystemTime::now())
        .to_string()
        .replace(':', "-");
    let world = config.actor.world.label();
    let dir = config.launcher.runs_root.join(format!(
        "{stamp}-{world}-{}-{}",
        config.algorithm().name(),
        std::process::id()
    ));
    std::fs::create_dir_all(&dir)
        .and_then(|()| std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)))
        .map_err(|e| format!("cannot create run directory {}: {e}", dir.display()))?;
    Ok(dir)
}

/// The per-process configuration files the children are started with.
struct ChildConfigs {
    actor: PathBuf,
    learner: Option<PathBuf>,
    expert: Option<PathBuf>,
}

fn write_child_configs(config: &RunConfig, run_dir: &Path) -> Result<ChildConfigs, String> {
    let write = |name: &str, text: String| -> Result<PathBuf, String> {
        let path = run_dir.join(name);
        std::fs::write(&path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        Ok(path)
    };
    write(
        "run.toml",
        toml::to_string_pretty(config).map_err(|e| e.to_string())?,
    )?;
    let actor = write(
        "actor.toml",
        toml::to_string_pretty(&config.actor).map_err(|e| e.to_string())?,
    )?;
    let learner = if config.learner.is_empty() {
        None
    } else {
        Some(write("learner.toml", config.learner.to_string())?)
    };
    let expert = if config.expert.is_empty() {
        None
    } else {
        Some(write(
            "expert.json",
            serde_json::to_string_pretty(&config.expert).map_err(|e| e.to_string())?,
        )?)
    };
    Ok(ChildConfigs {
        actor,
        learner,
        expert,
    })
}
