//! Checkpoints: everything needed to resume a run as if it had never stopped.
//!
//! A checkpoint is a directory `checkpoints/ckpt-<updates>-<unix_ms>/` under the run directory:
//! - `state.json`: format version, actor layout id, algorithm, the full configuration, update
//!   and policy-version counters, ingest counters (accepted/rejected, episodes seen per actor),
//!   the RNG state, the learning curve, and the CRC-32 of the agent file. JSON because it
//!   is small and a user should be able to read it.
//! - `agent.safetensors`: every network (online and target), log(alpha), and each Adam's
//!   moments and step (safetensors: self-describing, readable from Python/numpy).
//! - `replay.bin`: the replay buffer as raw little-endian columns with its own header and CRC
//!   (fastest for ~250 MB, bit-exact, and trivially readable; bincode 3 is a tombstone).
//! - `expert_replay.bin`: the expert buffer in the same format, when the run keeps one
//!   (`demonstrations.batch_fraction > 0`).
//! - `policy.bin`: the actor alone in the broadcast layout with its version and update count
//!   (`shm_types::policy_file`), which evaluation and deployment read without libtorch; not
//!   read on resume.
//!
//! Atomicity: the directory is written under a `.tmp-...` name, every file and the directory
//! are fsynced, then it is renamed into place and the parent fsynced. Only complete
//! checkpoints ever carry a `ckpt-` name, so a writer killed at any point (even `kill -9`)
//! leaves the previous one as the newest usable checkpoint. Older ones are pruned after.

use shm_types::cli::Overrides;
use std::collections::HashMap;
use std::fs::{self, File};
use std::io::{BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use rand_chacha::ChaCha12Rng;
use serde::{Deserialize, Serialize};
use shm_types::policy::ActorLayout;
use tch::{Device, Tensor};

use crate::Error;
pub use crate::config::ResumeOverrides;
use crate::config::{Algorithm, LearnerConfig};
use crate::ingest::IngestCounters;
use crate::replay::{Replay, ReplayBuffer, ReplayError};
use crate::trainer::{CurvePoint, Trainer};

mod error;
pub use error::{CheckpointError, WriteFileError};

/// Bumped whenever the content or meaning of a checkpoint changes.
pub const FORMAT_VERSION: u32 = 1;

/// The learner's ChaCha12 stream exactly where it stood, so a resumed run draws the same batches
/// and noise as one that never stopped.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RngState {
    /// The 32-byte ChaCha key (derived from the configured `seed` at the start of the run).
    pub seed: [u8; 32],
    /// The ChaCha stream number (0: the learner never changes it).
    pub stream: u64,
    /// The ChaCha word position (a u128, as a decimal string: JSON numbers are f64).
    pub word_pos: String,
}

