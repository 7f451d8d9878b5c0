//! One training run, start to end: namespace and run directory, children, progress, shutdown,
//! cleanup and the final evaluation.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use navsim::{EvalReport, Scenario};

use crate::actor_args::ActorArgs;
use crate::binaries::{self, bin_dir, check_built_together};
use crate::config::RunConfig;
use crate::cpu_time::{CPU_FILE, CpuReport, CpuTime};
use crate::evaluation;
use crate::metrics::MetricsWriter;
use crate::progress::RunStats;
use crate::resume::{self, PriorRun};
use crate::training_eval::{EvalRow, TrainingEvaluator};

mod setup;
mod spawn;
mod supervise;

use crate::error::{Error, Result};
pub(crate) use setup::create_run_dir;
use setup::{Ports, RunDir};
use supervise::{Ended, LiveRun, RunClock, Stopped};

/// How a run ended.
#[derive(Debug)]
pub struct RunOutcome {
    /// The run's directory (`<runs_root>/<UTC time>-<world>-<algo>-<pid>/`, or the one
    /// `--resume` named).
    pub run_dir: PathBuf,
    /// The run's iceoryx2 prefix (`mpcnav_run_<pid>_<stamp>_`), named in the closing line;
    /// the launcher has removed its shared-memory files by the time this is returned.
    pub prefix: String,
    /// True when a signal cut the run short.
    pub interrupted: bool,
    /// The progress figures at the stop ([`crate::progress::RunStats::line`]), printed in the
    /// closing line.
    pub stats_line: String,
    /// The run's env steps at the stop, earlier launches of a resumed run included (what
    /// `finished.json` records).
    pub env_steps: u64,
    /// The final evaluation, one report per evaluation world.
    pub evaluation: Vec<EvalReport>,
    /// Where this launch's CPU time went (also in `cpu.csv`).
    pub cpu: CpuReport,
}

/// The signals a launcher acts on, counted by a signal thread: SIGINT/SIGTERM (stop) and
/// SIGUSR1 (checkpoint now).
#[derive(Clone, Default)]
pub struct Signals {
    stops: Arc<AtomicUsize>,
    checkpoints: Arc<AtomicUsize>,
}

impl Signals {
    /// Installs the handler: every SIGINT or SIGTERM increments the stop count, every SIGUSR1
    /// asks for a checkpoint.
    pub fn install() -> std::io::Result<Self> {
        use signal_hook::consts::{SIGINT, SIGTERM, SIGUSR1};
        let counter = Self::default();
        let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM, SIGUSR1])?;
        let (stops, checkpoints) = (counter.stops.clone(), counter.checkpoints.clone());
        std::thread::spawn(move || {
            for signal in signals.forever() {
                let count = if signal == SIGUSR1 {
                    &checkpoints
                } else {
                    &stops
                };
                count.fetch_add(1, Ordering::SeqCst);
            }
        });
        Ok(counter)
    }

    /// How many SIGINT/SIGTERM have arrived since [`Signals::install`]: 1 asks for a clean
    /// stop, a second one to kill everything at once.
    pub fn count(&self) -> usize {
        self.stops.load(Ordering::SeqCst)
    }

    /// Whether a SIGUSR1 arrived since the last call (several in between ask once).
    pub fn take_checkpoint_request(&self) -> bool {
        self.checkpoints.swap(0, Ordering::SeqCst) > 0
    }
}

/// The feeder's per-file lines (published, cut short, refused), in the run directory.
pub const REPLAY_SUMMARY_FILE: &str = "replay.txt";

