//! Continuing a run where it stopped: `launcher --resume RUN_DIR`.
//!
//! A run directory holds everything a continuation needs: `run.toml` (the effective config
//! the run started with), the learner's checkpoints and write-ahead log, and the CSVs. A
//! resumed run takes that config as it is, counts its env-step budget on from what the learner
//! had accepted, continues each actor's MPC-rate schedule from the episodes it had finished,
//! and appends to the CSVs with the wall clock going on. Two guards make the same command
//! safe to repeat: a finished run (`finished.json`) is not trained again, and a run directory
//! a live launcher holds (`launcher.lock`, an advisory lock the kernel releases when that
//! launcher dies, `kill -9` included) is refused.

use std::collections::BTreeMap;
use std::fs::File;
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};

use crate::actor_steps::ActorSteps;
use crate::config::RunConfig;
use crate::csv::Csv;
use crate::error::{Error, Result};

/// Written when a run has finished (budget reached, final evaluation done).
pub const FINISHED_FILE: &str = "finished.json";
/// Held (flock) by the launcher that owns the run directory.
pub const LOCK_FILE: &str = "launcher.lock";
/// The effective config of the run, written at its start.
pub const CONFIG_FILE: &str = "run.toml";

/// The exclusive hold of a launcher on its run directory, for the launcher's lifetime.
#[derive(Debug)]
pub struct RunDirLock {
    _file: File,
}

impl RunDirLock {
    /// Takes the lock, or says which run directory is busy.
    pub fn acquire(run_dir: &Path) -> Result<Self> {
        let path = run_dir.join(LOCK_FILE);
        let file = File::options()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(Error::file("open", &path))?;
        // SAFETY: flock(2) on a descriptor this function owns.
        let taken = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } == 0;
        if !taken {
            return Err(Error::Run(format!(
                "{} is in use by a running launcher; stop that one first (or wait for it)",
                run_dir.display()
            )));
        }
        Ok(Self { _file: file })
    }
}

/// What the stopped run had done, read back from its CSVs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PriorRun {
    /// The run directory given to `--resume`; the resumed launch writes into it again.
    pub run_dir: PathBuf,
    /// Environment steps done (the learner's accepted + rejected, or the episodes' steps if
    /// more).
    pub env_steps: u64,
    /// Wall time of the latest row, s: the resumed CSVs go on from there.
    pub wall_s: f64,
    /// Episodes finished per actor id.
    pub episodes_per_actor: BTreeMap<u32, u64>,
}

/// Whether the run in `run_dir` has finished (nothing is left to resume).
pub fn finished(run_dir: &Path) -> bool {
    run_dir.join(FINISHED_FILE).exists()
}

/// Marks the run finished: a later `--resume` of it trains nothing.
pub fn mark_finished(run_dir: &Path, env_steps: u64, wall_s: f64) -> Result<()> {
    let path = run_dir.join(FINISHED_FILE);
    let text = serde_json::json!({ "env_steps": env_steps, "wall_s": wall_s }).to_string();
    std::fs::write(&path, text).map_err(Error::file("write", &path))
}

/// The config of a stopped run to resume, and what it had done.
pub fn load(run_dir: &Path) -> Result<(RunConfig, PriorRun)> {
    if !run_dir.is_dir() {
        return Err(Error::Config(format!(
            "--resume {}: no such run directory",
            run_dir.display()
        )));
    }
    let config_path = run_dir.join(CONFIG_FILE);
    if !config_path.is_file() {
        return Err(Error::Config(format!(
            "--resume {}: no {CONFIG_FILE} there: not a run directory the launcher made",
            run_dir.display()
        )));
    }
    let config = RunConfig::load(&config_path)?;
    let prior = PriorRun::read(run_dir)?;
    Ok((config, prior))
}

