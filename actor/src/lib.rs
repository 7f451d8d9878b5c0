//! The actor process of a run: it steps one [`navsim`] environment, lets the MPC expert or the
//! policy drive each episode, and publishes every transition to the learner ([`process`]).
//!
//! The simulator itself is its own crate, so the expert's evaluation and the launcher use it
//! without depending on this process.

pub mod process;
