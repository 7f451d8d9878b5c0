//! Replay: recorded transitions fed into a running learner exactly as a live actor feeds it.
//!
//! The feeder is one more publisher on the run's transition service: it publishes each decoded
//! transition (recorded source code and policy version kept), notifies the `transitions` event,
//! and obeys the learner's rate limiter from `LearnerStatus` (see its doc comment): it publishes
//! while `transitions_accepted + own sends since that status < transitions_allowed`, and sleeps
//! on the `learner-status` event otherwise. No status for `learner_timeout_ms` means the learner
//! is gone: the feeder stops and reports instead of publishing into the void.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use shm_types::{LearnerStatus, REJECTION_REASONS, RunNamespace};

use crate::config::ReplayOptions;
use crate::error::ReadError;
use crate::metadata::unix_now_ns;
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
}

/// What happened to one file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FileReplay {
    pub path: PathBuf,
    /// Transitions of this file published.
    pub published: u64,
    /// The reader's counts (truncation recovery included).
    pub read: ReadReport,
    /// A read error that ended this file early (the replay went on with the next file).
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
    pub stop: ReplayStop,
    /// Transitions published over all files.
    pub published: u64,
    /// Sends that reached no subscriber (no learner connected at that moment).
    pub undelivered: u64,
    pub files: Vec<FileReplay>,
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
    #[error("replay: {0}")]
    Read(#[from] ReadError),
    #[error("replay: no recordings given")]
    NoFiles,
    #[error("replay into run {run}: {what}: {detail}")]
    Ipc {
        run: String,
        what: &'static str,
        detail: String,
    },
}

/// Maps an iceoryx2 error to a [`ReplayError`] naming the run and the step that failed.
fn ipc_err<E: std::fmt::Debug>(
    ns: &RunNamespace,
    what: &'static str,
) -> impl FnOnce(E) -> ReplayError {
    let run = ns.prefix().to_string();
    move |e| ReplayError::Ipc {
        run,
        what,
        detail: format!("{e:?}"),
    }
}

/// The feeder's view of the learner's rate limiter.
#[derive(Debug, Default)]
struct Gate {
    status: Option<LearnerStatus>,
    last_status_at: Option<Instant>,
    sends_since_status: u64,
    /// Prefill accounting: our sends since the first status, and what the learner had drained
    /// (accepted + rejected) at that status.
    sent_since_first: u64,
    drained_at_first: u64,
    /// The learner's refusals by reason at its first status (a resumed learner counts on).
    rejected_at_first: [u64; REJECTION_REASONS],
}

impl Gate {
    fn observe(&mut self, status: LearnerStatus, timeout: Duration) {
        // A status from a learner that died long ago (history of the service) is no heartbeat.
        let age_ns = unix_now_ns().saturating_sub(status.published_unix_ns);
        if status.published_unix_ns != 0 && age_ns > timeout.as_nanos() as u64 {
            return;
        }
        if self.status.is_none() {
            self.drained_at_first = status.transitions_accepted + status.transitions_rejected;
            self.rejected_at_first = status.rejected_by_reason;
        }
        self.status = Some(status);
        self.last_status_at = Some(Instant::now());
        self.sends_since_status = 0;
    }

    fn may_send(&self, options: &ReplayOptions) -> bool {
        let Some(s) = &self.status else {
            return false;
        };
        if options.ignore_allowance {
            let drained = (s.transitions_accepted + s.transitions_rejected)
                .saturating_sub(self.drained_at_first);
            self.sent_since_first.saturating_sub(drained) < options.max_in_flight
        } else {
            s.transitions_accepted + self.sends_since_status < s.transitions_allowed
        }
    }

    /// Transitions the learner has taken (accepted or refused) since its first status.
    fn drained(&self) -> Option<u64> {
        let s = self.status.as_ref()?;
        Some(
            (s.transitions_accepted + s.transitions_rejected).saturating_sub(self.drained_at_first),
        )
    }

    fn rejected_by_reason(&self) -> [u64; REJECTION_REASONS] {
        self.status
            .as_ref()
            .map_or([0; REJECTION_REASONS], |s| s.rejected_by_reason)
    }