/// Recorded transitions to feed into the run's learner, by a feeder process that publishes
/// them exactly as an actor does.
#[derive(Debug, Clone)]
pub struct FeedPlan {
    /// The MCAP recordings, replayed in this order (`launcher replay --mcap` or `--prefill`).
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
) -> Result<RunOutcome> {
    check(config, feed)?;
    let bins = bin_dir();
    check_built_together(&bins, &children_started(config))?;
    prepare_process();
    let dir = RunDir::prepare(config, resume)?;
    let ports = Ports::open(&dir.namespace)?;
    let l = &config.launcher;
    let mut supervisor = spawn::supervisor(l);
    spawn::learner(&mut supervisor, config, &dir, resume, &bins)?;
    if let Some(plan) = feed {
        spawn::feeder(&mut supervisor, plan, &dir)?;
    }
    if let Some(endpoint) = &l.listen {
        spawn::listening_gateway(&mut supervisor, config, endpoint, &dir, &bins)?;
    }
    spawn::experts(&mut supervisor, l, &dir, &bins)?;
    let stats = resume.map_or_else(RunStats::default, RunStats::resumed);
    let actor_args = ActorArgs::new(
        &dir.prefix,
        dir.files.actor.clone(),
        l.actors,
        l.live.clone().map(|addr| (0, addr)),
    );
    spawn::actors(&mut supervisor, l.actors, &actor_args, &stats, &dir, &bins)?;
    let eval_scenarios = config.eval_worlds().load().map_err(Error::Config)?;
    let evaluator = training_evaluator(config, &dir, &ports, &eval_scenarios, &stats)?;
    let clock = RunClock::start(resume.map_or(0.0, |p| p.wall_s));
    announce(config, &dir, resume);
    let metrics = open_metrics(config, &dir, resume)?;
    let mut live = LiveRun {
        l,
        dir: &dir,
        supervisor,
        ports,
        actor_args,
        stats,
        evaluator,
        metrics,
        clock,
    };
    let ended = live.supervise(signals);
    let stopped = live.shut_down(signals);
    let env_steps_before = resume.map_or(0, |p| p.env_steps);
    conclude(
        config,
        &dir,
        &eval_scenarios,
        env_steps_before,
        ended,
        stopped,
    )
}

/// What the config alone can tell before anything is created.
fn check(config: &RunConfig, feed: Option<&FeedPlan>) -> Result<()> {
    config.validate()?;
    if config.launcher.actors == 0 && feed.is_none() && config.launcher.listen.is_none() {
        return Err(Error::Config(
            "launcher.actors must be at least 1 (or replay recordings, or --listen for actor hosts)"
                .into(),
        ));
    }
    Ok(())
}

/// The binaries the run starts beside the launcher (which replays recordings itself).
fn children_started(config: &RunConfig) -> Vec<&'static str> {
    let l = &config.launcher;
    let used = [
        (binaries::LEARNER, true),
        (binaries::MPC_EXPERT, l.experts > 0),
        (binaries::ACTOR, l.actors > 0),
        (binaries::GATEWAY, l.listen.is_some()),
    ];
    used.into_iter()
        .filter_map(|(name, used)| used.then_some(name))
        .collect()
}

/// Makes what the run creates private, and sweeps what dead runs left in shared memory.
fn prepare_process() {
    // Everything the run creates (run directory, shared memory) is for its owner only.
    // SAFETY: umask(2) only changes this process's file-mode creation mask.
    unsafe {
        libc::umask(0o077);
    }
    match crate::clean::sweep_dead_runs() {
        Ok(swept) if !swept.prefixes.is_empty() => tracing::info!("{swept}"),
        Ok(_) => {}
        // Leftovers of other runs never stop this one.
        Err(e) => tracing::warn!("{e}"),
    }
}

/// The evaluator of the broadcast policy during training (the learning curve), if the
/// config asks for one.
fn training_evaluator(
    config: &RunConfig,
    dir: &RunDir,
    ports: &Ports,
    eval_scenarios: &[Scenario],
    stats: &RunStats,
) -> Result<Option<TrainingEvaluator>> {
    let l = &config.launcher;
    if l.eval_every_env_steps == 0 {
        return Ok(None);
    }
    let weights = ports.weights(&dir.namespace)?;
    TrainingEvaluator::new(
        weights,
        eval_scenarios.to_vec(),
        l.eval_seed,
        l.eval_every_env_steps,
        stats.env_steps(),
    )
    .map(Some)
    .map_err(|e| Error::Run(format!("cannot start the evaluation thread: {e}")))
}

