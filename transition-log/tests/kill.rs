//! A writer process killed with SIGKILL mid-recording leaves a file that reads up to its last
//! complete chunk.
//!
//! The test runs its own binary a second time as the writer (selected by an environment
//! variable), so the child is a real separate process that never gets to finish the file.

mod common;

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{metadata, transition};
use transition_log::{RecordOptions, TranscriptReader, TranscriptWriter};

const CHILD_ENV: &str = "TRANSITION_LOG_KILL_TEST_WRITER";

/// In the child: record forever (until killed), flushing a chunk every 20 ms.
fn run_child_writer(path: PathBuf) -> ! {
    let options = RecordOptions {
        flush_interval_ms: 20,
        chunk_size_bytes: 64 * 1024,
        ..RecordOptions::default()
    };
    let mut writer = TranscriptWriter::create_with(&path, &metadata(), &options).unwrap();
    let start = Instant::now();
    for i in 0.. {
        writer.write(&transition(i)).unwrap();
        if i % 50 == 49 {
            // About 50k transitions/s: a realistic run rate, and a file of modest size.
            std::thread::sleep(Duration::from_millis(1));
            // Should the parent die without killing us, do not write forever.
            if start.elapsed() > Duration::from_secs(30) {
                std::process::abort();
            }
        }
    }
    unreachable!()
}

/// Kills the child writer however the test ends (a failed assertion included).
struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn sigkilled_writer_leaves_a_readable_prefix() {
    if let Some(path) = std::env::var_os(CHILD_ENV) {
        run_child_writer(PathBuf::from(path));
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("killed.mcap");
    let mut child = KillOnDrop(
        Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                "sigkilled_writer_leaves_a_readable_prefix",
                "--nocapture",
            ])
            .env(CHILD_ENV, &path)
            .stdout(Stdio::null())
            .spawn()
            .unwrap(),
    );
    // Let it write several chunks, then kill it mid-write.
    let start = Instant::now();
    while std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0) < 150_000 {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "child wrote too little"
        );
        assert!(
            child.0.try_wait().unwrap().is_none(),
            "child writer exited early"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    child.0.kill().unwrap(); // SIGKILL on Unix: no destructor, no finish
    let status = child.0.wait().unwrap();
    assert!(!status.success());

    let bytes = std::fs::read(&path).unwrap();
    assert_ne!(
        &bytes[bytes.len() - 8..],
        mcap::MAGIC,
        "file must really be unfinished"
    );
    // The strict reader of the mcap crate refuses the file (no footer) ...
    let strict_fails = match mcap::MessageStream::new(&bytes) {
        Err(_) => true,
        Ok(mut stream) => stream.any(|m| m.is_err()),
    };
    assert!(strict_fails);
    // ... ours recovers every complete chunk, in order.
    let mut reader = TranscriptReader::open(&path).unwrap();
    assert_eq!(reader.metadata(), Some(&metadata()));
    let mut count = 0u64;
    for item in reader.by_ref() {
        assert_eq!(item.unwrap(), transition(count), "transition {count}");
        count += 1;
    }
    let report = reader.report();
    assert!(report.recovered_from_truncated);
    assert_eq!(report.messages, count);
    // 150 kB of compressed file hold thousands of transitions.
    assert!(count > 1000, "only {count} recovered");
    eprintln!(
        "recovered {count} transitions from {} bytes; stopped at: {}",
        bytes.len(),
        report.truncation_detail.as_deref().unwrap_or("-")
    );
}
