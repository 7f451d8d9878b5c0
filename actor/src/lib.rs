//! The mpcnav actor crate.
//!
//! Today it holds the navigation simulator, [`env`]: scenarios (built-in worlds and TOML
//! files) go in, normalised actions go in step by step, and observations, rewards,
//! privileged expert state, evaluation reports and episode pictures come out. The actor
//! process (policy runner, expert client, transition publisher) will build on it.

pub mod env;
pub mod process;
