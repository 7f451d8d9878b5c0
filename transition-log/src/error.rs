//! Errors of recording and reading: each one line, naming the file and what is wrong with it.

use std::path::{Path, PathBuf};

use crate::cdr::CdrError;
use crate::schema::{SCHEMA_NAME, SCHEMA_VERSION};

/// Why a recording could not be written.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error(
        "{}: file already exists (choose a new path or set record.overwrite = true)",
        .path.display()
    )]
    Exists { path: PathBuf },
    #[error("{}: cannot create the recording: {source}", .path.display())]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: writing the recording failed: {detail}", .path.display())]
    Write { path: PathBuf, detail: String },
}

impl WriteError {
    pub(crate) fn write(path: &Path, detail: impl std::fmt::Display) -> Self {
        Self::Write {
            path: path.to_path_buf(),
            detail: detail.to_string(),
        }
    }
}

/// Why a file cannot be read as a transition recording.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("{}: cannot read: {source}", .path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: not an MCAP file ({detail})", .path.display())]
    NotMcap { path: PathBuf, detail: String },
    #[error(
        "{}: holds no mpcnav transitions: no channel with schema {SCHEMA_NAME} and no mpcnav.run metadata{}",
        .path.display(),
        describe_found(.found_schemas, *.truncated)
    )]
    NotTransitions {
        path: PathBuf,
        found_schemas: Vec<String>,
        truncated: bool,
    },
    #[error(
        "{}: schema {SCHEMA_NAME} is not this build's version {SCHEMA_VERSION}: {detail}",
        .path.display()
    )]
    SchemaMismatch { path: PathBuf, detail: String },
    #[error("{}: {what} is {found:?}, expected {expected:?}", .path.display())]
    WrongEncoding {
        path: PathBuf,
        what: &'static str,
        found: String,
        expected: &'static str,
    },
    #[error("{}: corrupt MCAP (the file is complete, so this is damage, not a cut-off): {detail}", .path.display())]
    Corrupt { path: PathBuf, detail: String },
    #[error("{}: message {index} is not a valid transition: {source}", .path.display())]
    BadMessage {
        path: PathBuf,
        index: u64,
        source: CdrError,
    },
}

fn describe_found(found: &[String], truncated: bool) -> String {
    let mut text = String::new();
    if !found.is_empty() {
        text.push_str(&format!(" (schemas found: {})", found.join(", ")));
    }
    if truncated {
        text.push_str(" (the file is cut short before any of our records)");
    }
    text
}
