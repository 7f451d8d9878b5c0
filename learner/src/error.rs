//! The learner's top-level error, what [`crate::process::run`] and
//! [`crate::checkpoint::resume`] return: one variant per part that can fail.
//!
//! Every error of the crate is one line that names what failed (a path, a config key, a
//! service) and, where there is one, what the user can do. A cause's text is part of that line
//! rather than also a `source()`, so the binaries' `anyhow` chains (`{:#}`) print it once.

use std::path::PathBuf;

use crate::checkpoint::CheckpointError;
use crate::config::ConfigError;
use crate::trainer::TrainerError;
use crate::wal::WalError;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Namespace(#[from] shm_types::NamespaceError),
    #[error(transparent)]
    Port(#[from] shm_types::endpoints::PortError),
    #[error(transparent)]
    Tch(#[from] tch::TchError),
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Trainer(#[from] TrainerError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error(transparent)]
    Wal(#[from] WalError),
    #[error("cannot create run dir {}: {err}", .path.display())]
    RunDir { path: PathBuf, err: std::io::Error },
    /// `curves.csv` next to the checkpoints.
    #[error("cannot write {}: {err}", .path.display())]
    Curves { path: PathBuf, err: std::io::Error },
    /// The iceoryx2 WaitSet the event loop sleeps on (`action`: what was being done).
    #[error("{action}: {reason}")]
    WaitSet {
        action: &'static str,
        reason: String,
    },
}
