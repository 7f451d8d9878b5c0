//! Helper processes for the learner's integration tests (not used in a real run):
//! - `actor`: a fake actor that publishes synthetic transitions through the shm-types endpoints
//!   while obeying the learner's allowance (`AllowanceGate`), as real actors must;
//! - `checkpoint-loop`: fills a replay buffer and writes checkpoints back to back, so a test
//!   can `kill -9` it in the middle of a write.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, Subcommand};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shm_types::endpoints::TransitionSender;
use shm_types::{
    ACT_DIM, ActionSource, Allowance, AllowanceGate, Limit, OBS_DIM, RunNamespace, Transition,
};

#[derive(Debug, Parser)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    Actor {
        #[arg(long = "run")]
        prefix: String,
        #[arg(long)]
        actor_id: u32,
        /// Transitions to publish (valid and invalid together).
        #[arg(long)]
        transitions: u64,
        /// Make every K-th transition invalid (NaN reward); 0 = never.
        #[arg(long, default_value_t = 0)]
        bad_every: u64,
        /// Steps per episode (episodes alternate MPC and policy).
        #[arg(long, default_value_t = 50)]
        episode_len: u32,
        /// Give up when the learner's heartbeat is older than this.
        #[arg(long, default_value_t = 3000)]
        learner_timeout_ms: u64,
    },
    CheckpointLoop {
        #[arg(long)]
        run_dir: PathBuf,
        #[arg(long)]
        fill: u32,
    },
}

fn main() -> ExitCode {
    match Cli::parse().cmd {
        Cmd::Actor {
            prefix,
            actor_id,
            transitions,
            bad_every,
            episode_len,
            learner_timeout_ms,
        } => match actor(
            &prefix,
            actor_id,
            transitions,
            bad_every,
            episode_len,
            learner_timeout_ms,
        ) {
            Ok(code) => code,
            Err(e) => {
                eprintln!("fake actor {actor_id}: {e:#}");
                ExitCode::FAILURE
            }
        },
        Cmd::CheckpointLoop { run_dir, fill } => match checkpoint_loop(&run_dir, fill) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("checkpoint-loop: {e:#}");
                ExitCode::FAILURE
            }
        },
    }
}

/// Exit 0 after `n` sends or when the learner finished; exit 3 when the learner vanished.
fn actor(
    prefix: &str,
    id: u32,
    n: u64,
    bad_every: u64,
    episode_len: u32,
    timeout_ms: u64,
) -> anyhow::Result<ExitCode> {
    let ns = RunNamespace::new(prefix)?;
    let node = ns.node(&format!("fake-actor-{id}"))?;
    let transitions = TransitionSender::open(&ns, &node)?;
    let timeout = Duration::from_millis(timeout_ms);
    let mut gate = AllowanceGate::open(&ns, &node, Limit::Allowance, timeout)?;
    let mut rng = ChaCha8Rng::seed_from_u64(u64::from(id));
    let mut sent = 0u64;
    while sent < n {
        match gate.check() {
            Allowance::Granted => {}
            Allowance::LearnerFinished => break,
            Allowance::LearnerSilent => {
                eprintln!("fake actor {id}: learner heartbeat lost after {sent} transitions");
                return Ok(ExitCode::from(3));
            }
            // Blocked by the rate limiter: sleep on the learner's status event.
            Allowance::Exhausted => {
                gate.wait(Duration::from_millis(100));
                continue;
            }
        }
        let policy_version = gate.latest().map_or(0, |s| s.policy_version);
        let episode = sent / u64::from(episode_len);
        let step = (sent % u64::from(episode_len)) as u32;
        let source = if episode.is_multiple_of(2) {
            ActionSource::Mpc
        } else {
            ActionSource::Policy
        };
        let obs: [f32; OBS_DIM] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        let next: [f32; OBS_DIM] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        let action: [f32; ACT_DIM] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        let last = step + 1 == episode_len;
        let mut t = Transition::new(
            id,
            episode,
            step,
            obs,
            action,
            -action[0].powi(2),
            next,
            false,
            last,
            source,
            policy_version,
        );
        sent += 1;
        if bad_every > 0 && sent.is_multiple_of(bad_every) {
            t.reward = f32::NAN;
        }
        transitions.send(t)?;
        transitions.wake();
        gate.sent();
    }
    Ok(ExitCode::SUCCESS)
}

fn checkpoint_loop(run_dir: &std::path::Path, fill: u32) -> anyhow::Result<()> {
    let cfg = learner::LearnerConfig {
        batch_size: 16,
        learning_starts: 0,
        checkpoints_kept: 2,
        ..learner::LearnerConfig::default()
    };
    let mut trainer = learner::Trainer::new(cfg)?;
    for k in 0..fill {
        let mut obs = [0.0; OBS_DIM];
        obs[0] = k as f32;
        let t = Transition::new(
            0,
            0,
            k,
            obs,
            [0.0, 0.0],
            k as f32,
            obs,
            false,
            false,
            ActionSource::Policy,
            0,
        );
        trainer
            .offer(&t)
            .with_context(|| format!("offering filler transition {k}"))?;
    }
    let mut out = std::io::stdout();
    loop {
        trainer.update();
        let dir = learner::checkpoint::write(&trainer, run_dir)?;
        writeln!(out, "written {}", dir.display())
            .and_then(|()| out.flush())
            .context("writing to stdout")?;
    }
}
