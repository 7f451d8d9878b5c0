//! The run's child processes: how each is started, watched, restarted and stopped.
//!
//! A child that exits with status 0 has finished its work. One that dies any other way
//! (crash, kill -9, non-zero exit) is restarted after a backoff that doubles per consecutive
//! failure; the learner comes back from its latest checkpoint. Children write their logs to
//! `<run dir>/logs/<name>.log`.

use std::fs::OpenOptions;
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use crate::cpu_time::{self, CpuTime};

/// What a child is in the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Role {
    /// The learner; restarted from its newest checkpoint when it dies.
    Learner,
    /// The MPC expert with this id (the launcher's own are numbered from 0).
    Expert(u32),
    /// The actor with this id, unique over the whole run (on an actor host, counted from the
    /// host's first actor id).
    Actor(u32),
    /// Replays recorded transitions into the learner.
    Feeder,
    /// Bridges the run to other hosts (`--listen`, `--join`).
    Gateway,
}

impl Role {
    /// Name used for its log file and in messages.
    pub fn name(self) -> String {
        match self {
            Role::Learner => "learner".into(),
            Role::Expert(id) => format!("expert-{id}"),
            Role::Actor(id) => format!("actor-{id}"),
            Role::Feeder => "feeder".into(),
            Role::Gateway => "gateway".into(),
        }
    }

    /// What kind of process it is, one name for all actors and one for all experts (the rows
    /// of `cpu.csv`).
    pub fn kind(self) -> &'static str {
        match self {
            Role::Learner => "learner",
            Role::Actor(_) => "actors",
            Role::Expert(_) => "experts",
            Role::Feeder => "feeder",
            Role::Gateway => "gateway",
        }
    }
}

/// How to start one child.
#[derive(Debug, Clone)]
pub struct ChildSpec {
    /// What the child is; names its log and its row of `cpu.csv`.
    pub role: Role,
    /// The executable, normally a binary beside the launcher's own.
    pub program: PathBuf,
    /// Its arguments at the first start, and at restarts unless `restart_args` applies
    /// ([`Supervisor::set_args`] replaces them for later restarts).
    pub args: Vec<String>,
    /// Arguments used instead of `args` on a restart when the directory holds a complete
    /// checkpoint ([`holds_a_checkpoint`]: the learner resumes from it).
    /// The tuple is that checkpoint directory and those arguments.
    pub restart_args: Option<(PathBuf, Vec<String>)>,
    /// The file its stdout and stderr are appended to (`<run dir>/logs/<name>.log`), kept
    /// across restarts.
    pub log: PathBuf,
    /// Whether a death is worth a restart (a feeder would replay its files again: no).
    pub restartable: bool,
}

/// Something that happened to a child during [`Supervisor::poll`].
#[derive(Debug, Clone, PartialEq)]
pub enum ChildEvent {
    /// Exited with status 0: its work is done.
    Finished(Role),
    /// Died; it will be restarted after `after`.
    Died {
        /// The child that died.
        role: Role,
        /// How it ended, for the user: its exit code or the signal that killed it.
        status: String,
        /// The backoff before its restart: `restart_backoff_s` doubled per consecutive
        /// failure, at most `restart_backoff_max_s`.
        after: Duration,
    },
    /// Started again after its backoff.
    Restarted {
        /// The child restarted.
        role: Role,
        /// The new process's id.
        pid: u32,
    },
    /// Died more often than allowed: the run cannot go on.
    GaveUp(Role),
}

struct Supervised {
    spec: ChildSpec,
    process: Option<Child>,
    restarts: u32,
    consecutive_failures: u32,
    restart_at: Option<Instant>,
    started_at: Instant,
    finished: bool,
    /// CPU time of its reaped processes, restarts included.
    cpu: CpuTime,
}

/// Starts, watches and stops the run's children.
pub struct Supervisor {
    children: Vec<Supervised>,
    backoff: Duration,
    backoff_max: Duration,
    max_restarts: u32,
    restarting: bool,
}

impl Supervisor {
    /// A supervisor with no children yet and the run's restart policy: the first backoff
    /// (`restart_backoff_s`), its cap (`restart_backoff_max_s`) and how many restarts one
    /// child gets in all before the run gives up on it (`max_restarts`).
    pub fn new(backoff: Duration, backoff_max: Duration, max_restarts: u32) -> Self {
        Self {
            children: Vec::new(),
            backoff,
            backoff_max,
            max_restarts,
            restarting: true,
        }
    }

