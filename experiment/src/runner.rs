//! Runs a plan's cells x seeds, each as its own `launcher` process, skipping the ones that
//! already finished with the same effective configuration.
//!
//! Layout of `OUT` (the results folder, meant to be committed):
//!
//! | path | content |
//! |---|---|
//! | `<cell>/seed-<s>/config.toml` | the effective run file (written when the run finished) |
//! | `<cell>/seed-<s>/result.json` | provenance and final rates: the "finished" marker |
//! | `<cell>/seed-<s>/{evals,episodes,learner,cpu}.csv`, `eval.json`, `launcher.log`, `tb/` | the run's own files |
//! | `runs/` | scratch run directories with checkpoints and logs (ignored by git, never needed by the report) |
//! | `report.md`, `*.png` | the report |
//!
//! A cell x seed is done when its `result.json` exists and its `config.toml` holds the same
//! settings (as TOML values) as the effective run file the plan gives now. A run that was
//! interrupted or killed with those same settings continues from where it stopped
//! (`launcher --resume` on its scratch run directory); anything else (never run, changed in
//! the plan) runs from the start, so the same command continues a plan.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant, SystemTime};

use serde::{Deserialize, Serialize};

use super::plan::{Cell, Plan};
use super::provenance::Provenance;
use launcher::config::RunConfig;
use launcher::error::{Error, Result};
use launcher::run::Signals;

/// Final rates of one world, as fractions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FinalRates {
    /// The evaluation world's scenario name, as `eval.json` has it.
    pub world: String,
    /// Goals of the protocol that were driven (70).
    pub goals: usize,
    /// Share of the goals reached within the step limit, in [0, 1].
    pub success: f64,
    /// Share of the goals that ended in a collision, in [0, 1].
    pub collision: f64,
    /// Share of the goals not reached in time, in [0, 1].
    pub timeout: f64,
}

/// `result.json`: what finished, where, from which code, and how long it took.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    /// The cell's name in the plan.
    pub cell: String,
    /// The run's seed (`actor.seed` of its run file).
    pub seed: u64,
    /// The cell's policy name (`MPC_SAC`, `SAC`, ...), as the report shows it.
    pub label: String,
    /// The commit the runner's launcher was built from (`-dirty`: with changes to tracked files).
    pub commit: String,
    /// The machine it ran on: CPU model and instruction sets, cores, memory.
    pub machine: String,
    /// `launcher experiment PLAN --out DIR`: the command that reproduces (or continues) it.
    pub command: String,
    /// When the runner recorded it, RFC 3339 in UTC to the second.
    pub finished_utc: String,
    /// The run's wall time, s: over all its launches (`finished.json`) when it was resumed,
    /// else the time its launcher process took.
    pub wall_s: f64,
    /// The run's env steps as its `episodes.csv` tells them, up to its last complete
    /// episode.
    pub env_steps: u64,
    /// The final policy's rates, one entry per evaluation world (from `eval.json`).
    pub final_eval: Vec<FinalRates>,
}

/// One cell x seed of a plan.
#[derive(Debug, Clone)]
pub struct Job<'a> {
    /// The plan's cell it belongs to.
    pub cell: &'a Cell,
    /// Its seed, one of the cell's.
    pub seed: u64,
    /// Its results folder, `<out>/<cell>/seed-<s>/`, where the kept files, `config.toml` and
    /// `result.json` go.
    pub dir: PathBuf,
    /// The effective run file as TOML text: what the run starts with, and what a stored
    /// `config.toml` must match for the job to count as done.
    pub config_text: String,
}

impl<'a> Job<'a> {
    fn new(cell: &'a Cell, seed: u64, out: &Path) -> Result<Self> {
        let config_text = effective_text(&cell.config(seed))?;
        Ok(Self {
            cell,
            seed,
            dir: out.join(&cell.name).join(format!("seed-{seed}")),
            config_text,
        })
    }

    /// Finished with this configuration: the stored run file and the plan's now hold the same
    /// keys and values (compared as TOML, so formatting and key order do not matter).
    pub fn is_done(&self) -> bool {
        self.dir.join("result.json").is_file()
            && std::fs::read_to_string(self.dir.join("config.toml"))
                .is_ok_and(|t| same_config(&t, &self.config_text))
    }

