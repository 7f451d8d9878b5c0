//! The learner as a real process with real fake-actor processes over iceoryx2: the rate limiter
//! holds the update-to-data ratio with 1 and 4 actors, invalid transitions are counted and kept
//! out of the buffer, SIGTERM / a Stop command end the run with a final checkpoint, and a
//! checkpoint that cannot be written costs only itself.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use learner::checkpoint::{self, ResumeOverrides};
use shm_types::endpoints::{ControlPublisher, StatusReceiver};
use shm_types::{ControlCommand, RunNamespace};

const LEARNING_STARTS: u64 = 200;
const LEAD: u64 = 16;

fn write_config(dir: &Path, extra: &str) -> std::path::PathBuf {
    let path = dir.join("learner.toml");
    std::fs::write(
        &path,
        format!(
            "replay_capacity = 20000\nbatch_size = 32\nlearning_starts = {LEARNING_STARTS}\n\
             allowance_lead = {LEAD}\ncurve_every_updates = 50\nbroadcast_every_updates = 100\n\
             checkpoint_every_updates = 0\n{extra}"
        ),
    )
    .unwrap();
    path
}

/// A learner on `run_dir`; with `--resume` among `args` it takes its config from the
/// checkpoint (the learner refuses `--config` then), else from `config`.
fn spawn_learner(ns: &RunNamespace, run_dir: &Path, config: &Path, args: &[&str]) -> Proc {
    let mut command = Command::new(env!("CARGO_BIN_EXE_learner"));
    command
        .args(["--run", ns.prefix(), "--run-dir"])
        .arg(run_dir);
    if !args.contains(&"--resume") {
        command.arg("--config").arg(config);
    }
    command
        .args(args)
        .env(
            "RUST_LOG",
            std::env::var("LEARNER_TEST_LOG").unwrap_or_else(|_| "warn".into()),
        )
        .stdin(Stdio::null())
        .stderr(std::fs::File::create(run_dir.join("learner.stderr")).unwrap())
        .spawn()
        .map(Proc)
        .expect("spawn learner")
}

fn spawn_actor(ns: &RunNamespace, id: u32, transitions: u64, bad_every: u64) -> Proc {
    Command::new(env!("CARGO_BIN_EXE_learner-test-helper"))
        .args(["actor", "--run", ns.prefix()])
        .args([
            "--actor-id",
            &id.to_string(),
            "--transitions",
            &transitions.to_string(),
        ])
        .args(["--bad-every", &bad_every.to_string()])
        .stdin(Stdio::null())
        .spawn()
        .map(Proc)
        .expect("spawn fake actor")
}

/// A child process that a failing test does not leave behind: killed when dropped (an
/// orphan would keep the test harness's output pipe open and hang `cargo test`).
struct Proc(Child);

impl std::ops::Deref for Proc {
    type Target = Child;
    fn deref(&self) -> &Child {
        &self.0
    }
}

