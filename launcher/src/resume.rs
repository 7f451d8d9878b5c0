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

use crate::config::RunConfig;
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
        let mut steps_per_actor: BTreeMap<u32, u64> = BTreeMap::new();
        for row in csv_rows(&run_dir.join("episodes.csv"))? {
            let actor = field(&row, "actor_id")?;
            *prior.episodes_per_actor.entry(actor as u32).or_default() += 1;
            // An actor's step counter restarts with the actor: sum the maxima of its runs.
            let steps = field(&row, "actor_env_steps")?;
            let entry = steps_per_actor.entry(actor as u32).or_default();
            if steps < *entry {
                prior.env_steps += *entry;
            }
            *entry = steps;
            prior.wall_s = prior.wall_s.max(wall(&row)?);
        }
        prior.env_steps += steps_per_actor.values().sum::<u64>();
        if let Some(last) = csv_rows(&run_dir.join("learner.csv"))?.last() {
            let received =
                field(last, "transitions_accepted")? + field(last, "transitions_rejected")?;
            prior.env_steps = prior.env_steps.max(received);
            prior.wall_s = prior.wall_s.max(wall(last)?);
        }
        Ok(prior)
    }

    /// Episodes actor `id` had finished.
    pub fn episodes_of(&self, id: u32) -> u64 {
        self.episodes_per_actor.get(&id).copied().unwrap_or(0)
    }
}

type Row = BTreeMap<String, String>;

fn csv_rows(path: &Path) -> Result<Vec<Row>> {
    let text = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(Error::file("read", path)(e)),
    };
    // A launcher killed mid-write can leave a cut-off last line (no newline yet): not a row.
    let complete = match text.rfind('\n') {
        Some(end) => &text[..end],
        None => "",
    };
    let mut lines = complete.lines();
    let Some(header) = lines.next() else {
        return Ok(Vec::new());
    };
    let keys: Vec<&str> = header.split(',').collect();
    Ok(lines
        .filter(|l| l.split(',').count() == keys.len())
        .map(|l| {
            keys.iter()
                .zip(l.split(','))
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect()
        })
        .collect())
}

fn field(row: &Row, key: &str) -> Result<u64> {
    row.get(key)
        .and_then(|v| v.parse().ok())
        .ok_or_else(|| Error::Config(format!("the run's CSVs have no number in column {key}")))
}

fn wall(row: &Row) -> Result<f64> {
    row.get("wall_s")
        .and_then(|v| v.parse().ok())
        .ok_or_else(|| Error::Config("the run's CSVs have no number in column wall_s".to_string()))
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
