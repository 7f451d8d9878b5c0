//! The write-ahead log: every accepted transition reaches the run directory within
//! `wal_flush_interval_ms`, so a learner that crashes loses at most that window of accepted
//! transitions, not everything since its last checkpoint.
//!
//! The log is a sequence of MCAP segments in `<run dir>/wal/` (the transition-log format, so
//! any recording tool reads them), named `wal-<first index>-<unix ms>.mcap`, where the index
//! of a transition is its position in the learner's accepted stream (0, 1, ...; the same count
//! as `IngestCounters::accepted`). A checkpoint holding the first `C` accepted transitions
//! covers every transition below `C`: after each checkpoint the learner starts a new segment at
//! `C` and deletes the older ones. A starting learner (fresh or resumed) re-offers every logged
//! transition at or above its own accepted count, in order, then logs on in a new segment.
//!
//! A flushed chunk survives a crash of the learner process; it is not fsynced, so a crash of
//! the machine may lose more.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use shm_types::Transition;
use transition_log::{RecordOptions, RunMetadata, TranscriptReader, TranscriptWriter};

/// The log's directory under a learner's run directory.
pub fn dir(run_dir: &Path) -> PathBuf {
    run_dir.join("wal")
}

/// One segment on disk: the accepted index of its first transition, and its file.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
struct Segment {
    first_index: u64,
    created_unix_ms: u64,
    path: PathBuf,
}

/// Why the write-ahead log could not be read, written or cleaned up.
#[derive(Debug, thiserror::Error)]
pub enum WalError {
    /// An entry of the log's directory could not be read while listing its segments.
    #[error("cannot read {}: {err}", .dir.display())]
    ReadDir {
        /// The log's directory, `<run dir>/wal`.
        dir: PathBuf,
        /// What the operating system reported.
        err: std::io::Error,
    },
    /// A `wal-*.mcap` file whose name does not parse as `wal-<index>-<ms>.mcap`: the learner does
    /// not guess where it belongs in the stream.
    #[error(
        "{}: not a write-ahead log segment name (wal-<index>-<ms>.mcap); move it out of {}",
        .path.display(),
        .dir.display()
    )]
    SegmentName {
        /// The misnamed file.
        path: PathBuf,
        /// The log's directory, to move it out of.
        dir: PathBuf,
    },
    /// The log's directory could not be created.
    #[error("cannot create {}: {err}", .dir.display())]
    CreateDir {
        /// The log's directory, `<run dir>/wal`.
        dir: PathBuf,
        /// What the operating system reported.
        err: std::io::Error,
    },
    /// A segment that a checkpoint covers could not be deleted.
    #[error("cannot remove {}: {err}", .path.display())]
    Remove {
        /// The covered segment, `wal-<index>-<ms>.mcap`.
        path: PathBuf,
        /// What the operating system reported.
        err: std::io::Error,
    },
    /// Creating, appending to, flushing or finishing a segment (the error names the file).
    #[error(transparent)]
    Segment(#[from] transition_log::WriteError),
}

fn segments(dir: &Path) -> Result<Vec<Segment>, WalError> {
    // No log directory is no log (a run with `wal_flush_interval_ms = 0`, or before the first
    // flush); an unreadable one is an error, not an empty log to recover nothing from.
    let entries = match std::fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(err) if err.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(err) => {
            return Err(WalError::ReadDir {
                dir: dir.to_path_buf(),
                err,
            });
        }
    };
    let mut found = Vec::new();
    for entry in entries {
        let path = entry
            .map_err(|err| WalError::ReadDir {
                dir: dir.to_path_buf(),
                err,
            })?
            .path();
        let name = path.file_name().unwrap_or_default().to_string_lossy();
        let Some(stem) = name
            .strip_prefix("wal-")
            .and_then(|s| s.strip_suffix(".mcap"))
        else {
            continue;
        };
        let parsed = stem
            .split_once('-')
            .and_then(|(a, b)| Some((a.parse().ok()?, b.parse().ok()?)));
        let Some((first_index, created_unix_ms)) = parsed else {
            return Err(WalError::SegmentName {
                path,
                dir: dir.to_path_buf(),
            });
        };
        found.push(Segment {
            first_index,
            created_unix_ms,
            path,
        });
    }
    found.sort();
    Ok(found)
}

