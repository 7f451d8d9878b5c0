//! Shared helpers of the learner's integration tests.
#![allow(dead_code)]

pub mod bandit;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shm_types::{ACT_DIM, ActionSource, OBS_DIM, Transition};

/// The contextual bandit: the best action for observation `s` is `f(s)`, reward
/// `-|a - f(s)|^2`, every step terminal. A learner with a wrong gradient anywhere (critic
/// regression, reparameterisation, squashing, Adam) does not find `f`.
pub fn best_action(obs: &[f32; OBS_DIM]) -> [f32; ACT_DIM] {
    [0.8 * obs[0], -0.6 * obs[1] + 0.2]
}

pub fn bandit_transition(
    rng: &mut ChaCha8Rng,
    k: u64,
    action: Option<[f32; ACT_DIM]>,
    source: ActionSource,
) -> Transition {
    let obs: [f32; OBS_DIM] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
    let best = best_action(&obs);
    let action = action.unwrap_or_else(|| std::array::from_fn(|_| rng.random_range(-1.0..1.0)));
    let reward = -(action[0] - best[0]).powi(2) - (action[1] - best[1]).powi(2);
    Transition::new(0, k, 0, obs, action, reward, obs, true, false, source, 0)
}

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}
