//! `actor`: one environment-stepping process of a run (started by the launcher).

use std::path::PathBuf;
use std::process::ExitCode;

use actor::process::{ActorConfig, Algorithm, Worlds, run_actor};
use clap::Parser;
use shm_types::RunNamespace;

/// Steps a navigation environment, asks the run's MPC experts for demonstrations on a decaying
/// share of episodes, and publishes every transition to the run's learner.
#[derive(Debug, Parser)]
#[command(version)]
struct Cli {
    /// Run prefix (the launcher prints it; all processes of a run share it).
    #[arg(long, value_name = "PREFIX")]
    run: String,
    /// This actor's id within the run (0-based).
    #[arg(long, default_value_t = 0)]
    id: u32,
    /// TOML file with an [`ActorConfig`]; flags below override it.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// World: a built-in name (static, dynamic, train1..train5, unseen) or a TOML path;
    /// several, comma-separated, taken in shuffled rounds of one episode each.
    #[arg(long)]
    world: Option<Worlds>,
    #[arg(long)]
    seed: Option<u64>,
    /// sac, td3 or gps.
    #[arg(long)]
    algo: Option<Algorithm>,
    /// Initial MPC rate eps_0.
    #[arg(long)]
    eps0: Option<f64>,
    /// Number of actors in the run (the MPC-rate schedule counts the run's episodes).
    #[arg(long)]
    actors: Option<u32>,
    /// Run episodes done before this actor started (resume).
    #[arg(long)]
    start_run_episode: Option<u64>,
    /// Stop after this many environment steps.
    #[arg(long)]
    max_steps: Option<u64>,
}

fn main() -> ExitCode {
    let cli = match shm_types::cli::start::<Cli>("actor") {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("actor: error: {e}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> Result<(), String> {
    let mut config = match &cli.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
            toml::from_str::<ActorConfig>(&text)
                .map_err(|e| format!("{}: {}", path.display(), e.message()))?
        }
        None => ActorConfig::default(),
    };
    if let Some(v) = cli.world {
        config.world = v;
    }
    if let Some(v) = cli.seed {
        config.seed = v;
    }
    if let Some(v) = cli.algo {
        config.algorithm = v;
    }
    if let Some(v) = cli.eps0 {
        config.eps0 = v;
    }
    if let Some(v) = cli.actors {
        config.run_actors = v;
    }
    if let Some(v) = cli.start_run_episode {
        config.start_run_episode = v;
    }
    if cli.max_steps.is_some() {
        config.max_env_steps = cli.max_steps;
    }
    let namespace = RunNamespace::new(&cli.run).map_err(|e| e.to_string())?;
    run_actor(&namespace, cli.id, &config).map_err(|e| e.to_string())?;
    Ok(())
}
