//! Errors of recording and reading: each one line, naming the file and what is wrong with it.

use std::path::{Path, PathBuf};

use crate::cdr::CdrError;
use crate::schema::{SCHEMA_NAME, SCHEMA_VERSION};

/// Why a recording could not be written.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// The path is taken and [`RecordOptions::overwrite`](crate::RecordOptions::overwrite) is
    /// off: recordings are never replaced by accident. Pick a new path (or
    /// [`next_free_segment`](crate::next_free_segment)) or set `overwrite`.
    #[error(
        "{}: file already exists (choose a new path, or set `RecordOptions::overwrite`)",
        .path.display()
    )]
    Exists {
        /// The existing file.
        path: PathBuf,
    },
    /// The file could not be opened for writing (missing directory, permissions, read-only
    /// file system, ...).
    #[error("{}: cannot create the recording: {source}", .path.display())]
    Create {
        /// The recording that was to be created.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// Writing to the opened recording failed: an MCAP or I/O error (disk full, ...) while
    /// writing the header, metadata, schema or channel, a message, closing a chunk, writing
    /// the summary and footer or syncing the file. Messages in chunks closed before the
    /// failure stay readable.
    #[error("{}: writing the recording failed: {detail}", .path.display())]
    Write {
        /// The recording being written.
        path: PathBuf,
        /// The underlying error, as text.
        detail: String,
    },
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
    /// The file could not be opened or read (missing, permissions, an I/O error mid-read).
    #[error("{}: cannot read: {source}", .path.display())]
    Io {
        /// The file being read.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The file does not start with the 8-byte MCAP magic: empty, shorter than the magic, or
    /// some other format.
    #[error("{}: not an MCAP file ({detail})", .path.display())]
    NotMcap {
        /// The file being read.
        path: PathBuf,
        /// Which of those it is.
        detail: String,
    },
    /// A valid MCAP file, but not a recording of ours: no channel has schema
    /// [`SCHEMA_NAME`] and there is no `mpcnav.run` metadata record (another program's
    /// recording, or a file of ours cut off before its first records).
    #[error(
        "{}: holds no mpcnav transitions: no channel with schema {SCHEMA_NAME} and no mpcnav.run metadata{}",
        .path.display(),
        describe_found(.found_schemas, *.truncated)
    )]
    NotTransitions {
        /// The file being read.
        path: PathBuf,
        /// Names of the schemas the file does hold, sorted and deduplicated (empty if none),
        /// so the user sees what the file is instead.
        found_schemas: Vec<String>,
        /// The file was cut off (no MCAP end magic) before any of our records.
        truncated: bool,
    },
    /// The file has a schema named [`SCHEMA_NAME`] whose field definitions differ from this
    /// build's schema version: a recording of another version, or a hand-written schema with
    /// a wrong field. Comments, whitespace and constants are not compared.
    #[error(
        "{}: schema {SCHEMA_NAME} is not this build's version {SCHEMA_VERSION}: {detail}",
        .path.display()
    )]
    SchemaMismatch {
        /// The file being read.
        path: PathBuf,
        /// The first differing, missing or extra field definition, with its position.
        detail: String,
    },
    /// Our schema name with an encoding this reader cannot decode: schema encoding other than
    /// `ros2msg`, or a channel of our schema whose message encoding is not `cdr`.
    #[error("{}: {what} is {found:?}, expected {expected:?}", .path.display())]
    WrongEncoding {
        /// The file being read.
        path: PathBuf,
        /// Which encoding is wrong (`"schema encoding"` or `"message encoding of channel"`).
        what: &'static str,
        /// The encoding the file declares.
        found: String,
        /// The encoding required (`"ros2msg"` or `"cdr"`).
        expected: &'static str,
    },
    /// The file is damaged: in a finished file (it ends with the MCAP end magic), an
    /// unreadable record or a CRC mismatch (chunk, data section or summary), which in a file
    /// without end magic instead ends reading at its last complete chunk; in any file, a
    /// message on a channel no channel record defined, or a record with an opcode the MCAP
    /// spec reserves.
    #[error("{}: corrupt MCAP: {detail}", .path.display())]
    Corrupt {
        /// The file being read.
        path: PathBuf,
        /// The `mcap` crate's or the reader's description of the damage.
        detail: String,
    },
    /// A message on a transition channel is not a valid CDR transition of this schema.
    #[error("{}: message {index} is not a valid transition: {source}", .path.display())]
    BadMessage {
        /// The file being read.
        path: PathBuf,
        /// Position of the message among the file's transition messages, from 0.
        index: u64,
        /// What is wrong with its bytes, naming the field.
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
