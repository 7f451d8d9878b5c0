//! Training on the contextual bandit of `common`, shared by the learning tests (several test
//! binaries, because libtorch's matmul precision is process-wide).

use learner::threads::Threads;
use learner::{Algorithm, LearnerConfig, Trainer};
use shm_types::{ACT_DIM, ActionSource, OBS_DIM};
use tch::{Device, Kind, Tensor};

use super::{bandit_transition, best_action, rng};

pub fn config(algo: Algorithm) -> LearnerConfig {
    LearnerConfig {
        algo,
        replay_capacity: 4_000,
        batch_size: 64,
        learning_starts: 0,
        // Faster than the paper's 3e-4 so a debug-build test converges in ~1500 updates.
        actor_lr: 1e-3,
        critic_lr: 1e-3,
        // A bandit needs little entropy: starting at the paper's alpha = 1 biases the squashed
        // mean towards 0 for longer than a quick test runs.
        sac: learner::config::SacConfig {
            initial_alpha: 0.1,
            alpha_lr: 1e-3,
            ..Default::default()
        },
        // The same numbers every run: `auto` may change the thread count, and with it the
        // order of libtorch's sums (threads_auto.rs tests it).
        threads: Threads::Fixed(1),
        ..LearnerConfig::default()
    }
}

/// Mean absolute error of the deterministic policy against `f` on fresh observations.
pub fn policy_error(trainer: &Trainer) -> f64 {
    let mut r = rng(99);
    let obs: Vec<[f32; OBS_DIM]> = (0..256)
        .map(|k| bandit_transition(&mut r, k, None, ActionSource::Policy).observation)
        .collect();
    let flat: Vec<f32> = obs.iter().flatten().copied().collect();
    let x = Tensor::from_slice(&flat).view([256, OBS_DIM as i64]);
    let a = tch::no_grad(|| trainer.agent.actor().deterministic(&x));
    let want: Vec<f32> = obs.iter().flat_map(best_action).collect();
    let want = Tensor::from_slice(&want).view([256, ACT_DIM as i64]);
    (a - want).abs().mean(Kind::Float).double_value(&[])
}

/// Trains `cfg` for `updates` on 3000 bandit transitions; the policy error before and after.
pub fn train(cfg: LearnerConfig, updates: u64, source: ActionSource, expert: bool) -> (f64, f64) {
    let mut trainer = Trainer::new(cfg).unwrap();
    assert_eq!(trainer.device, Device::Cpu);
    let mut r = rng(1);
    for k in 0..3_000 {
        // GPS learns from expert (MPC) actions; the RL agents from random exploration.
        let mut t = bandit_transition(&mut r, k, None, source);
        if expert {
            t.action = best_action(&t.observation);
        }
        trainer.offer(&t).unwrap();
    }
    let before = policy_error(&trainer);
    for _ in 0..updates {
        assert!(trainer.may_update());
        trainer.update();
    }
    (before, policy_error(&trainer))
}
