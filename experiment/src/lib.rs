//! Experiment plans: a matrix of trainings (cells x seeds) run one launcher process at a time
//! (or `--parallel K`), resumable, and a report that aggregates them.
//!
//! `launcher experiment PLAN.toml [--out DIR] [--parallel K]` runs every unfinished cell x
//! seed of the plan ([`plan`]) and writes the report ([`report`]) at the end;
//! `launcher experiment PLAN.toml --report` only writes the report. What is kept per run and
//! when a run counts as finished: [`runner`].
//!
//! A layer above the `launcher` library: each run of a plan is a `launcher` process of the same
//! build (its run file written by [`plan`]), so a plan's runs are exactly what a user's
//! `launcher --config` runs; this crate reads what they leave in their run directories. Its
//! errors are the launcher's ([`launcher::error::Error`]): each reaches the user as one
//! `launcher: error:` line.

#![warn(missing_docs)]

pub mod compare;
pub mod plan;
pub mod plot;
pub mod provenance;
pub mod report;
mod run_files;
pub mod runner;
pub mod stats;

pub use plan::Plan;
pub use report::write_report;
pub use runner::{PlanOutcome, run_plan};
