//! SAC (and TD3/GPS) gradient updates per second at batch 256 on the CPU, for 1 and 2 torch
//! intra-op threads. Run: `cargo bench -p learner --bench sac_updates` (release).
//! `BENCH_UPDATES` sets the timed updates per configuration (default 500); `BENCH_ALGOS`
//! (e.g. `sac,td3`), `BENCH_THREADS` (e.g. `1`, or `auto`: the learner's own choice, which
//! tries the counts while it is timed) and `BENCH_PRECISION` (`highest,medium`, the default;
//! `medium-emulated` for SAC too) narrow the grid. `BENCH_RECIPES` (default `paper,all`)
//! picks the learner recipes of SAC and TD3: `paper` (one uniform buffer, plain critics, no
//! cloning), `expert-replay` (`[demonstrations] batch_fraction = 0.5`), `layer-norm`
//! (`critic_layer_norm`), `bc` (`[demonstrations] bc_weight = 1` with the Q-filter), `bc-mean`
//! (the same at SAC's mean action, `bc_action = "mean"`; SAC only) and `all`.

use std::time::Instant;

use learner::threads::Threads;
use learner::{Algorithm, LearnerConfig, MatmulPrecision, Trainer};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shm_types::{ActionSource, Transition};

fn main() -> anyhow::Result<()> {
    let timed: u64 = std::env::var("BENCH_UPDATES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(500);
    println!("learner update throughput, batch 256, 24-d obs, 2-d action, 2x256 MLPs, CPU");
    // Other processes on the machine change these numbers a lot: print the load with them.
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "load average at start: {}",
        load.split_whitespace()
            .take(3)
            .collect::<Vec<_>>()
            .join(" ")
    );
    let algos = std::env::var("BENCH_ALGOS").unwrap_or_else(|_| "sac,td3,gps".into());
    let threads_list = std::env::var("BENCH_THREADS").unwrap_or_else(|_| "1,2".into());
    let precisions = std::env::var("BENCH_PRECISION").unwrap_or_else(|_| "highest,medium".into());
    let recipes = std::env::var("BENCH_RECIPES").unwrap_or_else(|_| "paper,all".into());
    for algo in [Algorithm::Sac, Algorithm::Td3, Algorithm::Gps] {
        if !algos.split(',').any(|a| a.trim() == algo.name()) {
            continue;
        }
        for precision in [
            MatmulPrecision::Highest,
            MatmulPrecision::Medium,
            MatmulPrecision::MediumEmulated,
        ] {
            let sac_only = precision == MatmulPrecision::MediumEmulated && algo != Algorithm::Sac;
            if sac_only || !precisions.split(',').any(|p| p.trim() == precision.name()) {
                continue;
            }
            for recipe in Recipe::ALL {
                // GPS has no critic and clones everything already: only the paper's recipe;
                // the mean action is SAC's.
                let applies = (recipe == Recipe::Paper || algo != Algorithm::Gps)
                    && (recipe != Recipe::BcMean || algo == Algorithm::Sac);
                if !applies || !recipes.split(',').any(|r| r.trim() == recipe.name()) {
                    continue;
                }
                for threads in threads_list
                    .split(',')
                    .filter_map(|t| t.trim().parse::<Threads>().ok())
                {
                    let (rate, cpu_ms) = measure(algo, threads, precision, recipe, timed)?;
                    println!(
                        "{:<4} matmul={:<15} recipe={:<13} threads={threads}: {rate:7.1} updates/s ({:.2} ms/update, {cpu_ms:.2} ms CPU/update, {timed} updates)",
                        algo.name(),
                        precision.name(),
                        recipe.name(),
                        1e3 / rate
                    );
                }
            }
        }
    }
    Ok(())
}

/// The options of learning more from the expert's transitions, alone and together.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Recipe {
    Paper,
    ExpertReplay,
    LayerNorm,
    Bc,
    BcMean,
    All,
}

impl Recipe {
    const ALL: [Recipe; 6] = [
        Recipe::Paper,
        Recipe::ExpertReplay,
        Recipe::LayerNorm,
        Recipe::Bc,
        Recipe::BcMean,
        Recipe::All,
    ];

