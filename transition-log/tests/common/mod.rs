//! Helpers shared by the integration tests: deterministic transitions and small recordings.
#![allow(dead_code)] // each test binary uses a different subset

pub mod learner;

use std::path::Path;

use shm_types::{ACT_DIM, ActionSource, OBS_DIM, Transition};
use transition_log::{RecordOptions, RunMetadata, TranscriptWriter};

/// Transition number `i` of a synthetic run: every field depends on `i`, so a reordered,
/// dropped or altered transition shows up in an equality check.
pub fn transition(i: u64) -> Transition {
    let mut observation = [0.0f32; OBS_DIM];
    let mut next_observation = [0.0f32; OBS_DIM];
    for k in 0..OBS_DIM {
        observation[k] = ((i * 31 + k as u64) % 97) as f32 / 97.0;
        next_observation[k] = ((i * 17 + 3 * k as u64) % 89) as f32 / -89.0;
    }
    let action: [f32; ACT_DIM] = [((i % 21) as f32 - 10.0) / 10.0, (i as f32 * 0.37).sin()];
    let source = match i % 3 {
        0 => ActionSource::Mpc,
        1 => ActionSource::Policy,
        _ => ActionSource::Replay,
    };
    Transition::new(
        (i % 5) as u32,
        i / 100,
        (i % 100) as u32,
        observation,
        action,
        [0.0, 100.0, -100.0][(i % 7 % 3) as usize],
        next_observation,
        i % 11 == 10,
        i % 13 == 12,
        source,
        i / 50 + (1 << 40),
    )
}

pub fn metadata() -> RunMetadata {
    let mut meta = RunMetadata::new("static", 7, "sac", 0.25);
    meta.created_unix_ns = 1_797_084_656_000_000_000; // fixed, so two calls compare equal
    meta.extra.insert("note".into(), "integration test".into());
    meta
}

/// Writes transitions `0..n` and finishes the file.
pub fn write_recording(path: &Path, n: u64, options: &RecordOptions) {
    let mut writer = TranscriptWriter::create_with(path, &metadata(), options).unwrap();
    for i in 0..n {
        writer.write(&transition(i)).unwrap();
    }
    let summary = writer.finish().unwrap();
    assert_eq!(summary.messages, n);
}

/// Options with small chunks, so a small file has many chunks.
pub fn small_chunks() -> RecordOptions {
    RecordOptions {
        chunk_size_bytes: 4096,
        flush_interval_ms: 0,
        ..RecordOptions::default()
    }
}
