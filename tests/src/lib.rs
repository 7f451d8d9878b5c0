//! Helpers for the end-to-end tests: they start the real binaries of the workspace (built by
//! `make test` before the tests run) and read what a run leaves in its run directory.
//!
//! Every helper has a deadline: a test fails with a message instead of hanging. Each test works
//! in its own scratch directory under the system's temp dir, removed when the test ends; with
//! `MPCNAV_TEST_KEEP=1` a failed test keeps it (its run directories with every process's log)
//! and says where.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// The directory of the workspace's binaries: the test executable lives in `<target>/<profile>/deps`.
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("<target>/<profile>/deps layout")
        .to_path_buf();
    for bin in ["launcher", "actor", "learner", "mpc-expert", "gateway"] {
        assert!(
            dir.join(bin).is_file(),
            "{} is missing: build the binaries first in this test's profile (`make test` does: cargo build --release --workspace --bins)",
            dir.join(bin).display()
        );
    }
    dir
}

/// Fails the test if run `prefix` left files in `/dev/shm` or the iceoryx2 root.
pub fn assert_no_files_left(prefix: &str) {
    let left = shm_types::cleanup::leftover_files(prefix, Path::new("/tmp/iceoryx2"));
    assert!(left.is_empty(), "run {prefix} left files behind: {left:?}");
}

/// The Python of the test environment that `python/setup-test-env.sh` creates (`make test`
/// first of all; `$MPCNAV_PY_TEST` points elsewhere): the independent readers of what mpcnav
/// writes for TensorBoard and Foxglove run in it.
pub fn py_test_python() -> PathBuf {
    let venv = std::env::var_os("MPCNAV_PY_TEST")
        .map(PathBuf::from)
        .or_else(|| {
            let cache = std::env::var_os("MPCNAV_CACHE")
                .map(PathBuf::from)
                .or_else(|| {
                    std::env::var_os("XDG_CACHE_HOME").map(|c| PathBuf::from(c).join("mpcnav"))
                })
                .or_else(|| {
                    std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/mpcnav"))
                })?;
            Some(cache.join("py-test"))
        })
        .expect("neither MPCNAV_PY_TEST nor HOME is set: no Python test environment");
    venv.join("bin/python")
}

/// Runs a reader script of the repository (`path` from the workspace root) in the Python test
/// environment and parses the JSON it prints.
fn python_reader(script: &str, args: &[&std::ffi::OsStr]) -> serde_json::Value {
    let python = py_test_python();
    let script = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(script);
    let out = Command::new(&python)
        .arg(&script)
        .args(args)
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run {} ({e}): run python/setup-test-env.sh (make test does)",
                python.display()
            )
        });
    assert!(
        out.status.success(),
        "{script:?} {args:?} failed (is {} set up? run python/setup-test-env.sh): {}",
        python.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("the reader prints JSON")
}

/// The scalar series TensorBoard's own reader finds under `logdir`, as
/// `{run: {tag: [[step, value], ...]}}` (`tensorboard-events/tools/read_tensorboard.py`).
pub fn tensorboard_scalars(logdir: &Path) -> serde_json::Value {
    python_reader(
        "tensorboard-events/tools/read_tensorboard.py",
        &[logdir.as_os_str()],
    )
}

/// A Foxglove scene MCAP as the official `mcap` reader decodes it with the schemas the file
/// carries (`foxglove-scene/tools/read_scene.py`): `{"channels": {topic: {schema, count,
/// ...}}, "messages": {topic: [[log_time_ns, message], ...]}}`. Every channel is counted;
/// only the messages of `topics` are decoded (all when empty): decoding every lidar scan and
/// scene update of a 70-goal evaluation takes the Python reader minutes and prints ~70 MB of
/// JSON.
pub fn read_scene(mcap: &Path, topics: &[&str]) -> serde_json::Value {
    let topics = format!("--topics={}", topics.join(","));
    python_reader(
        "foxglove-scene/tools/read_scene.py",
        &[mcap.as_os_str(), topics.as_ref()],
    )
}

