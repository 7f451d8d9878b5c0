//! The settings of the writer ([`RecordOptions`]) and of the feeder ([`ReplayOptions`]), for
//! programs that embed this crate (serde, unknown keys rejected, every field defaulted). The
//! launcher's run file has no table for them: its recordings and replays use the defaults.

use serde::{Deserialize, Serialize};

/// Chunk compression of a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ChunkCompression {
    /// zstd: smaller files than lz4 on observation floats (see the README's benchmark) at a
    /// speed far above what a run produces.
    #[default]
    Zstd,
    /// lz4 frame: faster to write and read than zstd (about twice the recording rate in the
    /// README's benchmark), files about 15 % larger.
    Lz4,
    /// No compression (for debugging with a hex viewer).
    None,
}

/// Writer settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecordOptions {
    /// Compression of every chunk (`"zstd"`, `"lz4"` or `"none"`; default zstd). Readers need
    /// no setting: each chunk record names its compression.
    pub compression: ChunkCompression,
    /// Compression level (zstd 1-19, 0 = the library default, 3; lz4 0-12).
    pub compression_level: u32,
    /// zstd worker threads; 0 compresses on the writing thread, which keeps a learner's cores
    /// for training (a chunk compresses in about a millisecond).
    pub compression_threads: u32,
    /// Target uncompressed chunk size. A chunk is the unit that survives a crash: smaller
    /// chunks lose less on kill -9 and compress a little worse.
    pub chunk_size_bytes: u64,
    /// Close the current chunk after this long, so that a crash loses at most this much of a
    /// slow run (0: only when the chunk is full).
    pub flush_interval_ms: u64,
    /// Replace an existing file instead of refusing to.
    pub overwrite: bool,
}

impl Default for RecordOptions {
    fn default() -> Self {
        Self {
            compression: ChunkCompression::Zstd,
            compression_level: 0,
            compression_threads: 0,
            chunk_size_bytes: 1024 * 1024,
            flush_interval_ms: 1000,
            overwrite: false,
        }
    }
}

/// Replay-feeder settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReplayOptions {
    /// iceoryx2 node name of the feeder.
    pub node_name: String,
    /// Actor id to publish under instead of the recorded one (`None` keeps the recorded id).
    pub actor_id: Option<u32>,
    /// Ignore the learner's rate-limiter allowance (prefill): publish as fast as the learner
    /// drains, bounded only by `max_in_flight`.
    pub ignore_allowance: bool,
    /// With `ignore_allowance`: most transitions sent but not yet counted as accepted by the
    /// learner. Keeps the learner's subscriber buffer (4096) from overflowing, which would
    /// silently drop the oldest samples.
    pub max_in_flight: u64,
    /// Stop when no learner status arrived for this long.
    pub learner_timeout_ms: u64,
    /// Stop after this many transitions over all files (`None`: everything).
    pub max_transitions: Option<u64>,
    /// Transitions published between two wake-up notifications (1 = notify after each, as an
    /// actor does; larger batches cost the learner fewer wake-ups).
    pub notify_batch: u32,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        Self {
            node_name: "replay".to_string(),
            actor_id: None,
            ignore_allowance: false,
            max_in_flight: 2048,
            learner_timeout_ms: 5000,
            max_transitions: None,
            notify_batch: 64,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn partial_toml_fills_defaults_and_unknown_keys_are_rejected() {
        let record: RecordOptions = toml::from_str("compression = \"lz4\"\n").unwrap();
        assert_eq!(record.compression, ChunkCompression::Lz4);
        assert_eq!(record.chunk_size_bytes, 1024 * 1024);
        let replay: ReplayOptions = toml::from_str("ignore_allowance = true\n").unwrap();
        assert!(replay.ignore_allowance);
        assert_eq!(replay.learner_timeout_ms, 5000);
        let err = toml::from_str::<RecordOptions>("chunk_size = 1\n").unwrap_err();
        assert!(err.to_string().contains("chunk_size"), "{err}");
        let err = toml::from_str::<ReplayOptions>("notify = 1\n").unwrap_err();
        assert!(err.to_string().contains("notify"), "{err}");
    }
}
