//! Where a run's CPU time went: each child's user and system time as the kernel reports it when
//! the launcher reaps the child (`wait4`), summed per role across restarts, and the launcher's
//! own (`getrusage`).
//!
//! Why it exists: the run's processes share a few cores, so the wall-clock rates of the
//! progress line cannot tell which of them limits a run. Per env step, the table says what each
//! role costs; its `cores` column (CPU seconds over wall seconds) near the learner's thread
//! count means the learner is the limit, a total near the machine's core count means the
//! machine is. A run writes it to `cpu.csv` and prints it as one line at the end.

use std::io::{self, Write};
use std::os::unix::process::ExitStatusExt;
use std::path::Path;
use std::process::{Child, ExitStatus};

/// The run directory's table of CPU time per role.
pub const CPU_FILE: &str = "cpu.csv";

/// User and system CPU time, seconds.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CpuTime {
    /// Time spent running the process's own code, s (`ru_utime`; `user_s` of `cpu.csv`).
    pub user_s: f64,
    /// Time the kernel spent on the process's behalf (system calls, page faults), s
    /// (`ru_stime`; `system_s` of `cpu.csv`).
    pub system_s: f64,
}

impl CpuTime {
    fn from_rusage(usage: &libc::rusage) -> Self {
        let seconds = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
        Self {
            user_s: seconds(usage.ru_utime),
            system_s: seconds(usage.ru_stime),
        }
    }

    /// User plus system time, s: the `cpu_s` of `cpu.csv`.
    pub fn total_s(&self) -> f64 {
        self.user_s + self.system_s
    }

    /// The launcher process's own time so far, all its threads (the evaluation worker's
    /// included), not its children's.
    pub fn of_this_process() -> Self {
        // SAFETY: getrusage(2) writes one rusage into the zeroed struct we own.
        let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
        unsafe {
            libc::getrusage(libc::RUSAGE_SELF, &mut usage);
        }
        Self::from_rusage(&usage)
    }
}

impl std::ops::AddAssign for CpuTime {
    fn add_assign(&mut self, other: Self) {
        self.user_s += other.user_s;
        self.system_s += other.system_s;
    }
}

/// Reaps `child` if it has exited, without blocking: its exit status and the CPU time it used
/// (with that of any children it reaped itself). `std`'s `try_wait` reaps too but throws the
/// time away, which is why the supervisor waits through this instead.
pub fn try_reap(child: &Child) -> io::Result<Option<(ExitStatus, CpuTime)>> {
    wait4(child, libc::WNOHANG)
}

/// Waits for `child` to exit and reaps it, as [`try_reap`] does.
pub fn reap(child: &Child) -> io::Result<(ExitStatus, CpuTime)> {
    wait4(child, 0).map(|r| r.expect("a blocking wait4 returns only with a status"))
}

fn wait4(child: &Child, options: i32) -> io::Result<Option<(ExitStatus, CpuTime)>> {
    let pid = child.id() as libc::pid_t;
    let mut status = 0;
    // SAFETY: wait4(2) on a pid this process spawned and has not reaped (the callers drop the
    // `Child` once it returns a status); it writes the status and one rusage we own.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    loop {
        let r = unsafe { libc::wait4(pid, &mut status, options, &mut usage) };
        match r {
            0 => return Ok(None),
            r if r == pid => {
                return Ok(Some((
                    ExitStatus::from_raw(status),
                    CpuTime::from_rusage(&usage),
                )));
            }
            _ => {
                let e = io::Error::last_os_error();
                if e.kind() != io::ErrorKind::Interrupted {
                    return Err(e);
                }
            }
        }
    }
}

/// One role's share of the run: all its processes, restarts included.
#[derive(Debug, Clone, PartialEq)]
pub struct CpuRow {
    /// `learner`, `actors`, `experts`, `feeder`, `gateway` or `launcher`.
    pub role: &'static str,
    /// Processes started for the role (restarts count again).
    pub processes: u32,
    /// The CPU time of those processes, as the kernel reported it when each was reaped (at the
    /// end of a run every child has been).
    pub cpu: CpuTime,
}

/// CPU time per role over one launch of a run, against its wall time and env steps.
#[derive(Debug, Clone, PartialEq)]
pub struct CpuReport {
    /// One row per role present, in the order learner, actors, experts, feeder, gateway, and
    /// the launcher's own row last.
    pub rows: Vec<CpuRow>,
    /// Wall time of this launch, s (a resumed run counts from its resumption).
    pub wall_s: f64,
    /// Env steps this launch made.
    pub env_steps: u64,
}

