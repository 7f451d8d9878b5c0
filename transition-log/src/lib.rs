//! Transitions on disk: recording to MCAP and replaying into a learner.
//!
//! Users keep, share and reuse experience, so a recording is a standard, inspectable data set:
//! an MCAP file whose one channel (`/mpcnav/transitions`) carries
//! `mpcnav_msgs/msg/Transition` messages, a `ros2msg` schema with `cdr` message encoding. Any
//! MCAP tool that speaks the ROS 2 convention (ROS 2 itself, Foxglove, Python
//! `mcap-ros2-support`) decodes it from the file alone; see [`schema::SCHEMA_TEXT`].
//!
//! How data enters and leaves:
//! - **Recording**: a [`shm_types::Transition`] (as the learner receives it from an actor)
//!   enters [`TranscriptWriter::write`], is CDR-encoded ([`cdr`]) and leaves as a message in a
//!   zstd-compressed chunk. The run's description ([`RunMetadata`]) is an MCAP Metadata record
//!   named `mpcnav.run`, written first.
//! - **Reading**: [`TranscriptReader::open`] validates a file (MCAP, our schema name, encodings
//!   and schema version) and iterates `Transition`s, recovering a file cut short by a crash up
//!   to its last complete chunk ([`ReadReport::recovered_from_truncated`]).
//! - **Replay**: [`replay_into_run`] publishes a file's transitions on a run's iceoryx2
//!   transition service exactly as a live actor does, within the learner's rate-limiter
//!   allowance (or ignoring it, for prefill).
//!
//! Bad input (not MCAP, another schema, damage) is a one-line [`ReadError`] naming the file and
//! the problem; nothing in here panics on file contents.

#![warn(missing_docs)]

pub mod cdr;
mod config;
mod error;
mod feed;
mod metadata;
mod reader;
pub mod schema;
pub mod schema_decoder;
mod writer;

pub use config::{ChunkCompression, RecordOptions, ReplayOptions};
pub use error::{ReadError, WriteError};
pub use feed::{FileReplay, ReplayError, ReplayReport, ReplayStop, replay_into_run};
pub use metadata::{RunMetadata, rfc3339_utc, unix_now_ns};
pub use reader::{ReadReport, StampedTransition, TranscriptReader};
pub use writer::{TranscriptWriter, WriteSummary, next_free_segment};
