//! `actor`: one environment-stepping process of a run (started by the launcher).

use shm_types::cli::Overrides;
use std::path::PathBuf;
use std::process::ExitCode;

use actor::config::ActorOverrides;
use actor::{ActorConfig, run_actor};
use clap::Parser;
use foxglove_scene::LiveScene;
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
    /// TOML file with the actor's configuration (ActorConfig); flags below override it.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Serve this actor's episodes to the Foxglove app on HOST:PORT as they happen (the
    /// launcher gives actor 0 its `--live` address).
    #[arg(long, value_name = "HOST:PORT")]
    live: Option<String>,
    #[command(flatten)]
    overrides: ActorOverrides,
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
    cli.overrides.apply(&mut config);
    let namespace = RunNamespace::new(&cli.run).map_err(|e| e.to_string())?;
    let live = match &cli.live {
        Some(addr) => {
            let scene = LiveScene::serve(addr, &format!("mpcnav actor {}", cli.id))
                .map_err(|e| e.to_string())?;
            tracing::info!(
                "serving Foxglove on {addr} (port {}): open it in the app as a Foxglove WebSocket connection",
                scene.port()
            );
            Some(scene)
        }
        None => None,
    };
    run_actor(&namespace, cli.id, &config, live).map_err(|e| e.to_string())?;
    Ok(())
}
