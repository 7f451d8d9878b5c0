//! The learner's top-level error, what [`crate::process::run`] and
//! [`crate::checkpoint::resume`] return: one variant per part that can fail.
//!
//! Every error of the crate is one line that names what failed (a path, a config key, a
//! service) and, where there is one, what the user can do. A cause's text is part of that line
//! rather than also a `source()`, so the binaries' `anyhow` chains (`{:#}`) print it once.

use std::path::PathBuf;

use crate::checkpoint::CheckpointError;
use crate::trainer::TrainerError;
use crate::wal::WalError;

/// Why the learner process, or a resume, failed. Each variant's message is the failing part's own
/// one-line error.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The `--run` prefix is not a valid run namespace, or the learner's iceoryx2 node could not be
    /// created.
    #[error(transparent)]
    Namespace(#[from] shm_types::NamespaceError),
    /// A service of the run could not be opened, or a port on it failed: e.g. a process of another
    /// mpcnav version on the same prefix.
    #[error(transparent)]
    Port(#[from] shm_types::endpoints::PortError),
    /// The trainer could not be built: configuration, device or matmul precision.
    #[error(transparent)]
    Trainer(#[from] TrainerError),
    /// A checkpoint could not be written, found or read back.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// The write-ahead log could not be recovered or opened at start (once running, a failing log
    /// is logged and dropped, and training goes on).
    #[error(transparent)]
    Wal(#[from] WalError),
    /// The run directory could not be created.
    #[error("cannot create run dir {}: {err}", .path.display())]
    RunDir {
        /// The directory given with `--run-dir`.
        path: PathBuf,
        /// What the operating system reported.
        err: std::io::Error,
    },
    /// `curves.csv` next to the checkpoints.
    #[error("cannot write {}: {err}", .path.display())]
    Curves {
        /// `<run dir>/curves.csv`.
        path: PathBuf,
        /// Writing `curves.csv.partial` or renaming it into place failed with this.
        err: std::io::Error,
    },
    /// The iceoryx2 WaitSet the event loop sleeps on (`action`: what was being done).
    #[error("{action}: {reason}")]
    WaitSet {
        /// What was being done, e.g. `cannot attach the transitions event`.
        action: &'static str,
        /// iceoryx2's error, `Debug`-formatted (its types say nothing through `Display`).
        reason: String,
    },
}
