//! The learner process: the [`Trainer`] wired to the run's iceoryx2 services.
//!
//! Event loop, no busy polling: a WaitSet sleeps on the transitions and control events (and a
//! status deadline) whenever the rate limiter allows no update; while updates are allowed it
//! polls the events with a zero timeout between bursts of at most `BURST` (5 ms) of updates. Stops on
//! SIGINT/SIGTERM (iceoryx2 reports them through the WaitSet), on a `ControlCommand::Stop`, or
//! when the update/transition budget is spent, and always writes a final checkpoint.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use shm_types::RunNamespace;
use shm_types::endpoints::{
    ControlCommands, ControlReceiver, StatusPublisher, TransitionReceiver, WeightsPublisher,
};

use crate::Error;
use crate::checkpoint;
use crate::rate_limit::fair_share;
use crate::trainer::Trainer;
use crate::wal::{self, Wal};

/// Longest stretch of updates between two looks at the events.
const BURST: Duration = Duration::from_millis(5);
/// The status doubles as the heartbeat: at least this often.
const STATUS_PERIOD: Duration = Duration::from_millis(100);

/// Why the learner stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// The update or transition budget was reached.
    Finished,
    /// A `ControlCommand::Stop` arrived.
    ControlStop,
    /// SIGINT or SIGTERM.
    Signal,
}

/// What [`run`] returns after a clean stop: why the learner stopped, the run's final counts, and
/// where its final checkpoint is.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// Budget spent, `ControlCommand::Stop`, or a signal.
    pub reason: StopReason,
    /// Update slots run over the whole run (resumed segments included).
    pub updates: u64,
    /// Transitions accepted over the whole run.
    pub accepted: u64,
    /// Transitions refused by validation over the whole run, every reason together.
    pub rejected: u64,
    /// Valid transitions dropped because the budget was full (see `IngestCounters`).
    pub past_budget: u64,
    /// Directory of the checkpoint written at the stop, `<run dir>/checkpoints/ckpt-...`.
    pub final_checkpoint: PathBuf,
}

/// The learner's ports on the run's services.
struct Ports {
    /// Every port lives in this node; it must outlive them.
    _node: Node<ipc::Service>,
    transitions: TransitionReceiver,
    control: ControlReceiver,
    status: StatusPublisher,
    weights: WeightsPublisher,
}

impl Ports {
    fn open(ns: &RunNamespace) -> Result<Self, Error> {
        let node = ns.node("learner")?;
        Ok(Self {
            transitions: TransitionReceiver::open(ns, &node)?,
            control: ControlReceiver::open(ns, &node)?,
            status: StatusPublisher::open(ns, &node)?,
            weights: WeightsPublisher::open(ns, &node)?,
            _node: node,
        })
    }
}

