//! `threads`: a fixed count reaches libtorch, and `auto` tries the counts of its ladder on real
//! updates, tells libtorch each one, and learns as well as a fixed count does. Its own test
//! binary: libtorch's thread count is process-wide.

mod common;

use common::bandit::{config, policy_error};
use common::{bandit_transition, rng};
use learner::threads::{Threads, usable_cores};
use learner::{Algorithm, LearnerConfig, Trainer};
use shm_types::ActionSource;

fn filled(cfg: LearnerConfig) -> Trainer {
    let mut trainer = Trainer::new(cfg).unwrap();
    let mut r = rng(1);
    for k in 0..3_000 {
        trainer
            .offer(&bandit_transition(&mut r, k, None, ActionSource::Policy))
            .unwrap();
    }
    trainer
}

#[test]
fn a_fixed_count_reaches_libtorch_and_auto_tries_each_count_while_it_learns() {
    let fixed = filled(LearnerConfig {
        threads: Threads::Fixed(2),
        ..config(Algorithm::Sac)
    });
    assert_eq!(tch::get_num_threads(), 2);
    assert!(fixed.thread_tuner().is_none());
    drop(fixed);

    let mut trainer = filled(LearnerConfig {
        threads: Threads::Auto,
        ..config(Algorithm::Sac)
    });
    let before = policy_error(&trainer);
    assert_eq!(tch::get_num_threads(), 1, "auto starts at one thread");
    for _ in 0..1_500 {
        trainer.update();
        let tuner = trainer.thread_tuner().expect("auto keeps a tuner");
        assert_eq!(tch::get_num_threads() as usize, tuner.threads());
    }
    let tuner = trainer.thread_tuner().unwrap();
    let at: Vec<(usize, u64)> = tuner.updates_at().collect();
    assert_eq!(at.iter().map(|&(_, u)| u).sum::<u64>(), 1_500);
    if usable_cores() >= 2 {
        // The warm-up and the first window ran at one thread, the first probe at two.
        assert!(at[0].1 >= 60 && at[1].1 >= 8, "{at:?}");
    } else {
        assert_eq!(at, [(1, 1_500)]);
    }
    let after = policy_error(&trainer);
    assert!(
        after < 0.1 && after < before / 3.0,
        "SAC with threads = auto: policy error {before:.3} -> {after:.3}"
    );
}
