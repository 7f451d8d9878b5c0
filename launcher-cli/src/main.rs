//! `launcher`: train (`launcher --actors 2`), evaluate (`launcher eval`).

use shm_types::cli::Overrides;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use launcher::config::{ReplayOverrides, RunConfig, RunOverrides};
use launcher::evaluation;
use launcher::resume::PriorRun;
use launcher::run::{FeedPlan, Signals, run_training};

/// Trains a navigation policy with MPC-guided off-policy RL: actors, MPC experts and a learner
/// as separate processes over shared memory.
#[derive(Debug, Parser)]
#[command(version, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(flatten)]
    train: TrainArgs,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, Args)]
struct TrainArgs {
    /// Continue the stopped, interrupted or crashed run in RUN_DIR with its own config: the
    /// budget counts on, the MPC-rate schedule goes on, the CSVs are appended to. A finished
    /// run is left as it is.
    #[arg(long, value_name = "RUN_DIR", exclusive = true)]
    resume: Option<PathBuf>,
    /// Run file with [launcher], [actor], [learner] and [expert] tables; flags override it.
    #[arg(long, value_name = "FILE.toml")]
    config: Option<PathBuf>,
    #[command(flatten)]
    overrides: RunOverrides,
    /// Prefill the replay buffer from these recordings before and while the actors run.
    #[arg(long, value_name = "FILE.mcap")]
    prefill: Vec<PathBuf>,
    /// Be an actor host of the run that `launcher --listen` runs at this endpoint: run
    /// --actors actors and --experts experts here, with the learner host's settings.
    #[arg(long, value_name = "tcp/HOST:PORT", conflicts_with_all = ["config", "prefill"])]
    join: Option<String>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Train offline from recorded transitions alone: a learner and a feeder, no actors.
    Replay {
        /// Recordings (MCAP) to train from, in order.
        #[arg(long, value_name = "FILE.mcap", required = true)]
        mcap: Vec<PathBuf>,
        /// Run file (its [learner] and [launcher] tables apply).
        #[arg(long, value_name = "FILE.toml")]
        config: Option<PathBuf>,
        /// World(s) to evaluate the trained policy on, comma-separated as in training
        /// (default: the recording's world).
        #[arg(long, value_name = "WORLD,...")]
        world: Option<navsim::Worlds>,
        #[command(flatten)]
        overrides: ReplayOverrides,
    },
    /// (internal) Feed recordings into run PREFIX's learner; started by the launcher.
    #[command(hide = true)]
    Feed {
        #[arg(long)]
        run: String,
        #[arg(long, value_name = "FILE.mcap", required = true)]
        mcap: Vec<PathBuf>,
        #[arg(long)]
        prefill: bool,
        /// Also write the per-file lines to this file (the launcher prints them at the end).
        #[arg(long, value_name = "FILE")]
        summary: Option<PathBuf>,
    },
    /// Run an experiment plan (cells x seeds, resumable) and write its report.
    Experiment {
        /// The plan (format: `experiment/src/plan/mod.rs`, examples in experiments/).
        #[arg(value_name = "PLAN.toml")]
        plan: PathBuf,
        /// Results folder (default: `results/<plan name>` beside the plan file).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Runs at the same time; each run uses every core it can, so 1 unless the machine
        /// has cores to spare.
        #[arg(long, default_value_t = 1, value_name = "K")]
        parallel: usize,
        /// Only aggregate what has finished into report.md and the pictures.
        #[arg(long)]
        report: bool,
        /// Run only these cells now (comma-separated names); the report covers the whole plan.
        #[arg(long, value_delimiter = ',', value_name = "CELL,...")]
        cells: Vec<String>,
        /// `cell`: each cell's seeds before the next cell; `seed`: every cell's first seed
        /// before any second one.
        #[arg(long, value_enum, default_value = "cell")]
        order: experiment::runner::Order,
    },
    /// Remove the shared-memory files of runs whose launcher died (every start does this too).
    Clean,
    /// Evaluate a saved policy with the 70-goal protocol.
    Eval {
        /// A checkpoint directory, a run directory, or a policy.bin.
        #[arg(long, value_name = "DIR")]
        checkpoint: PathBuf,
        /// World(s) to evaluate on: a built-in name or a scenario file; several comma-separated,
        /// as in training.
        #[arg(long, value_name = "WORLD,...", default_value = "static")]
        world: navsim::Worlds,
        /// Seed of the goal sequence.
        #[arg(long, default_value_t = navsim::EVAL_SEED)]
        seed: u64,
        /// Render the evaluation as PNG pictures into this directory.
        #[arg(long, value_name = "DIR")]
        render: Option<PathBuf>,
        /// Record the evaluation as a Foxglove scene (MCAP) in this file; one world only.
        #[arg(long, value_name = "FILE.mcap")]
        scene: Option<PathBuf>,
    },
}