/// Runs the learner in the namespace `ns` until it stops; checkpoints go under `run_dir`.
///
/// With `recorder`, every transition the learner accepts is also written to that MCAP
/// recording (rejected ones are not); a write error stops the recording, not the training.
pub fn run(
    mut trainer: Trainer,
    ns: &RunNamespace,
    run_dir: &Path,
    recorder: Option<transition_log::TranscriptWriter>,
) -> Result<RunSummary, Error> {
    std::fs::create_dir_all(run_dir).map_err(|err| Error::RunDir {
        path: run_dir.to_path_buf(),
        err,
    })?;
    let ports = Ports::open(ns)?;
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(waitset_err("cannot create a WaitSet"))?;
    let _transitions_guard = waitset
        .attach_notification(ports.transitions.wake_event())
        .map_err(waitset_err("cannot attach the transitions event"))?;
    let _control_guard = waitset
        .attach_notification(ports.control.wake_event())
        .map_err(waitset_err("cannot attach the control event"))?;
    let wal = start_wal(&mut trainer, run_dir)?;
    tracing::info!(
        run = ns.prefix(),
        algo = trainer.cfg.algo.name(),
        device = ?trainer.device,
        threads = %trainer.cfg.threads,
        updates = trainer.updates,
        accepted = trainer.ingest.counters.accepted,
        "learner started"
    );
    let mut learner = Learner::start(trainer, &ports, run_dir, wal, recorder)?;

    let reason = loop {
        let woke = waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                learner.wait_timeout(),
            )
            .map_err(waitset_err("WaitSet failed"))?;
        // Not on `Interrupt`: a learner stopped and continued (SIGSTOP, SIGCONT) trains on.
        if shm_types::wake_asks_to_stop(woke) {
            break StopReason::Signal;
        }
        ports.transitions.clear_wake();
        ports.control.clear_wake();
        let commands = learner.commands()?;
        if commands.stop {
            break StopReason::ControlStop;
        }
        learner.ingest()?;
        let checkpoint_due = learner.update_burst()?;
        if commands.checkpoint || checkpoint_due || learner.timed_checkpoint_due() {
            learner.checkpoint();
        }
        // What arrived during the burst and the checkpoint was sent under the last status: a
        // status that did not count it would let each producer spend that allowance again.
        learner.ingest()?;
        learner.publish_status_if_due()?;
        if learner.trainer.finished() {
            break StopReason::Finished;
        }
    };
    learner.finish(reason)
}

/// iceoryx2's WaitSet errors are distinct types that only say something through `Debug`.
fn waitset_err<E: std::fmt::Debug>(action: &'static str) -> impl FnOnce(E) -> Error {
    move |e| Error::WaitSet {
        action,
        reason: format!("{e:?}"),
    }
}

/// The trainer wired to the run: what it has saved, logged and told the producers.
struct Learner<'a> {
    trainer: Trainer,
    ports: &'a Ports,
    run_dir: &'a Path,
    wal: Option<Wal>,
    recorder: Option<transition_log::TranscriptWriter>,
    last_allowed: u64,
    last_status: Instant,
    /// When the newest checkpoint was written and what it holds (accepted, updates): a timed
    /// checkpoint with nothing new is skipped.
    saved_at: Instant,
    saved_progress: (u64, u64),
}

impl<'a> Learner<'a> {
    /// Broadcasts the starting weights and the first status (the producers' first allowance).
    fn start(
        mut trainer: Trainer,
        ports: &'a Ports,
        run_dir: &'a Path,
        wal: Option<Wal>,
        recorder: Option<transition_log::TranscriptWriter>,
    ) -> Result<Self, Error> {
        broadcast(&mut trainer, &ports.weights)?;
        let allowed = allowance(&trainer, &ports.transitions);
        let last_status = publish_status(&mut trainer, &ports.status, allowed, false)?;
        let saved_progress = progress(&trainer);
        Ok(Self {
            trainer,
            ports,
            run_dir,
            wal,
            recorder,
            last_allowed: allowed,
            last_status,
            saved_at: Instant::now(),
            saved_progress,
        })
    }

    /// How long to sleep on the events: not at all while updates are allowed, else until the
    /// next status is due.
    fn wait_timeout(&self) -> Duration {
        if self.trainer.may_update() {
            Duration::ZERO
        } else {
            STATUS_PERIOD.saturating_sub(self.last_status.elapsed())
        }
    }

    fn commands(&self) -> Result<ControlCommands, Error> {
        let commands = self.ports.control.receive()?;
        for code in &commands.unknown {
            tracing::warn!(code, "ignoring unknown control command");
        }
        Ok(commands)
    }

