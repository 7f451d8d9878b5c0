//! Replay: recorded transitions fed into a running learner exactly as a live actor feeds it.
//!
//! The feeder is one more producer on the run's transition service: it publishes each decoded
//! transition (recorded source code and policy version kept), wakes the learner every
//! `notify_batch`, and obeys the learner's rate limiter through the same
//! [`AllowanceGate`](shm_types::AllowanceGate) as every actor (or, with `ignore_allowance`, keeps
//! at most `max_in_flight` transitions the learner has not taken yet). No status for
//! `learner_timeout_ms` means the learner is gone: the feeder stops and reports instead of
//! publishing into the void.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use shm_types::endpoints::TransitionSender;
use shm_types::{Allowance, AllowanceGate, Limit, REJECTION_REASONS, RunNamespace, Transition};

use crate::config::ReplayOptions;
use crate::error::ReadError;
use crate::reader::{ReadReport, TranscriptReader};

/// Longest sleep between two looks at the learner status while the allowance is spent (the
/// status event normally wakes the feeder sooner).
const POLL: Duration = Duration::from_millis(20);
/// Sends between two checks for SIGINT/SIGTERM while publishing freely.
const SIGNAL_CHECK_EVERY: u64 = 1024;

/// Why a replay ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReplayStop {
    /// Every transition of every file was published.
    Completed,
    /// `max_transitions` were published.
    MaxTransitions,
    /// No learner status for `learner_timeout_ms`.
    LearnerTimeout,
    /// The learner reported that it has finished.
    LearnerFinished,
    /// SIGINT or SIGTERM.
    Interrupted,
    /// Publishing a transition failed (the shared-memory segment was lost, the service was
    /// removed): the file it happened in says why ([`FileReplay::error`]); what was published
    /// before it is counted.
    PublishFailed,
}

/// What happened to one file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FileReplay {
    /// The recording, as it was passed to [`replay_into_run`].
    pub path: PathBuf,
    /// Transitions of this file published.
    pub published: u64,
    /// The reader's counts (truncation recovery included).
    pub read: ReadReport,
    /// A read error that ended this file early (the replay went on with the next file), or
    /// the publish failure that ended the replay in it ([`ReplayStop::PublishFailed`]).
    pub error: Option<String>,
    /// What the learner refused of this file's transitions, by reason (in the order of
    /// `shm_types::Rejection::ALL`), learned by waiting at the end of the file until the
    /// learner had taken all of it. `None` when that cannot be told apart: other publishers
    /// (live actors) feed the learner too, it stopped first, or the replay ended mid-file.
    pub refused: Option<[u64; REJECTION_REASONS]>,
}

/// The outcome of [`replay_into_run`].
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayReport {
    /// Why the replay ended.
    pub stop: ReplayStop,
    /// Transitions published over all files.
    pub published: u64,
    /// Sends that reached no subscriber (no learner connected at that moment).
    pub undelivered: u64,
    /// One entry per file the replay reached, in the order given; the file it stopped in
    /// is the last (files after it are missing).
    pub files: Vec<FileReplay>,
    /// Wall time from the start of publishing (after every file was opened and the
    /// iceoryx2 ports were created) to the end; waiting for refusal counts included.
    pub elapsed: Duration,
    /// Time spent waiting for the learner's allowance.
    pub waited: Duration,
}

impl ReplayReport {
    /// Published transitions per second of wall time.
    pub fn rate_per_s(&self) -> f64 {
        self.published as f64 / self.elapsed.as_secs_f64().max(1e-9)
    }
}

/// Why a replay could not start.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// A file could not be opened or validated (missing, not MCAP, not a recording of this
    /// schema version, ...); nothing was published. Errors later in a file do not stop the
    /// replay: they end that file ([`FileReplay::error`]).
    #[error("replay: {0}")]
    Read(#[from] ReadError),
    /// The list of recordings was empty.
    #[error("replay: no recordings given")]
    NoFiles,
    /// The feeder's iceoryx2 node or one of its ports (transition publisher and wake-up
    /// notifier, learner-status subscriber and listener) could not be created; nothing was
    /// published. (A publish that fails later ends the replay with its report:
    /// [`ReplayStop::PublishFailed`].)
    #[error("replay into run {run}: {detail}")]
    Ipc {
        /// The run's namespace prefix.
        run: String,
        /// The iceoryx2 or port error, as text.
        detail: String,
    },
}

