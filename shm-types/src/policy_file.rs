//! The policy file: the actor network's flat weights on disk, readable without libtorch.
//!
//! The learner writes one into every checkpoint (`policy.bin`) so that evaluation, pictures and
//! deployment need neither libtorch nor the learner's own checkpoint format. Layout, all
//! little-endian: magic `b"MPCNAVP1"`, `layout_id: u32`, `param_count: u32`, `version: u64`,
//! `updates: u64`, then `param_count` `f32` values.

use std::io::{Read, Write};
use std::path::Path;

use crate::policy::{ActorLayout, ActorNetwork, WeightsError};

const MAGIC: &[u8; 8] = b"MPCNAVP1";

/// A policy read back from disk.
#[derive(Debug, Clone)]
pub struct PolicyFile {
    /// The learner's policy version when it wrote the file: the
    /// [`WeightsHeader::version`](crate::WeightsHeader::version) of its latest broadcast (the
    /// weights are the actor's at writing time, updates since that broadcast included).
    pub version: u64,
    /// Gradient updates the learner had done when it wrote the file.
    pub updates: u64,
    /// The flat layout of `params` (see [`ActorLayout`]); checked by
    /// [`network`](Self::network), not by [`read`](Self::read).
    pub layout_id: u32,
    /// The actor network's weights, flat in the layout's order, as many as the header said.
    pub params: Vec<f32>,
}

/// Why a policy file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum PolicyFileError {
    /// The file could not be opened or read (missing, no permission, ...).
    #[error("{path}: {source}")]
    Io {
        /// The file read (a directory's `policy.bin`), as displayed.
        path: String,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The file is shorter than the 32-byte header or does not start with the magic
    /// `MPCNAVP1`: it is not a policy file.
    #[error(
        "{path}: not an mpcnav policy file (bad magic): pass a checkpoint directory or its policy.bin"
    )]
    BadMagic {
        /// The file read, as displayed.
        path: String,
    },
    /// The header is valid but the values after it are not the `param_count` it announces
    /// (a truncated or padded file).
    #[error("{path}: {source}")]
    Weights {
        /// The file read, as displayed.
        path: String,
        /// What is wrong with the weights.
        source: WeightsError,
    },
}

impl PolicyFile {
    /// Writes `params` atomically: to `<path>.partial`, fsync, rename.
    pub fn write(
        path: &Path,
        version: u64,
        updates: u64,
        layout: &ActorLayout,
        params: &[f32],
    ) -> std::io::Result<()> {
        let partial = path.with_extension("bin.partial");
        {
            let mut f = std::io::BufWriter::new(std::fs::File::create(&partial)?);
            f.write_all(MAGIC)?;
            f.write_all(&layout.layout_id.to_le_bytes())?;
            f.write_all(&(params.len() as u32).to_le_bytes())?;
            f.write_all(&version.to_le_bytes())?;
            f.write_all(&updates.to_le_bytes())?;
            for v in params {
                f.write_all(&v.to_le_bytes())?;
            }
            f.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        }
        std::fs::rename(&partial, path)
    }

    /// Reads and validates a policy file; a directory means its `policy.bin`.
    pub fn read(path: &Path) -> Result<Self, PolicyFileError> {
        let path = if path.is_dir() {
            path.join("policy.bin")
        } else {
            path.to_path_buf()
        };
        let shown = path.display().to_string();
        let io = |source| PolicyFileError::Io {
            path: shown.clone(),
            source,
        };
        let mut bytes = Vec::new();
        std::fs::File::open(&path)
            .and_then(|mut f| f.read_to_end(&mut bytes))
            .map_err(io)?;
        if bytes.len() < 32 || &bytes[..8] != MAGIC {
            return Err(PolicyFileError::BadMagic { path: shown });
        }
        let u32_at = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().unwrap());
        let u64_at = |i: usize| u64::from_le_bytes(bytes[i..i + 8].try_into().unwrap());
        let layout_id = u32_at(8);
        let count = u32_at(12) as usize;
        let body = &bytes[32..];
        if body.len() != count * 4 {
            return Err(PolicyFileError::Weights {
                path: shown,
                source: WeightsError::WrongLength {
                    layout: layout_id,
                    found: body.len() / 4,
                    expected: count,
                },
            });
        }
        let params = body
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        Ok(Self {
            version: u64_at(16),
            updates: u64_at(24),
            layout_id,
            params,
        })
    }

    /// The network, after checking the layout and values.
    pub fn network(&self) -> Result<ActorNetwork, WeightsError> {
        ActorNetwork::from_flat(self.layout_id, &self.params)
    }
}

/// The newest complete checkpoint directory (`ckpt-*`, names sort by update count) directly
/// under the first of `roots` that has one. The learner writes them; the learner (resume) and
/// the launcher (evaluation) look for them.
pub fn newest_checkpoint(roots: &[std::path::PathBuf]) -> Option<std::path::PathBuf> {
    roots.iter().find_map(|root| {
        std::fs::read_dir(root)
            .ok()?
            .flatten()
            .map(|e| e.file_name().to_string_lossy().to_string())
            .filter(|n| n.starts_with("ckpt-"))
            .max()
            .map(|name| root.join(name))
    })
}