fn main() -> ExitCode {
    let cli = match shm_types::cli::start::<Cli>("launcher") {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    let result = match cli.command {
        Some(Command::Eval {
            checkpoint,
            world,
            seed,
            render,
            scene,
        }) => eval(&checkpoint, world.names(), seed, render, scene),
        Some(Command::Replay {
            mcap,
            config,
            world,
            overrides,
        }) => replay(mcap, config, world, overrides),
        Some(Command::Feed {
            run,
            mcap,
            prefill,
            summary,
        }) => feed(&run, &mcap, prefill, summary.as_deref()),
        Some(Command::Experiment {
            plan,
            out,
            parallel,
            report,
            cells,
            order,
        }) => experiment(
            &plan,
            out,
            experiment::runner::Selection {
                cells,
                order,
                parallel,
            },
            report,
        ),
        Some(Command::Clean) => launcher::clean::sweep_dead_runs()
            .map(|swept| {
                println!("{swept}");
                ExitCode::SUCCESS
            })
            .context("clean"),
        None => train(cli.train),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            // `{:#}` adds the causes, one line: `context: cause`.
            eprintln!("launcher: error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn train(args: TrainArgs) -> anyhow::Result<ExitCode> {
    if let Some(run_dir) = &args.resume {
        if launcher::resume::finished(run_dir) {
            println!("{} has finished; nothing to resume", run_dir.display());
            return Ok(ExitCode::SUCCESS);
        }
        let (config, prior) = launcher::resume::load(run_dir)?;
        return finish(&config, None, Some(&prior));
    }
    if let Some(endpoint) = args.join {
        return join(endpoint, args.overrides);
    }
    let mut config = match &args.config {
        Some(path) => RunConfig::load(path)?,
        None => RunConfig::default(),
    };
    args.overrides.apply(&mut config);
    let feed = if args.prefill.is_empty() {
        None
    } else {
        // The learner's budget covers the prefilled transitions as well as the actors' steps.
        config.launcher.env_steps += launcher::recordings::count_transitions(&args.prefill)?;
        Some(FeedPlan {
            files: args.prefill,
            prefill: true,
        })
    };
    finish(&config, feed.as_ref(), None)
}

/// An actor host: the host's own flags, and none that the learner host defines.
fn join(endpoint: String, flags: RunOverrides) -> anyhow::Result<ExitCode> {
    let plan = launcher::join::JoinPlan::from_flags(endpoint, flags)?;
    let signals = Signals::install().context("cannot install signal handler")?;
    let outcome = launcher::join::run_joined(&plan, &signals)?;
    println!("{}", outcome.cpu.line());
    println!("run directory: {}", outcome.run_dir.display());
    Ok(if outcome.interrupted {
        ExitCode::from(130)
    } else {
        ExitCode::SUCCESS
    })
}

/// Runs the training and prints its outcome and evaluation table.
fn finish(
    config: &RunConfig,
    feed: Option<&FeedPlan>,
    resume: Option<&PriorRun>,
) -> anyhow::Result<ExitCode> {
    let signals = Signals::install().context("cannot install signal handler")?;
    let outcome = run_training(config, feed, resume, &signals)?;
    println!(
        "run {} {} after {} env steps: {}",
        outcome.prefix,
        if outcome.interrupted {
            "interrupted"
        } else {
            "finished"
        },
        outcome.env_steps,
        outcome.stats_line
    );
    println!("{}", outcome.cpu.line());
    println!("run directory: {}", outcome.run_dir.display());
    // What the feeder made of each recording: published, cut short, refused by the learner.
    if feed.is_some()
        && let Ok(text) =
            std::fs::read_to_string(outcome.run_dir.join(launcher::run::REPLAY_SUMMARY_FILE))
    {
        print!("{text}");
    }
    if !outcome.evaluation.is_empty() {
        let label = config.policy_label(feed.is_some_and(|f| !f.prefill));
        let rows: Vec<_> = outcome
            .evaluation
            .iter()
            .map(|r| (label.clone(), r.clone()))
            .collect();
        print!("{}", evaluation::table(&rows));
    }
    Ok(if outcome.interrupted {
        ExitCode::from(130)
    } else {
        ExitCode::SUCCESS
    })
}

fn replay(
    files: Vec<PathBuf>,
    config: Option<PathBuf>,
    world: Option<navsim::Worlds>,
    overrides: ReplayOverrides,
) -> anyhow::Result<ExitCode> {
    let config = match &config {
        Some(path) => RunConfig::load(path)?,
        None => RunConfig::default(),
    };
    let (config, total) = launcher::recordings::replay_config(config, &files, world, overrides)?;
    println!("replaying {total} transitions from {} file(s)", files.len());
    finish(
        &config,
        Some(&FeedPlan {
            files,
            prefill: false,
        }),
        None,
    )
}

fn feed(
    prefix: &str,
    files: &[PathBuf],
    prefill: bool,
    summary: Option<&std::path::Path>,
) -> anyhow::Result<ExitCode> {
    use transition_log::ReplayStop;
    let report = launcher::recordings::feed(prefix, files, prefill, summary)?;
    Ok(match report.stop {
        ReplayStop::Completed | ReplayStop::MaxTransitions | ReplayStop::LearnerFinished => {
            ExitCode::SUCCESS
        }
        ReplayStop::Interrupted => ExitCode::from(130),
        ReplayStop::LearnerTimeout | ReplayStop::PublishFailed => ExitCode::from(1),
    })
}

fn experiment(
    plan_path: &std::path::Path,
    out: Option<PathBuf>,
    selection: experiment::runner::Selection,
    report_only: bool,
) -> anyhow::Result<ExitCode> {
    use experiment::{Plan, run_plan, write_report};
    let plan = Plan::load(plan_path)?;
    let out = out.unwrap_or_else(|| plan.default_results_dir(plan_path));
    let mut code = ExitCode::SUCCESS;
    if !report_only {
        let signals = Signals::install().context("cannot install signal handler")?;
        let outcome = run_plan(&plan, &out, &selection, &signals)?;
        println!(
            "plan {}: {} finished now, {} skipped (done before), {} failed{}",
            plan.name,
            outcome.finished,
            outcome.skipped,
            outcome.failed.len(),
            if outcome.interrupted {
                "; interrupted: run the same command to continue"
            } else {
                ""
            }
        );
        for failure in &outcome.failed {
            eprintln!("launcher: failed: {failure}");
        }
        if outcome.interrupted {
            code = ExitCode::from(130);
        } else if !outcome.failed.is_empty() {
            code = ExitCode::from(1);
        }
    }
    let report = write_report(&plan, &out)?;
    println!("report: {}", report.display());
    Ok(code)
}

fn eval(
    checkpoint: &std::path::Path,
    worlds: &[String],
    seed: u64,
    render: Option<PathBuf>,
    scene: Option<PathBuf>,
) -> anyhow::Result<ExitCode> {
    if scene.is_some() && worlds.len() != 1 {
        anyhow::bail!(
            "--scene records one world, got {} ({}): evaluate each world with its own --scene file",
            worlds.len(),
            worlds.join(", ")
        );
    }
    let policy = evaluation::latest_policy(checkpoint)?;
    let mut rows = Vec::new();
    for world in worlds {
        let dir = render
            .as_ref()
            .map(|d| d.join(world.replace(['/', '.'], "_")));
        let outputs = evaluation::EvalOutputs {
            render_dir: dir.as_deref(),
            scene: scene.as_deref(),
        };
        let (report, written) = evaluation::evaluate_policy(&policy, world, seed, outputs)?;
        for p in written {
            let what = if p.extension().is_some_and(|e| e == "mcap") {
                "scene"
            } else {
                "picture"
            };
            println!("{what}: {}", p.display());
        }
        rows.push((evaluation::policy_label(&policy), report));
    }
    print!("{}", evaluation::table(&rows));
    Ok(ExitCode::SUCCESS)
}