impl ReplayError {
    /// Wraps a port failure with the run it happened in.
    fn ipc(ns: &RunNamespace) -> impl Fn(shm_types::endpoints::PortError) -> Self + Copy + '_ {
        |e| Self::Ipc {
            run: ns.prefix().to_string(),
            detail: e.to_string(),
        }
    }
}

/// The feeder: one more producer on the run's transition service, behind the learner's
/// allowance like any actor.
struct Feeder<'a> {
    options: &'a ReplayOptions,
    node: Node<ipc::Service>,
    sender: TransitionSender,
    gate: AllowanceGate,
    /// Sent since the last wake-up of the learner (it is woken every `notify_batch`).
    unwoken: u32,
}

impl<'a> Feeder<'a> {
    fn open(ns: &RunNamespace, options: &'a ReplayOptions) -> Result<Self, ReplayError> {
        let ipc = ReplayError::ipc(ns);
        let node = ns
            .node(&options.node_name)
            .map_err(|e| ipc(shm_types::endpoints::PortError::from(e)))?;
        let limit = if options.ignore_allowance {
            Limit::InFlight(options.max_in_flight)
        } else {
            Limit::Allowance
        };
        let timeout = Duration::from_millis(options.learner_timeout_ms);
        Ok(Self {
            sender: TransitionSender::open(ns, &node).map_err(ipc)?,
            gate: AllowanceGate::open(ns, &node, limit, timeout).map_err(ipc)?,
            node,
            options,
            unwoken: 0,
        })
    }

    /// Blocks until the gate lets one transition through; `Some(reason)` when the replay must
    /// stop.
    fn wait_for_allowance(&mut self) -> Option<ReplayStop> {
        loop {
            match self.gate.check() {
                Allowance::Granted => return None,
                Allowance::LearnerFinished => return Some(ReplayStop::LearnerFinished),
                Allowance::LearnerSilent => {
                    tracing::warn!(
                        timeout_ms = self.options.learner_timeout_ms,
                        "no learner status: stopping the replay"
                    );
                    return Some(ReplayStop::LearnerTimeout);
                }
                Allowance::Exhausted => {
                    // Hand over what is already published before sleeping.
                    self.wake();
                    self.gate.wait(POLL);
                    if self.interrupted() {
                        return Some(ReplayStop::Interrupted);
                    }
                }
            }
        }
    }

    /// Publishes one transition (counted against the allowance); returns whether a learner
    /// received it.
    fn send(&mut self, t: Transition) -> Result<bool, shm_types::endpoints::PortError> {
        let reached = self.sender.send(t)?;
        self.gate.sent();
        self.unwoken += 1;
        if self.unwoken >= self.options.notify_batch.max(1) {
            self.wake();
        }
        Ok(reached > 0)
    }

    fn wake(&mut self) {
        if self.unwoken > 0 {
            self.sender.wake();
            self.unwoken = 0;
        }
    }

    fn interrupted(&self) -> bool {
        self.node.wait(Duration::ZERO).is_err()
    }

    /// Waits (at most the learner timeout) until the learner has taken every transition sent
    /// so far, and returns its refusals by reason then; `None` when it took more than was sent
    /// (others publish too, so the refusals are not all ours) or did not catch up in time.
    fn settle(&mut self) -> Option<[u64; REJECTION_REASONS]> {
        self.wake();
        let deadline = Instant::now() + Duration::from_millis(self.options.learner_timeout_ms);
        loop {
            let allowance = self.gate.check();
            let taken = self.gate.taken_since_first()?;
            let sent = self.gate.sent_since_first();
            if taken >= sent {
                return (taken == sent).then(|| self.rejected_by_reason());
            }
            if Instant::now() >= deadline || allowance == Allowance::LearnerFinished {
                return None;
            }
            self.gate.wait(POLL);
        }
    }

