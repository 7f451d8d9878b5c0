//! The learner of mpcnav: replay buffer, SAC / TD3 / GPS on libtorch, the update-to-data rate
//! limiter, policy-weight broadcast and checkpoints.
//!
//! Data enters as `shm_types::Transition`s that actors publish on the run's transitions service
//! ([`process`]; a recording replayed into the same service looks identical). Each is validated
//! ([`ingest`]) and stored in a preallocated ring ([`replay`]; the MPC's transitions also in a
//! ring of their own when batches mix them in). The [`trainer::Trainer`] runs gradient updates
//! of the configured algorithm ([`sac`], [`td3`], [`gps`]; the behaviour-cloning term of [`bc`]
//! and the critics' [`layer_norm`](sac::layer_norm) as options) only as fast as the [`rate_limit`] allows, and
//! data leaves as
//! - the actor's flat weights (`shm_types::policy::ActorLayout::v1()`) broadcast every K
//!   updates with a version (`shm_types::endpoints::WeightsPublisher`),
//! - a `LearnerStatus` heartbeat that carries the actors' publishing allowance,
//! - checkpoints and `curves.csv` in the run directory ([`checkpoint`]), with every accepted
//!   transition in a write-ahead log between them ([`wal`]).
//!
//! Every hyperparameter lives in [`config::LearnerConfig`]. Networks are flat tensors
//! ([`nets`]) trained by a checkpointable Adam ([`adam`]); SAC's gradients are written out by
//! hand for speed (`sac::grad`, tested against autograd; their matrix products, with the
//! bfloat16 emulation, in `sac::products`; everything of SAC is under [`sac`]), [`cpu_kernels`] runs the elementwise rest
//! of an update as single loops over host memory on the CPU, and [`process_settings`] holds the
//! process-wide settings the update speed depends on (denormals, matmul precision, the
//! allocator) and says which precision the matrix products get on this CPU; [`threads`]
//! chooses libtorch's thread count by timing the updates (`threads = "auto"`).
//!
//! Each module says what failed in its own error type (`config::ConfigError`,
//! `checkpoint::CheckpointError`, `wal::WalError`, ...); [`Error`] gathers them for the
//! process. Only the binaries use `anyhow`, to add which step failed.

#![warn(missing_docs)]

pub mod adam;
pub mod agent;
pub mod bc;
pub mod checkpoint;
pub mod config;
pub mod cpu_kernels;
pub mod error;
pub mod gps;
pub mod ingest;
pub mod nets;
pub mod process;
pub mod process_settings;
pub mod rate_limit;
pub mod replay;
pub mod sac;
pub mod td3;
pub mod threads;
pub mod trainer;
pub mod wal;

pub use config::{Algorithm, LearnerConfig, MatmulPrecision};
pub use error::Error;
pub use shm_types::Device;
pub use trainer::Trainer;