/// What [`recover`] found.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Recovery {
    /// Segments opened and read, at any index (an unreadable one, skipped with a warning, is not
    /// counted).
    pub segments: usize,
    /// Transitions at or above the starting index, offered again.
    pub offered: u64,
    /// Segments cut off by a crash (read up to their last complete chunk).
    pub truncated: usize,
}

/// Offers `offer` every logged transition whose accepted index is `from` or above, in order.
/// `offer` returns whether it took the transition; the first refusal ends the recovery (the
/// learner's budget is spent). A segment whose indices do not continue the stream (a gap: a
/// segment lost or cut off before a later one began) ends it too, with a warning.
pub fn recover(
    dir: &Path,
    from: u64,
    mut offer: impl FnMut(&Transition) -> bool,
) -> Result<Recovery, WalError> {
    let mut recovery = Recovery::default();
    let mut next = from;
    for segment in segments(dir)? {
        if segment.first_index > next {
            tracing::warn!(
                segment = %segment.path.display(),
                expected = next,
                "write-ahead log has a gap: recovery stops before this segment"
            );
            break;
        }
        // A crash can leave a segment unreadable (cut off inside its header) or with a broken
        // last chunk: take what it holds and go on; the gap check above keeps the stream whole.
        let mut reader = match TranscriptReader::open(&segment.path) {
            Ok(reader) => reader,
            Err(e) => {
                tracing::warn!("write-ahead log segment skipped: {e}");
                continue;
            }
        };
        recovery.segments += 1;
        for (index, t) in (segment.first_index..).zip(reader.by_ref()) {
            let t = match t {
                Ok(t) => t,
                Err(e) => {
                    tracing::warn!("write-ahead log segment read up to an error: {e}");
                    break;
                }
            };
            if index == next {
                if !offer(&t) {
                    return Ok(recovery);
                }
                recovery.offered += 1;
                next += 1;
            }
        }
        if reader.report().recovered_from_truncated {
            recovery.truncated += 1;
        }
    }
    Ok(recovery)
}

/// The open log: appends accepted transitions and flushes them at the interval.
#[derive(Debug)]
pub struct Wal {
    dir: PathBuf,
    writer: TranscriptWriter,
    flush_interval: Duration,
    last_flush: Instant,
    unflushed: bool,
}

impl Wal {
    /// Opens a new segment whose first transition will have accepted index `next_index`.
    pub fn open(dir: &Path, next_index: u64, flush_interval: Duration) -> Result<Self, WalError> {
        std::fs::create_dir_all(dir).map_err(|err| WalError::CreateDir {
            dir: dir.to_path_buf(),
            err,
        })?;
        Ok(Self {
            dir: dir.to_path_buf(),
            writer: Self::segment(dir, next_index)?,
            flush_interval,
            last_flush: Instant::now(),
            unflushed: false,
        })
    }

    fn segment(dir: &Path, first_index: u64) -> Result<TranscriptWriter, WalError> {
        let unix_ms = transition_log::unix_now_ns() / 1_000_000;
        let path = dir.join(format!("wal-{first_index:012}-{unix_ms}.mcap"));
        let mut meta = RunMetadata::new("unknown", 0, "unknown", f64::NAN);
        meta.extra
            .insert("wal_first_index".into(), first_index.to_string());
        // The log flushes itself (`tick`), also when no transition arrives.
        let options = RecordOptions {
            flush_interval_ms: 0,
            ..RecordOptions::default()
        };
        Ok(TranscriptWriter::create_with(&path, &meta, &options)?)
    }

    /// Appends one accepted transition.
    pub fn append(&mut self, t: &Transition) -> Result<(), WalError> {
        self.writer.write(t)?;
        self.unflushed = true;
        self.tick()
    }

