//! The one client of the learner's rate limiter, against a real status publisher over real
//! iceoryx2 services: it grants exactly what the contract allows, and tells a finished, a
//! silent and a stale learner apart.

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use shm_types::cleanup::RunFilesGuard;
use shm_types::endpoints::StatusPublisher;
use shm_types::*;

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

fn status(accepted: u64, rejected: u64, allowed: u64) -> LearnerStatus {
    let mut s = LearnerStatus::default();
    s.published_unix_ns = now_ns();
    s.transitions_accepted = accepted;
    s.transitions_rejected = rejected;
    s.transitions_allowed = allowed;
    s
}

/// Checks until the gate answers something other than `Exhausted` (a status is in flight), or
/// returns `Exhausted` after `patience`.
fn settled(gate: &mut AllowanceGate, patience: Duration) -> Allowance {
    let start = Instant::now();
    loop {
        let a = gate.check();
        if a != Allowance::Exhausted || start.elapsed() > patience {
            return a;
        }
        gate.wait(Duration::from_millis(5));
    }
}

/// Sends while granted; returns how many.
fn drain(gate: &mut AllowanceGate) -> u64 {
    let mut n = 0;
    while gate.check() == Allowance::Granted {
        gate.sent();
        n += 1;
        assert!(n < 1_000_000, "the gate never closes");
    }
    n
}

#[test]
fn grants_exactly_the_allowance_and_reopens_on_each_status() {
    let guard = RunFilesGuard::new(RunNamespace::unique("gate1"));
    let ns = guard.namespace().clone();
    let node = ns.node("gate-test").unwrap();
    let learner = StatusPublisher::open(&ns, &node).unwrap();
    let mut gate =
        AllowanceGate::open(&ns, &node, Limit::Allowance, Duration::from_secs(5)).unwrap();
    // No status yet: nothing is granted, and a starting learner is not silent.
    assert_eq!(gate.check(), Allowance::Exhausted);

    learner.publish(&status(10, 0, 13)).unwrap();
    assert_eq!(
        settled(&mut gate, Duration::from_secs(5)),
        Allowance::Granted
    );
    assert_eq!(drain(&mut gate), 3, "allowed - accepted = 3 sends");
    assert_eq!(gate.check(), Allowance::Exhausted);

    // The learner took two of them and raised the allowance by 5: 18 - 12 = 6 more.
    learner.publish(&status(12, 0, 18)).unwrap();
    assert_eq!(
        settled(&mut gate, Duration::from_secs(5)),
        Allowance::Granted
    );
    assert_eq!(drain(&mut gate), 6);
    assert_eq!(gate.latest().unwrap().transitions_allowed, 18);

    let mut done = status(18, 0, 18);
    done.set_finished(true);
    learner.publish(&done).unwrap();
    assert_eq!(
        settled(&mut gate, Duration::from_secs(5)),
        Allowance::LearnerFinished
    );
}

#[test]
fn a_silent_or_long_dead_learner_is_reported_after_the_timeout() {
    let guard = RunFilesGuard::new(RunNamespace::unique("gate2"));
    let ns = guard.namespace().clone();
    let node = ns.node("gate-test").unwrap();
    let learner = StatusPublisher::open(&ns, &node).unwrap();
    let timeout = Duration::from_millis(300);
    let mut gate = AllowanceGate::open(&ns, &node, Limit::Allowance, timeout).unwrap();
    // A status published longer ago than the timeout (a dead learner's, kept as the service's
    // history) is no heartbeat and grants nothing.
    let mut old = status(0, 0, 1_000);
    old.published_unix_ns = now_ns() - 10_000_000_000;
    learner.publish(&old).unwrap();
    std::thread::sleep(Duration::from_millis(20));
    assert_eq!(gate.check(), Allowance::Exhausted);
    assert!(gate.latest().is_none());
    std::thread::sleep(timeout + Duration::from_millis(50));
    assert_eq!(gate.check(), Allowance::LearnerSilent);
    assert!(gate.silent_for() > timeout);

    // A learner that comes back is heard at once.
    learner.publish(&status(0, 0, 2)).unwrap();
    assert_eq!(
        settled(&mut gate, Duration::from_secs(5)),
        Allowance::Granted
    );
    assert_eq!(drain(&mut gate), 2);
    // Spent and silent again: silent wins over exhausted once the timeout is over.
    std::thread::sleep(timeout + Duration::from_millis(50));
    assert_eq!(gate.check(), Allowance::LearnerSilent);
}

#[test]
fn the_in_flight_limit_follows_what_the_learner_took_not_its_allowance() {
    let guard = RunFilesGuard::new(RunNamespace::unique("gate3"));
    let ns = guard.namespace().clone();
    let node = ns.node("gate-test").unwrap();
    let learner = StatusPublisher::open(&ns, &node).unwrap();
    let mut gate =
        AllowanceGate::open(&ns, &node, Limit::InFlight(4), Duration::from_secs(5)).unwrap();
    // Allowance 0, but the prefill limit ignores it: 4 may be in flight.
    learner.publish(&status(100, 7, 0)).unwrap();
    assert_eq!(
        settled(&mut gate, Duration::from_secs(5)),
        Allowance::Granted
    );
    assert_eq!(drain(&mut gate), 4);
    assert_eq!(gate.taken_since_first(), Some(0));
    // The learner took 3 (2 accepted, 1 refused): 3 more may go.
    learner.publish(&status(102, 8, 0)).unwrap();
    assert_eq!(
        settled(&mut gate, Duration::from_secs(5)),
        Allowance::Granted
    );
    assert_eq!(drain(&mut gate), 3);
    assert_eq!(gate.sent_since_first(), 7);
    assert_eq!(gate.taken_since_first(), Some(3));
}
