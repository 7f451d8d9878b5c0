//! A fake learner for replay tests: a thread with the learner's real services (transition
//! subscriber and its event, learner-status publisher and its event) that records what arrives.

use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

use shm_types::endpoints::{StatusPublisher, TransitionReceiver};
use shm_types::{LearnerStatus, RunNamespace, Transition};

/// What the fake learner announces after each look at its subscriber, given how many
/// transitions it has accepted: `Some((allowed, finished))` publishes a status, `None` stays
/// silent (a dead learner).
pub type Script = Box<dyn FnMut(u64) -> Option<(u64, bool)> + Send>;

/// What the fake learner saw.
pub struct Received {
    pub transitions: Vec<Transition>,
    /// Largest number of transitions waiting in its subscriber at one look.
    pub max_backlog: usize,
}

/// Starts the fake learner; it runs until `stop` receives a message. Returns once its
/// services exist, so a replay started afterwards finds them.
pub fn fake_learner(
    ns: &RunNamespace,
    mut script: Script,
) -> (mpsc::Sender<()>, JoinHandle<Received>) {
    let (stop_tx, stop_rx) = mpsc::channel::<()>();
    let (ready_tx, ready_rx) = mpsc::channel::<()>();
    let ns = ns.clone();
    let handle = std::thread::spawn(move || {
        let node = ns.node("fake-learner").unwrap();
        let subscriber = TransitionReceiver::open(&ns, &node).unwrap();
        let status = StatusPublisher::open(&ns, &node).unwrap();
        ready_tx.send(()).unwrap();
        let mut received = Received {
            transitions: Vec::new(),
            max_backlog: 0,
        };
        while stop_rx.try_recv().is_err() {
            let _ = subscriber
                .wake_event()
                .timed_wait(|_| {}, Duration::from_millis(2));
            let mut backlog = 0;
            while let Some(sample) = subscriber.receive().unwrap() {
                received.transitions.push(*sample);
                backlog += 1;
            }
            received.max_backlog = received.max_backlog.max(backlog);
            // Status only once caught up (nothing new for a whole look): then no transition of
            // the feeder is in flight when it reads the status, and the allowance is exact.
            // (The rate-limit contract tolerates the in-flight overshoot a busier learner
            // causes; these tests check the gate itself.)
            if backlog > 0 {
                continue;
            }
            let accepted = received.transitions.len() as u64;
            if let Some((allowed, finished)) = script(accepted) {
                let mut s = LearnerStatus::default();
                s.published_unix_ns = transition_log::unix_now_ns();
                s.transitions_accepted = accepted;
                s.transitions_allowed = allowed;
                s.set_finished(finished);
                status.publish(&s).unwrap();
            }
        }
        received
    });
    ready_rx.recv().unwrap();
    (stop_tx, handle)
}