    /// Offers every waiting transition; the accepted ones also go to the write-ahead log and
    /// the recording.
    fn ingest(&mut self) -> Result<(), Error> {
        while let Some(sample) = self.ports.transitions.receive()? {
            if let Ok(true) = self.trainer.offer(&sample) {
                if let Some(log) = self.wal.as_mut()
                    && let Err(e) = log.append(&sample)
                {
                    tracing::error!("write-ahead log stopped, training goes on: {e:#}");
                    self.wal = None;
                }
                if let Some(writer) = self.recorder.as_mut()
                    && let Err(e) = writer.write(&sample)
                {
                    tracing::error!("recording stopped, training goes on: {e}");
                    self.recorder = None;
                }
            }
        }
        if let Some(log) = self.wal.as_mut()
            && let Err(e) = log.tick()
        {
            tracing::error!("write-ahead log stopped, training goes on: {e:#}");
            self.wal = None;
        }
        Ok(())
    }

    /// Updates while allowed, for at most [`BURST`], broadcasting on schedule; returns whether
    /// an update-count checkpoint fell due.
    fn update_burst(&mut self) -> Result<bool, Error> {
        let mut checkpoint_due = false;
        let burst = Instant::now();
        while self.trainer.may_update() && burst.elapsed() < BURST {
            self.trainer.update();
            if self
                .trainer
                .updates
                .is_multiple_of(self.trainer.cfg.broadcast_every_updates)
            {
                broadcast(&mut self.trainer, &self.ports.weights)?;
            }
            let every = self.trainer.cfg.checkpoint_every_updates;
            if every > 0 && self.trainer.updates.is_multiple_of(every) {
                checkpoint_due = true;
            }
        }
        Ok(checkpoint_due)
    }

    fn timed_checkpoint_due(&self) -> bool {
        let every_s = self.trainer.cfg.checkpoint_every_s;
        every_s > 0.0
            && self.saved_at.elapsed().as_secs_f64() >= every_s
            && progress(&self.trainer) != self.saved_progress
    }

    /// A failed checkpoint (full disk, a directory gone read-only) leaves the previous one
    /// whole (checkpoints are renamed into place) and costs only the window since then:
    /// training goes on and the next trigger tries again. Only the final one, in
    /// [`finish`](Self::finish), ends the learner with the error.
    fn checkpoint(&mut self) {
        match save(&self.trainer, self.run_dir) {
            Ok(_) => {
                (self.saved_at, self.saved_progress) = (Instant::now(), progress(&self.trainer));
                if let Some(log) = self.wal.as_mut()
                    && let Err(e) = log.checkpointed(self.trainer.ingest.counters.accepted)
                {
                    tracing::error!("write-ahead log stopped, training goes on: {e:#}");
                    self.wal = None;
                }
            }
            Err(e) => {
                tracing::error!("checkpoint failed, training goes on without it: {e:#}");
                self.saved_at = Instant::now();
            }
        }
    }

    /// A new status when the allowance changed, and at least every [`STATUS_PERIOD`] as the
    /// heartbeat.
    fn publish_status_if_due(&mut self) -> Result<(), Error> {
        let allowed = allowance(&self.trainer, &self.ports.transitions);
        if allowed != self.last_allowed || self.last_status.elapsed() >= STATUS_PERIOD {
            self.last_status =
                publish_status(&mut self.trainer, &self.ports.status, allowed, false)?;
            self.last_allowed = allowed;
        }
        Ok(())
    }

    /// The last broadcast, the final checkpoint, the log and recording closed, and the
    /// `finished` status that stops the producers.
    fn finish(mut self, reason: StopReason) -> Result<RunSummary, Error> {
        let trainer = &mut self.trainer;
        tracing::info!(?reason, updates = trainer.updates, "learner stopping");
        if let Some(tuner) = trainer.thread_tuner() {
            tracing::info!(
                updates_at = tuner.updates_at_line(),
                threads = tuner.threads(),
                "threads: auto's updates per thread count"
            );
        }
        broadcast(trainer, &self.ports.weights)?;
        let final_checkpoint = save(trainer, self.run_dir)?;
        if let Some(log) = self.wal
            && let Err(e) = log.close_covered()
        {
            tracing::warn!(
                "write-ahead log not cleaned up (the final checkpoint covers it): {e:#}"
            );
        }
        if let Some(writer) = self.recorder {
            match writer.finish() {
                Ok(done) => tracing::info!(
                    path = %done.path.display(),
                    transitions = done.messages,
                    "recording finished"
                ),
                Err(e) => tracing::error!("recording could not be finished: {e}"),
            }
        }
        let allowed = trainer.ingest.counters.accepted;
        publish_status(trainer, &self.ports.status, allowed, true)?;
        let c = &trainer.ingest.counters;
        Ok(RunSummary {
            reason,
            updates: trainer.updates,
            accepted: c.accepted,
            rejected: c.rejected(),
            past_budget: c.past_budget,
            final_checkpoint,
        })
    }
}

