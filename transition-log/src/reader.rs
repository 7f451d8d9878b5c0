//! Reading: validation of a recording and iteration over its transitions.
//!
//! The reader walks the file front to back with the `mcap` crate's linear (streaming) reader,
//! so it needs neither the summary section nor the footer: a recording cut off by a crash reads
//! up to its last complete chunk. Chunk CRCs are checked before any message of a chunk is
//! handed out, so a half-written chunk contributes nothing rather than garbage.
//!
//! Cut-off versus damage: a file that does not end with the MCAP end magic was never finished,
//! so the first unreadable record is where the writer stopped; reading ends there and the
//! [`ReadReport`] says so. A finished file (end magic present) that fails to parse is damaged:
//! that is an error.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use shm_types::Transition;

use crate::cdr;
use crate::error::ReadError;
use crate::metadata::RunMetadata;
use crate::schema::{
    MESSAGE_ENCODING, METADATA_NAME, SCHEMA_ENCODING, SCHEMA_NAME, check_schema_text,
};

/// Bytes requested from the file at a time when the reader asks for less.
const READ_BLOCK: usize = 256 * 1024;

/// What reading a file found.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct ReadReport {
    /// Transitions handed out so far (all of them once iteration has ended).
    pub messages: u64,
    /// The file was never finished (no end magic): it was read up to its last complete chunk.
    pub recovered_from_truncated: bool,
    /// Why reading a cut-off file stopped (the `mcap` crate's description of the first
    /// unreadable record).
    pub truncation_detail: Option<String>,
    /// Messages on channels of other schemas, skipped.
    pub foreign_messages: u64,
    /// File size in bytes.
    pub file_bytes: u64,
}

/// One transition with its MCAP timestamps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StampedTransition {
    /// MCAP log time (ns; our writer: wall clock at creation + monotonic elapsed).
    pub log_time_ns: u64,
    /// MCAP publish time (ns); our writer stores the log time here too, as a transition
    /// carries no timestamp of its own. Other writers may differ.
    pub publish_time_ns: u64,
    /// The decoded transition.
    pub transition: Transition,
}

/// Reads the transitions of one recording; also an `Iterator` over `Result<Transition, _>`.
pub struct TranscriptReader {
    path: PathBuf,
    file: File,
    linear: LinearReader,
    /// The file ends with the MCAP end magic (it was finished).
    complete: bool,
    /// Schema id -> whether it is our (validated) transition schema; others keep their name.
    schemas: HashMap<u16, Option<String>>,
    /// Channel id -> whether its messages are transitions.
    channels: HashMap<u16, bool>,
    metadata: Option<RunMetadata>,
    metadata_map: Option<BTreeMap<String, String>>,
    pending: Option<StampedTransition>,
    report: ReadReport,
    done: bool,
}

impl std::fmt::Debug for TranscriptReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TranscriptReader")
            .field("path", &self.path)
            .field("report", &self.report)
            .finish_non_exhaustive()
    }
}

/// Outcome of pulling the next record out of the file.
// Moved once per message; boxing the transition would allocate per message instead.
#[allow(clippy::large_enum_variant)]
enum Step {
    Transition(StampedTransition),
    Other,
    End,
}