impl RngState {
    /// The state of `rng` now.
    pub fn capture(rng: &ChaCha12Rng) -> Self {
        Self {
            seed: rng.get_seed(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos().to_string(),
        }
    }

    /// A generator at exactly the captured position; fails only when `word_pos` is not a number (an
    /// edited `state.json`).
    pub fn restore(&self) -> Result<ChaCha12Rng, CheckpointError> {
        use rand::SeedableRng;
        let mut rng = ChaCha12Rng::from_seed(self.seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(
            self.word_pos
                .parse()
                .map_err(|_| CheckpointError::RngWordPos {
                    word_pos: self.word_pos.clone(),
                })?,
        );
        Ok(rng)
    }
}

/// The content of `state.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointState {
    /// The writer's [`FORMAT_VERSION`]; checked first on resume.
    pub format_version: u32,
    /// The actor's broadcast layout (`ActorLayout::v1()`: 1); checked on resume.
    pub layout_id: u32,
    /// The algorithm trained, for a reader of the file; always `config.algo` (which is what a
    /// resume uses: a file where they differ is refused).
    pub algo: Algorithm,
    /// The configuration the run trains with; a resume keeps it, changed only by the
    /// [`ResumeOverrides`].
    pub config: LearnerConfig,
    /// Update slots run when the checkpoint was written (skipped ones included).
    pub updates: u64,
    /// Update slots in which the algorithm had nothing to learn from (GPS before enough MPC data).
    pub skipped_updates: u64,
    /// Version of the latest broadcast weights; the resumed learner's next broadcast is the one
    /// after.
    pub policy_version: u64,
    /// Everything offered so far: accepted, rejected by reason, episodes seen per actor.
    pub ingest: IngestCounters,
    /// The learner's random stream when the checkpoint was written.
    pub rng: RngState,
    /// Wall time of the run so far, seconds, summed over resumed segments.
    pub wall_s: f64,
    /// The learning curve so far (`curves.csv`).
    pub curves: Vec<CurvePoint>,
    /// CRC-32 of `agent.safetensors` (`replay.bin` carries its own).
    pub agent_crc32: u32,
}

const STATE: &str = "state.json";
const AGENT: &str = "agent.safetensors";
const REPLAY: &str = "replay.bin";
const EXPERT_REPLAY: &str = "expert_replay.bin";
const POLICY: &str = "policy.bin";

/// Writes a checkpoint of `trainer` under `run_dir/checkpoints`; returns its directory.
pub fn write(trainer: &Trainer, run_dir: &Path) -> Result<PathBuf, CheckpointError> {
    let root = run_dir.join("checkpoints");
    fs::create_dir_all(&root).map_err(|err| CheckpointError::CreateDir {
        path: root.clone(),
        err,
    })?;
    let unix_ms = crate::trainer::unix_ns() / 1_000_000;
    let name = format!("ckpt-{:012}-{unix_ms}", trainer.updates);
    let tmp = root.join(format!(".tmp-{name}-{}", std::process::id()));
    let result = write_into(trainer, &tmp);
    if let Err((file, err)) = result {
        let _ = fs::remove_dir_all(&tmp);
        return Err(CheckpointError::Write {
            dir: tmp,
            file,
            err,
        });
    }
    let dst = root.join(&name);
    fs::rename(&tmp, &dst).map_err(|err| CheckpointError::Rename {
        from: tmp.clone(),
        to: dst.clone(),
        err,
    })?;
    // Every error names its path: a full disk or a vanished directory must say where.
    File::open(&root)
        .and_then(|dir| dir.sync_all())
        .map_err(|err| CheckpointError::Sync {
            path: root.clone(),
            err,
        })?;
    prune(&root, trainer.cfg.checkpoints_kept).map_err(|err| CheckpointError::Prune {
        path: root.clone(),
        err,
    })?;
    Ok(dst)
}

/// What `write_into` was writing when it failed: a file's name, or the directory itself.
const DIRECTORY: &str = "the directory";

/// Writes every file; an error says which file (see [`CheckpointError::Write`]).
fn write_into(trainer: &Trainer, dir: &Path) -> Result<(), (&'static str, WriteFileError)> {
    fn at<E: Into<WriteFileError>>(
        file: &'static str,
    ) -> impl FnOnce(E) -> (&'static str, WriteFileError) {
        move |e| (file, e.into())
    }
    fs::create_dir_all(dir).map_err(at(DIRECTORY))?;
    // Replay buffers: raw columns through a large buffer, then fsync.
    let write_ring = |name: &'static str, ring: &ReplayBuffer| {
        let file = File::create(dir.join(name)).map_err(at(name))?;
        let mut w = BufWriter::with_capacity(1 << 22, file);
        ring.write_to(&mut w).map_err(at(name))?;
        let file = w.into_inner().map_err(|e| at(name)(e.into_error()))?;
        file.sync_all().map_err(at(name))
    };
    write_ring(REPLAY, &trainer.replay.main)?;
    if let Some(expert) = &trainer.replay.expert {
        write_ring(EXPERT_REPLAY, expert)?;
    }