    fn name(&self) -> String {
        format!("{} seed {}", self.cell.name, self.seed)
    }
}

/// The run file a cell x seed runs with, as text. `runs_root` is left at its default: where
/// a plan's scratch runs go is not part of what it measures.
fn effective_text(config: &RunConfig) -> Result<String> {
    toml::to_string_pretty(config).map_err(Error::serialise("a run file"))
}

/// Keys the run file gained after plans had recorded results, each with the value that does
/// what builds without the key did. A stored `config.toml` without such a key is read with
/// that value: a plan that pins it keeps its finished runs, one that takes the new default
/// runs them again.
const ADDED_KEYS: [(&str, &str, i64); 1] = [
    // Before it, the first late or unusable expert answer handed the episode to the policy.
    ("actor", "expert_max_consecutive_failures", 1),
];

/// Whether the stored run file `stored` has the settings of `current` (as TOML values).
fn same_config(stored: &str, current: &str) -> bool {
    let (Ok(mut stored), Ok(current)) = (
        stored.parse::<toml::Table>(),
        current.parse::<toml::Table>(),
    ) else {
        return false;
    };
    for (table, key, value) in ADDED_KEYS {
        if let Some(toml::Value::Table(t)) = stored.get_mut(table) {
            t.entry(key).or_insert(toml::Value::Integer(value));
        }
    }
    stored == current
}

/// Every cell x seed of the plan, in plan order (cell by cell).
pub fn jobs<'a>(plan: &'a Plan, out: &Path) -> Result<Vec<Job<'a>>> {
    let mut jobs = Vec::new();
    for cell in &plan.cells {
        for &seed in &cell.seeds {
            jobs.push(Job::new(cell, seed, out)?);
        }
    }
    Ok(jobs)
}

/// How a plan's execution ended.
#[derive(Debug, Default)]
pub struct PlanOutcome {
    /// Runs of the whole plan, selected by `--cells` or not, already done with the same
    /// settings when the call began.
    pub skipped: usize,
    /// Runs this call ran to the end (their `result.json` written).
    pub finished: usize,
    /// One line per run that failed, `<cell> seed <s>: <error>`; the other runs went on.
    pub failed: Vec<String>,
    /// Whether a signal stopped the plan; the same command continues it.
    pub interrupted: bool,
}

/// In which order a plan's runs go.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Order {
    /// Cell by cell, in plan order: each cell gets all its seeds before the next starts.
    #[default]
    Cell,
    /// Seed by seed: every (selected) cell gets its first seed before any gets its second, so
    /// a comparison has one run per cell early and its spread later.
    Seed,
}

/// Which runs of a plan to run now, and in which order.
#[derive(Debug, Clone, Default)]
pub struct Selection {
    /// Only these cells (all when empty); the report still covers the whole plan.
    pub cells: Vec<String>,
    /// Which run goes next (`--order`; default [`Order::Cell`]).
    pub order: Order,
    /// Runs at the same time.
    pub parallel: usize,
}

/// The unfinished runs of `all` that `selection` picks, in its order.
fn schedule<'a>(plan: &Plan, all: &[Job<'a>], selection: &Selection) -> Result<Vec<Job<'a>>> {
    if let Some(unknown) = selection
        .cells
        .iter()
        .find(|c| !plan.cells.iter().any(|p| &p.name == *c))
    {
        return Err(Error::Config(format!(
            "--cells {unknown:?}: no such cell in {}",
            plan.path.display()
        )));
    }
    let mut picked: Vec<&Job<'a>> = all
        .iter()
        .filter(|j| selection.cells.is_empty() || selection.cells.contains(&j.cell.name))
        .collect();
    if selection.order == Order::Seed {
        // A stable sort by the seed's position in its cell keeps plan order within a round.
        let rank = |j: &Job<'_>| j.cell.seeds.iter().position(|s| *s == j.seed).unwrap_or(0);
        picked.sort_by_key(|j| rank(j));
    }
    Ok(picked
        .into_iter()
        .filter(|j| !j.is_done())
        .cloned()
        .collect())
}