impl TranscriptReader {
    /// Opens and validates a recording: it must be MCAP, and it must identify as ours by a
    /// channel of schema [`SCHEMA_NAME`] (encoding `ros2msg`, text of this schema version,
    /// messages `cdr`) or by the `mpcnav.run` metadata record. Reads up to the first
    /// transition, so a file of another schema fails here, not half-way through a replay.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, ReadError> {
        let path = path.as_ref().to_path_buf();
        let io_err = |source| ReadError::Io {
            path: path.clone(),
            source,
        };
        let mut file = File::open(&path).map_err(io_err)?;
        let file_bytes = file.metadata().map_err(io_err)?.len();
        let (starts_with_magic, complete) = check_magic(&mut file, file_bytes).map_err(io_err)?;
        if !starts_with_magic {
            let detail = if file_bytes == 0 {
                "the file is empty".to_string()
            } else if file_bytes < mcap::MAGIC.len() as u64 {
                format!("only {file_bytes} bytes, shorter than the MCAP magic")
            } else {
                "its first 8 bytes are not the MCAP magic".to_string()
            };
            return Err(ReadError::NotMcap { path, detail });
        }
        let options = LinearReaderOptions::default()
            .with_skip_end_magic(!complete)
            .with_prevalidate_chunk_crcs(true)
            .with_validate_data_section_crc(complete)
            .with_validate_summary_section_crc(complete)
            // No sane transition record comes near this; a corrupt length does.
            .with_record_length_limit(256 * 1024 * 1024);
        let mut reader = Self {
            path,
            file,
            linear: LinearReader::new_with_options(options),
            complete,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            metadata: None,
            metadata_map: None,
            pending: None,
            report: ReadReport {
                file_bytes,
                ..ReadReport::default()
            },
            done: false,
        };
        reader.pending = loop {
            match reader.step()? {
                Step::Transition(t) => break Some(t),
                Step::Other => {}
                Step::End => break None,
            }
        };
        let ours = reader.channels.values().any(|&ours| ours) || reader.metadata_map.is_some();
        if !ours {
            let mut found: Vec<String> = reader.schemas.values().flatten().cloned().collect();
            found.sort();
            found.dedup();
            return Err(ReadError::NotTransitions {
                path: reader.path,
                found_schemas: found,
                truncated: reader.report.recovered_from_truncated,
            });
        }
        Ok(reader)
    }

    /// Reads a whole recording into memory.
    pub fn read_all(path: impl AsRef<Path>) -> Result<(Vec<Transition>, ReadReport), ReadError> {
        let mut reader = Self::open(path)?;
        let transitions = reader.by_ref().collect::<Result<Vec<_>, _>>()?;
        Ok((transitions, reader.report))
    }

    /// The file being read, as given to [`open`](Self::open).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The run description, when the file has a well-formed `mpcnav.run` record (files from
    /// other writers may have none). Metadata records after the first transition are only seen
    /// once iteration reaches them.
    pub fn metadata(&self) -> Option<&RunMetadata> {
        self.metadata.as_ref()
    }

    /// The raw `mpcnav.run` map, also when it does not parse as [`RunMetadata`].
    pub fn metadata_map(&self) -> Option<&BTreeMap<String, String>> {
        self.metadata_map.as_ref()
    }

    /// Counts so far; final once iteration has returned `None`.
    pub fn report(&self) -> &ReadReport {
        &self.report
    }

    /// The next transition with its timestamps; `None` at the end (also the end of what a
    /// cut-off file holds). After an error, iteration ends.
    pub fn next_stamped(&mut self) -> Option<Result<StampedTransition, ReadError>> {
        if let Some(t) = self.pending.take() {
            self.report.messages += 1;
            return Some(Ok(t));
        }
        loop {
            if self.done {
                return None;
            }
            match self.step() {
                Ok(Step::Transition(t)) => {
                    self.report.messages += 1;
                    return Some(Ok(t));
                }
                Ok(Step::Other) => {}
                Ok(Step::End) => return None,
                Err(e) => {
                    self.done = true;
                    return Some(Err(e));
                }
            }
        }
    }

    /// Pulls one record (reading the file as needed) and interprets it.
    fn step(&mut self) -> Result<Step, ReadError> {
        if self.done {
            return Ok(Step::End);
        }
        loop {
            let event = match self.linear.next_event() {
                None => {
                    self.done = true;
                    if !self.complete {
                        // Cut exactly at a record boundary: nothing unreadable, but no footer.
                        self.mark_truncated("the file ends without summary and footer");
                    }
                    return Ok(Step::End);
                }
                Some(Err(e)) => return self.stop_on(e),
                Some(Ok(event)) => event,
            };
            match event {
                LinearReadEvent::ReadRequest(need) => {
                    let buf = self.linear.insert(need.max(READ_BLOCK));
                    let n = read_some(&mut self.file, buf).map_err(|source| ReadError::Io {
                        path: self.path.clone(),
                        source,
                    })?;
                    self.linear.notify_read(n);
                }
                LinearReadEvent::Record { data, opcode } => {
                    let record = match mcap::parse_record(opcode, data) {
                        Ok(record) => record,
                        Err(e) => return self.stop_on(e),
                    };
                    return interpret(
                        record,
                        &self.path,
                        &mut self.schemas,
                        &mut self.channels,
                        &mut self.metadata,
                        &mut self.metadata_map,
                        &mut self.report,
                    );
                }
            }
        }
    }

    /// An unreadable record ends a cut-off file quietly (with a report) and is an error in a
    /// finished one.
    fn stop_on(&mut self, e: mcap::McapError) -> Result<Step, ReadError> {
        self.done = true;
        if self.complete {
            return Err(ReadError::Corrupt {
                path: self.path.clone(),
                detail: format!(
                    "{e} (the file ends with the MCAP end magic, so this is damage, not a cut-off)"
                ),
            });
        }
        self.mark_truncated(&e.to_string());
        Ok(Step::End)
    }

    fn mark_truncated(&mut self, detail: &str) {
        tracing::warn!(
            path = %self.path.display(),
            "recording was not finished (crash?): reading up to its last complete chunk ({detail})"
        );
        self.report.recovered_from_truncated = true;
        self.report.truncation_detail = Some(detail.to_string());
    }
}