    // Networks and optimisers (host copies: safetensors writes host memory).
    let agent_path = dir.join(AGENT);
    let tensors: Vec<(String, Tensor)> = trainer
        .agent
        .state()
        .into_iter()
        .map(|(n, t)| (n, t.to_device(Device::Cpu)))
        .collect();
    Tensor::write_safetensors(&tensors, &agent_path).map_err(at(AGENT))?;
    File::open(&agent_path)
        .and_then(|f| f.sync_all())
        .map_err(at(AGENT))?;
    let agent_crc32 = file_crc32(&agent_path).map_err(at(AGENT))?;

    // The actor alone, in the broadcast layout: evaluation and deployment read it without
    // libtorch (`shm_types::policy_file`).
    shm_types::policy_file::PolicyFile::write(
        &dir.join(POLICY),
        trainer.policy_version,
        trainer.updates,
        &ActorLayout::v1(),
        &trainer.agent.actor().to_flat(),
    )
    .map_err(at(POLICY))?;

    let state = CheckpointState {
        format_version: FORMAT_VERSION,
        layout_id: ActorLayout::v1().layout_id,
        algo: trainer.cfg.algo,
        config: trainer.cfg.clone(),
        updates: trainer.updates,
        skipped_updates: trainer.skipped_updates,
        policy_version: trainer.policy_version,
        ingest: trainer.ingest.counters.clone(),
        rng: RngState::capture(&trainer.rng),
        wall_s: trainer.wall_s(),
        curves: trainer.curves.clone(),
        agent_crc32,
    };
    let state_path = dir.join(STATE);
    let json = serde_json::to_string_pretty(&state).map_err(at(STATE))?;
    File::create(&state_path)
        .and_then(|mut f| {
            f.write_all(json.as_bytes())?;
            f.sync_all()
        })
        .map_err(at(STATE))?;
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(at(DIRECTORY))?;
    Ok(())
}

/// Keeps the newest `kept` complete checkpoints; removes older ones and temporary directories
/// left by killed writers (other than a writer's own, which is already renamed by now).
fn prune(root: &Path, kept: usize) -> std::io::Result<()> {
    let mut complete = Vec::new();
    for entry in fs::read_dir(root)?.flatten() {
        let name = entry.file_name().to_string_lossy().to_string();
        if name.starts_with("ckpt-") {
            complete.push(name);
        } else if name.starts_with(".tmp-ckpt-") {
            let _ = fs::remove_dir_all(entry.path());
        }
    }
    complete.sort();
    let excess = complete.len().saturating_sub(kept);
    for name in &complete[..excess] {
        let _ = fs::remove_dir_all(root.join(name));
    }
    Ok(())
}

/// Finds the checkpoint to resume from: `dir` itself when it holds `state.json`, else the
/// newest `ckpt-*` in `dir` or in `dir/checkpoints`.
pub fn locate(dir: &Path) -> Result<PathBuf, CheckpointError> {
    if dir.join(STATE).is_file() {
        return Ok(dir.to_path_buf());
    }
    if let Some(newest) =
        shm_types::policy_file::newest_checkpoint(&[dir.to_path_buf(), dir.join("checkpoints")])
    {
        return Ok(newest);
    }
    Err(CheckpointError::NotFound {
        dir: dir.to_path_buf(),
    })
}

/// Reads and checks `state.json` of a checkpoint directory.
pub fn read_state(dir: &Path) -> Result<CheckpointState, CheckpointError> {
    let path = dir.join(STATE);
    let text = fs::read_to_string(&path).map_err(|err| CheckpointError::Read {
        path: path.clone(),
        err,
    })?;
    // Check the version before the full schema, so an old or new checkpoint gets the right
    // message rather than a field error.
    let probe: serde_json::Value =
        serde_json::from_str(&text).map_err(|err| CheckpointError::NotJson {
            path: path.clone(),
            err,
        })?;
    let version = probe.get("format_version").and_then(|v| v.as_u64());
    if version != Some(u64::from(FORMAT_VERSION)) {
        return Err(CheckpointError::FormatVersion {
            dir: dir.to_path_buf(),
            found: version,
        });
    }
    let layout = probe.get("layout_id").and_then(|v| v.as_u64());
    let ours = ActorLayout::v1().layout_id;
    if layout != Some(u64::from(ours)) {
        return Err(CheckpointError::Layout {
            dir: dir.to_path_buf(),
            found: layout,
            ours,
        });
    }
    let state: CheckpointState =
        serde_json::from_str(&text).map_err(|err| CheckpointError::State {
            path: path.clone(),
            err,
        })?;
    if state.algo != state.config.algo {
        return Err(CheckpointError::Algorithm {
            path,
            state: state.algo,
            config: state.config.algo,
        });
    }
    Ok(state)
}

