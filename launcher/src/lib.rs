//! The launcher: starts and supervises a whole training run, shows its progress, and
//! evaluates what it learned. The `launcher` command (`launcher-cli/`) drives it; plans of many
//! runs are the `experiment` crate's, one layer up.
//!
//! Data in: a [`config::RunConfig`] (flags or a TOML run file). It checks that its children
//! are of its own build ([`binaries`]), creates a unique iceoryx2 run prefix and a run
//! directory, spawns the learner, the experts and the actors as child
//! processes ([`children`]), reads the actors' episode summaries and the learner's status to
//! show progress ([`progress`]) and to record CSV metrics and TensorBoard series
//! ([`metrics`]), stops everything on a signal or when the learner has consumed the step
//! budget, removes the run's shared-memory files, and
//! finally evaluates the policy with the 70-goal protocol ([`evaluation`]). Files that killed
//! runs left behind go at the next start ([`clean`]). It never links libtorch: it reads
//! policies from the learner's libtorch-free `policy.bin`.

#![warn(missing_docs)]

pub mod actor_args;
pub mod actor_steps;
pub mod binaries;
pub mod children;
pub mod clean;
pub mod config;
pub mod cpu_time;
pub mod csv;
pub mod error;
pub mod evaluation;
pub mod join;
pub mod metrics;
pub mod progress;
pub mod recordings;
pub mod resume;
pub mod run;
pub mod training_eval;
