//! What a run records in its directory as it goes: `episodes.csv` (each training episode),
//! `learner.csv` (the learner's status, at most once a second), `evals.csv` (the learning
//! curve) and the same figures as TensorBoard series in `tb/` ([`board`]). A resumed run
//! appends to the CSVs, with the wall clock going on, and continues the series.

pub mod board;

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::Path;
use std::time::{Duration, Instant};

use shm_types::{ActionSource, EpisodeEnd, EpisodeSummary, LearnerStatus};

use crate::resume::PriorRun;
use crate::training_eval::EvalRow;
use board::RunBoard;

/// The header of `episodes.csv`.
pub const EPISODES_CSV_HEADER: &str = "wall_s,actor_id,episode,source,end,steps,goals,return,mpc_rate,policy_version,expert_fallbacks,expert_latency_p50_us,actor_env_steps,world,expert_lost";
/// The header of `learner.csv`.
pub const LEARNER_CSV_HEADER: &str = "wall_s,updates,transitions_accepted,transitions_rejected,transitions_allowed,buffer_len,policy_version,updates_per_s,alpha,critic_loss,actor_loss,mpc_in_buffer,mean_q,expert_buffer_len,bc_kept_share";
/// The header of `evals.csv`.
pub const EVALS_CSV_HEADER: &str =
    "env_steps,wall_s,policy_version,world,goals,success,collision,timeout";

/// A CSV opened for appending; a new (or empty) one gets `header` first, on disk at once (a
/// launcher killed before its first row leaves a file a resumed run can append to). A row cut
/// off by a killed launcher is ended with a newline, so the next row starts on its own line.
/// An existing file with other columns (another mpcnav version wrote it) is refused: rows of
/// two layouts in one file would be unreadable.
pub(crate) fn csv_for_append(path: &Path, header: &str) -> std::io::Result<BufWriter<File>> {
    let existing = std::fs::read(path).unwrap_or_default();
    if let Some(first) = existing.split(|&b| b == b'\n').next()
        && !existing.is_empty()
        && first != header.as_bytes()
    {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!(
                "{} has other columns than this launcher writes (another mpcnav version made it): resume it with that version",
                path.display()
            ),
        ));
    }
    let mut file = BufWriter::new(OpenOptions::new().create(true).append(true).open(path)?);
    if existing.is_empty() {
        writeln!(file, "{header}")?;
    } else if existing.last() != Some(&b'\n') {
        writeln!(file)?;
    }
    file.flush()?;
    Ok(file)
}

/// Writes the run's CSVs and its TensorBoard series.
pub struct MetricsWriter {
    started: Instant,
    /// Wall time already on the clock (a resumed run's CSVs go on from their last row), s.
    wall_offset_s: f64,
    /// The run's world names, indexed by an episode summary's `world`.
    worlds: Vec<String>,
    episodes: BufWriter<File>,
    learner: BufWriter<File>,
    evals: BufWriter<File>,
    board: RunBoard,
    last_learner_row: Option<Instant>,
}

impl MetricsWriter {
    /// Opens the CSVs (new ones with their header, or a resumed run's to append to, its wall
    /// times going on from where `prior` stopped) and a new event file in `tb/`.
    pub fn open(
        run_dir: &Path,
        worlds: Vec<String>,
        prior: Option<&PriorRun>,
    ) -> std::io::Result<Self> {
        let csv = |name: &str, header: &str| csv_for_append(&run_dir.join(name), header);
        Ok(Self {
            started: Instant::now(),
            wall_offset_s: prior.map_or(0.0, |p| p.wall_s),
            worlds,
            episodes: csv("episodes.csv", EPISODES_CSV_HEADER)?,
            learner: csv("learner.csv", LEARNER_CSV_HEADER)?,
            evals: csv("evals.csv", EVALS_CSV_HEADER)?,
            board: RunBoard::open(run_dir, prior.map(|p| p.env_steps))?,
            last_learner_row: None,
        })
    }