    /// Flushes what was appended if the interval has passed; call it from the learner's loop.
    pub fn tick(&mut self) -> Result<(), WalError> {
        if self.unflushed && self.last_flush.elapsed() >= self.flush_interval {
            self.writer.flush()?;
            self.unflushed = false;
            self.last_flush = Instant::now();
        }
        Ok(())
    }

    /// A checkpoint now holds every transition accepted so far (`covered` of them): log on in
    /// a new segment from there and delete all the others.
    pub fn checkpointed(&mut self, covered: u64) -> Result<(), WalError> {
        let next = Self::segment(&self.dir, covered)?;
        let keep = next.path().to_path_buf();
        std::mem::replace(&mut self.writer, next).finish()?;
        for segment in segments(&self.dir)? {
            if segment.path != keep {
                std::fs::remove_file(&segment.path).map_err(|err| WalError::Remove {
                    path: segment.path.clone(),
                    err,
                })?;
            }
        }
        self.unflushed = false;
        Ok(())
    }

    /// The final checkpoint holds everything: finish the segment and delete every segment.
    pub fn close_covered(self) -> Result<(), WalError> {
        self.writer.finish()?;
        for segment in segments(&self.dir)? {
            std::fs::remove_file(&segment.path).map_err(|err| WalError::Remove {
                path: segment.path.clone(),
                err,
            })?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_types::{ActionSource, OBS_DIM};

    fn transition(step: u32) -> Transition {
        Transition::new(
            0,
            0,
            step,
            [0.0; OBS_DIM],
            [0.0, 0.0],
            0.0,
            [0.0; OBS_DIM],
            false,
            false,
            ActionSource::Policy,
            0,
        )
    }

    /// The steps of what `recover` offers from `from` on.
    fn recovered(dir: &Path, from: u64) -> Vec<u32> {
        let mut steps = Vec::new();
        recover(dir, from, |t| {
            steps.push(t.step);
            true
        })
        .unwrap();
        steps
    }

    #[test]
    fn recovery_continues_the_stream_across_segments_and_skips_what_a_crash_broke() {
        let dir = tempfile::tempdir().unwrap();
        let mut wal = Wal::open(dir.path(), 0, Duration::ZERO).unwrap();
        for step in 0..5 {
            wal.append(&transition(step)).unwrap();
        }
        // A checkpoint holds those 5: the log goes on from 5 in a new segment, the old one
        // is gone.
        wal.checkpointed(5).unwrap();
        for step in 5..8 {
            wal.append(&transition(step)).unwrap();
        }
        drop(wal);
        assert_eq!(segments(dir.path()).unwrap().len(), 1);
        assert_eq!(recovered(dir.path(), 5), [5, 6, 7]);
        assert_eq!(recovered(dir.path(), 6), [6, 7]);
        // A segment cut off inside its header (a crash right after it was created) holds
        // nothing: skipped, and the next learner's segment from the same index goes on.
        std::fs::write(dir.path().join("wal-000000000008-1.mcap"), b"\x89MCAP0\r").unwrap();
        let mut next = Wal::open(dir.path(), 8, Duration::ZERO).unwrap();
        next.append(&transition(8)).unwrap();
        drop(next);
        assert_eq!(recovered(dir.path(), 5), [5, 6, 7, 8]);
        // A segment that would leave a gap (9 and 10 missing) ends the recovery before it.
        let mut later = Wal::open(dir.path(), 11, Duration::ZERO).unwrap();
        later.append(&transition(11)).unwrap();
        drop(later);
        assert_eq!(recovered(dir.path(), 5), [5, 6, 7, 8]);
        // A name that is not a segment's is refused, with the file named.
        std::fs::write(dir.path().join("wal-notes.mcap"), b"").unwrap();
        let err = recover(dir.path(), 0, |_| true).unwrap_err().to_string();
        assert!(err.contains("wal-notes.mcap"), "{err}");
    }
}
