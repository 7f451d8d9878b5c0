//! `learner`: the learner process of an mpcnav run (see the crate docs and README).

use shm_types::cli::Overrides;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use learner::checkpoint;
use learner::config::LearnerOverrides;
use learner::{LearnerConfig, Trainer};
use shm_types::RunNamespace;

#[derive(Debug, Parser)]
#[command(
    version,
    about = "mpcnav learner: replay buffer, SAC/TD3/GPS, rate limiter, weight broadcast, checkpoints"
)]
struct Cli {
    /// The run's iceoryx2 prefix (shared by every process of the run).
    #[arg(long = "run", value_name = "PREFIX")]
    prefix: String,
    /// Directory for checkpoints and curves.csv.
    #[arg(long, value_name = "DIR")]
    run_dir: PathBuf,
    /// TOML file with any subset of the configuration (defaults: the paper's).
    #[arg(long, value_name = "FILE.toml", conflicts_with = "resume")]
    config: Option<PathBuf>,
    /// Resume from a checkpoint directory or a run directory (its newest checkpoint); the run
    /// keeps the checkpoint's configuration except the device, thread, precision, budget and
    /// checkpoint flags.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["algo", "seed"])]
    resume: Option<PathBuf>,
    #[command(flatten)]
    overrides: LearnerOverrides,
    /// Record every accepted transition to this MCAP file (if it exists, to the first free
    /// `<stem>.<n>.mcap`: a restarted learner records on in the next segment).
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
    /// Metadata of the recording, `KEY=VALUE` (world, eps0, or any extra key); repeatable.
    #[arg(long, value_name = "KEY=VALUE", requires = "record")]
    record_meta: Vec<String>,
}

fn main() -> ExitCode {
    let cli = match shm_types::cli::start::<Cli>("learner") {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("learner: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let ns = RunNamespace::new(&cli.prefix)?;
    let trainer = match &cli.resume {
        // The resumed configuration's errors (a device, a thread count) do not say they come
        // from a resume.
        Some(dir) => checkpoint::resume(dir, &cli.overrides.resumable)
            .with_context(|| format!("resuming {}", dir.display()))?,
        None => {
            let mut cfg = match &cli.config {
                Some(path) => LearnerConfig::from_toml_file(path)?,
                None => LearnerConfig::default(),
            };
            cli.overrides.apply(&mut cfg);
            Trainer::new(cfg)?
        }
    };
    let recorder = match &cli.record {
        Some(path) => Some(open_recording(
            path,
            &cli.record_meta,
            &trainer,
            &cli.prefix,
        )?),
        None => None,
    };
    let summary = learner::process::run(trainer, &ns, &cli.run_dir, recorder)?;
    tracing::info!(
        reason = ?summary.reason,
        updates = summary.updates,
        accepted = summary.accepted,
        rejected = summary.rejected,
        past_budget = summary.past_budget,
        checkpoint = %summary.final_checkpoint.display(),
        "learner finished"
    );
    Ok(())
}

/// Opens the MCAP recording with the run's metadata: the learner's own algorithm and seed, and
/// what the launcher passes with `--record-meta` (world, eps0, ...).
fn open_recording(
    path: &std::path::Path,
    meta: &[String],
    trainer: &learner::trainer::Trainer,
    prefix: &str,
) -> anyhow::Result<transition_log::TranscriptWriter> {
    let mut metadata = transition_log::RunMetadata::new(
        "unknown",
        trainer.cfg.seed,
        trainer.cfg.algo.name(),
        f64::NAN,
    );
    metadata.extra.insert("run_prefix".into(), prefix.into());
    for kv in meta {
        let (key, value) = kv
            .split_once('=')
            .ok_or_else(|| anyhow::anyhow!("--record-meta {kv:?}: expected KEY=VALUE"))?;
        match key {
            "world" => metadata.world = value.to_string(),
            "eps0" => {
                metadata.eps0 = value
                    .parse()
                    .map_err(|_| anyhow::anyhow!("--record-meta eps0={value}: not a number"))?
            }
            _ => {
                metadata.extra.insert(key.to_string(), value.to_string());
            }
        }
    }
    // A learner restarted by the launcher gets the same `--record`: it goes on in a new segment.
    let path = transition_log::next_free_segment(path);
    tracing::info!(path = %path.display(), "recording accepted transitions");
    transition_log::TranscriptWriter::create(&path, &metadata).map_err(|e| anyhow::anyhow!("{e}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn flags_are_consistent_and_a_resume_refuses_what_changes_learning() {
        Cli::command().debug_assert();
        let base = ["learner", "--run", "p", "--run-dir", "d", "--resume", "r"];
        for extra in [["--seed", "1"], ["--algo", "td3"], ["--config", "c.toml"]] {
            let args = base.iter().chain(extra.iter());
            assert!(
                Cli::try_parse_from(args).is_err(),
                "{extra:?} with --resume"
            );
        }
        let args = base
            .iter()
            .chain(["--device", "auto", "--threads", "2"].iter());
        let cli = Cli::try_parse_from(args).unwrap();
        assert_eq!(
            cli.overrides.resumable.threads,
            Some(learner::threads::Threads::Fixed(2))
        );
    }
}
