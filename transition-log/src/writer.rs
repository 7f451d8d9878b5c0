//! Recording: transitions into a chunked, compressed, self-describing MCAP file.

use std::fs::{File, OpenOptions};
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use mcap::records::MessageHeader;
use mcap::{Compression, WriteOptions};
use shm_types::Transition;

use crate::cdr;
use crate::config::{ChunkCompression, RecordOptions};
use crate::error::WriteError;
use crate::metadata::{RunMetadata, unix_now_ns};
use crate::schema::{
    ENCODED_LEN, MESSAGE_ENCODING, METADATA_NAME, SCHEMA_ENCODING, SCHEMA_NAME, SCHEMA_TEXT,
    SCHEMA_VERSION, TOPIC,
};

/// Message timestamps: the wall clock at creation plus a monotonic clock's elapsed time, so
/// times never go backwards (an NTP step cannot reorder a recording) yet read as real dates in
/// Foxglove and `mcap info`.
#[derive(Debug)]
struct LogClock {
    anchor_unix_ns: u64,
    start: Instant,
}

impl LogClock {
    fn start() -> Self {
        Self {
            anchor_unix_ns: unix_now_ns(),
            start: Instant::now(),
        }
    }

    fn now_ns(&self) -> u64 {
        self.anchor_unix_ns + self.start.elapsed().as_nanos() as u64
    }
}

/// What a finished recording holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriteSummary {
    /// The recording, as its path was given when the writer was created.
    pub path: PathBuf,
    /// Transitions written (one MCAP message each).
    pub messages: u64,
    /// File size in bytes.
    pub bytes: u64,
}

/// `path` if nothing is there, else the first free `<stem>.<n>.<ext>` (n = 1, 2, ...): a
/// recording that goes on after a learner restart continues in the next segment and never
/// overwrites the previous one. Replay the segments in order (`--mcap` per file).
pub fn next_free_segment(path: &Path) -> PathBuf {
    if !path.exists() {
        return path.to_path_buf();
    }
    let stem = path.file_stem().unwrap_or_default().to_string_lossy();
    let ext = path
        .extension()
        .map(|e| format!(".{}", e.to_string_lossy()))
        .unwrap_or_default();
    (1u32..)
        .map(|n| path.with_file_name(format!("{stem}.{n}{ext}")))
        .find(|p| !p.exists())
        .expect("some segment number is free")
}

/// Writes transitions to one MCAP file; see the crate docs for the layout.
///
/// Call [`finish`](Self::finish) to write the summary and footer and see any error; dropping
/// the writer finishes it too, logging an error instead of returning it.
pub struct TranscriptWriter {
    path: PathBuf,
    mcap: Option<mcap::Writer<BufWriter<File>>>,
    channel_id: u16,
    sequence: u32,
    clock: LogClock,
    buf: Vec<u8>,
    messages: u64,
    flush_interval: Option<Duration>,
    last_flush: Instant,
}

impl std::fmt::Debug for TranscriptWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TranscriptWriter")
            .field("path", &self.path)
            .field("messages", &self.messages)
            .finish_non_exhaustive()
    }
}

impl TranscriptWriter {
    /// Creates a recording with the default [`RecordOptions`] (refuses an existing file).
    pub fn create(path: impl AsRef<Path>, meta: &RunMetadata) -> Result<Self, WriteError> {
        Self::create_with(path, meta, &RecordOptions::default())
    }

