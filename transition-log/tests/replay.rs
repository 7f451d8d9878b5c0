//! Replay into a run: a fake learner (a thread with the learner's real services: transition
//! subscriber, learner-status publisher and their events) checks what arrives.

mod common;

use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use common::{small_chunks, transition, write_recording};
use shm_types::cleanup::RunFilesGuard;
use shm_types::{LearnerStatus, RunNamespace, TRANSITION_BUFFER, Transition};
use transition_log::{ReadError, ReplayError, ReplayOptions, ReplayStop, replay_into_run};

/// What the fake learner announces after each look at its subscriber, given how many
/// transitions it has accepted: `Some((allowed, finished))` publishes a status, `None` stays
/// silent (a dead learner).
type Script = Box<dyn FnMut(u64) -> Option<(u64, bool)> + Send>;

/// What the fake learner saw.
struct Received {
    transitions: Vec<Transition>,
    /// Largest number of transitions waiting in its subscriber at one look.
    max_backlog: usize,
}

/// Starts the fake learner; it runs until `stop` receives a message. Returns once its
/// services exist, so a replay started afterwards finds them.
fn fake_learner(ns: &RunNamespace, mut script: Script) -> (mpsc::Sender<()>, JoinHandle<Received>) {
    let (stop_tx, stop_rx) = mpsc::channel::<()>();
    let (ready_tx, ready_rx) = mpsc::channel::<()>();
    let ns = ns.clone();
    let handle = std::thread::spawn(move || {
        let node = ns.node("fake-learner").unwrap();
        let subscriber = ns
            .transitions(&node)
            .unwrap()
            .subscriber_builder()
            .buffer_size(TRANSITION_BUFFER)
            .create()
            .unwrap();
        let listener = ns
            .event(&node, "transitions")
            .unwrap()
            .listener_builder()
            .create()
            .unwrap();
        let status = ns
            .learner_status(&node)
            .unwrap()
            .publisher_builder()
            .create()
            .unwrap();
        let status_event = ns
            .event(&node, "learner-status")
            .unwrap()
            .notifier_builder()
            .create()
            .unwrap();
        ready_tx.send(()).unwrap();
        let mut received = Received {
            transitions: Vec::new(),
            max_backlog: 0,
        };
        let mut last_published = None;
        while stop_rx.try_recv().is_err() {
            let _ = listener.timed_wait(|_| {}, Duration::from_millis(2));
            let mut backlog = 0;
            while let Some(sample) = subscriber.receive().unwrap() {
                received.transitions.push(*sample);
                backlog += 1;
            }
            received.max_backlog = received.max_backlog.max(backlog);
            let accepted = received.transitions.len() as u64;
            if let Some((allowed, finished)) = script(accepted) {
                // Like the real learner: announce changes at once, otherwise a heartbeat
                // (here whenever it is caught up).
                let state = (accepted, allowed, finished);
                if last_published != Some(state) || backlog == 0 {
                    let mut s = LearnerStatus::default();
                    s.published_unix_ns = transition_log::unix_now_ns();
                    s.transitions_accepted = accepted;
                    s.transitions_allowed = allowed;
                    s.set_finished(finished);
                    status.send_copy(s).unwrap();
                    status_event.notify().unwrap();
                    last_published = Some(state);
                }
            }
        }
        received
    });
    ready_rx.recv().unwrap();
    (stop_tx, handle)
}

fn recording(dir: &Path, name: &str, range: std::ops::Range<u64>) -> PathBuf {
    let path = dir.join(name);
    let mut writer =
        transition_log::TranscriptWriter::create_with(&path, &common::metadata(), &small_chunks())
            .unwrap();
    for i in range {
        writer.write(&transition(i)).unwrap();
    }
    writer.finish().unwrap();
    path
}

#[test]
fn replay_honours_the_allowance_and_stops_when_the_learner_goes_silent() {
    let guard = RunFilesGuard::new(RunNamespace::unique("tlallow"));
    let ns = guard.namespace();
    let dir = tempfile::tempdir().unwrap();
    let path = recording(dir.path(), "a.mcap", 0..300);
    // Allow 100; once they are in, wait 100 ms (the feeder must sit still), then allow 250;
    // once those are in, fall silent.
    let mut stage1_done: Option<Instant> = None;
    let mut stage1_count = 0;
    let script: Script = Box::new(move |accepted| {
        if accepted < 100 && stage1_done.is_none() {
            return Some((100, false));
        }
        let done = *stage1_done.get_or_insert_with(|| {
            stage1_count = accepted;
            Instant::now()
        });
        if done.elapsed() < Duration::from_millis(100) {
            Some((100, false))
        } else if accepted < 250 {
            Some((250, false))
        } else {
            None
        }
    });
    let (stop, learner) = fake_learner(ns, script);
    let options = ReplayOptions {
        learner_timeout_ms: 300,
        node_name: "replay-allow".into(),
        ..ReplayOptions::default()
    };
    let report = replay_into_run(ns, &[&path], &options).unwrap();
    stop.send(()).unwrap();
    let received = learner.join().unwrap();

    assert_eq!(report.stop, ReplayStop::LearnerTimeout);
    // The contract allows an overshoot of what was in flight when a status was taken; with
    // one feeder and a caught-up learner that is at most one notify batch.
    assert!(
        (250..=250 + 64).contains(&report.published),
        "published {}",
        report.published
    );
    assert!(
        report.waited >= Duration::from_millis(100),
        "{:?}",
        report.waited
    );
    assert_eq!(report.files[0].published, report.published);
    // Everything published arrived, in order, unchanged (recorded source codes included).
    let want: Vec<Transition> = (0..report.published).map(transition).collect();
    assert_eq!(received.transitions, want);
    assert_eq!(report.undelivered, 0);
}