    /// Starts a child now.
    pub fn start(&mut self, spec: ChildSpec) -> std::io::Result<u32> {
        let process = spawn(&spec, &spec.args)?;
        let pid = process.id();
        tracing::info!(child = %spec.role.name(), pid, "started");
        self.children.push(Supervised {
            spec,
            process: Some(process),
            restarts: 0,
            consecutive_failures: 0,
            restart_at: None,
            started_at: Instant::now(),
            finished: false,
            cpu: CpuTime::default(),
        });
        Ok(pid)
    }

    /// Reaps exited children and restarts dead ones whose backoff has passed.
    pub fn poll(&mut self) -> Vec<ChildEvent> {
        let mut events = Vec::new();
        for child in &mut self.children {
            if let Some(process) = &child.process
                && let Ok(Some((status, used))) = cpu_time::try_reap(process)
            {
                child.process = None;
                child.cpu += used;
                if status.success() {
                    child.finished = true;
                    events.push(ChildEvent::Finished(child.spec.role));
                    continue;
                }
                // A child that ran for a while before dying starts its backoff afresh.
                if child.started_at.elapsed() > Duration::from_secs(60) {
                    child.consecutive_failures = 0;
                }
                child.consecutive_failures += 1;
                if !child.spec.restartable || child.restarts >= self.max_restarts {
                    events.push(ChildEvent::GaveUp(child.spec.role));
                    child.finished = true;
                    continue;
                }
                let after = self
                    .backoff
                    .mul_f64(2f64.powi(child.consecutive_failures as i32 - 1))
                    .min(self.backoff_max);
                child.restart_at = Some(Instant::now() + after);
                events.push(ChildEvent::Died {
                    role: child.spec.role,
                    status: describe(status),
                    after,
                });
            }
            if self.restarting
                && child.process.is_none()
                && child.restart_at.is_some_and(|t| Instant::now() >= t)
            {
                child.restart_at = None;
                let args = match &child.spec.restart_args {
                    Some((checkpoints, args)) if holds_a_checkpoint(checkpoints) => args.clone(),
                    _ => child.spec.args.clone(),
                };
                match spawn(&child.spec, &args) {
                    Ok(process) => {
                        child.restarts += 1;
                        child.started_at = Instant::now();
                        events.push(ChildEvent::Restarted {
                            role: child.spec.role,
                            pid: process.id(),
                        });
                        child.process = Some(process);
                    }
                    Err(e) => {
                        tracing::error!(child = %child.spec.role.name(), "restart failed: {e}");
                        child.restart_at = Some(Instant::now() + self.backoff_max);
                    }
                }
            }
        }
        events
    }

    /// Replaces the arguments `role` gets at its next restart (an actor continues its MPC-rate
    /// schedule from the episodes it finished). Arguments of a running child do not change.
    pub fn set_args(&mut self, role: Role, args: Vec<String>) {
        if let Some(child) = self.children.iter_mut().find(|c| c.spec.role == role) {
            child.spec.args = args;
        }
    }

    /// Pid of a running child.
    pub fn pid(&self, role: Role) -> Option<u32> {
        self.children
            .iter()
            .find(|c| c.spec.role == role)
            .and_then(|c| c.process.as_ref().map(Child::id))
    }

    /// Whether `role` died and waits for its restart.
    pub fn restart_pending(&self, role: Role) -> bool {
        self.restarting
            && self
                .children
                .iter()
                .any(|c| c.spec.role == role && c.restart_at.is_some())
    }

    /// Whether any child is still running (or waiting to be restarted).
    pub fn any_alive(&self) -> bool {
        self.children
            .iter()
            .any(|c| c.process.is_some() || (self.restarting && c.restart_at.is_some()))
    }

    /// Stops restarting children (shutdown has begun).
    pub fn stop_restarting(&mut self) {
        self.restarting = false;
        for child in &mut self.children {
            child.restart_at = None;
        }
    }

