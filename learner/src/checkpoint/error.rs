//! Why a checkpoint could not be written or read back: one variant per thing the user has to
//! look at, each naming the file.

use std::path::PathBuf;

use super::{FORMAT_VERSION, STATE};
use crate::agent::StateError;
use crate::config::Algorithm;
use crate::replay::ReplayError;

/// Why a checkpoint could not be written or read back. Every variant names the path; a cause's
/// text is part of the message (not also a `source()`), so a chain prints it once.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// `<run dir>/checkpoints` could not be created.
    #[error("cannot create {}: {err}", .path.display())]
    CreateDir {
        /// The `checkpoints` directory.
        path: PathBuf,
        /// What the operating system reported.
        err: std::io::Error,
    },
    /// One file of a checkpoint being written under its temporary name (`file`: which one).
    #[error("writing checkpoint {}: {file}: {err}", .dir.display())]
    Write {
        /// The temporary `.tmp-ckpt-...` directory, removed again after the failure.
        dir: PathBuf,
        /// The file being written (`replay.bin`, `expert_replay.bin`, `agent.safetensors`,
        /// `policy.bin`, `state.json`) or `the directory` itself.
        file: &'static str,
        /// What failed in it (e.g. a full disk).
        err: WriteFileError,
    },
    /// The complete temporary directory could not be renamed to its `ckpt-` name; the previous
    /// checkpoint stays the newest.
    #[error("cannot rename {} to {}: {err}", .from.display(), .to.display())]
    Rename {
        /// The temporary directory.
        from: PathBuf,
        /// The `ckpt-<updates>-<unix ms>` name it was to get.
        to: PathBuf,
        /// What the operating system reported.
        err: std::io::Error,
    },
    /// `checkpoints/` could not be fsynced after the rename: the new checkpoint is in place but
    /// may not survive a power loss.
    #[error("cannot sync {}: {err}", .path.display())]
    Sync {
        /// The `checkpoints` directory.
        path: PathBuf,
        /// What the operating system reported.
        err: std::io::Error,
    },
    /// `checkpoints/` could not be listed to prune the old checkpoints (the new one is
    /// complete; a removal that fails is ignored).
    #[error("cannot prune old checkpoints in {}: {err}", .path.display())]
    Prune {
        /// The `checkpoints` directory.
        path: PathBuf,
        /// What the operating system reported.
        err: std::io::Error,
    },
    /// `--resume` was given a directory with neither `state.json` nor a `ckpt-*` checkpoint, in it
    /// or in its `checkpoints/`.
    #[error(
        "no checkpoint in {}: expected a checkpoint directory (with {STATE}) or a run directory with checkpoints/ckpt-*",
        .dir.display()
    )]
    NotFound {
        /// The directory given to `--resume`.
        dir: PathBuf,
    },
    /// A checkpoint file could not be read: `state.json`, or `agent.safetensors` for its
    /// checksum.
    #[error("cannot read {}: {err}", .path.display())]
    Read {
        /// `state.json` or `agent.safetensors` of the checkpoint.
        path: PathBuf,
        /// What the operating system reported.
        err: std::io::Error,
    },
    /// A replay file (`replay.bin`, `expert_replay.bin`) could not be opened, e.g. because it
    /// is missing.
    #[error("cannot open {}: {err}", .path.display())]
    Open {
        /// `replay.bin` or `expert_replay.bin` of the checkpoint.
        path: PathBuf,
        /// What the operating system reported.
        err: std::io::Error,
    },
    /// `state.json` is not JSON at all (cut short, or another file in its place).
    #[error("{} is not valid JSON: {err}", .path.display())]
    NotJson {
        /// `<checkpoint>/state.json`.
        path: PathBuf,
        /// serde_json's error, with line and column.
        err: serde_json::Error,
    },
    /// `state.json` states another `format_version` than this build's [`FORMAT_VERSION`], or none:
    /// resume it with the learner version that wrote it.
    #[error(
        "checkpoint {} has format version {}, this learner reads version {FORMAT_VERSION}: resume it with the learner version that wrote it",
        .dir.display(),
        or_none(*.found)
    )]
    FormatVersion {
        /// The checkpoint directory.
        dir: PathBuf,
        /// The version found; `None` when the field is missing or not a number.
        found: Option<u64>,
    },
    /// The checkpoint's actor layout is not this build's `ActorLayout::v1()`: its actor would not
    /// fit the networks or the broadcast.
    #[error(
        "checkpoint {} holds actor layout {}, this build uses layout {ours}",
        .dir.display(),
        or_none(*.found)
    )]
    Layout {
        /// The checkpoint directory.
        dir: PathBuf,
        /// The `layout_id` found; `None` when the field is missing or not a number.
        found: Option<u64>,
        /// This build's layout id (1).
        ours: u32,
    },
    /// `state.json` of the right version whose fields do not parse.
    #[error("{}: {err}", .path.display())]
    State {
        /// `<checkpoint>/state.json`.
        path: PathBuf,
        /// serde_json's error, naming the field and where it is.
        err: serde_json::Error,
    },
    /// `state.json`'s `algo` is not its `config.algo` (they are written equal: the file was
    /// edited); a resume would train `config.algo` on networks saved for the other.
    #[error(
        "{}: algo is \"{state}\" but config.algo is \"{config}\": set both to the algorithm that wrote the checkpoint",
        .path.display()
    )]
    Algorithm {
        /// `<checkpoint>/state.json`.
        path: PathBuf,
        /// The top-level `algo`.
        state: Algorithm,
        /// `config.algo`, what a resume would use.
        config: Algorithm,
    },
    /// `agent.safetensors` does not match the CRC-32 that `state.json` holds for it: the
    /// checkpoint is corrupt.
    #[error("{} does not match its checksum in {STATE}: the checkpoint is corrupt", .path.display())]
    AgentChecksum {
        /// `<checkpoint>/agent.safetensors`.
        path: PathBuf,
    },
    /// libtorch could not read `agent.safetensors`.
    #[error("cannot read {}: {err}", .path.display())]
    AgentFile {
        /// `<checkpoint>/agent.safetensors`.
        path: PathBuf,
        /// libtorch's reason (not safetensors, cut short, ...).
        err: tch::TchError,
    },
    /// `agent.safetensors` reads, but its tensors do not fit this algorithm's networks and
    /// optimisers.
    #[error("{}: {err}", .path.display())]
    AgentState {
        /// `<checkpoint>/agent.safetensors`.
        path: PathBuf,
        /// The first tensor that does not fit, and how.
        err: StateError,
    },
    /// A replay file is not a valid buffer: magic, version, dimensions, header, checksum, or
    /// cut short.
    #[error("reading {}: {err}", .path.display())]
    Replay {
        /// The `replay.bin` or `expert_replay.bin`.
        path: PathBuf,
        /// What is wrong with it.
        err: ReplayError,
    },
    /// A replay file's capacity differs from the configuration's: the buffer and `state.json` do
    /// not belong together (files of different checkpoints, or an edited `state.json`).
    #[error("{} holds {found} transitions of capacity, the configuration's `{key}` says {configured}", .path.display())]
    ReplayCapacity {
        /// `replay.bin` or `expert_replay.bin` of the checkpoint.
        path: PathBuf,
        /// The configuration key that sets its capacity: `replay_capacity` or
        /// `demonstrations.capacity`.
        key: &'static str,
        /// The capacity stored in the file, transitions.
        found: usize,
        /// The capacity the configuration asks for, transitions.
        configured: usize,
    },
    /// `rng.word_pos` in `state.json` is not a decimal number.
    #[error("checkpoint RNG word position {word_pos:?} is not a number")]
    RngWordPos {
        /// The value `state.json` holds instead.
        word_pos: String,
    },
}

/// What failed in one file of a checkpoint being written.
#[derive(Debug, thiserror::Error)]
pub enum WriteFileError {
    /// Creating, writing or fsyncing the file (or the directory) failed, e.g. on a full disk.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// libtorch could not write `agent.safetensors`.
    #[error(transparent)]
    Tch(#[from] tch::TchError),
    /// `state.json` could not be serialised.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
}

fn or_none(v: Option<u64>) -> String {
    v.map_or("none".to_string(), |v| v.to_string())
}