/// Runs the unfinished cell x seeds that `selection` picks, `selection.parallel` at a time.
pub fn run_plan(
    plan: &Plan,
    out: &Path,
    selection: &Selection,
    signals: &Signals,
) -> Result<PlanOutcome> {
    if selection.parallel == 0 {
        return Err(Error::Config(
            "--parallel must be at least 1 (runs at the same time)".into(),
        ));
    }
    let parallel = selection.parallel;
    let provenance = Provenance::here(plan, out)?;
    std::fs::create_dir_all(out.join("runs")).map_err(Error::file("create", out))?;
    std::fs::write(
        out.join(".gitignore"),
        "# scratch run directories: checkpoints, buffers, logs\nruns/\n",
    )
    .map_err(Error::file("write", &out.join(".gitignore")))?;
    let all = jobs(plan, out)?;
    let mut outcome = PlanOutcome {
        skipped: all.iter().filter(|j| j.is_done()).count(),
        ..PlanOutcome::default()
    };
    let pending: VecDeque<Job<'_>> = schedule(plan, &all, selection)?.into();
    println!(
        "plan {}: {} runs, {} done, {} to run ({} at a time)",
        plan.name,
        all.len(),
        outcome.skipped,
        pending.len(),
        parallel
    );
    let total = pending.len();
    let queue = Mutex::new((pending, 0usize));
    let results = Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..parallel.max(1) {
            scope.spawn(|| {
                loop {
                    if signals.count() > 0 {
                        return;
                    }
                    let (job, index) = {
                        let mut q = queue.lock().expect("no thread panics holding it");
                        let Some(job) = q.0.pop_front() else { return };
                        q.1 += 1;
                        (job, q.1)
                    };
                    println!("[{index}/{total}] {}: started", job.name());
                    let result = run_job(&job, out, &provenance, signals);
                    match &result {
                        Ok(Some(r)) => println!(
                            "[{index}/{total}] {}: finished in {:.0} s: {}",
                            job.name(),
                            r.wall_s,
                            r.final_eval
                                .iter()
                                .map(|f| format!("{} success {:.1} %", f.world, 100.0 * f.success))
                                .collect::<Vec<_>>()
                                .join(", ")
                        ),
                        Ok(None) => println!("[{index}/{total}] {}: interrupted", job.name()),
                        Err(e) => eprintln!("[{index}/{total}] {}: failed: {e}", job.name()),
                    }
                    results
                        .lock()
                        .expect("no thread panics holding it")
                        .push((job.name(), result));
                }
            });
        }
    });
    for (name, result) in results.into_inner().expect("threads joined") {
        match result {
            Ok(Some(_)) => outcome.finished += 1,
            Ok(None) => outcome.interrupted = true,
            Err(e) => outcome.failed.push(format!("{name}: {e}")),
        }
    }
    outcome.interrupted |= signals.count() > 0;
    Ok(outcome)
}

/// Runs one cell x seed; Ok(None) when a signal interrupted it.
fn run_job(
    job: &Job<'_>,
    out: &Path,
    provenance: &Provenance,
    signals: &Signals,
) -> Result<Option<RunResult>> {
    let scratch = out
        .join("runs")
        .join(format!("{}-seed-{}", job.cell.name, job.seed));
    let log_path = scratch.join("launcher.log");
    let (mut command, log) = launcher_command(job, &scratch, &log_path)?;
    command
        .stdin(Stdio::null())
        .stdout(log.try_clone().map_err(Error::file("open", &log_path))?)
        .stderr(log);
    // Killed with the runner (kill -9 included): an orphaned run would hold the cores.
    launcher::children::stop_with_parent(&mut command);
    let started = Instant::now();
    let mut child = command
        .spawn()
        .map_err(|e| Error::Child(format!("cannot start a launcher: {e}")))?;
    let status = wait(&mut child, signals)?;
    let mut wall_s = started.elapsed().as_secs_f64();
    if signals.count() > 0 || status.code() == Some(130) {
        return Ok(None);
    }
    if !status.success() {
        let tail = last_lines(&log_path, 3);
        return Err(Error::Child(format!(
            "{status}; log {}: {tail}",
            log_path.display()
        )));
    }
    let run_dir = only_run_dir(&scratch)?;
    // The run's own clock covers every part of a resumed run.
    if let Some(run_wall_s) = finished_wall_s(&run_dir) {
        wall_s = run_wall_s;
    }
    super::run_files::keep(&job.dir, &run_dir, &log_path)?;
    record_result(job, provenance, &run_dir, wall_s).map(Some)
}