impl PriorRun {
    fn read(run_dir: &Path) -> Result<Self> {
        let mut prior = Self {
            run_dir: run_dir.to_path_buf(),
            ..Self::default()
        };
        let mut steps = ActorSteps::default();
        let path = run_dir.join("episodes.csv");
        if let Some(csv) = Csv::read_if_exists(&path)? {
            let [actor, actor_steps, wall] =
                ["actor_id", "actor_env_steps", "wall_s"].map(|c| csv.column(c, &path));
            let (actor, actor_steps, wall) = (actor?, actor_steps?, wall?);
            for row in csv.whole_rows() {
                let id = number::<u32>(row, actor, "actor_id")?;
                *prior.episodes_per_actor.entry(id).or_default() += 1;
                steps.record(id, number(row, actor_steps, "actor_env_steps")?);
                prior.wall_s = prior.wall_s.max(number(row, wall, "wall_s")?);
            }
        }
        prior.env_steps = steps.total();
        let path = run_dir.join("learner.csv");
        if let Some(csv) = Csv::read_if_exists(&path)?
            && let Some(last) = csv.whole_rows().last()
        {
            let [accepted, rejected, wall] =
                ["transitions_accepted", "transitions_rejected", "wall_s"]
                    .map(|c| csv.column(c, &path));
            let (accepted, rejected, wall) = (accepted?, rejected?, wall?);
            let received = number::<u64>(last, accepted, "transitions_accepted")?
                + number::<u64>(last, rejected, "transitions_rejected")?;
            prior.env_steps = prior.env_steps.max(received);
            prior.wall_s = prior.wall_s.max(number(last, wall, "wall_s")?);
        }
        Ok(prior)
    }

    /// Episodes actor `id` had finished.
    pub fn episodes_of(&self, id: u32) -> u64 {
        self.episodes_per_actor.get(&id).copied().unwrap_or(0)
    }
}

/// Field `col` (named `key`, for the error) of `row` as a number.
fn number<T: std::str::FromStr>(row: &[String], col: usize, key: &str) -> Result<T> {
    row[col]
        .parse()
        .map_err(|_| Error::Config(format!("the run's CSVs have no number in column {key}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prior_counts_steps_across_actor_restarts_and_ignores_a_cut_off_row() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("episodes.csv"),
            "wall_s,actor_id,actor_env_steps\n1.0,0,400\n2.0,1,300\n3.5,0,900\n\
             4.0,0,100\n5.0,1,800\n6.0,0,",
        )
        .unwrap();
        let prior = PriorRun::read(dir.path()).unwrap();
        // Actor 0: 900 before its restart, then 100; actor 1: 800.
        assert_eq!(prior.env_steps, 900 + 100 + 800);
        assert_eq!(prior.episodes_of(0), 3);
        assert_eq!(prior.episodes_of(1), 2);
        assert_eq!(prior.wall_s, 5.0);
        // The learner's count wins when it is ahead of the finished episodes.
        std::fs::write(
            dir.path().join("learner.csv"),
            "wall_s,transitions_accepted,transitions_rejected\n7.5,2500,3\n",
        )
        .unwrap();
        let prior = PriorRun::read(dir.path()).unwrap();
        assert_eq!((prior.env_steps, prior.wall_s), (2503, 7.5));
    }

    #[test]
    fn a_locked_run_dir_is_refused_until_its_holder_is_gone() {
        let dir = tempfile::tempdir().unwrap();
        let held = RunDirLock::acquire(dir.path()).unwrap();
        let err = RunDirLock::acquire(dir.path()).unwrap_err().to_string();
        assert!(err.contains("in use"), "{err}");
        drop(held);
        assert!(RunDirLock::acquire(dir.path()).is_ok());
    }

    #[test]
    fn foreign_directories_are_refused_and_finished_ones_known() {
        let dir = tempfile::tempdir().unwrap();
        let err = load(dir.path()).unwrap_err().to_string();
        assert!(err.contains("run.toml"), "{err}");
        assert!(!finished(dir.path()));
        mark_finished(dir.path(), 10, 1.5).unwrap();
        assert!(finished(dir.path()));
        let err = load(&dir.path().join("nope")).unwrap_err().to_string();
        assert!(err.contains("no such run directory"), "{err}");
    }
}
