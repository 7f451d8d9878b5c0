//! The actor process of a run: it steps one [`navsim`] environment, lets the MPC expert or the
//! policy drive each episode, and publishes every transition to the learner.
//!
//! The simulator itself is its own crate, so the expert's evaluation and the launcher use it
//! without depending on this process.
//!
//! The rooms, in the order an episode meets them: [`config`] (the process's one config type,
//! with its flags), [`run`] (the process: ports, worlds, episode after episode), `episode` (one
//! episode step by step), [`expert_client`] (requests to the live experts and their answers), `ports` (what
//! the actor talks to, opened once), [`report`] and [`error`] (what it did, why it could not),
//! [`policy`] (the policy network from the learner's latest weights), [`throttle`] (the
//! learner's rate limit).

#![warn(missing_docs)]

pub mod config;
mod episode;
pub mod error;
pub mod expert_client;
pub mod policy;
mod ports;
pub mod report;
pub mod run;
pub mod throttle;

pub use config::{ActorConfig, Algorithm};
pub use error::ActorError;
pub use report::ActorReport;
pub use run::run_actor;
