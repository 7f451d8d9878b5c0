//! Training from recorded transitions: what `launcher replay` (a learner and a feeder, no
//! actors) and `--prefill` (recordings before and beside the actors) decide before any
//! process starts, and the feeder child (`launcher feed`, started by the launcher) that
//! publishes the recordings into the run.
//!
//! Every recording is read through once before the run starts: that counts the transitions the
//! learner's budget must cover and refuses a broken file while nothing is running yet.

use std::path::{Path, PathBuf};

use navsim::Worlds;
use shm_types::RunNamespace;
use transition_log::{FileReplay, ReplayOptions, ReplayReport, TranscriptReader};

use crate::config::{ReplayOverrides, RunConfig};
use crate::error::{Error, Result};

/// The transitions in `files`, counted by reading every one of them to its end. A file cut
/// short (a recorder that was killed) counts up to its last complete chunk, with a warning.
pub fn count_transitions(files: &[PathBuf]) -> Result<u64> {
    let mut total = 0;
    for file in files {
        // The reader's messages name the file and embed their causes: keep them as they are.
        let mut reader = TranscriptReader::open(file).map_err(recording)?;
        for transition in reader.by_ref() {
            transition.map_err(recording)?;
            total += 1;
        }
        let report = reader.report();
        if report.recovered_from_truncated {
            tracing::warn!(
                "{} was cut short; recovered {} transitions",
                file.display(),
                report.messages
            );
        }
    }
    if total == 0 {
        return Err(Error::Config("the recordings hold no transitions".into()));
    }
    Ok(total)
}

/// The run of `launcher replay`: the run file's (or the default) config with no actors and no
/// experts, a budget of exactly the recordings' transitions, the flags applied, and the world
/// to evaluate on: `world` if given, else the one the first recording names. Returns the
/// config and the number of transitions.
pub fn replay_config(
    mut config: RunConfig,
    files: &[PathBuf],
    world: Option<Worlds>,
    flags: ReplayOverrides,
) -> Result<(RunConfig, u64)> {
    use shm_types::cli::Overrides;
    let total = count_transitions(files)?;
    let recorded_world = TranscriptReader::open(&files[0])
        .ok()
        .and_then(|r| r.metadata().map(|m| m.world.clone()));
    let l = &mut config.launcher;
    l.actors = 0;
    l.experts = 0;
    l.env_steps = total;
    flags.apply(&mut config);
    match (world, recorded_world) {
        (Some(world), _) => config.actor.world = world,
        (None, Some(recorded)) => config.actor.world = recorded.parse().map_err(Error::Config)?,
        (None, None) => {}
    }
    Ok((config, total))
}

/// The feeder child: publishes `files` into run `prefix`'s learner, `prefill` ignoring the
/// learner's allowance (the buffer fills before the actors' first step counts). Prints one
/// line per file, and writes the same lines to `summary` for the launcher to show at the end.
pub fn feed(
    prefix: &str,
    files: &[PathBuf],
    prefill: bool,
    summary: Option<&Path>,
) -> Result<ReplayReport> {
    let namespace = RunNamespace::new(prefix).map_err(|e| Error::Config(e.to_string()))?;
    let options = ReplayOptions {
        ignore_allowance: prefill,
        ..Default::default()
    };
    let report = transition_log::replay_into_run(&namespace, files, &options).map_err(recording)?;
    let lines: Vec<String> = report.files.iter().map(file_line).collect();
    for line in &lines {
        eprintln!("{line}");
    }
    if let Some(path) = summary {
        let mut text = lines.join("\n");
        text.push('\n');
        std::fs::write(path, text).map_err(Error::file("write", path))?;
    }
    eprintln!(
        "replay: {:?} after {} transitions ({:.0}/s)",
        report.stop,
        report.published,
        report.rate_per_s()
    );
    Ok(report)
}

/// What became of one recording: `rec.mcap: published 1500 of 1500 transitions; the learner
/// refused none`, with a cut-short file, the refusals by reason and a read error said.
pub fn file_line(file: &FileReplay) -> String {
    let cut = if file.read.recovered_from_truncated {
        " (file was cut short: recovered up to its last complete chunk)"
    } else {
        ""
    };
    let refused = match &file.refused {
        Some(by_reason) => match by_reason.iter().sum::<u64>() {
            0 => "; the learner refused none".to_string(),
            total => format!(
                "; the learner refused {total} ({})",
                shm_types::Rejection::breakdown(by_reason)
            ),
        },
        None => String::new(),
    };
    let error = file
        .error
        .as_ref()
        .map(|e| format!("; {e}"))
        .unwrap_or_default();
    format!(
        "{}: published {} of {} transitions{cut}{refused}{error}",
        file.path.display(),
        file.published,
        file.read.messages,
    )
}

/// A recording that cannot be read or replayed; transition-log's message names the file.
fn recording<E: std::fmt::Display>(error: E) -> Error {
    Error::Recording(error.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use transition_log::ReadReport;

    fn replayed(
        published: u64,
        refused: Option<[u64; shm_types::REJECTION_REASONS]>,
    ) -> FileReplay {
        FileReplay {
            path: "rec.mcap".into(),
            published,
            read: ReadReport {
                messages: 1500,
                ..Default::default()
            },
            error: None,
            refused,
        }
    }

    #[test]
    fn a_file_line_says_what_the_learner_refused_and_why() {
        let none = [0; shm_types::REJECTION_REASONS];
        assert_eq!(
            file_line(&replayed(1500, Some(none))),
            "rec.mcap: published 1500 of 1500 transitions; the learner refused none"
        );
        let mut some = none;
        some[0] = 150;
        let line = file_line(&replayed(1500, Some(some)));
        assert!(
            line.starts_with(
                "rec.mcap: published 1500 of 1500 transitions; the learner refused 150 ("
            ),
            "{line}"
        );
        assert!(
            line.contains(&shm_types::Rejection::breakdown(&some)),
            "{line}"
        );
        // Refusals that cannot be told apart from other publishers' are not guessed.
        assert_eq!(
            file_line(&replayed(700, None)),
            "rec.mcap: published 700 of 1500 transitions"
        );
    }

    #[test]
    fn a_cut_file_and_a_read_error_are_said() {
        let mut file = replayed(900, None);
        file.read.recovered_from_truncated = true;
        file.error = Some("bad chunk".into());
        assert_eq!(
            file_line(&file),
            "rec.mcap: published 900 of 1500 transitions (file was cut short: recovered up to its last complete chunk); bad chunk"
        );
    }

    #[test]
    fn a_recording_that_cannot_be_opened_is_named_in_the_error() {
        let missing = std::env::temp_dir().join("mpcnav-no-such-recording.mcap");
        let err = count_transitions(std::slice::from_ref(&missing))
            .unwrap_err()
            .to_string();
        assert!(err.contains(&missing.display().to_string()), "{err}");
    }
}