/// Applies one parsed record to the reader's state (a free function so the borrow of the
/// record, which points into the linear reader's buffer, does not conflict with `self`).
fn interpret(
    record: Record<'_>,
    path: &Path,
    schemas: &mut HashMap<u16, Option<String>>,
    channels: &mut HashMap<u16, bool>,
    metadata: &mut Option<RunMetadata>,
    metadata_map: &mut Option<BTreeMap<String, String>>,
    report: &mut ReadReport,
) -> Result<Step, ReadError> {
    match record {
        Record::Schema { header, data } => {
            if header.name == SCHEMA_NAME {
                if header.encoding != SCHEMA_ENCODING {
                    return Err(ReadError::WrongEncoding {
                        path: path.to_path_buf(),
                        what: "schema encoding",
                        found: header.encoding,
                        expected: SCHEMA_ENCODING,
                    });
                }
                let text = String::from_utf8_lossy(&data);
                check_schema_text(&text).map_err(|detail| ReadError::SchemaMismatch {
                    path: path.to_path_buf(),
                    detail,
                })?;
                schemas.insert(header.id, None);
            } else {
                schemas.insert(header.id, Some(header.name));
            }
        }
        Record::Channel(channel) => {
            let ours = matches!(schemas.get(&channel.schema_id), Some(None));
            if ours && channel.message_encoding != MESSAGE_ENCODING {
                return Err(ReadError::WrongEncoding {
                    path: path.to_path_buf(),
                    what: "message encoding of channel",
                    found: channel.message_encoding,
                    expected: MESSAGE_ENCODING,
                });
            }
            channels.insert(channel.id, ours);
        }
        Record::Message { header, data } => match channels.get(&header.channel_id) {
            Some(true) => {
                let transition = cdr::decode(&data).map_err(|source| ReadError::BadMessage {
                    path: path.to_path_buf(),
                    index: report.messages,
                    source,
                })?;
                return Ok(Step::Transition(StampedTransition {
                    log_time_ns: header.log_time,
                    publish_time_ns: header.publish_time,
                    transition,
                }));
            }
            Some(false) => report.foreign_messages += 1,
            None => {
                return Err(ReadError::Corrupt {
                    path: path.to_path_buf(),
                    detail: format!(
                        "message refers to channel {} that no channel record defined",
                        header.channel_id
                    ),
                });
            }
        },
        // Opcodes below 0x80 are reserved by the MCAP spec; the crate knows all it defines.
        // One here is a damaged record header (a whole chunk would otherwise vanish quietly).
        Record::Unknown { opcode, .. } if opcode < 0x80 => {
            return Err(ReadError::Corrupt {
                path: path.to_path_buf(),
                detail: format!("record with reserved opcode {opcode:#04x}"),
            });
        }
        Record::Metadata(m) if m.name == METADATA_NAME && metadata_map.is_none() => {
            match RunMetadata::from_map(&m.metadata) {
                Ok(meta) => *metadata = Some(meta),
                Err(e) => tracing::warn!(path = %path.display(), "ignoring run metadata: {e}"),
            }
            *metadata_map = Some(m.metadata);
        }
        _ => {}
    }
    Ok(Step::Other)
}

impl Iterator for TranscriptReader {
    type Item = Result<Transition, ReadError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_stamped().map(|r| r.map(|s| s.transition))
    }
}

/// Whether the file starts with the MCAP magic and whether it also ends with it (finished).
fn check_magic(file: &mut File, len: u64) -> std::io::Result<(bool, bool)> {
    let magic_len = mcap::MAGIC.len() as u64;
    let mut buf = [0u8; 8];
    if len < magic_len {
        return Ok((false, false));
    }
    file.read_exact(&mut buf)?;
    let starts = buf == mcap::MAGIC;
    let mut ends = false;
    if starts && len >= 2 * magic_len {
        file.seek(SeekFrom::End(-(magic_len as i64)))?;
        file.read_exact(&mut buf)?;
        ends = buf == mcap::MAGIC;
    }
    file.seek(SeekFrom::Start(0))?;
    Ok((starts, ends))
}

/// `read` that retries on EINTR.
fn read_some(file: &mut File, buf: &mut [u8]) -> std::io::Result<usize> {
    loop {
        match file.read(buf) {
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            other => return other,
        }
    }
}