    /// Sends `signal` to every running child.
    pub fn signal_all(&self, signal: i32) {
        for child in &self.children {
            if let Some(process) = &child.process {
                // SAFETY: kill(2) on a pid we spawned and have not reaped yet.
                unsafe {
                    libc::kill(process.id() as libc::pid_t, signal);
                }
            }
        }
    }

    /// Waits up to `grace` for every child to exit; returns the roles still running.
    pub fn wait_all(
        &mut self,
        grace: Duration,
        mut interrupted: impl FnMut() -> bool,
    ) -> Vec<Role> {
        let deadline = Instant::now() + grace;
        while Instant::now() < deadline && !interrupted() {
            self.poll();
            if !self.any_alive() {
                return Vec::new();
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.children
            .iter()
            .filter(|c| c.process.is_some())
            .map(|c| c.spec.role)
            .collect()
    }

    /// Kills every child at once and reaps it.
    pub fn kill_all(&mut self) {
        for child in &mut self.children {
            if let Some(mut process) = child.process.take() {
                let _ = process.kill();
                if let Ok((_, used)) = cpu_time::reap(&process) {
                    child.cpu += used;
                }
            }
        }
    }

    /// Each child's kind of role, processes started (restarts count again) and the CPU time of
    /// those already reaped.
    pub fn cpu_by_role(&self) -> impl Iterator<Item = (&'static str, u32, CpuTime)> + '_ {
        self.children
            .iter()
            .map(|c| (c.spec.role.kind(), c.restarts + 1, c.cpu))
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        // Never leave orphans behind, whatever path led here.
        self.kill_all();
    }
}

fn spawn(spec: &ChildSpec, args: &[String]) -> std::io::Result<Child> {
    let log = OpenOptions::new()
        .create(true)
        .append(true)
        .open(&spec.log)?;
    let mut command = Command::new(&spec.program);
    command
        .args(args)
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log);
    stop_with_parent(&mut command);
    command.spawn().map_err(|e| {
        std::io::Error::new(
            e.kind(),
            format!("cannot start {}: {e}", spec.program.display()),
        )
    })
}

/// The child gets SIGTERM (its clean-shutdown signal) if the thread that spawned it dies, so
/// a launcher killed with `kill -9` leaves no orphans behind.
pub fn stop_with_parent(command: &mut Command) {
    use std::os::unix::process::CommandExt;
    // SAFETY: prctl(2) and getppid(2) are async-signal-safe; the closure touches no memory of
    // the parent.
    unsafe {
        let parent = libc::getpid();
        command.pre_exec(move || {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            // The parent may have died between fork and prctl.
            if libc::getppid() != parent {
                libc::raise(libc::SIGTERM);
            }
            Ok(())
        });
    }
}

fn describe(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exit code {code}"),
        (None, Some(sig)) => format!("killed by signal {sig}"),
        _ => "unknown status".into(),
    }
}

/// Whether the learner's checkpoint directory holds a complete checkpoint, so that a restarted
/// learner can resume from it. The learner writes each checkpoint under a hidden `.tmp-` name
/// and renames it to `ckpt-...` when it is whole (`learner/src/checkpoint/mod.rs`): a learner killed
/// during its first checkpoint leaves the directory with only the hidden one, and must then be
/// restarted fresh (it takes its transitions back from the write-ahead log), not resumed from
/// nothing, which fails at every try.
pub fn holds_a_checkpoint(dir: &std::path::Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|entries| {
        entries
            .flatten()
            .any(|e| e.file_name().to_string_lossy().starts_with("ckpt-"))
    })
}

#[cfg(test)]
mod tests {
    use super::holds_a_checkpoint;

    #[test]
    fn a_checkpoint_still_being_written_is_not_one_to_resume_from() {
        let dir = tempfile::tempdir().unwrap();
        let checkpoints = dir.path().join("checkpoints");
        assert!(!holds_a_checkpoint(&checkpoints), "no directory yet");
        std::fs::create_dir_all(checkpoints.join(".tmp-ckpt-000000000500-1-42")).unwrap();
        assert!(
            !holds_a_checkpoint(&checkpoints),
            "only a checkpoint cut off mid-write"
        );
        std::fs::create_dir_all(checkpoints.join("ckpt-000000000500-1")).unwrap();
        assert!(holds_a_checkpoint(&checkpoints));
    }
}