/// The `launcher` command of one job, and its log opened for it: `--resume` of the scratch
/// run when that has the same settings and did not finish, else a fresh run in a cleared
/// scratch directory.
fn launcher_command(
    job: &Job<'_>,
    scratch: &Path,
    log_path: &Path,
) -> Result<(Command, std::fs::File)> {
    let run_file = scratch.join("plan-run.toml");
    let exe = std::env::current_exe()
        .map_err(|e| Error::Run(format!("cannot find the launcher binary: {e}")))?;
    let mut command = Command::new(exe);
    // A run of the same settings that an end of session (or a kill) cut short goes on where it
    // stopped (`launcher --resume`); anything else starts over in a clean scratch directory.
    let resumable = std::fs::read_to_string(&run_file).is_ok_and(|t| t == job.config_text)
        && only_run_dir(scratch).is_ok_and(|d| !launcher::resume::finished(&d));
    let log = if resumable {
        let run_dir = only_run_dir(scratch)?;
        command.arg("--resume").arg(&run_dir);
        std::fs::OpenOptions::new()
            .append(true)
            .create(true)
            .open(log_path)
    } else {
        if scratch.exists() {
            std::fs::remove_dir_all(scratch).map_err(Error::file("clear", scratch))?;
        }
        std::fs::create_dir_all(scratch).map_err(Error::file("create", scratch))?;
        std::fs::write(&run_file, &job.config_text).map_err(Error::file("write", &run_file))?;
        command
            .arg("--config")
            .arg(&run_file)
            .arg("--runs-root")
            .arg(scratch);
        std::fs::File::create(log_path)
    }
    .map_err(Error::file("open", log_path))?;
    Ok((command, log))
}

/// Writes the job's `config.toml` and then `result.json`, which marks it finished.
fn record_result(
    job: &Job<'_>,
    provenance: &Provenance,
    run_dir: &Path,
    wall_s: f64,
) -> Result<RunResult> {
    let final_eval = read_final_eval(&run_dir.join("eval.json"))?;
    let env_steps = super::stats::read_episodes(&run_dir.join("episodes.csv"))?
        .last()
        .map_or(0, |e| e.run_env_steps);
    let result = RunResult {
        cell: job.cell.name.clone(),
        seed: job.seed,
        label: job.cell.label.clone(),
        commit: provenance.commit.clone(),
        machine: provenance.machine.clone(),
        command: provenance.command.clone(),
        finished_utc: humantime::format_rfc3339_seconds(SystemTime::now()).to_string(),
        wall_s,
        env_steps,
        final_eval,
    };
    // config.toml first, result.json last: result.json marks the run as finished.
    write_atomically(&job.dir.join("config.toml"), &job.config_text)?;
    let json = serde_json::to_string_pretty(&result).map_err(Error::serialise("a run result"))?;
    write_atomically(&job.dir.join("result.json"), &json)?;
    Ok(result)
}

