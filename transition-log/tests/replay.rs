//! Replay into a run, checked by a fake learner (`common::learner`) that records what arrives.

mod common;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use common::learner::{Script, fake_learner};
use common::{small_chunks, transition, write_recording};
use shm_types::cleanup::RunFilesGuard;
use shm_types::{RunNamespace, Transition};
use transition_log::{ReadError, ReplayError, ReplayOptions, ReplayStop, replay_into_run};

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
    let path = recording(dir.path(), "a.mcap", 0..400);
    // Allow 100; once they are in, hold for 100 ms (the feeder must sit still), then allow
    // 250; once those are in, fall silent.
    let stage1 = Arc::new(AtomicU64::new(0));
    let stage1_seen = stage1.clone();
    let mut hold_start: Option<Instant> = None;
    let script: Script = Box::new(move |accepted| {
        if accepted < 100 && hold_start.is_none() {
            return Some((100, false));
        }
        let start = *hold_start.get_or_insert_with(|| {
            stage1_seen.store(accepted, Ordering::SeqCst);
            Instant::now()
        });
        if start.elapsed() < Duration::from_millis(100) {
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
    // Exact with a caught-up learner; the slack only absorbs a feeder descheduled mid-burst
    // on a loaded machine (the contract's in-flight overshoot).
    let stage1 = stage1.load(Ordering::SeqCst);
    assert!(
        (100..150).contains(&stage1),
        "first allowance 100, got {stage1}"
    );
    assert!(
        (250..300).contains(&report.published),
        "allowance 250, published {}",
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

#[test]
fn cut_off_and_bad_files_replay_what_they_hold_and_the_replay_goes_on() {
    let guard = RunFilesGuard::new(RunNamespace::unique("tlcut"));
    let ns = guard.namespace();
    let dir = tempfile::tempdir().unwrap();
    // A recording cut off mid-way, as a crash leaves it.
    let full = recording(dir.path(), "full.mcap", 0..500);
    let bytes = std::fs::read(&full).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let (recovered, _) = transition_log::TranscriptReader::read_all(&cut).unwrap();
    assert!(!recovered.is_empty() && recovered.len() < 500);
    // A file whose second message is garbage (written with the mcap crate directly).
    let bad = dir.path().join("bad.mcap");
    {
        let file = std::io::BufWriter::new(std::fs::File::create(&bad).unwrap());
        let mut w = mcap::Writer::new(file).unwrap();
        let schema = transition_log::schema::SCHEMA_TEXT.as_bytes();
        let s = w
            .add_schema(transition_log::schema::SCHEMA_NAME, "ros2msg", schema)
            .unwrap();
        let c = w.add_channel(s, "/t", "cdr", &Default::default()).unwrap();
        let good = transition_log::cdr::encode(&transition(1000));
        for (i, data) in [good.clone(), vec![0, 1, 0, 0, 9], good].iter().enumerate() {
            let header = mcap::records::MessageHeader {
                channel_id: c,
                sequence: i as u32,
                log_time: i as u64,
                publish_time: i as u64,
            };
            w.write_to_known_channel(&header, data).unwrap();
        }
        w.finish().unwrap();
    }
    let tail = recording(dir.path(), "tail.mcap", 2000..2010);

    let (stop, learner) = fake_learner(ns, Box::new(|_| Some((0, false))));
    let options = ReplayOptions {
        ignore_allowance: true,
        node_name: "replay-cut".into(),
        ..ReplayOptions::default()
    };
    let report = replay_into_run(ns, &[&cut, &bad, &tail], &options).unwrap();
    stop.send(()).unwrap();
    let received = learner.join().unwrap();

    assert_eq!(report.stop, ReplayStop::Completed);
    assert!(report.files[0].read.recovered_from_truncated);
    assert_eq!(report.files[0].published, recovered.len() as u64);
    assert_eq!(report.files[1].published, 1);
    assert!(
        report.files[1]
            .error
            .as_deref()
            .unwrap()
            .contains("message 1")
    );
    assert_eq!(report.files[2].published, 10);
    let mut want = recovered;
    want.push(transition(1000));
    want.extend((2000..2010).map(transition));
    assert_eq!(received.transitions, want);
}