    fn name(self) -> &'static str {
        match self {
            Recipe::Paper => "paper",
            Recipe::ExpertReplay => "expert-replay",
            Recipe::LayerNorm => "layer-norm",
            Recipe::Bc => "bc",
            Recipe::BcMean => "bc-mean",
            Recipe::All => "all",
        }
    }

    fn apply(self, cfg: &mut LearnerConfig) {
        let all = self == Recipe::All;
        if all || self == Recipe::ExpertReplay {
            cfg.demonstrations.batch_fraction = 0.5;
            cfg.demonstrations.capacity = 100_000;
        }
        if all || self == Recipe::LayerNorm {
            cfg.critic_layer_norm = true;
        }
        if all || self == Recipe::Bc || self == Recipe::BcMean {
            cfg.demonstrations.bc_weight = 1.0;
        }
        if self == Recipe::BcMean {
            cfg.demonstrations.bc_action = learner::config::BcAction::Mean;
        }
    }
}

fn measure(
    algo: Algorithm,
    threads: Threads,
    matmul_precision: MatmulPrecision,
    recipe: Recipe,
    timed: u64,
) -> anyhow::Result<(f64, f64)> {
    let mut cfg = LearnerConfig {
        algo,
        threads,
        matmul_precision,
        replay_capacity: 100_000,
        learning_starts: 0,
        ..LearnerConfig::default()
    };
    recipe.apply(&mut cfg);
    let mut trainer = Trainer::new(cfg)?;
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for k in 0..100_000u32 {
        let src = if k % 3 == 0 {
            ActionSource::Mpc
        } else {
            ActionSource::Policy
        };
        let t = Transition::new(
            0,
            u64::from(k / 1000),
            k % 1000,
            std::array::from_fn(|_| rng.random_range(0.0..1.0)),
            std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
            if k % 97 == 0 { 100.0 } else { 0.0 },
            std::array::from_fn(|_| rng.random_range(0.0..1.0)),
            k % 500 == 0,
            false,
            src,
            0,
        );
        trainer.offer(&t).map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    for _ in 0..30 {
        trainer.update();
    }
    let (start, cpu_start) = (Instant::now(), process_cpu_s());
    for _ in 0..timed {
        trainer.update();
    }
    // Reading the losses forces any queued work to finish before the clock stops.
    let _ = trainer.agent.stats();
    let rate = timed as f64 / start.elapsed().as_secs_f64();
    let cpu_ms = (process_cpu_s() - cpu_start) * 1e3 / timed as f64;
    if let Some(tuner) = trainer.thread_tuner() {
        println!(
            "  auto's updates per thread count: {}",
            tuner.updates_at_line()
        );
    }
    if algo == Algorithm::Sac
        && recipe == Recipe::Paper
        && threads == Threads::Fixed(1)
        && matmul_precision == MatmulPrecision::Highest
    {
        broadcast_cost(&mut trainer, rate);
    }
    Ok((rate, cpu_ms))
}

/// CPU time of this process, user and system, in seconds: what the updates cost the machine
/// whatever else runs on it (wall time on a busy machine also counts the waits for a core).
fn process_cpu_s() -> f64 {
    // SAFETY: getrusage(2) writes one rusage into the zeroed struct we own.
    let usage = unsafe {
        let mut usage: libc::rusage = std::mem::zeroed();
        libc::getrusage(libc::RUSAGE_SELF, &mut usage);
        usage
    };
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    s(usage.ru_utime) + s(usage.ru_stime)
}

/// What a weight broadcast costs the learner: taking the policy's flat weights (what
/// `broadcast_every_updates` pays every N updates; publishing copies them once more into
/// shared memory), against the update time, for the intervals the experiments compare.
fn broadcast_cost(trainer: &mut Trainer, updates_per_s: f64) {
    const TAKES: u32 = 2000;
    let start = Instant::now();
    let mut floats = 0usize;
    for _ in 0..TAKES {
        floats += trainer.next_weights().1.len();
    }
    let us = start.elapsed().as_secs_f64() * 1e6 / f64::from(TAKES);
    let update_us = 1e6 / updates_per_s;
    println!(
        "weight broadcast: {us:.1} us to take {} floats ({:.2} % of an update); learner time spent broadcasting every 1000 / 100 / 10 / 1 updates: {:.5} / {:.4} / {:.3} / {:.2} %",
        floats / TAKES as usize,
        100.0 * us / update_us,
        100.0 * us / (us + 1000.0 * update_us),
        100.0 * us / (us + 100.0 * update_us),
        100.0 * us / (us + 10.0 * update_us),
        100.0 * us / (us + update_us),
    );
}