impl std::ops::DerefMut for Proc {
    fn deref_mut(&mut self) -> &mut Child {
        &mut self.0
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

fn sigterm(child: &Child) {
    let ok = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
}

fn wait(child: &mut Child, limit: Duration, what: &str) -> std::process::ExitStatus {
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what} did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Runs `actors` fake actors against one learner that stops after the updates their data
/// allows; checks the ratio along the learning curve and returns the final checkpoint state.
fn ratio_run(
    actors: u32,
    per_actor: u64,
    bad_every: u64,
) -> (checkpoint::CheckpointState, learner::Trainer) {
    let ns = RunNamespace::unique("lrnratio");
    let dir = tempfile::tempdir().unwrap();
    let bad_per_actor = per_actor.checked_div(bad_every).unwrap_or(0);
    let valid = u64::from(actors) * (per_actor - bad_per_actor);
    let total_updates = valid - LEARNING_STARTS;
    let config = write_config(dir.path(), &format!("total_updates = {total_updates}\n"));
    let mut learner = spawn_learner(&ns, dir.path(), &config, &[]);
    let mut children: Vec<Proc> = (0..actors)
        .map(|id| spawn_actor(&ns, id, per_actor, bad_every))
        .collect();
    let status = wait(&mut learner, Duration::from_secs(240), "learner");
    for (id, c) in children.iter_mut().enumerate() {
        let s = wait(c, Duration::from_secs(10), "fake actor");
        assert!(s.success(), "fake actor {id} exited with {s}");
    }
    ns.remove_files().unwrap();
    assert!(status.success(), "learner exited with {status}");

    let ckpt = checkpoint::locate(dir.path()).unwrap();
    let state = checkpoint::read_state(&ckpt).unwrap();
    assert_eq!(state.updates, total_updates);
    // Along the curve the learner never runs ahead of its data, and the actors never run more
    // than their lead ahead of the learner: within 10 % once past the first 500 transitions.
    let mut checked = 0;
    for p in &state.curves {
        let data = p.accepted - LEARNING_STARTS;
        assert!(p.updates <= data, "learner ahead of the ratio: {p:?}");
        assert!(
            data <= p.updates + u64::from(actors) * LEAD + 1,
            "actors ran past the allowance: {p:?}"
        );
        if data >= 500 {
            let ratio = p.updates as f64 / data as f64;
            assert!((0.9..=1.0).contains(&ratio), "ratio {ratio} at {p:?}");
            checked += 1;
        }
    }
    assert!(checked >= 10, "too few curve points checked ({checked})");
    let trainer = checkpoint::resume(&ckpt, &ResumeOverrides::default()).unwrap();
    (state, trainer)
}

#[test]
fn ratio_holds_with_one_actor_and_bad_transitions_are_counted_not_stored() {
    let (state, trainer) = ratio_run(1, 1_500, 10);
    assert_eq!(state.ingest.rejected(), 150);
    assert_eq!(
        state.ingest.rejected_by_reason[0], 150,
        "all rejections are NaN rewards"
    );
    assert_eq!(state.ingest.accepted, 1_350);
    assert_eq!(trainer.replay.len(), 1_350);
    for i in 0..trainer.replay.len() {
        assert!(trainer.replay.get(i).unwrap().reward.is_finite());
    }
    // Episodes of 50 steps, alternating MPC and policy: both sources arrived.
    assert!(state.ingest.accepted_mpc > 0 && state.ingest.accepted_policy > 0);
    assert_eq!(state.ingest.episodes_seen[0], 30);
}

#[test]
fn ratio_holds_with_four_actors() {
    let (state, _) = ratio_run(4, 1_000, 0);
    assert_eq!(state.ingest.accepted, 4_000);
    assert!(state.ingest.episodes_seen[..4].iter().all(|&e| e == 20));
}

#[test]
fn sigterm_and_stop_command_end_the_run_with_a_checkpoint() {
    for how in ["sigterm", "stop"] {
        let ns = RunNamespace::unique("lrnstop");
        let dir = tempfile::tempdir().unwrap();
        let config = write_config(dir.path(), "");
        let mut learner = spawn_learner(&ns, dir.path(), &config, &[]);
        let mut actor = spawn_actor(&ns, 0, 600, 0);
        assert!(wait(&mut actor, Duration::from_secs(60), "fake actor").success());
        // The launcher side lives until the learner exits: a dropped publisher takes its
        // undelivered samples with it.
        let node = ns.node("test-launcher").unwrap();
        let mut control = ControlPublisher::open(&ns, &node).unwrap();
        if how == "sigterm" {
            sigterm(&learner);
        } else {
            control.send(ControlCommand::Stop).unwrap();
        }
        let status = wait(&mut learner, Duration::from_secs(60), "learner");
        drop((control, node));
        ns.remove_files().unwrap();
        assert!(status.success(), "{how}: learner exited with {status}");
        let state = checkpoint::read_state(&checkpoint::locate(dir.path()).unwrap()).unwrap();
        assert_eq!(state.ingest.accepted, 600, "{how}");
        // The actor's last send needed an allowance of 600: updates >= 600 - starts - lead.
        assert!(
            state.updates >= 600 - LEARNING_STARTS - LEAD && state.updates <= 400,
            "{how}: {}",
            state.updates
        );
        assert!(dir.path().join("curves.csv").is_file());
    }
}

#[test]
fn checkpoints_also_come_by_wall_time_so_a_kill_9_loses_at_most_that_window() {
    for every_s in [0.0, 1.0] {
        let ns = RunNamespace::unique("lrntime");
        let dir = tempfile::tempdir().unwrap();
        let config = write_config(dir.path(), &format!("checkpoint_every_s = {every_s}\n"));
        let mut learner = spawn_learner(&ns, dir.path(), &config, &[]);
        let mut actor = spawn_actor(&ns, 0, 600, 0);
        assert!(wait(&mut actor, Duration::from_secs(60), "fake actor").success());
        // Longer than the interval after the last transition, then no chance of a final one.
        std::thread::sleep(Duration::from_millis(2500));
        learner.kill().unwrap();
        let _ = learner.wait();
        ns.remove_files().unwrap();
        let newest = checkpoint::locate(dir.path());
        if every_s == 0.0 {
            // Update-count checkpoints are off here, so only time could have written one.
            assert!(newest.is_err(), "a checkpoint without a timer: {newest:?}");
        } else {
            let state = checkpoint::read_state(&newest.unwrap()).unwrap();
            assert_eq!(
                state.ingest.accepted, 600,
                "the timed checkpoint missed transitions"
            );
        }
    }
}

#[test]
fn a_checkpoint_that_cannot_be_written_costs_that_checkpoint_not_the_run() {
    let ns = RunNamespace::unique("lrnckfail");
    let dir = tempfile::tempdir().unwrap();
    let config = write_config(dir.path(), "checkpoint_every_s = 0.5\n");
    let mut learner = spawn_learner(&ns, dir.path(), &config, &[]);
    let mut actor = spawn_actor(&ns, 0, 300, 0);
    assert!(wait(&mut actor, Duration::from_secs(60), "fake actor").success());
    let checkpoints = dir.path().join("checkpoints");
    let deadline = Instant::now() + Duration::from_secs(30);
    let first = loop {
        if let Ok(found) = checkpoint::locate(dir.path())
            && checkpoint::read_state(&found).unwrap().ingest.accepted == 300
        {
            break found;
        }
        assert!(
            Instant::now() < deadline,
            "no timed checkpoint of 300 transitions"
        );
        std::thread::sleep(Duration::from_millis(50));
    };

    // The checkpoint directory becomes a file: every write fails with a real filesystem error
    // (as root, which CI may be, permissions would not stop the learner).
    let kept = dir.path().join("checkpoints.kept");
    std::fs::rename(&checkpoints, &kept).unwrap();
    std::fs::write(&checkpoints, b"not a directory").unwrap();
    let mut actor = spawn_actor(&ns, 1, 300, 0);
    assert!(wait(&mut actor, Duration::from_secs(60), "second fake actor").success());
    // A timed checkpoint comes every 0.5 s while there is progress: wait for its error, then
    // as long again, and the learner must still be running.
    let stderr = dir.path().join("learner.stderr");
    let deadline = Instant::now() + Duration::from_secs(30);
    while !std::fs::read_to_string(&stderr)
        .unwrap()
        .contains("checkpoint failed")
    {
        assert!(
            learner.try_wait().unwrap().is_none(),
            "the learner stopped when a checkpoint failed: {}",
            std::fs::read_to_string(&stderr).unwrap()
        );
        assert!(
            Instant::now() < deadline,
            "no error for the failed checkpoint"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(1000));
    assert!(
        learner.try_wait().unwrap().is_none(),
        "the learner stopped when a checkpoint failed"
    );
    let log = std::fs::read_to_string(&stderr).unwrap();
    let failures: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("checkpoint failed"))
        .collect();
    assert!(
        !failures.is_empty(),
        "no error for the failed checkpoint: {log}"
    );
    assert!(
        failures
            .iter()
            .all(|l| l.contains(&*checkpoints.to_string_lossy())),
        "the error does not name the directory: {failures:?}"
    );

    // Put the directory back: the checkpoint written before the failures is whole, and the
    // final one holds every transition, those accepted while no checkpoint could be written.
    std::fs::remove_file(&checkpoints).unwrap();
    std::fs::rename(&kept, &checkpoints).unwrap();
    let first = checkpoints.join(first.file_name().unwrap());
    assert_eq!(checkpoint::read_state(&first).unwrap().ingest.accepted, 300);
    sigterm(&learner);
    assert!(wait(&mut learner, Duration::from_secs(60), "learner").success());
    ns.remove_files().unwrap();
    let last = checkpoint::locate(dir.path()).unwrap();
    assert_eq!(checkpoint::read_state(&last).unwrap().ingest.accepted, 600);
}

/// Sends `transitions` from a fake actor to a learner started with `args` on `run_dir`, waits
/// past the log's flush interval and kills the learner with SIGKILL.
fn feed_and_kill_9(run_dir: &Path, config: &Path, args: &[&str], actor_id: u32, transitions: u64) {
    let ns = RunNamespace::unique("lrnwal");
    let mut learner = spawn_learner(&ns, run_dir, config, args);
    let mut actor = spawn_actor(&ns, actor_id, transitions, 0);
    let sent = wait(&mut actor, Duration::from_secs(60), "fake actor");
    let log = std::fs::read_to_string(run_dir.join("learner.stderr")).unwrap_or_default();
    assert!(sent.success(), "fake actor failed; learner: {log}");
    std::thread::sleep(Duration::from_millis(800));
    learner.kill().unwrap();
    let _ = learner.wait();
    ns.remove_files().unwrap();
}

/// Starts a learner with `args` on `run_dir`, stops it with SIGTERM (a final checkpoint) and
/// returns how many transitions that checkpoint's buffer holds.
fn restart_and_count(run_dir: &Path, config: &Path, args: &[&str]) -> (u64, u64) {
    let ns = RunNamespace::unique("lrnwal");
    let node = ns.node("test-observer").unwrap();
    let status = StatusReceiver::open(&ns, &node).unwrap();
    let mut learner = spawn_learner(&ns, run_dir, config, args);
    // The first status comes after the learner took what the log holds (and after it can
    // take a signal): a slow start on a loaded machine must not meet SIGTERM half-way.
    let deadline = Instant::now() + Duration::from_secs(60);
    while status.receive().unwrap().is_none() {
        assert!(Instant::now() < deadline, "the learner published no status");
        std::thread::sleep(Duration::from_millis(20));
    }
    sigterm(&learner);
    assert!(wait(&mut learner, Duration::from_secs(60), "learner").success());
    drop((status, node));
    ns.remove_files().unwrap();
    let newest = checkpoint::locate(run_dir).unwrap();
    let state = checkpoint::read_state(&newest).unwrap();
    let trainer = checkpoint::resume(&newest, &ResumeOverrides::default()).unwrap();
    (state.ingest.accepted, trainer.replay.len() as u64)
}

#[test]
fn a_learner_killed_with_sigkill_comes_back_with_every_transition_its_log_flushed() {
    for flush_ms in [200, 0] {
        let dir = tempfile::tempdir().unwrap();
        // No timed or update-count checkpoints: only the log can carry the transitions.
        let config = write_config(
            dir.path(),
            &format!("checkpoint_every_s = 0\nwal_flush_interval_ms = {flush_ms}\n"),
        );
        let wal = dir.path().join("wal");
        // Killed before any checkpoint existed: the next learner starts fresh, from the log.
        feed_and_kill_9(dir.path(), &config, &[], 0, 600);
        assert!(checkpoint::locate(dir.path()).is_err());
        let (accepted, buffered) = restart_and_count(dir.path(), &config, &[]);
        let expect = if flush_ms > 0 { 600 } else { 0 };
        assert_eq!(
            (accepted, buffered),
            (expect, expect),
            "flush {flush_ms} ms"
        );
        // The final checkpoint covers the log: nothing of it is left.
        let left = std::fs::read_dir(&wal).map_or(0, |d| d.count());
        assert_eq!(
            left, 0,
            "flush {flush_ms} ms: log segments after a final checkpoint"
        );

        // Killed after a checkpoint: the resumed learner takes the checkpoint and the log.
        let resume = ["--resume", dir.path().to_str().unwrap()];
        feed_and_kill_9(dir.path(), &config, &resume, 1, 300);
        let (accepted, buffered) = restart_and_count(dir.path(), &config, &resume);
        let expect = if flush_ms > 0 { 900 } else { 0 };
        assert_eq!(
            (accepted, buffered),
            (expect, expect),
            "flush {flush_ms} ms"
        );
    }
}
