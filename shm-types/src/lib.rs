//! The contracts every mpcnav process speaks over iceoryx2 shared memory.
//!
//! Actors, experts, the learner and the launcher are separate binaries; the only thing they share
//! is this crate. It defines
//!
//! - the dimensions of the problem ([`LIDAR_RAYS`], [`OBS_DIM`], [`ACT_DIM`]);
//! - every payload that crosses a process boundary ([`Transition`], [`ExpertRequest`],
//!   [`ExpertResponse`], [`WeightsHeader`], [`LearnerStatus`], [`EpisodeSummary`],
//!   [`ControlMessage`]), each `#[repr(C)]`, [`ZeroCopySend`](iceoryx2::prelude::ZeroCopySend) and
//!   named `mpcnav.v<N>.<Type>`: a layout change bumps `N`, so a stale binary fails to open the
//!   service with an incompatible-type error instead of reading garbage;
//! - the run namespace ([`RunNamespace`]): one iceoryx2 `global.prefix` per run, the service
//!   names inside it, the QoS every opener must agree on, and the removal of the run's files;
//! - the typed endpoints ([`endpoints`]): one type per service and role, owning its port and
//!   wake event (the table of services, payloads, publishers and subscribers is there), and the
//!   one client of the learner's rate limiter every producer uses ([`AllowanceGate`]);
//! - the settings more than one process reads ([`Algorithm`], [`Device`]), defined once;
//! - the flat layout of the actor network ([`policy::ActorLayout`]) and a libtorch-free forward
//!   pass over it ([`policy::ActorNetwork`]), so actors run the policy without linking libtorch.
//!
//! Data enters as plain Rust values, leaves as shared-memory samples, and is read back in place
//! by the receiving process; nothing here allocates on the hot path.

#![warn(missing_docs)]

mod allowance;
pub mod cleanup;
pub mod cli;
mod codes;
pub mod endpoints;
mod expert;
mod messages;
pub mod policy;
pub mod policy_file;
mod services;
mod settings;

pub use allowance::{Allowance, AllowanceGate, Limit};
pub use expert::*;
pub use messages::*;
pub use services::*;
pub use settings::{Algorithm, Device};

/// Lidar beams per scan, evenly spaced over 360° starting at the robot's heading.
pub const LIDAR_RAYS: usize = 20;
/// Observation length: 20 normalised ranges, goal distance and bearing, nearest-return distance
/// and bearing (docs/architecture.md, Environment).
pub const OBS_DIM: usize = LIDAR_RAYS + 4;
/// Action length: forward speed and turn rate, normalised to [-1, 1].
pub const ACT_DIM: usize = 2;
/// Hidden width of every network (the paper: two hidden layers of 256 units).
pub const HIDDEN: usize = 256;
/// Most obstacles an expert request can carry. Every obstacle is one entry whatever its shape
/// (a wall is one rounded rectangle), so 64 leaves room for a furnished indoor floor:
/// `worlds/office.toml` needs 7. The request stays 2.4 KiB; each entry costs the expert one
/// distance per horizon stage and SQP iteration.
pub const MAX_EXPERT_OBSTACLES: usize = 64;