/// The lines that tell the user which run this is and where it writes.
fn announce(config: &RunConfig, dir: &RunDir, resume: Option<&PriorRun>) {
    if let Some(prior) = resume {
        println!(
            "resuming {} after {} env steps",
            dir.path.display(),
            prior.env_steps
        );
    }
    let prefix = &dir.prefix;
    println!("run {prefix}");
    println!("  directory: {}", dir.path.display());
    if config.launcher.actors > 0 {
        println!("  attach another expert: mpc-expert --run {prefix}");
    }
    if let Some(endpoint) = &config.launcher.listen {
        println!("  actor hosts join with: launcher --join {endpoint} --actors N");
    }
}

/// The metrics CSVs and TensorBoard series, continued when the run resumes.
fn open_metrics(
    config: &RunConfig,
    dir: &RunDir,
    resume: Option<&PriorRun>,
) -> Result<MetricsWriter> {
    let world_names = config
        .actor
        .world
        .load()
        .map_err(Error::Config)?
        .into_iter()
        .map(|s| s.name)
        .collect();
    MetricsWriter::open(&dir.path, world_names, resume)
        .map_err(Error::file("open the metrics files in", &dir.path))
}

/// The outcome: a failed child is the run's error; a run that was not interrupted gets its
/// final evaluation (if asked for) and is marked finished, so that a resume leaves it alone.
/// Either way the launch's CPU table goes to `cpu.csv`.
fn conclude(
    config: &RunConfig,
    dir: &RunDir,
    eval_scenarios: &[Scenario],
    env_steps_before: u64,
    ended: Ended,
    mut stopped: Stopped,
) -> Result<RunOutcome> {
    if let Some(reason) = ended.failed {
        return Err(Error::Child(reason));
    }
    let interrupted = ended.interrupted;
    let env_steps = stopped.stats.env_steps();
    let stats_line = stopped.stats.line();
    let mut evaluation = Vec::new();
    if !interrupted && config.launcher.evaluate_at_end {
        evaluation = evaluate_final_policy(config, dir, eval_scenarios, &mut stopped)?;
    }
    if !interrupted {
        resume::mark_finished(&dir.path, env_steps, stopped.clock.wall_s())?;
    }
    // Last, so that the launcher's own time includes the final evaluation.
    let cpu = CpuReport::new(
        std::mem::take(&mut stopped.children_cpu),
        CpuTime::of_this_process(),
        stopped.clock.this_launch_s(),
        env_steps.saturating_sub(env_steps_before),
    );
    let path = dir.path.join(CPU_FILE);
    cpu.write_csv(&path).map_err(Error::file("write", &path))?;
    let outcome = RunOutcome {
        run_dir: dir.path.clone(),
        prefix: dir.prefix.clone(),
        interrupted,
        stats_line,
        env_steps,
        evaluation,
        cpu,
    };
    Ok(outcome)
}

/// Evaluates the learner's last policy on every evaluation world, writes `eval.json`, and
/// appends the rows to `evals.csv`, where they close the learning curve.
fn evaluate_final_policy(
    config: &RunConfig,
    dir: &RunDir,
    eval_scenarios: &[Scenario],
    stopped: &mut Stopped,
) -> Result<Vec<EvalReport>> {
    let l = &config.launcher;
    let policy = evaluation::latest_policy(&dir.learner_dir)?;
    let file =
        shm_types::policy_file::PolicyFile::read(&policy).map_err(Error::content(&policy))?;
    println!(
        "evaluating {} on {} (70-goal protocol)",
        policy.display(),
        config.eval_worlds()
    );
    let env_steps = stopped.stats.env_steps();
    let mut reports = Vec::new();
    let mut rows = Vec::new();
    for scenario in eval_scenarios {
        let report = evaluation::evaluate_network(&file, &policy, scenario, l.eval_seed)?;
        rows.push(EvalRow {
            env_steps,
            wall_s: stopped.clock.wall_s(),
            policy_version: file.version,
            world: scenario.name.clone(),
            report: report.clone(),
        });
        reports.push(report);
    }
    let json =
        serde_json::to_string_pretty(&reports).map_err(Error::serialise("the evaluation"))?;
    std::fs::write(dir.path.join("eval.json"), json)
        .map_err(Error::file("write", &dir.path.join("eval.json")))?;
    // The final policy's evaluation closes the learning curve.
    if let Err(e) = stopped.metrics.evals(&rows) {
        tracing::warn!("cannot record the final evaluation in evals.csv and tb/: {e}");
    }
    Ok(reports)
}
