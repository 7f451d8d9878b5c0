//! `mpc-expert`: serve expert requests of a run (`--run PREFIX [--id K]`), solve one JSON
//! instance (`solve --instance FILE`), or drive the simulator with the MPC (`eval`).

use std::io::Read;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand};
use mpc_expert::config::MpcParams;
use mpc_expert::instance::{Instance, parse_params};
use mpc_expert::server::{ServeOptions, serve};

#[derive(Parser)]
#[command(
    version,
    about = "NMPC expert (teacher) for MPC-guided SAC",
    args_conflicts_with_subcommands = true
)]
struct Cli {
    /// Run prefix (iceoryx2 global.prefix) to serve expert requests in.
    #[arg(long)]
    run: Option<String>,
    /// Expert id; default: the lowest free one in the run.
    #[arg(long)]
    id: Option<u32>,
    /// JSON file with parameter overrides (same keys as an instance's "params").
    #[arg(long)]
    params: Option<String>,
    /// The paper's plain OCP (no planner, no hard clearance, sigma 0.3), for ablations.
    #[arg(long)]
    plain: bool,
    /// Polling period for clients that do not notify, microseconds.
    #[arg(long, default_value_t = 1000)]
    poll_us: u64,
    /// Keep polling this long after a request before sleeping, microseconds.
    #[arg(long, default_value_t = 500)]
    spin_us: u64,
    #[command(subcommand)]
    command: Option<Cmd>,
}

#[derive(Subcommand)]
enum Cmd {
    /// Solve one OCP from a cold start to convergence; JSON on stdout.
    Solve {
        /// Instance file, `-` for stdin.
        #[arg(long)]
        instance: String,
    },
}

fn load_params(path: Option<&str>, plain: bool) -> Result<MpcParams, String> {
    let mut p = match path {
        None => MpcParams::default(),
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| format!("cannot read --params {path}: {e}"))?;
            let v = serde_json::from_str(&text)
                .map_err(|e| format!("--params {path} is not JSON: {e}"))?;
            parse_params(&v, "params")?
        }
    };
    if plain {
        let plain = MpcParams::paper_plain();
        p.planner = plain.planner;
        p.clearance = plain.clearance;
        p.obstacle_sigma_m = plain.obstacle_sigma_m;
    }
    Ok(p)
}

fn solve(path: &str) -> ExitCode {
    let text = if path == "-" {
        let mut s = String::new();
        if let Err(e) = std::io::stdin().read_to_string(&mut s) {
            eprintln!("error: cannot read the instance from stdin: {e}");
            return ExitCode::from(2);
        }
        s
    } else {
        match std::fs::read_to_string(path) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("error: cannot read instance {path}: {e}");
                return ExitCode::from(2);
            }
        }
    };
    let out = match Instance::from_json(&text).and_then(|i| i.solve()) {
        Ok(o) => o,
        Err(e) => {
            eprintln!("error: bad instance: {e}");
            return ExitCode::from(2);
        }
    };
    match serde_json::to_string(&out) {
        Ok(s) => {
            use std::io::Write;
            // A closed pipe (`| head`) is the reader's choice, not an error worth a panic.
            let _ = writeln!(std::io::stdout().lock(), "{s}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: cannot encode the solution: {e}");
            ExitCode::FAILURE
        }
    }
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Warn);
    let cli = Cli::parse();
    match cli.command {
        Some(Cmd::Solve { instance }) => solve(&instance),
        None => {
            let Some(prefix) = cli.run else {
                eprintln!("error: give --run PREFIX to serve, or a subcommand (solve); see --help");
                return ExitCode::from(2);
            };
            let params = match load_params(cli.params.as_deref(), cli.plain) {
                Ok(p) => p,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            let ns = match shm_types::RunNamespace::new(&prefix) {
                Ok(ns) => ns,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            let opts = ServeOptions {
                id: cli.id,
                poll: Duration::from_micros(cli.poll_us.max(1)),
                spin: Duration::from_micros(cli.spin_us),
            };
            match serve(&ns, params, &opts) {
                Ok(_) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::FAILURE
                }
            }
        }
    }
}