#[test]
fn prefill_ignores_the_allowance_but_never_floods_the_learner() {
    let guard = RunFilesGuard::new(RunNamespace::unique("tlprefil"));
    let ns = guard.namespace();
    let dir = tempfile::tempdir().unwrap();
    let first = recording(dir.path(), "1.mcap", 0..1000);
    let second = recording(dir.path(), "2.mcap", 1000..3000);
    let (stop, learner) = fake_learner(ns, Box::new(|_| Some((0, false))));
    let options = ReplayOptions {
        ignore_allowance: true,
        max_in_flight: 256,
        actor_id: Some(99),
        node_name: "replay-prefill".into(),
        ..ReplayOptions::default()
    };
    let report = replay_into_run(ns, &[&first, &second], &options).unwrap();
    stop.send(()).unwrap();
    let received = learner.join().unwrap();

    assert_eq!(report.stop, ReplayStop::Completed);
    assert_eq!(report.published, 3000);
    let per_file: Vec<u64> = report.files.iter().map(|f| f.published).collect();
    assert_eq!(per_file, [1000, 2000]);
    assert!(
        report
            .files
            .iter()
            .all(|f| f.error.is_none() && f.read.messages == f.published)
    );
    let want: Vec<Transition> = (0..3000)
        .map(|i| {
            let mut t = transition(i);
            t.actor_id = 99;
            t
        })
        .collect();
    assert_eq!(received.transitions, want);
    assert!(
        received.max_backlog <= 256,
        "backlog {}",
        received.max_backlog
    );
}

#[test]
fn replay_stops_when_the_learner_has_finished() {
    let guard = RunFilesGuard::new(RunNamespace::unique("tlfinish"));
    let ns = guard.namespace();
    let dir = tempfile::tempdir().unwrap();
    let path = recording(dir.path(), "f.mcap", 0..50);
    let (stop, learner) = fake_learner(ns, Box::new(|_| Some((10, true))));
    let options = ReplayOptions {
        node_name: "replay-finish".into(),
        ..ReplayOptions::default()
    };
    let report = replay_into_run(ns, &[&path], &options).unwrap();
    stop.send(()).unwrap();
    learner.join().unwrap();
    assert_eq!(report.stop, ReplayStop::LearnerFinished);
    assert!(report.published <= 10);
}

#[test]
fn without_a_learner_replay_times_out_having_published_nothing() {
    let guard = RunFilesGuard::new(RunNamespace::unique("tlnolrn"));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("n.mcap");
    write_recording(&path, 20, &small_chunks());
    let options = ReplayOptions {
        learner_timeout_ms: 200,
        ..ReplayOptions::default()
    };
    let start = Instant::now();
    let report = replay_into_run(guard.namespace(), &[&path], &options).unwrap();
    assert_eq!(report.stop, ReplayStop::LearnerTimeout);
    assert_eq!(report.published, 0);
    assert!(start.elapsed() >= Duration::from_millis(200));
}

#[test]
fn every_file_is_validated_before_anything_is_published() {
    let guard = RunFilesGuard::new(RunNamespace::unique("tlvalid"));
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.mcap");
    write_recording(&good, 5, &small_chunks());
    let bad = dir.path().join("notes.txt");
    std::fs::write(&bad, "not a recording").unwrap();
    let err =
        replay_into_run(guard.namespace(), &[&good, &bad], &ReplayOptions::default()).unwrap_err();
    assert!(
        matches!(err, ReplayError::Read(ReadError::NotMcap { .. })),
        "{err}"
    );
    assert!(err.to_string().contains("notes.txt"));
    let none: [&Path; 0] = [];
    assert!(matches!(
        replay_into_run(guard.namespace(), &none, &ReplayOptions::default()),
        Err(ReplayError::NoFiles)
    ));
}
