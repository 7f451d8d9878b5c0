//! The algorithms learn: a contextual bandit (reward = -|a - f(s)|^2) solved to a threshold.

mod common;

use common::bandit::{config, train};
use common::{bandit_transition, rng};
use learner::{Algorithm, Trainer};
use shm_types::ActionSource;

#[test]
fn sac_solves_the_contextual_bandit() {
    let (before, after) = train(config(Algorithm::Sac), 1_500, ActionSource::Policy, false);
    assert!(
        after < 0.1 && after < before / 3.0,
        "SAC policy error {before:.3} -> {after:.3}"
    );
}

#[test]
fn td3_solves_the_contextual_bandit() {
    let (before, after) = train(config(Algorithm::Td3), 1_500, ActionSource::Policy, false);
    assert!(
        after < 0.1 && after < before / 3.0,
        "TD3 policy error {before:.3} -> {after:.3}"
    );
}

#[test]
fn gps_imitates_the_expert() {
    let (before, after) = train(config(Algorithm::Gps), 600, ActionSource::Mpc, true);
    assert!(
        after < 0.05 && after < before / 5.0,
        "GPS policy error {before:.3} -> {after:.3}"
    );
}

#[test]
fn gps_ignores_policy_transitions() {
    // Only policy data: GPS must not regress on it (it would learn random actions).
    let mut trainer = Trainer::new(config(Algorithm::Gps)).unwrap();
    let mut r = rng(2);
    for k in 0..500 {
        trainer
            .offer(&bandit_transition(&mut r, k, None, ActionSource::Policy))
            .unwrap();
    }
    let before = trainer.agent.actor().to_flat();
    for _ in 0..10 {
        trainer.update();
    }
    assert_eq!(trainer.skipped_updates, 10);
    assert_eq!(trainer.agent.actor().to_flat(), before);
}