/// What a checkpoint holds: (accepted transitions, updates).
fn progress(trainer: &Trainer) -> (u64, u64) {
    (trainer.ingest.counters.accepted, trainer.updates)
}

/// One producer's share of the headroom (see `rate_limit`): before learning starts the
/// configured maximum of actors share it, then the producers connected now (+1 for one that
/// is about to connect).
fn allowance(trainer: &Trainer, transitions: &TransitionReceiver) -> u64 {
    let accepted = trainer.ingest.counters.accepted;
    let shares = if accepted < trainer.cfg.learning_starts {
        trainer.cfg.max_actors as usize
    } else {
        transitions.producers() + 1
    };
    fair_share(trainer.transitions_allowed(), accepted, shares)
}

/// Re-offers what the write-ahead log holds beyond the trainer's own state (a learner that
/// crashed before or after its newest checkpoint), then opens the log for this learner's
/// transitions (none when `wal_flush_interval_ms` is 0).
fn start_wal(trainer: &mut Trainer, run_dir: &Path) -> Result<Option<Wal>, Error> {
    let dir = wal::dir(run_dir);
    let from = trainer.ingest.counters.accepted;
    let recovery = wal::recover(&dir, from, |t| matches!(trainer.offer(t), Ok(true)))?;
    if recovery.segments > 0 {
        tracing::info!(
            from,
            recovered = recovery.offered,
            segments = recovery.segments,
            cut_off = recovery.truncated,
            "transitions recovered from the write-ahead log"
        );
    }
    let interval_ms = trainer.cfg.wal_flush_interval_ms;
    if interval_ms == 0 {
        return Ok(None);
    }
    let accepted = trainer.ingest.counters.accepted;
    Ok(Some(Wal::open(
        &dir,
        accepted,
        Duration::from_millis(interval_ms),
    )?))
}

fn broadcast(trainer: &mut Trainer, weights: &WeightsPublisher) -> Result<(), Error> {
    let (version, flat) = trainer.next_weights();
    Ok(weights.publish(version, trainer.updates, &flat)?)
}

fn publish_status(
    trainer: &mut Trainer,
    status: &StatusPublisher,
    allowed: u64,
    finished: bool,
) -> Result<Instant, Error> {
    let rate = trainer.take_update_rate() as f32;
    let stats = trainer.agent.stats();
    let mut s = trainer.status(stats, rate, finished);
    s.transitions_allowed = allowed;
    status.publish(&s)?;
    Ok(Instant::now())
}

/// A checkpoint and the curves next to it.
fn save(trainer: &Trainer, run_dir: &Path) -> Result<PathBuf, Error> {
    let started = Instant::now();
    let dir = checkpoint::write(trainer, run_dir)?;
    let csv = run_dir.join("curves.csv");
    let tmp = run_dir.join("curves.csv.partial");
    std::fs::write(&tmp, trainer.curves_csv())
        .and_then(|()| std::fs::rename(&tmp, &csv))
        .map_err(|err| Error::Curves { path: csv, err })?;
    tracing::info!(
        checkpoint = %dir.display(),
        seconds = format!("{:.2}", started.elapsed().as_secs_f64()),
        "checkpoint written"
    );
    Ok(dir)
}
