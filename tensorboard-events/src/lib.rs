//! TensorBoard event files for scalar series: what `tensorboard --logdir` reads.
//!
//! Why a crate of its own: the launcher records every run's learning curves for TensorBoard,
//! and the format is small and stable (TFRecord framing with CRC-32C, a three-message subset of
//! TensorBoard's protobuf schema), so this writes it directly instead of pulling in a protobuf
//! toolchain or an unmaintained wrapper. What it writes is checked with TensorBoard's own
//! reader (the workspace's `tests/tests/tensorboard.rs`).
//!
//! ```no_run
//! let mut tb = tensorboard_events::EventWriter::create("runs/my-run/tb".as_ref())?;
//! tb.scalars(1_000, &[("learner/critic_loss", 0.25), ("learner/alpha", 0.9)])?;
//! # Ok::<(), std::io::Error>(())
//! ```

#![warn(missing_docs)]

pub mod crc32c;
pub mod proto;
pub mod writer;

pub use writer::{EventWriter, FILE_PREFIX};