fn wait(child: &mut Child, signals: &Signals) -> Result<std::process::ExitStatus> {
    let mut forwarded = false;
    loop {
        if let Some(status) = child
            .try_wait()
            .map_err(|e| Error::Child(format!("cannot wait for a launcher: {e}")))?
        {
            return Ok(status);
        }
        if signals.count() > 0 && !forwarded {
            // A terminal's Ctrl-C reached the child already; a SIGTERM to the runner did not.
            // SAFETY: kill(2) on our own child, not yet reaped.
            unsafe {
                libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
            }
            forwarded = true;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// The wall time the launcher recorded when the run finished, over all its parts.
fn finished_wall_s(run_dir: &Path) -> Option<f64> {
    let text = std::fs::read_to_string(run_dir.join(launcher::resume::FINISHED_FILE)).ok()?;
    serde_json::from_str::<serde_json::Value>(&text).ok()?["wall_s"].as_f64()
}

fn only_run_dir(scratch: &Path) -> Result<PathBuf> {
    let dirs: Vec<PathBuf> = std::fs::read_dir(scratch)
        .map_err(Error::file("list", scratch))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    match dirs.as_slice() {
        [one] => Ok(one.clone()),
        _ => Err(Error::Run(format!(
            "expected one run directory in {}, found {}",
            scratch.display(),
            dirs.len()
        ))),
    }
}

fn read_final_eval(path: &Path) -> Result<Vec<FinalRates>> {
    let text = std::fs::read_to_string(path).map_err(Error::file("read", path))?;
    let reports: Vec<navsim::EvalReport> =
        serde_json::from_str(&text).map_err(Error::content(path))?;
    Ok(reports
        .into_iter()
        .map(|r| FinalRates {
            world: r.scenario_name,
            goals: r.goals.len(),
            success: r.success_rate,
            collision: r.collision_rate,
            timeout: r.timeout_rate,
        })
        .collect())
}

fn write_atomically(path: &Path, text: &str) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text)
        .and_then(|()| std::fs::rename(&tmp, path))
        .map_err(Error::file("write", path))
}

fn last_lines(path: &Path, n: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join(" / ")
}

/// Reads a finished run's `result.json`.
pub fn read_result(dir: &Path) -> Option<RunResult> {
    let text = std::fs::read_to_string(dir.join("result.json")).ok()?;
    serde_json::from_str(&text).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    const PLAN: &str = r#"
        [defaults]
        seeds = [1, 2, 3]
        env_steps = 2000
        [[cell]]
        name = "a"
        algo = "sac"
        eps0 = 0.25
        world = "static"
        [[cell]]
        name = "b"
        algo = "sac"
        eps0 = 0.0
        world = "static"
    "#;

    #[test]
    fn a_stored_config_without_a_later_key_means_the_old_behaviour() {
        let old = "[actor]\neps0 = 0.25\n";
        assert!(same_config(
            old,
            "[actor]\neps0 = 0.25\nexpert_max_consecutive_failures = 1\n"
        ));
        assert!(!same_config(
            old,
            "[actor]\neps0 = 0.25\nexpert_max_consecutive_failures = 3\n"
        ));
        assert!(!same_config(
            old,
            "[actor]\neps0 = 0.5\nexpert_max_consecutive_failures = 1\n"
        ));
    }

    #[test]
    fn schedules_select_cells_order_by_seed_and_leave_out_finished_runs() {
        let out = std::env::temp_dir().join(format!("mpcnav-schedule-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let plan = Plan::from_toml_str(PLAN, Path::new("t.toml")).unwrap();
        let all = jobs(&plan, &out).unwrap();
        // a seed 1 has finished.
        std::fs::create_dir_all(&all[0].dir).unwrap();
        std::fs::write(all[0].dir.join("config.toml"), &all[0].config_text).unwrap();
        std::fs::write(all[0].dir.join("result.json"), "{}").unwrap();
        let names = |jobs: Vec<Job<'_>>| -> Vec<String> {
            jobs.iter()
                .map(|j| format!("{}{}", j.cell.name, j.seed))
                .collect()
        };
        let by_cell = Selection::default();
        assert_eq!(
            names(schedule(&plan, &all, &by_cell).unwrap()),
            ["a2", "a3", "b1", "b2", "b3"]
        );
        let by_seed = Selection {
            order: Order::Seed,
            ..Selection::default()
        };
        assert_eq!(
            names(schedule(&plan, &all, &by_seed).unwrap()),
            ["b1", "a2", "b2", "a3", "b3"]
        );
        let only_b = Selection {
            cells: vec!["b".into()],
            ..by_seed
        };
        assert_eq!(
            names(schedule(&plan, &all, &only_b).unwrap()),
            ["b1", "b2", "b3"]
        );
        // The same values in another layout still count as done; another value does not.
        let reordered: toml::Table = all[0].config_text.parse().unwrap();
        std::fs::write(
            all[0].dir.join("config.toml"),
            toml::to_string(&reordered).unwrap(),
        )
        .unwrap();
        assert!(all[0].is_done());
        std::fs::write(
            all[0].dir.join("config.toml"),
            all[0].config_text.replace("eps0 = 0.25", "eps0 = 0.5"),
        )
        .unwrap();
        assert!(!all[0].is_done());
        let unknown = Selection {
            cells: vec!["c".into()],
            ..Selection::default()
        };
        assert!(
            schedule(&plan, &all, &unknown)
                .unwrap_err()
                .to_string()
                .contains("\"c\"")
        );
        std::fs::remove_dir_all(&out).unwrap();
    }
}