    fn wall_s(&self) -> f64 {
        self.wall_offset_s + self.started.elapsed().as_secs_f64()
    }

    /// Records a finished episode; `env_steps` is the run's count once it is in.
    pub fn episode(&mut self, e: &EpisodeSummary, env_steps: u64) -> std::io::Result<()> {
        writeln!(
            self.episodes,
            "{:.3},{},{},{},{},{},{},{},{:.5},{},{},{:.1},{},{},{}",
            self.wall_s(),
            e.actor_id,
            e.episode,
            e.action_source().map_or("unknown", ActionSource::name),
            e.episode_end().map_or("unknown", EpisodeEnd::name),
            e.steps,
            e.goals_reached,
            e.episode_return,
            e.mpc_rate,
            e.policy_version,
            e.expert_fallbacks,
            e.expert_latency_p50_us,
            e.actor_env_steps,
            self.worlds
                .get(usize::from(e.world))
                .map_or("unknown", String::as_str),
            e.expert_lost
        )?;
        // Rows are few (one per episode) and read live by users and tests: flush each.
        self.episodes.flush()?;
        self.board.episode(e, env_steps)
    }

    /// Records the learner's status at most once per second, and always its final one.
    pub fn learner(&mut self, s: &LearnerStatus, env_steps: u64) -> std::io::Result<()> {
        if s.finished == 0
            && self
                .last_learner_row
                .is_some_and(|t| t.elapsed() < Duration::from_secs(1))
        {
            return Ok(());
        }
        self.last_learner_row = Some(Instant::now());
        writeln!(
            self.learner,
            "{:.3},{},{},{},{},{},{},{:.2},{:.5},{:.5},{:.5},{},{:.5},{},{:.4}",
            self.wall_s(),
            s.updates,
            s.transitions_accepted,
            s.transitions_rejected,
            s.transitions_allowed,
            s.buffer_len,
            s.policy_version,
            s.updates_per_s,
            s.alpha,
            s.critic_loss,
            s.actor_loss,
            s.mpc_in_buffer,
            s.mean_q,
            s.expert_buffer_len,
            s.bc_kept_share
        )?;
        self.learner.flush()?;
        self.board.learner(s, env_steps)
    }

    /// Records evaluations (during training, or the final policy's, which closes the curve).
    pub fn evals(&mut self, rows: &[EvalRow]) -> std::io::Result<()> {
        for row in rows {
            writeln!(self.evals, "{}", row.csv())?;
        }
        self.evals.flush()?;
        self.board.evals(rows)
    }

    /// Pushes the three CSVs' buffered rows to disk (each writer also flushes after every row
    /// it writes, so this only matters after an error); the TensorBoard writer flushes each
    /// event itself.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.episodes.flush()?;
        self.learner.flush()?;
        self.evals.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir =
            std::env::temp_dir().join(format!("mpcnav-metrics-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_csv_gets_its_header_once_and_a_cut_row_is_ended() {
        let dir = scratch("append");
        let path = dir.join("x.csv");
        writeln!(csv_for_append(&path, "a,b").unwrap(), "1,2").unwrap();
        std::fs::write(&path, std::fs::read_to_string(&path).unwrap() + "3,").unwrap();
        writeln!(csv_for_append(&path, "a,b").unwrap(), "5,6").unwrap();
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "a,b\n1,2\n3,\n5,6\n"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_csv_with_other_columns_is_refused_untouched() {
        let dir = scratch("columns");
        let path = dir.join("learner.csv");
        std::fs::write(&path, "wall_s,updates\n1.0,5\n").unwrap();
        let err = csv_for_append(&path, LEARNER_CSV_HEADER).unwrap_err();
        assert!(err.to_string().contains("another mpcnav version"), "{err}");
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "wall_s,updates\n1.0,5\n"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
