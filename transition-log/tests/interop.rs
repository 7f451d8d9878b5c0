//! Interop with the official Python MCAP libraries (`mcap`, `mcap-ros2-support`): their writer
//! and CDR encoder produce a file our reader and replay take; their decoder reads our file to
//! the same values.
//!
//! Needs the venv of `transition-log/interop/setup.sh` (or `$MPCNAV_PY_MCAP`); without it each
//! test prints why it is skipped and passes.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::learner::fake_learner;
use common::{small_chunks, transition, write_recording};
use serde_json::Value;
use shm_types::cleanup::RunFilesGuard;
use shm_types::{ActionSource, RunNamespace, Transition};
use transition_log::{ChunkCompression, RecordOptions, ReplayOptions, TranscriptReader};

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("interop/mcap_interop.py")
}

/// The venv's python, or `None` (with the reason printed) when the interop test must skip.
fn python() -> Option<PathBuf> {
    let venv = std::env::var_os("MPCNAV_PY_MCAP")
        .map(PathBuf::from)
        .or_else(|| {
            std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/mpcnav/py-mcap"))
        });
    let Some(venv) = venv else {
        eprintln!("SKIPPED: neither MPCNAV_PY_MCAP nor HOME is set, no Python MCAP environment");
        return None;
    };
    let python = venv.join("bin/python");
    let ok = Command::new(&python)
        .args([
            "-c",
            "import mcap.reader, mcap_ros2.decoder, mcap_ros2.writer",
        ])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        eprintln!(
            "SKIPPED: no Python MCAP environment at {} (run transition-log/interop/setup.sh)",
            venv.display()
        );
        return None;
    }
    Some(python)
}

fn run_script(python: &Path, args: &[&str]) -> Value {
    let out = Command::new(python)
        .arg(script())
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "mcap_interop.py {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn floats(v: &Value) -> Vec<f32> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect()
}

/// The transition a JSON message of the Python script describes.
fn from_json(m: &Value) -> Transition {
    let u = |k: &str| m[k].as_u64().unwrap();
    Transition::new(
        u("actor_id") as u32,
        u("episode"),
        u("step") as u32,
        floats(&m["observation"]).try_into().unwrap(),
        floats(&m["action"]).try_into().unwrap(),
        m["reward"].as_f64().unwrap() as f32,
        floats(&m["next_observation"]).try_into().unwrap(),
        m["terminal"].as_bool().unwrap(),
        m["truncated"].as_bool().unwrap(),
        ActionSource::from_code(u("source") as u8).unwrap(),
        u("policy_version"),
    )
}

#[test]
fn file_written_by_python_mcap_reads_and_replays() {
    let Some(python) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    // The script takes the schema from a recording of ours: one definition, the writer's.
    let ours = dir.path().join("ours.mcap");
    write_recording(&ours, 1, &small_chunks());
    for compression in ["zstd", "lz4", "none"] {
        let path = dir.path().join(format!("python-{compression}.mcap"));
        let written = run_script(
            &python,
            &[
                "write",
                path.to_str().unwrap(),
                "40",
                compression,
                ours.to_str().unwrap(),
            ],
        );
        let want: Vec<Transition> = written["messages"]
            .as_array()
            .unwrap()
            .iter()
            .map(from_json)
            .collect();
        assert_eq!(want.len(), 40);

        let mut reader = TranscriptReader::open(&path).unwrap();
        let meta = reader.metadata().expect("python wrote mpcnav.run").clone();
        assert_eq!(
            (meta.world.as_str(), meta.seed, meta.eps0),
            ("python-world", 3, 0.5)
        );
        let got: Vec<Transition> = reader.by_ref().map(Result::unwrap).collect();
        assert_eq!(got, want, "{compression}");
        assert!(!reader.report().recovered_from_truncated);
    }

    // And it replays into a run like any recording.
    let path = dir.path().join("python-zstd.mcap");
    let guard = RunFilesGuard::new(RunNamespace::unique("tlpy"));
    let (stop, learner) = fake_learner(guard.namespace(), Box::new(|_| Some((1000, false))));
    let options = ReplayOptions {
        node_name: "replay-python".into(),
        ..ReplayOptions::default()
    };
    let report = transition_log::replay_into_run(guard.namespace(), &[&path], &options).unwrap();
    stop.send(()).unwrap();
    let received = learner.join().unwrap();
    assert_eq!(report.published, 40);
    let (want, _) = TranscriptReader::read_all(&path).unwrap();
    assert_eq!(received.transitions, want);
    // Sources cycle mpc, policy, replay in the Python file, and stay what was recorded.
    let sources: Vec<u8> = received
        .transitions
        .iter()
        .take(3)
        .map(|t| t.source)
        .collect();
    assert_eq!(sources, [0, 1, 2]);
}

#[test]
fn file_we_write_decodes_with_python_mcap_ros2() {
    let Some(python) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    for compression in [ChunkCompression::Zstd, ChunkCompression::Lz4] {
        let path = dir.path().join(format!("ours-{compression:?}.mcap"));
        let options = RecordOptions {
            compression,
            ..small_chunks()
        };
        write_recording(&path, 120, &options);
        let decoded = run_script(&python, &["decode", path.to_str().unwrap()]);
        assert_eq!(
            decoded["schemas"],
            serde_json::json!(["mpcnav_msgs/msg/Transition/ros2msg"])
        );
        assert_eq!(decoded["encodings"], serde_json::json!(["cdr"]));
        let run = &decoded["metadata"]["mpcnav.run"];
        assert_eq!(run["world"], "static");
        assert_eq!(run["schema_version"], "1");
        let messages = decoded["messages"].as_array().unwrap();
        assert_eq!(messages.len(), 120);
        for (i, m) in messages.iter().enumerate() {
            // Python decodes float32 to float (f64) exactly; compare through f32.
            assert_eq!(from_json(m), transition(i as u64), "message {i}");
        }
    }
}