    /// Creates a recording: writes the header, the `mpcnav.run` metadata record (first, outside
    /// any chunk, so even a file cut off right after creation says what it is), the schema and
    /// the channel.
    pub fn create_with(
        path: impl AsRef<Path>,
        meta: &RunMetadata,
        options: &RecordOptions,
    ) -> Result<Self, WriteError> {
        let path = path.as_ref().to_path_buf();
        let mut open = OpenOptions::new();
        open.write(true);
        if options.overwrite {
            open.create(true).truncate(true);
        } else {
            open.create_new(true);
        }
        let file = open.open(&path).map_err(|source| {
            if source.kind() == std::io::ErrorKind::AlreadyExists {
                WriteError::Exists { path: path.clone() }
            } else {
                WriteError::Create {
                    path: path.clone(),
                    source,
                }
            }
        })?;
        let compression = match options.compression {
            ChunkCompression::Zstd => Some(Compression::Zstd),
            ChunkCompression::Lz4 => Some(Compression::Lz4),
            ChunkCompression::None => None,
        };
        let write_options = WriteOptions::new()
            .profile("ros2")
            .library(concat!("mpcnav-transition-log/", env!("CARGO_PKG_VERSION")))
            .compression(compression)
            .compression_level(options.compression_level)
            .compression_threads(options.compression_threads)
            .chunk_size(Some(options.chunk_size_bytes.max(1)));
        let err = |e: mcap::McapError| WriteError::write(&path, e);
        let mut mcap = write_options
            .create(BufWriter::with_capacity(256 * 1024, file))
            .map_err(err)?;

        let mut meta = meta.clone();
        meta.schema_version = SCHEMA_VERSION;
        if meta.created_unix_ns == 0 {
            meta.created_unix_ns = unix_now_ns();
        }
        mcap.write_metadata(&mcap::records::Metadata {
            name: METADATA_NAME.to_string(),
            metadata: meta.to_map(),
        })
        .map_err(err)?;
        let schema_id = mcap
            .add_schema(SCHEMA_NAME, SCHEMA_ENCODING, SCHEMA_TEXT.as_bytes())
            .map_err(err)?;
        let channel_id = mcap
            .add_channel(schema_id, TOPIC, MESSAGE_ENCODING, &Default::default())
            .map_err(err)?;
        // Make the header, metadata, schema and channel durable before the first message.
        mcap.flush().map_err(err)?;
        tracing::info!(path = %path.display(), world = %meta.world, "recording transitions");
        Ok(Self {
            path,
            mcap: Some(mcap),
            channel_id,
            sequence: 0,
            clock: LogClock::start(),
            buf: Vec::with_capacity(ENCODED_LEN),
            messages: 0,
            flush_interval: (options.flush_interval_ms > 0)
                .then(|| Duration::from_millis(options.flush_interval_ms)),
            last_flush: Instant::now(),
        })
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Transitions written so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Appends one transition, stamped with the current log time (also its publish time: a
    /// transition carries no timestamp of its own). Closes the chunk when the flush interval
    /// has passed.
    pub fn write(&mut self, t: &Transition) -> Result<(), WriteError> {
        let now = self.clock.now_ns();
        self.buf.clear();
        cdr::encode_into(t, &mut self.buf);
        let header = MessageHeader {
            channel_id: self.channel_id,
            sequence: self.sequence,
            log_time: now,
            publish_time: now,
        };
        let mcap = self
            .mcap
            .as_mut()
            .expect("mcap writer present until finish");
        mcap.write_to_known_channel(&header, &self.buf)
            .map_err(|e| WriteError::write(&self.path, e))?;
        self.sequence = self.sequence.wrapping_add(1);
        self.messages += 1;
        if let Some(interval) = self.flush_interval
            && self.last_flush.elapsed() >= interval
        {
            self.flush()?;
        }
        Ok(())
    }

    /// Closes the current chunk and hands it to the OS: everything written so far survives a
    /// crash of this process from here on.
    pub fn flush(&mut self) -> Result<(), WriteError> {
        self.last_flush = Instant::now();
        let mcap = self
            .mcap
            .as_mut()
            .expect("mcap writer present until finish");
        mcap.flush().map_err(|e| WriteError::write(&self.path, e))
    }

    /// Writes the summary section and footer, and syncs the file to disk.
    pub fn finish(mut self) -> Result<WriteSummary, WriteError> {
        self.finish_inner()
    }

    fn finish_inner(&mut self) -> Result<WriteSummary, WriteError> {
        let Some(mut mcap) = self.mcap.take() else {
            return Err(WriteError::write(&self.path, "already finished"));
        };
        let err = |e: &dyn std::fmt::Display| WriteError::write(&self.path, e);
        mcap.finish().map_err(|e| err(&e))?;
        let file = mcap
            .into_inner()
            .into_inner()
            .map_err(|e| err(&e.into_error()))?;
        file.sync_all().map_err(|e| err(&e))?;
        let bytes = file.metadata().map(|m| m.len()).unwrap_or(0);
        tracing::info!(path = %self.path.display(), messages = self.messages, bytes, "recording finished");
        Ok(WriteSummary {
            path: self.path.clone(),
            messages: self.messages,
            bytes,
        })
    }
}

impl Drop for TranscriptWriter {
    fn drop(&mut self) {
        if self.mcap.is_some()
            && let Err(e) = self.finish_inner()
        {
            tracing::error!("{e}");
        }
    }
}