/// Rebuilds a trainer from the checkpoint in `dir` (see [`locate`]).
///
/// Fails with [`Error::Checkpoint`] for what is wrong with the checkpoint's files, and
/// [`Error::Trainer`] when its configuration (with `overrides`) cannot start a trainer here.
pub fn resume(dir: &Path, overrides: &ResumeOverrides) -> Result<Trainer, Error> {
    let dir = locate(dir)?;
    let state = read_state(&dir)?;
    let mut cfg = state.config.clone();
    overrides.apply(&mut cfg);
    let mut trainer = Trainer::new(cfg)?;

    let agent_path = dir.join(AGENT);
    let crc = file_crc32(&agent_path).map_err(|err| CheckpointError::Read {
        path: agent_path.clone(),
        err,
    })?;
    if crc != state.agent_crc32 {
        return Err(CheckpointError::AgentChecksum { path: agent_path }.into());
    }
    let mut tensors: HashMap<String, Tensor> = Tensor::read_safetensors(&agent_path)
        .map_err(|err| CheckpointError::AgentFile {
            path: agent_path.clone(),
            err,
        })?
        .into_iter()
        .collect();
    trainer
        .agent
        .load_state(&mut tensors)
        .map_err(|err| CheckpointError::AgentState {
            path: agent_path.clone(),
            err,
        })?;

    let main = read_ring(&dir, REPLAY, "replay_capacity", trainer.cfg.replay_capacity)?;
    let d = &trainer.cfg.demonstrations;
    let expert = (d.batch_fraction > 0.0)
        .then(|| read_ring(&dir, EXPERT_REPLAY, "demonstrations.capacity", d.capacity))
        .transpose()?;
    trainer.replay = Replay::new(main, expert, d.batch_fraction);
    trainer.ingest.counters = state.ingest;
    trainer.rng = state.rng.restore()?;
    trainer.updates = state.updates;
    trainer.skipped_updates = state.skipped_updates;
    trainer.policy_version = state.policy_version;
    trainer.curves = state.curves;
    trainer.restart_clock(state.wall_s);
    tracing::info!(
        checkpoint = %dir.display(),
        updates = trainer.updates,
        accepted = trainer.ingest.counters.accepted,
        buffer = trainer.replay.len(),
        "resumed"
    );
    Ok(trainer)
}

/// Reads the ring `name` of a checkpoint and checks its capacity against the config's `key`.
fn read_ring(
    dir: &Path,
    name: &str,
    key: &'static str,
    configured: usize,
) -> Result<ReplayBuffer, CheckpointError> {
    let path = dir.join(name);
    let file = File::open(&path).map_err(|err| CheckpointError::Open {
        path: path.clone(),
        err,
    })?;
    ReplayBuffer::read_from(BufReader::with_capacity(1 << 22, file), configured).map_err(|err| {
        match err {
            ReplayError::Capacity { found, .. } => CheckpointError::ReplayCapacity {
                path,
                key,
                found,
                configured,
            },
            err => CheckpointError::Replay { path, err },
        }
    })
}

fn file_crc32(path: &Path) -> std::io::Result<u32> {
    use std::io::Read;
    let mut f = BufReader::with_capacity(1 << 20, File::open(path)?);
    let mut h = crc32fast::Hasher::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            return Ok(h.finalize());
        }
        h.update(&buf[..n]);
    }
}