/// The `[step, value]` points of one series of [`tensorboard_scalars`]'s answer.
pub fn series(points: &serde_json::Value) -> Vec<(u64, f64)> {
    points
        .as_array()
        .unwrap_or_else(|| panic!("not a series: {points}"))
        .iter()
        .map(|p| (p[0].as_u64().unwrap(), p[1].as_f64().unwrap()))
        .collect()
}

/// Runs that share two cores must not overlap, or their timing assumptions break.
pub fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|poison| poison.into_inner())
}

/// A fresh scratch directory, removed when dropped.
pub struct Scratch(pub PathBuf);

impl Scratch {
    pub fn new(tag: &str) -> Self {
        let dir = std::env::temp_dir().join(format!(
            "mpcnav-e2e-{tag}-{}-{}",
            std::process::id(),
            Instant::now().elapsed().as_nanos()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("scratch dir");
        Self(dir)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if std::thread::panicking() && std::env::var_os("MPCNAV_TEST_KEEP").is_some() {
            eprintln!("kept the failed test's files: {}", self.0.display());
            return;
        }
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A launcher started by a test, with its stdout lines collected on a thread.
pub struct Launcher {
    pub child: Child,
    lines: Receiver<String>,
    pub stdout: Vec<String>,
    /// Where the launcher's stderr (progress and log lines) goes.
    pub stderr_log: PathBuf,
}

impl Launcher {
    /// Starts `launcher --config run_file` with `args`.
    pub fn start(run_file: &Path, args: &[&str]) -> Self {
        let mut all = vec!["--config", run_file.to_str().expect("utf-8 path")];
        all.extend_from_slice(args);
        Self::start_with(&all)
    }

    /// Starts `launcher` with exactly `args`.
    pub fn start_with(args: &[&str]) -> Self {
        let bins = bin_dir();
        static STARTED: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = STARTED.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        let stderr_log = std::env::temp_dir().join(format!(
            "mpcnav-e2e-launcher-{}-{n}.log",
            std::process::id()
        ));
        let mut child = Command::new(bins.join("launcher"))
            .args(args)
            .env("MPCNAV_BIN_DIR", &bins)
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            // Progress lines go to stderr every second: into a file, named in failure messages.
            .stderr(Stdio::from(
                std::fs::File::create(&stderr_log).expect("launcher stderr log"),
            ))
            .spawn()
            .expect("start launcher");
        let lines = collect_lines(child.stdout.take().expect("stdout"));
        Self {
            child,
            lines,
            stdout: Vec::new(),
            stderr_log,
        }
    }

    /// Waits for a stdout line containing `needle`; returns it.
    pub fn wait_line(&mut self, needle: &str, timeout: Duration) -> String {
        let deadline = Instant::now() + timeout;
        if let Some(l) = self.stdout.iter().find(|l| l.contains(needle)) {
            return l.clone();
        }
        while let Some(left) = deadline.checked_duration_since(Instant::now()) {
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    self.stdout.push(line.clone());
                    if line.contains(needle) {
                        return line;
                    }
                }
                Err(_) => break,
            }
        }
        panic!(
            "launcher printed no line with {needle:?} within {timeout:?}; stdout so far: {:#?}",
            self.stdout
        );
    }

    /// The run prefix the launcher printed (`run <prefix>`).
    pub fn prefix(&mut self) -> String {
        let line = self.wait_line("run mpcnav_", Duration::from_secs(30));
        line.trim_start_matches("run ").trim().to_string()
    }

    /// The run directory the launcher printed.
    pub fn run_dir(&mut self) -> PathBuf {
        let line = self.wait_line("directory:", Duration::from_secs(30));
        PathBuf::from(line.split("directory:").nth(1).unwrap().trim())
    }

    /// Waits for the launcher to exit; returns its exit code (None: killed by a signal).
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<i32> {
        self.wait_exit_with_cpu(timeout).0
    }

    /// [`Self::wait_exit`], and the CPU seconds (user + system) the kernel counted for the
    /// launcher and every process it reaped: a measurement independent of the launcher's own.
    pub fn wait_exit_with_cpu(&mut self, timeout: Duration) -> (Option<i32>, f64) {
        let deadline = Instant::now() + timeout;
        let pid = self.child.id() as libc::pid_t;
        loop {
            let mut status = 0;
            // SAFETY: wait4(2) on our own unreaped child; writes a status and a rusage we own.
            let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
            let r = unsafe { libc::wait4(pid, &mut status, libc::WNOHANG, &mut usage) };
            assert!(r >= 0, "wait4: {}", std::io::Error::last_os_error());
            if r == pid {
                while let Ok(line) = self.lines.recv_timeout(Duration::from_millis(200)) {
                    self.stdout.push(line);
                }
                let seconds = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
                let cpu_s = seconds(usage.ru_utime) + seconds(usage.ru_stime);
                let code = libc::WIFEXITED(status).then(|| libc::WEXITSTATUS(status));
                return (code, cpu_s);
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                panic!(
                    "launcher did not exit within {timeout:?}; stdout: {:#?}",
                    self.stdout
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    pub fn signal(&self, signal: i32) {
        // SAFETY: kill(2) on our own child.
        unsafe {
            libc::kill(self.child.id() as libc::pid_t, signal);
        }
    }
}

impl Drop for Launcher {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            self.signal(libc::SIGINT);
            std::thread::sleep(Duration::from_millis(200));
            self.signal(libc::SIGINT);
            let _ = self.child.wait();
        }
    }
}

fn collect_lines(stdout: ChildStdout) -> Receiver<String> {
    let (tx, rx) = channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

/// Waits up to `timeout` for `child` to exit on its own; kills it and fails the test with
/// `what` if it does not.
pub fn wait_child(child: &mut Child, timeout: Duration, what: &str) -> std::process::ExitStatus {
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().expect("poll a child") {
            return status;
        }
        if start.elapsed() > timeout {
            let _ = child.kill();
            panic!("{what} did not exit within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Pids of processes whose command line contains every one of `parts`.
pub fn pids_with_args(parts: &[&str]) -> Vec<u32> {
    let mut pids = Vec::new();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return pids;
    };
    for entry in entries.flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<String> = cmdline
            .split(|b| *b == 0)
            .map(|a| String::from_utf8_lossy(a).to_string())
            .collect();
        let joined = args.join(" ");
        if parts.iter().all(|p| joined.contains(p)) {
            pids.push(pid);
        }
    }
    pids
}

/// Sends SIGKILL to `pid`.
pub fn kill9(pid: u32) {
    signal_pid(pid, libc::SIGKILL);
}

/// Sends `signal` to a process of the run (its pid read from /proc by the caller).
pub fn signal_pid(pid: u32, signal: i32) {
    // SAFETY: kill(2) has no memory effects in this process.
    unsafe {
        libc::kill(pid as libc::pid_t, signal);
    }
}

/// Rows of a CSV file written by the launcher, as header-keyed maps.
pub fn read_csv(path: &Path) -> Vec<std::collections::HashMap<String, String>> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let mut lines = text.lines();
    let Some(header) = lines.next() else {
        return Vec::new();
    };
    let keys: Vec<&str> = header.split(',').collect();
    lines
        .map(|l| {
            keys.iter()
                .zip(l.split(','))
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect()
        })
        .collect()
}

/// Polls `cond` every 100 ms until it holds or `timeout` passes.
pub fn wait_until(timeout: Duration, what: &str, cond: impl FnMut() -> bool) {
    wait_until_explained(timeout, what, cond, String::new);
}

/// As [`wait_until`], and on a timeout the failure also says what `state` describes then (what
/// the run did instead), so a timeout in CI can be understood without rerunning it.
pub fn wait_until_explained(
    timeout: Duration,
    what: &str,
    mut cond: impl FnMut() -> bool,
    state: impl FnOnce() -> String,
) {
    let deadline = Instant::now() + timeout;
    while !cond() {
        if Instant::now() >= deadline {
            panic!(
                "timed out after {timeout:?} waiting for {what}\n{}",
                state()
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The learner's batch in the end-to-end runs: a quarter of the paper's 256. These runs test
/// what the processes do (transitions, restarts, checkpoints, evaluations), not how well the
/// policy learns (the learner's own tests do), and at 256 the learner's updates pace them on
/// two cores: the actors wait for the update allowance.
pub const TEST_BATCH_SIZE: usize = 64;

/// A run file for short test runs: small budget, early learning and frequent broadcasts.
pub fn write_run_file(dir: &Path, steps: u64, actors: u32, experts: u32, eps0: f64) -> PathBuf {
    write_run_file_with(dir, steps, actors, experts, eps0, "")
}

/// The newest complete checkpoint of `run_dir`'s learner (`ckpt-<updates, zero-padded>-...`, so
/// the names sort by age; one still being written is a hidden `.tmp-` directory).
pub fn newest_checkpoint(run_dir: &Path) -> PathBuf {
    let checkpoints = run_dir.join("learner").join("checkpoints");
    std::fs::read_dir(&checkpoints)
        .unwrap_or_else(|e| panic!("{}: {e}", checkpoints.display()))
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with("ckpt-"))
        })
        .max()
        .unwrap_or_else(|| panic!("no checkpoint in {}", checkpoints.display()))
}

/// The learner's `state.json` in checkpoint `dir`: its whole configuration (defaults
/// included) under `config`, its counters under `ingest`.
pub fn checkpoint_state(dir: &Path) -> serde_json::Value {
    let path = dir.join("state.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The rows of `run_dir/cpu.csv`, after checking that they add up to what the kernel counted
/// for the launcher and everything it reaped (`kernel_total_s`, from
/// [`Launcher::wait_exit_with_cpu`]): the launcher reads each child's time when it reaps it,
/// the kernel sums the same times into the launcher's when the test reaps that.
pub fn cpu_table(
    run_dir: &Path,
    kernel_total_s: f64,
) -> Vec<std::collections::HashMap<String, String>> {
    let rows = read_csv(&run_dir.join("cpu.csv"));
    let table_total_s: f64 = rows
        .iter()
        .map(|r| r["cpu_s"].parse::<f64>().unwrap())
        .sum();
    assert!(
        (table_total_s - kernel_total_s).abs() <= 0.05 + 0.02 * kernel_total_s,
        "{}: the rows add up to {table_total_s:.3} s, the kernel counted {kernel_total_s:.3} s",
        run_dir.join("cpu.csv").display()
    );
    rows
}

/// [`write_run_file`] with a decaying MPC rate (eps_n = eps0 * 0.5^(n / 4)), so that an
/// actor's schedule that starts over shows in the episodes' `mpc_rate`.
pub fn write_decaying_run_file(
    dir: &Path,
    steps: u64,
    actors: u32,
    experts: u32,
    eps0: f64,
) -> PathBuf {
    let path = write_run_file(dir, steps, actors, experts, eps0);
    let text = std::fs::read_to_string(&path).expect("read run file");
    assert!(
        text.contains("eps_decay = 1.0"),
        "the run file changed: {text}"
    );
    std::fs::write(&path, text.replace("eps_decay = 1.0", "eps_decay = 0.5"))
        .expect("write run file");
    path
}

/// [`write_run_file`] with `actor_keys` added (TOML lines of the `[actor]` table other than
/// `world`, `eps0`, `eps_decay` and `seed`).
pub fn write_run_file_with(
    dir: &Path,
    steps: u64,
    actors: u32,
    experts: u32,
    eps0: f64,
    actor_keys: &str,
) -> PathBuf {
    let text = format!(
        r#"[launcher]
actors = {actors}
experts = {experts}
env_steps = {steps}
runs_root = "{root}"
progress_interval_s = 1.0
restart_backoff_s = 0.2
eval_every_env_steps = 1000

[actor]
world = "static"
eps0 = {eps0}
eps_decay = 1.0
seed = 3
{actor_keys}

[learner]
learning_starts = 200
batch_size = {batch_size}
broadcast_every_updates = 50
checkpoint_every_updates = 500
replay_capacity = 100000
"#,
        root = dir.join("runs").display(),
        batch_size = TEST_BATCH_SIZE,
    );
    let path = dir.join("run.toml");
    std::fs::write(&path, text).expect("write run file");
    path
}