    /// The learner's refusals by reason at its newest status.
    fn rejected_by_reason(&self) -> [u64; REJECTION_REASONS] {
        self.gate
            .latest()
            .map_or([0; REJECTION_REASONS], |s| s.rejected_by_reason)
    }
}

/// Publishes the transitions of `paths`, in order, on `ns`'s transition service. Every file is
/// opened and validated before anything is published, so a wrong path or a foreign file fails
/// at once. Returns how far it got and why it stopped.
pub fn replay_into_run(
    ns: &RunNamespace,
    paths: &[impl AsRef<Path>],
    options: &ReplayOptions,
) -> Result<ReplayReport, ReplayError> {
    if paths.is_empty() {
        return Err(ReplayError::NoFiles);
    }
    let mut readers = paths
        .iter()
        .map(TranscriptReader::open)
        .collect::<Result<Vec<_>, _>>()?;
    let mut feeder = Feeder::open(ns, options)?;
    tracing::info!(
        run = ns.prefix(),
        files = readers.len(),
        ignore_allowance = options.ignore_allowance,
        "replay started"
    );
    let started = Instant::now();
    let mut report = ReplayReport {
        stop: ReplayStop::Completed,
        published: 0,
        undelivered: 0,
        files: Vec::new(),
        elapsed: Duration::ZERO,
        waited: Duration::ZERO,
    };
    // The refusals before each file (the first file's: those at the learner's first status).
    let mut refused_before: Option<[u64; REJECTION_REASONS]> = None;
    for reader in &mut readers {
        let (mut file, stop) = replay_file(reader, &mut feeder, &mut report);
        if let Some(stop) = stop {
            report.stop = stop;
            report.files.push(file);
            break;
        }
        // The refusals so far were the earlier files': this file's are what is added now.
        let before = refused_before.unwrap_or(feeder.gate.rejected_at_first());
        file.refused = feeder
            .settle()
            .map(|now| std::array::from_fn(|i| now[i].saturating_sub(before[i])));
        refused_before = Some(feeder.rejected_by_reason());
        report.files.push(file);
    }
    feeder.wake();
    report.elapsed = started.elapsed();
    tracing::info!(
        published = report.published,
        stop = ?report.stop,
        rate_per_s = report.rate_per_s() as u64,
        "replay ended"
    );
    Ok(report)
}

/// Publishes one file's transitions; `Some(stop)` when the replay must end within it. A read
/// error ends the file (recorded in it), not the replay; a publish error ends the replay, and
/// is recorded in the file too, so that the counts so far reach the caller.
fn replay_file(
    reader: &mut TranscriptReader,
    feeder: &mut Feeder,
    report: &mut ReplayReport,
) -> (FileReplay, Option<ReplayStop>) {
    let options = feeder.options;
    let mut file = FileReplay {
        path: reader.path().to_path_buf(),
        published: 0,
        read: ReadReport::default(),
        error: None,
        refused: None,
    };
    let mut stop = None;
    for item in reader.by_ref() {
        let mut t = match item {
            Ok(t) => t,
            Err(e) => {
                tracing::error!("{e}; going on with the next file");
                file.error = Some(e.to_string());
                break;
            }
        };
        if options
            .max_transitions
            .is_some_and(|max| report.published >= max)
        {
            stop = Some(ReplayStop::MaxTransitions);
            break;
        }
        let wait_start = Instant::now();
        if let Some(why) = feeder.wait_for_allowance() {
            stop = Some(why);
            break;
        }
        report.waited += wait_start.elapsed();
        if let Some(id) = options.actor_id {
            t.actor_id = id;
        }
        match feeder.send(t) {
            Ok(true) => {}
            Ok(false) => report.undelivered += 1,
            Err(e) => {
                tracing::error!("publishing a transition failed: {e}; stopping the replay");
                file.error = Some(format!("publishing failed: {e}"));
                stop = Some(ReplayStop::PublishFailed);
                break;
            }
        }
        file.published += 1;
        report.published += 1;
        if report.published.is_multiple_of(SIGNAL_CHECK_EVERY) && feeder.interrupted() {
            stop = Some(ReplayStop::Interrupted);
            break;
        }
    }
    file.read = reader.report().clone();
    (file, stop)
}
