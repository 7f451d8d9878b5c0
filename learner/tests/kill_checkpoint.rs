//! A `kill -9` in the middle of a checkpoint write leaves the previous checkpoint usable: a real
//! process writes ~70 MB checkpoints back to back and is killed at random moments.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use learner::checkpoint::{self, ResumeOverrides};
use rand::{Rng, SeedableRng};

const FILL: u32 = 300_000;

#[test]
fn kill_9_during_a_checkpoint_write_keeps_the_previous_one() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let mut killed_mid_write = 0;
    for round in 0..4 {
        let mut child = Command::new(env!("CARGO_BIN_EXE_learner-test-helper"))
            .args(["checkpoint-loop", "--fill", &FILL.to_string(), "--run-dir"])
            .arg(dir.path())
            .stdout(Stdio::piped())
            .stdin(Stdio::null())
            .spawn()
            .unwrap();
        // Wait until this writer has completed one checkpoint, then kill it at a random point
        // of a following write.
        let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
        let first = lines.next().expect("helper wrote nothing").unwrap();
        assert!(first.starts_with("written "), "{first}");
        std::thread::sleep(Duration::from_millis(rng.random_range(0..400)));
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();

        let root = dir.path().join("checkpoints");
        let partial = std::fs::read_dir(&root)
            .unwrap()
            .flatten()
            .any(|e| e.file_name().to_string_lossy().starts_with(".tmp-"));
        killed_mid_write += usize::from(partial);

        // Whatever moment the kill hit, the newest complete checkpoint loads and is whole.
        let trainer = checkpoint::resume(dir.path(), &ResumeOverrides::default())
            .unwrap_or_else(|e| panic!("round {round}: newest checkpoint unusable: {e:#}"));
        assert_eq!(trainer.replay.len(), FILL as usize);
        let last = trainer.replay.get(FILL as usize - 1).unwrap();
        assert_eq!(last.reward, (FILL - 1) as f32);
        assert!(trainer.updates >= 1);
    }
    // A kill that never lands inside a write would prove nothing.
    assert!(
        killed_mid_write >= 1,
        "no kill landed inside a checkpoint write"
    );
}
