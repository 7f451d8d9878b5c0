//! `mpc-expert`: serve expert requests of a run (`--run PREFIX [--id K]`), solve one JSON
//! instance (`solve --instance FILE`), or drive the simulator with the MPC (`eval`).

use std::io::Read;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand};
use mpc_expert::config::{MpcParams, Preset};
use mpc_expert::instance::{Instance, parse_params};
use mpc_expert::server::{ServeOptions, serve};

#[derive(Parser)]
#[command(version, about = "NMPC expert (teacher) for MPC-guided SAC")]
struct Cli {
    /// Run prefix (iceoryx2 global.prefix) to serve expert requests in.
    #[arg(long)]
    run: Option<String>,
    /// Expert id; default: the lowest free one in the run.
    #[arg(long)]
    id: Option<u32>,
    /// JSON file with parameter overrides (same keys as an instance's "params"); for every
    /// subcommand. Order: defaults, then this file, then --preset, then an instance's own
    /// "params".
    #[arg(long, global = true)]
    params: Option<String>,
    /// A named parameter set for ablations, over the defaults and --params: `plain` (no
    /// planner, no hard clearance, sigma 0.3 over every obstacle) or `literal` (the paper's
    /// cost as written: D exp(-2 d^2) to the nearest obstacle, no planner, no hard clearance).
    #[arg(long, global = true, value_enum)]
    preset: Option<Preset>,
    /// Shorthand for --preset plain.
    #[arg(long, global = true, conflicts_with = "preset")]
    plain: bool,
    /// Polling period for clients that do not notify, microseconds.
    #[arg(long, default_value_t = ServeOptions::default().poll.as_micros() as u64)]
    poll_us: u64,
    /// Keep polling this long after a request before sleeping, microseconds.
    #[arg(long, default_value_t = ServeOptions::default().spin.as_micros() as u64)]
    spin_us: u64,
    #[command(subcommand)]
    command: Option<Cmd>,
}

impl Cli {
    /// The preset asked for, `--plain` included.
    fn preset(&self) -> Option<Preset> {
        if self.plain {
            Some(Preset::Plain)
        } else {
            self.preset
        }
    }
}

#[derive(Subcommand)]
enum Cmd {
    /// Solve one OCP from a cold start to convergence; JSON on stdout.
    Solve {
        /// Instance file, `-` for stdin.
        #[arg(long)]
        instance: String,
    },
    /// Drive the simulator with the MPC over the 70-goal evaluation protocol.
    Eval {
        /// Built-in world (`static`, `dynamic`, ...) or a scenario TOML file.
        #[arg(long, default_value = "static")]
        world: String,
        /// Seed of the goal sequence (the protocol's, as `launcher eval` uses, by default).
        #[arg(long, default_value_t = navsim::EVAL_SEED)]
        seed: u64,
        /// `rti` (what training uses) or `converged`.
        #[arg(long, default_value = "rti")]
        mode: String,
        /// Print every goal's outcome as JSON lines too.
        #[arg(long)]
        verbose: bool,
        /// Record the evaluation as a Foxglove scene (MCAP) here, with the MPC's predicted
        /// trajectory at every step.
        #[arg(long, value_name = "FILE.mcap")]
        scene: Option<std::path::PathBuf>,
    },
}

fn load_params(path: Option<&str>, preset: Option<Preset>) -> Result<MpcParams, String> {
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
    if let Some(preset) = preset {
        preset.apply(&mut p);
    }
    Ok(p)
}

fn solve(path: &str, base: &MpcParams) -> ExitCode {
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
    let out = match Instance::from_json_over(&text, base).and_then(|i| i.solve()) {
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

fn eval(
    world: &str,
    seed: u64,
    mode: &str,
    verbose: bool,
    scene: Option<&std::path::Path>,
    params: MpcParams,
) -> ExitCode {
    let mut params = params;
    params.mode = match mode {
        "rti" => mpc_expert::config::SolveMode::Rti,
        "converged" => mpc_expert::config::SolveMode::Converged,
        other => {
            eprintln!("error: --mode must be rti or converged, got {other:?}");
            return ExitCode::from(2);
        }
    };
    let scenario = match navsim::Scenario::by_name_or_path(world) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: --world {world}: {e}");
            return ExitCode::from(2);
        }
    };
    // The parameters the MPC drives with and the world it plans in (what an actor in this
    // scenario sends), so a reader can check that --params, --plain and --world took effect.
    println!(
        "params {}",
        serde_json::to_string(&params).unwrap_or_default()
    );
    println!(
        "world {}",
        mpc_expert::expert_world::to_json(&scenario.expert_world())
    );
    let evaluated = match scene {
        Some(path) => foxglove_scene::SceneRecorder::create(path, &scenario)
            .map_err(|e| e.to_string())
            .and_then(|mut recorder| {
                let done = mpc_expert::eval::evaluate_mpc(&scenario, seed, params, &mut recorder)?;
                recorder.finish().map_err(|e| e.to_string())?;
                println!("scene {}", path.display());
                Ok(done)
            }),
        None => mpc_expert::eval::evaluate_mpc(&scenario, seed, params, &mut navsim::Unobserved),
    };
    let (report, driver) = match evaluated {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    if verbose {
        for g in &report.goals {
            println!("{}", serde_json::to_string(g).unwrap_or_default());
        }
    }
    let mut t = driver.solve_us.clone();
    t.sort_unstable();
    println!("{report}");
    println!(
        "solves {}: p50 {} us, p99 {} us, max {} us; failed {}",
        t.len(),
        mpc_expert::eval::percentile(&t, 50.0),
        mpc_expert::eval::percentile(&t, 99.0),
        t.last().copied().unwrap_or(0),
        driver.failures
    );
    ExitCode::SUCCESS
}

fn main() -> ExitCode {
    let cli = match shm_types::cli::start::<Cli>("mpc-expert") {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    if cli.command.is_some() && (cli.run.is_some() || cli.id.is_some()) {
        eprintln!("error: --run/--id serve requests and do not go with a subcommand");
        return ExitCode::from(2);
    }
    let preset = cli.preset();
    match cli.command {
        Some(Cmd::Solve { instance }) => match load_params(cli.params.as_deref(), preset) {
            Ok(p) => solve(&instance, &p),
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(2)
            }
        },
        Some(Cmd::Eval {
            world,
            seed,
            mode,
            verbose,
            scene,
        }) => match load_params(cli.params.as_deref(), preset) {
            Ok(p) => eval(&world, seed, &mode, verbose, scene.as_deref(), p),
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(2)
            }
        },
        None => {
            let Some(prefix) = cli.run else {
                eprintln!("error: give --run PREFIX to serve, or a subcommand (solve); see --help");
                return ExitCode::from(2);
            };
            let params = match load_params(cli.params.as_deref(), preset) {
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