    fn sent(&mut self) {
        self.sends_since_status += 1;
        self.sent_since_first += 1;
    }
}

/// The iceoryx2 ports of the feeder.
struct Ports {
    node: Node<ipc::Service>,
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, shm_types::Transition, ()>,
    notifier: Notifier<ipc::Service>,
    status: Subscriber<ipc::Service, LearnerStatus, ()>,
    status_event: iceoryx2::port::listener::Listener<ipc::Service>,
}

impl Ports {
    fn open(ns: &RunNamespace, options: &ReplayOptions) -> Result<Self, ReplayError> {
        let node = ns
            .node(&options.node_name)
            .map_err(ipc_err(ns, "cannot create the feeder node"))?;
        let publisher = ns
            .transitions(&node)
            .map_err(ipc_err(ns, "cannot open the transition service"))?
            .publisher_builder()
            .create()
            .map_err(ipc_err(ns, "cannot create a transition publisher"))?;
        let notifier = ns
            .event(&node, "transitions")
            .map_err(ipc_err(ns, "cannot open the transitions event"))?
            .notifier_builder()
            .create()
            .map_err(ipc_err(ns, "cannot create the transitions notifier"))?;
        let status = ns
            .learner_status(&node)
            .map_err(ipc_err(ns, "cannot open the learner-status service"))?
            .subscriber_builder()
            .create()
            .map_err(ipc_err(ns, "cannot subscribe to the learner status"))?;
        let status_event = ns
            .event(&node, "learner-status")
            .map_err(ipc_err(ns, "cannot open the learner-status event"))?
            .listener_builder()
            .create()
            .map_err(ipc_err(ns, "cannot listen to the learner-status event"))?;
        Ok(Self {
            node,
            publisher,
            notifier,
            status,
            status_event,
        })
    }

    fn drain_status(&self, gate: &mut Gate, timeout: Duration) {
        loop {
            match self.status.receive() {
                Ok(Some(sample)) => gate.observe(*sample, timeout),
                Ok(None) => return,
                Err(e) => {
                    tracing::warn!("receiving the learner status failed: {e:?}");
                    return;
                }
            }
        }
    }

    /// A failed wake-up is not fatal: the learner also wakes on its own status deadline.
    fn notify(&self) {
        if let Err(e) = self.notifier.notify() {
            tracing::debug!("transitions notify failed: {e:?}");
        }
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
    let ports = Ports::open(ns, options)?;
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(ipc_err(ns, "cannot create a WaitSet"))?;
    let _guard = waitset
        .attach_notification(&ports.status_event)
        .map_err(ipc_err(ns, "cannot attach the learner-status event"))?;
    let timeout = Duration::from_millis(options.learner_timeout_ms);
    tracing::info!(
        run = ns.prefix(),
        files = readers.len(),
        ignore_allowance = options.ignore_allowance,
        "replay started"
    );

    let started = Instant::now();
    let mut gate = Gate::default();
    let mut report = ReplayReport {
        stop: ReplayStop::Completed,
        published: 0,
        undelivered: 0,
        files: Vec::new(),
        elapsed: Duration::ZERO,
        waited: Duration::ZERO,
    };
    let mut unnotified = 0u32;
    let batch = options.notify_batch.max(1);

    let mut refused_before: Option<[u64; REJECTION_REASONS]> = None;
    'files: for reader in &mut readers {
        let mut file = FileReplay {
            path: reader.path().to_path_buf(),
            published: 0,
            read: ReadReport::default(),
            error: None,
            refused: None,
        };
        while let Some(item) = reader.next() {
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
                report.stop = ReplayStop::MaxTransitions;
                file.read = reader.report().clone();
                report.files.push(file);
                break 'files;
            }
            let wait_start = Instant::now();
            if let Some(stop) = wait_for_allowance(
                &ports,
                &waitset,
                &mut gate,
                options,
                timeout,
                started,
                &mut unnotified,
            ) {
                report.stop = stop;
                file.read = reader.report().clone();
                report.files.push(file);
                break 'files;
            }
            report.waited += wait_start.elapsed();
            if let Some(id) = options.actor_id {
                t.actor_id = id;
            }
            match ports.publisher.send_copy(t) {
                Ok(0) => report.undelivered += 1,
                Ok(_) => {}
                Err(e) => return Err(ipc_err(ns, "publishing a transition failed")(e)),
            }
            gate.sent();
            file.published += 1;
            report.published += 1;
            unnotified += 1;
            if unnotified >= batch {
                ports.notify();
                unnotified = 0;
            }
            if report.published.is_multiple_of(SIGNAL_CHECK_EVERY)
                && ports.node.wait(Duration::ZERO).is_err()
            {
                report.stop = ReplayStop::Interrupted;
                file.read = reader.report().clone();
                report.files.push(file);
                break 'files;
            }
        }
        file.read = reader.report().clone();
        if unnotified > 0 {
            ports.notify();
            unnotified = 0;
        }
        // The refusals so far were the earlier files': this file's are what is added now.
        let before = refused_before.unwrap_or(gate.rejected_at_first);
        file.refused = settle(&ports, &waitset, &mut gate, timeout)
            .map(|now| std::array::from_fn(|i| now[i].saturating_sub(before[i])));
        refused_before = Some(gate.rejected_by_reason());
        report.files.push(file);
    }
    if unnotified > 0 {
        ports.notify();
    }
    report.elapsed = started.elapsed();
    tracing::info!(
        published = report.published,
        stop = ?report.stop,
        rate_per_s = report.rate_per_s() as u64,
        "replay ended"
    );
    Ok(report)
}

