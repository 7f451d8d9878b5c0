//! Recording and replay throughput, in transitions per second.
//!
//!     cargo bench -p transition-log --bench throughput        (TLOG_BENCH_N=300000 by default)
//!
//! Prints CDR encode/decode alone, recording to a file (per compression, with the file size),
//! reading a file back (decompress + validate + decode: the replay feeder's read path), and an
//! end-to-end replay through iceoryx2 into a draining subscriber that plays the learner.

use std::time::{Duration, Instant};

use shm_types::cleanup::RunFilesGuard;
use shm_types::endpoints::{StatusPublisher, TransitionReceiver};
use shm_types::{ACT_DIM, ActionSource, LearnerStatus, OBS_DIM, RunNamespace, Transition};
use transition_log::{
    ChunkCompression, RecordOptions, ReplayOptions, RunMetadata, TranscriptReader,
    TranscriptWriter, cdr, replay_into_run,
};

/// xorshift64*: random mantissas, the worst case for compression and so an honest one for
/// lidar ranges, which are continuous.
struct Rng(u64);

impl Rng {
    fn unit(&mut self) -> f32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 40) as f32 / (1u64 << 24) as f32
    }
}

fn transitions(n: usize) -> Vec<Transition> {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let mut obs = [0.0f32; OBS_DIM];
    obs.iter_mut().for_each(|x| *x = rng.unit());
    (0..n)
        .map(|i| {
            let mut next = [0.0f32; OBS_DIM];
            next.iter_mut().for_each(|x| *x = rng.unit());
            let action: [f32; ACT_DIM] = [rng.unit() * 2.0 - 1.0, rng.unit() * 2.0 - 1.0];
            let end = i % 400 == 399;
            let t = Transition::new(
                (i % 8) as u32,
                (i / 400) as u64,
                (i % 400) as u32,
                obs,
                action,
                if end { -100.0 } else { 0.0 },
                next,
                end,
                false,
                if (i / 400) % 4 == 0 {
                    ActionSource::Mpc
                } else {
                    ActionSource::Policy
                },
                (i / 1000) as u64,
            );
            obs = next;
            t
        })
        .collect()
}

fn rate(n: usize, d: Duration) -> String {
    format!("{:>12.0} transitions/s", n as f64 / d.as_secs_f64())
}

fn main() {
    let n: usize = std::env::var("TLOG_BENCH_N")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(300_000);
    let data = transitions(n);
    println!("transition-log throughput, {n} transitions (random observation floats)");

    let mut buf = Vec::with_capacity(256);
    let start = Instant::now();
    let mut bytes = 0;
    for t in &data {
        buf.clear();
        cdr::encode_into(t, &mut buf);
        bytes += buf.len();
    }
    println!("cdr encode:                 {}", rate(n, start.elapsed()));
    let encoded = cdr::encode(&data[0]);
    let start = Instant::now();
    for _ in 0..n {
        std::hint::black_box(cdr::decode(std::hint::black_box(&encoded)).unwrap());
    }
    println!("cdr decode:                 {}", rate(n, start.elapsed()));

    let dir = tempfile::tempdir().unwrap();
    let meta = RunMetadata::new("static", 1, "sac", 0.25);
    for compression in [
        ChunkCompression::Zstd,
        ChunkCompression::Lz4,
        ChunkCompression::None,
    ] {
        let path = dir.path().join(format!("{compression:?}.mcap"));
        let options = RecordOptions {
            compression,
            ..RecordOptions::default()
        };
        let start = Instant::now();
        let mut writer = TranscriptWriter::create_with(&path, &meta, &options).unwrap();
        for t in &data {
            writer.write(t).unwrap();
        }
        let summary = writer.finish().unwrap();
        let write_time = start.elapsed();
        let start = Instant::now();
        let mut reader = TranscriptReader::open(&path).unwrap();
        let mut count = 0;
        for t in reader.by_ref() {
            std::hint::black_box(t.unwrap());
            count += 1;
        }
        let read_time = start.elapsed();
        assert_eq!(count, n);
        // Per transition on disk: its share of the compressed chunk (CDR plus a 31 B message
        // record header) and a 16 B message-index entry, which MCAP keeps uncompressed.
        println!(
            "{:<5} record: {}   read+decode: {}   file {:.1} MB = {:.0} B/transition (CDR {} B)",
            format!("{compression:?}").to_lowercase(),
            rate(n, write_time),
            rate(n, read_time),
            summary.bytes as f64 / 1e6,
            summary.bytes as f64 / n as f64,
            bytes / n
        );
    }

    let path = dir.path().join("Zstd.mcap");
    let (published, received, elapsed) = replay_end_to_end(&path);
    println!(
        "replay via iceoryx2 (prefill window 2048): {}   ({published} published, {received} received)",
        rate(published as usize, elapsed)
    );
}

/// Replays `path` into a thread that drains the transition service and publishes a status
/// after every look, as the learner's ingest loop does.
fn replay_end_to_end(path: &std::path::Path) -> (u64, u64, Duration) {
    let guard = RunFilesGuard::new(RunNamespace::unique("tlbench"));
    let ns = guard.namespace().clone();
    let (stop_tx, stop_rx) = std::sync::mpsc::channel::<()>();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<()>();
    let drain_ns = ns.clone();
    let drain = std::thread::spawn(move || {
        let node = drain_ns.node("bench-learner").unwrap();
        let sub = TransitionReceiver::open(&drain_ns, &node).unwrap();
        let status = StatusPublisher::open(&drain_ns, &node).unwrap();
        ready_tx.send(()).unwrap();
        let mut received = 0u64;
        while stop_rx.try_recv().is_err() {
            let _ = sub
                .wake_event()
                .timed_wait(|_| {}, Duration::from_millis(1));
            while let Some(sample) = sub.receive().unwrap() {
                std::hint::black_box(&*sample);
                received += 1;
            }
            let mut s = LearnerStatus::default();
            s.published_unix_ns = transition_log::unix_now_ns();
            s.transitions_accepted = received;
            status.publish(&s).unwrap();
        }
        received
    });
    ready_rx.recv().unwrap();
    let options = ReplayOptions {
        ignore_allowance: true,
        ..ReplayOptions::default()
    };
    let report = replay_into_run(&ns, &[path], &options).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    stop_tx.send(()).unwrap();
    let received = drain.join().unwrap();
    (report.published, received, report.elapsed)
}
