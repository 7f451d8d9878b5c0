//! `gateway`: bridges this host's run to a learner host over Zenoh. Started by the launcher
//! (`launcher --listen` / `launcher --join`), not by hand.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use gateway::actor_host::{JoinOptions, Joined, join};
use gateway::learner_host::{ListenOptions, serve};
use gateway::{Error, LinkConfig};

#[derive(Debug, Parser)]
#[command(version)]
struct Cli {
    #[command(subcommand)]
    role: Role,
}

#[derive(Debug, Args)]
struct Common {
    /// The local run's prefix.
    #[arg(long)]
    run: String,
    /// Zenoh endpoint: where to listen, or the learner host to join (tcp/HOST:PORT).
    #[arg(long, value_name = "tcp/HOST:PORT")]
    endpoint: String,
    /// File whose first line is the shared secret (the same on every host).
    #[arg(long, value_name = "FILE")]
    secret_file: Option<PathBuf>,
    /// The local run directory.
    #[arg(long, value_name = "DIR")]
    run_dir: PathBuf,
}

#[derive(Debug, Subcommand)]
enum Role {
    /// The learner host's side: accept actor hosts.
    Listen {
        #[command(flatten)]
        common: Common,
        /// Actors the learner host runs itself (ids below this are taken).
        #[arg(long, default_value_t = 0)]
        local_actors: u32,
        /// The learner's max_actors: remote actor ids stay below it.
        #[arg(long, default_value_t = shm_types::MAX_ACTORS as u32)]
        max_actors: u32,
        /// The run's actor config, sent to every joining host.
        #[arg(long, value_name = "FILE")]
        actor_config: PathBuf,
        /// The run's expert config, sent to every joining host.
        #[arg(long, value_name = "FILE")]
        expert_config: Option<PathBuf>,
    },
    /// An actor host's side: join the learner host.
    Join {
        #[command(flatten)]
        common: Common,
        /// Actors this host runs.
        #[arg(long)]
        actors: u32,
        /// Identifies this host across gateway restarts.
        #[arg(long)]
        host_token: u64,
    },
}

fn main() -> ExitCode {
    let cli = match shm_types::cli::start::<Cli>("gateway") {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    match run(cli.role) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("gateway: error: {e}");
            ExitCode::from(2)
        }
    }
}

fn run(role: Role) -> Result<(), Error> {
    match role {
        Role::Listen {
            common,
            local_actors,
            max_actors,
            actor_config,
            expert_config,
        } => {
            let read = |path: &PathBuf| {
                std::fs::read_to_string(path)
                    .map_err(|e| Error::Io(format!("cannot read {}: {e}", path.display())))
            };
            let report = serve(ListenOptions {
                link: LinkConfig::new(&common.endpoint, common.secret_file.as_deref())?,
                run: common.run,
                run_dir: common.run_dir,
                local_actors,
                max_actors,
                actor_config: read(&actor_config)?,
                expert_config: expert_config
                    .as_ref()
                    .map(read)
                    .transpose()?
                    .unwrap_or_default(),
            })?;
            tracing::info!(?report, "stopped");
            Ok(())
        }
        Role::Join {
            common,
            actors,
            host_token,
        } => {
            // A restarted gateway names the run it joined before, so that a learner host now
            // running another run refuses it instead of mixing two runs' data.
            let expect_run = Joined::read(&common.run_dir)?.map(|j| j.run);
            let report = join(JoinOptions {
                link: LinkConfig::new(&common.endpoint, common.secret_file.as_deref())?,
                run: common.run,
                run_dir: common.run_dir,
                actors,
                host_token,
                host_name: host_name(),
                expect_run,
            })?;
            tracing::info!(
                batches = report.batches_sent,
                transitions = report.transitions_sent,
                resends = report.resends,
                link_losses = report.link_losses,
                run_over = report.run_over,
                "stopped"
            );
            Ok(())
        }
    }
}

fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown".into())
}