/// Waits (at most `timeout`) until the learner has taken every transition sent so far, and
/// returns its refusals by reason then; `None` when it took more than was sent (others
/// publish too, so the refusals are not all ours) or did not catch up in time.
fn settle(
    ports: &Ports,
    waitset: &WaitSet<ipc::Service>,
    gate: &mut Gate,
    timeout: Duration,
) -> Option<[u64; REJECTION_REASONS]> {
    let deadline = Instant::now() + timeout;
    loop {
        ports.drain_status(gate, timeout);
        let drained = gate.drained()?;
        if drained >= gate.sent_since_first {
            return (drained == gate.sent_since_first).then(|| gate.rejected_by_reason());
        }
        if Instant::now() >= deadline || gate.status.is_some_and(|s| s.finished != 0) {
            return None;
        }
        let _ = waitset.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, POLL);
        let _ = ports.status_event.try_wait(|_| {});
    }
}

/// Blocks until the gate lets one transition through; `Some(reason)` when the replay must stop.
fn wait_for_allowance(
    ports: &Ports,
    waitset: &WaitSet<ipc::Service>,
    gate: &mut Gate,
    options: &ReplayOptions,
    timeout: Duration,
    started: Instant,
    unnotified: &mut u32,
) -> Option<ReplayStop> {
    loop {
        if gate.may_send(options) {
            return None;
        }
        ports.drain_status(gate, timeout);
        if gate.status.is_some_and(|s| s.finished != 0) {
            return Some(ReplayStop::LearnerFinished);
        }
        if gate.may_send(options) {
            return None;
        }
        // Hand over what is already published before sleeping.
        if *unnotified > 0 {
            ports.notify();
            *unnotified = 0;
        }
        let heard = gate.last_status_at.unwrap_or(started);
        if heard.elapsed() > timeout {
            tracing::warn!(
                timeout_ms = options.learner_timeout_ms,
                "no learner status: stopping the replay"
            );
            return Some(ReplayStop::LearnerTimeout);
        }
        match waitset.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, POLL) {
            Ok(WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt) => {
                return Some(ReplayStop::Interrupted);
            }
            Ok(_) => {}
            Err(e) => {
                // Fall back to sleeping: the timeout above still ends the wait.
                tracing::debug!("WaitSet failed: {e:?}");
                std::thread::sleep(POLL);
            }
        }
        let _ = ports.status_event.try_wait(|_| {});
    }
}
