//! The launcher's errors. Each message is one line the user reads after `launcher: error:`,
//! naming the file, key, cell or process concerned and, where it is not obvious, what to do.

use std::path::{Path, PathBuf};

/// What can go wrong in the launcher, by what the user has to look at.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A flag, a run-file key or a plan entry the launcher cannot run with; the message names
    /// it and what is allowed.
    #[error("{0}")]
    Config(String),
    /// A file or directory that could not be read, written, created or listed.
    #[error("cannot {action} {}: {error}", path.display())]
    File {
        /// What was tried, as a verb in the message: `"read"`, `"write"`, `"create"`, ...
        action: &'static str,
        /// The file or directory it was tried on.
        path: PathBuf,
        /// The operating system's error.
        error: std::io::Error,
    },
    /// A file the launcher read but cannot use (a run file, a CSV, a plan, a policy, a
    /// recording): fix or replace that file.
    #[error("{}: {reason}", path.display())]
    Content {
        /// The file that holds it.
        path: PathBuf,
        /// What is wrong with it: the parser's message or the check that failed.
        reason: String,
    },
    /// A recording that cannot be read or replayed; the message names the file and why.
    #[error("{0}")]
    Recording(String),
    /// The run directory or shared memory is held by another launcher, or cannot be set up.
    #[error("{0}")]
    Run(String),
    /// The run's binaries were built from different states of the code; the message names a
    /// source that changed between their builds and the command that rebuilds them all.
    #[error("{0}")]
    Build(String),
    /// A child process that could not be started or kept alive; its log says why.
    #[error("{0}")]
    Child(String),
    /// The launcher could not serialise its own data: a bug of the launcher.
    #[error("cannot serialise {what}: {reason}")]
    Serialise {
        /// What was being serialised, e.g. `"run.toml"`.
        what: &'static str,
        /// The serialiser's message.
        reason: String,
    },
}

/// The launcher's `Result`, with [`Error`] as its default error.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// For `map_err`: the I/O error of `action` (`"read"`, `"write"`, ...) on `path`.
    pub fn file(action: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> Self {
        move |error| Self::File {
            action,
            path: path.to_path_buf(),
            error,
        }
    }

    /// For `map_err`: serialising `what` failed.
    pub fn serialise<E: std::fmt::Display>(what: &'static str) -> impl FnOnce(E) -> Self {
        move |reason| Self::Serialise {
            what,
            reason: reason.to_string(),
        }
    }

    /// For `map_err`: `path` holds something unusable, as `reason` says.
    pub fn content<E: std::fmt::Display>(path: &Path) -> impl FnOnce(E) -> Self {
        move |reason| Self::Content {
            path: path.to_path_buf(),
            reason: reason.to_string(),
        }
    }
}