impl CpuReport {
    /// Sums the children's times by role name (`Role::kind`: all actors in one row, all experts
    /// in one) and adds the launcher's own time as the last row.
    pub fn new(
        children: impl IntoIterator<Item = (&'static str, u32, CpuTime)>,
        launcher: CpuTime,
        wall_s: f64,
        env_steps: u64,
    ) -> Self {
        let mut rows: Vec<CpuRow> = Vec::new();
        for (name, processes, cpu) in children {
            match rows.iter_mut().find(|r| r.role == name) {
                Some(row) => {
                    row.processes += processes;
                    row.cpu += cpu;
                }
                None => rows.push(CpuRow {
                    role: name,
                    processes,
                    cpu,
                }),
            }
        }
        rows.sort_by_key(|r| {
            ORDER
                .iter()
                .position(|&n| n == r.role)
                .unwrap_or(ORDER.len())
        });
        rows.push(CpuRow {
            role: "launcher",
            processes: 1,
            cpu: launcher,
        });
        Self {
            rows,
            wall_s,
            env_steps,
        }
    }

    /// CPU milliseconds per env step of a row (0 before any step).
    pub fn ms_per_env_step(&self, cpu: CpuTime) -> f64 {
        if self.env_steps == 0 {
            return 0.0;
        }
        cpu.total_s() * 1e3 / self.env_steps as f64
    }

    /// Cores a row kept busy on average: its CPU seconds over the wall seconds.
    pub fn cores(&self, cpu: CpuTime) -> f64 {
        cpu.total_s() / self.wall_s.max(1e-9)
    }

    /// The CPU time of every row together, the launcher's included: the line's `all`.
    pub fn total(&self) -> CpuTime {
        let mut sum = CpuTime::default();
        for row in &self.rows {
            sum += row.cpu;
        }
        sum
    }

    /// `cpu per env step: learner 9.71 ms (0.98 cores), actors ... | all 11.92 ms, 1.21 of 2
    /// cores`.
    pub fn line(&self) -> String {
        let rows: Vec<String> = self
            .rows
            .iter()
            .map(|r| {
                format!(
                    "{} {:.2} ms ({:.2} cores)",
                    r.role,
                    self.ms_per_env_step(r.cpu),
                    self.cores(r.cpu)
                )
            })
            .collect();
        let machine = std::thread::available_parallelism().map_or(0, |n| n.get());
        format!(
            "cpu per env step: {} | all {:.2} ms, {:.2} of {machine} cores",
            rows.join(", "),
            self.ms_per_env_step(self.total()),
            self.cores(self.total())
        )
    }

    /// Writes the table as `cpu.csv`: one row per role, then nothing else (sum the rows for the
    /// total).
    pub fn write_csv(&self, path: &Path) -> io::Result<()> {
        let mut out = io::BufWriter::new(std::fs::File::create(path)?);
        writeln!(
            out,
            "role,processes,user_s,system_s,cpu_s,cpu_ms_per_env_step,cores,wall_s,env_steps"
        )?;
        for r in &self.rows {
            writeln!(
                out,
                "{},{},{:.3},{:.3},{:.3},{:.4},{:.3},{:.3},{}",
                r.role,
                r.processes,
                r.cpu.user_s,
                r.cpu.system_s,
                r.cpu.total_s(),
                self.ms_per_env_step(r.cpu),
                self.cores(r.cpu),
                self.wall_s,
                self.env_steps
            )?;
        }
        out.flush()
    }
}

/// The rows' order: the learner first, the launcher (added last) after everything.
const ORDER: [&str; 5] = ["learner", "actors", "experts", "feeder", "gateway"];

#[cfg(test)]
mod tests {
    use super::*;

    fn cpu(user_s: f64, system_s: f64) -> CpuTime {
        CpuTime { user_s, system_s }
    }

    #[test]
    fn roles_are_grouped_and_per_step_figures_follow_from_the_sums() {
        let report = CpuReport::new(
            [
                ("actors", 1, cpu(2.0, 0.5)),
                ("learner", 2, cpu(9.0, 1.0)),
                ("actors", 2, cpu(1.0, 0.5)),
                ("experts", 1, cpu(0.75, 0.25)),
            ],
            cpu(0.4, 0.1),
            10.0,
            1000,
        );
        let roles: Vec<_> = report.rows.iter().map(|r| (r.role, r.processes)).collect();
        assert_eq!(
            roles,
            [
                ("learner", 2),
                ("actors", 3),
                ("experts", 1),
                ("launcher", 1)
            ]
        );
        let actors = report.rows[1].cpu;
        assert_eq!(actors, cpu(3.0, 1.0));
        assert!((report.ms_per_env_step(actors) - 4.0).abs() < 1e-12);
        assert!((report.cores(report.rows[0].cpu) - 1.0).abs() < 1e-12);
        assert!((report.total().total_s() - 15.5).abs() < 1e-12);
        let line = report.line();
        assert!(
            line.starts_with("cpu per env step: learner 10.00 ms (1.00 cores), actors 4.00 ms"),
            "{line}"
        );
        assert!(line.contains("| all 15.50 ms, 1.55 of "), "{line}");
    }

    #[test]
    // Reaped by `try_reap` (wait4), which clippy does not know about.
    #[allow(clippy::zombie_processes)]
    fn a_reaped_child_reports_the_cpu_it_burned_and_its_status() {
        // A fixed amount of work (~0.2 s of one core here), however loaded the machine is.
        let child = std::process::Command::new("sh")
            .args([
                "-c",
                "i=0; while [ $i -lt 100000 ]; do i=$((i+1)); done; exit 3",
            ])
            .spawn()
            .unwrap();
        let (status, used) = loop {
            if let Some(done) = try_reap(&child).unwrap() {
                break done;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        };
        assert_eq!(status.code(), Some(3));
        assert!(used.user_s > 0.02, "{used:?}");
        assert!(used.total_s() < 10.0, "{used:?}");
    }
}
