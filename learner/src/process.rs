//! The learner process: the [`Trainer`] wired to the run's iceoryx2 services.
//!
//! Event loop, no busy polling: a WaitSet sleeps on the transitions and control events (and a
//! status deadline) whenever the rate limiter allows no update; while updates are allowed it
//! polls the events with a zero timeout between bursts of at most [`BURST`] of updates. Stops on
//! SIGINT/SIGTERM (iceoryx2 reports them through the WaitSet), on a `ControlCommand::Stop`, or
//! when the update/transition budget is spent, and always writes a final checkpoint.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use shm_types::{ControlCommand, RunNamespace, TRANSITION_BUFFER};

use crate::broadcast::{StatusPublisher, WeightsBroadcaster};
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

#[derive(Debug, Clone)]
pub struct RunSummary {
    pub reason: StopReason,
    pub updates: u64,
    pub accepted: u64,
    pub rejected: u64,
    /// Valid transitions dropped because the budget was full (see `IngestCounters`).
    pub past_budget: u64,
    pub final_checkpoint: PathBuf,
}

/// Runs the learner in the namespace `ns` until it stops; checkpoints go under `run_dir`.
///
/// With `recorder`, every transition the learner accepts is also written to that MCAP
/// recording (rejected ones are not); a write error stops the recording, not the training.
pub fn run(
    mut trainer: Trainer,
    ns: &RunNamespace,
    run_dir: &Path,
    mut recorder: Option<transition_log::TranscriptWriter>,
) -> anyhow::Result<RunSummary> {
    std::fs::create_dir_all(run_dir)
        .map_err(|e| anyhow::anyhow!("cannot create run dir {}: {e}", run_dir.display()))?;
    let node = ns.node("learner")?;
    let transitions_service = ns.transitions(&node)?;
    let transitions = transitions_service
        .subscriber_builder()
        .buffer_size(TRANSITION_BUFFER)
        .create()
        .map_err(|e| anyhow::anyhow!("cannot subscribe to transitions: {e:?}"))?;
    let transitions_event = ns
        .event(&node, "transitions")?
        .listener_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("cannot listen to the transitions event: {e:?}"))?;
    let control = ns
        .control(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("cannot subscribe to control: {e:?}"))?;
    let control_event = ns
        .event(&node, "control")?
        .listener_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("cannot listen to the control event: {e:?}"))?;
    let status = StatusPublisher::open(ns, &node)?;
    let weights = WeightsBroadcaster::open(ns, &node)?;
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("cannot create a WaitSet: {e:?}"))?;
    let _transitions_guard = waitset
        .attach_notification(&transitions_event)
        .map_err(|e| anyhow::anyhow!("cannot attach the transitions event: {e:?}"))?;
    let _control_guard = waitset
        .attach_notification(&control_event)
        .map_err(|e| anyhow::anyhow!("cannot attach the control event: {e:?}"))?;

    let mut wal = start_wal(&mut trainer, run_dir)?;

    tracing::info!(
        run = ns.prefix(),
        algo = trainer.cfg.algo.name(),
        device = ?trainer.device,
        threads = trainer.cfg.threads,
        updates = trainer.updates,
        accepted = trainer.ingest.counters.accepted,
        "learner started"
    );
    broadcast(&mut trainer, &weights)?;
    // One actor's share of the headroom (see `rate_limit`).
    let allowance = |trainer: &Trainer| {
        let accepted = trainer.ingest.counters.accepted;
        let shares = if accepted < trainer.cfg.learning_starts {
            trainer.cfg.max_actors as usize
        } else {
            transitions_service.dynamic_config().number_of_publishers() + 1
        };
        fair_share(trainer.transitions_allowed(), accepted, shares)
    };
    let mut last_allowed = allowance(&trainer);
    let mut last_status = publish_status(&mut trainer, &status, last_allowed, false)?;
    let mut last_control_seq = None;
    // When the newest checkpoint was written and what it holds (a timed checkpoint with
    // nothing new is skipped).
    let progress = |t: &Trainer| (t.ingest.counters.accepted, t.updates);
    let (mut saved_at, mut saved_progress) = (Instant::now(), progress(&trainer));

    let reason = loop {
        let timeout = if trainer.may_update() {
            Duration::ZERO
        } else {
            STATUS_PERIOD.saturating_sub(last_status.elapsed())
        };
        let woke = waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
            .map_err(|e| anyhow::anyhow!("WaitSet failed: {e:?}"))?;
        if matches!(
            woke,
            WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt
        ) {
            break StopReason::Signal;
        }
        // Reset the events (their content is irrelevant: the data is in the subscribers).
        let _ = transitions_event.try_wait(|_| {});
        let _ = control_event.try_wait(|_| {});

        let mut stop = false;
        let mut checkpoint_now = false;
        while let Some(sample) = control
            .receive()
            .map_err(|e| anyhow::anyhow!("receiving control: {e:?}"))?
        {
            if last_control_seq == Some(sample.sequence) {
                continue;
            }
            last_control_seq = Some(sample.sequence);
            match sample.control_command() {
                Some(ControlCommand::Stop) => stop = true,
                Some(ControlCommand::Checkpoint) => checkpoint_now = true,
                None => tracing::warn!(code = sample.command, "ignoring unknown control command"),
            }
        }
        if stop {
            break StopReason::ControlStop;
        }

        while let Some(sample) = transitions
            .receive()
            .map_err(|e| anyhow::anyhow!("receiving transitions: {e:?}"))?
        {
            if let Ok(true) = trainer.offer(&sample) {
                if let Some(log) = wal.as_mut()
                    && let Err(e) = log.append(&sample)
                {
                    tracing::error!("write-ahead log stopped, training goes on: {e:#}");
                    wal = None;
                }
                if let Some(writer) = recorder.as_mut()
                    && let Err(e) = writer.write(&sample)
                {
                    tracing::error!("recording stopped, training goes on: {e}");
                    recorder = None;
                }
            }
        }
        if let Some(log) = wal.as_mut()
            && let Err(e) = log.tick()
        {
            tracing::error!("write-ahead log stopped, training goes on: {e:#}");
            wal = None;
        }

        let burst = Instant::now();
        while trainer.may_update() && burst.elapsed() < BURST {
            trainer.update();
            if trainer
                .updates
                .is_multiple_of(trainer.cfg.broadcast_every_updates)
            {
                broadcast(&mut trainer, &weights)?;
            }
            let every = trainer.cfg.checkpoint_every_updates;
            if every > 0 && trainer.updates.is_multiple_of(every) {
                checkpoint_now = true;
            }
        }
        let every_s = trainer.cfg.checkpoint_every_s;
        if every_s > 0.0
            && saved_at.elapsed().as_secs_f64() >= every_s
            && progress(&trainer) != saved_progress
        {
            checkpoint_now = true;
        }
        if checkpoint_now {
            // A failed checkpoint (full disk, a directory gone read-only) leaves the previous
            // one whole (checkpoints are renamed into place) and costs only the window since
            // then: training goes on and the next trigger tries again. Only the final one,
            // below, ends the learner with the error.
            match save(&trainer, run_dir) {
                Ok(_) => {
                    (saved_at, saved_progress) = (Instant::now(), progress(&trainer));
                    if let Some(log) = wal.as_mut()
                        && let Err(e) = log.checkpointed(trainer.ingest.counters.accepted)
                    {
                        tracing::error!("write-ahead log stopped, training goes on: {e:#}");
                        wal = None;
                    }
                }
                Err(e) => {
                    tracing::error!("checkpoint failed, training goes on without it: {e:#}");
                    saved_at = Instant::now();
                }
            }
        }

        let allowed = allowance(&trainer);
        if allowed != last_allowed || last_status.elapsed() >= STATUS_PERIOD {
            last_status = publish_status(&mut trainer, &status, allowed, false)?;
            last_allowed = allowed;
        }
        if trainer.finished() {
            break StopReason::Finished;
        }
    };

    tracing::info!(?reason, updates = trainer.updates, "learner stopping");
    broadcast(&mut trainer, &weights)?;
    let final_checkpoint = save(&trainer, run_dir)?;
    if let Some(log) = wal
        && let Err(e) = log.close_covered()
    {
        tracing::warn!("write-ahead log not cleaned up (the final checkpoint covers it): {e:#}");
    }
    if let Some(writer) = recorder {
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
    publish_status(&mut trainer, &status, allowed, true)?;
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

/// Re-offers what the write-ahead log holds beyond the trainer's own state (a learner that
/// crashed before or after its newest checkpoint), then opens the log for this learner's
/// transitions (none when `wal_flush_interval_ms` is 0).
fn start_wal(trainer: &mut Trainer, run_dir: &Path) -> anyhow::Result<Option<Wal>> {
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

fn broadcast(trainer: &mut Trainer, weights: &WeightsBroadcaster) -> anyhow::Result<()> {
    let (version, flat) = trainer.next_weights();
    weights.publish(version, trainer.updates, &flat)
}

fn publish_status(
    trainer: &mut Trainer,
    status: &StatusPublisher,
    allowed: u64,
    finished: bool,
) -> anyhow::Result<Instant> {
    let rate = trainer.take_update_rate() as f32;
    let stats = trainer.agent.stats();
    let mut s = trainer.status(stats, rate, finished);
    s.transitions_allowed = allowed;
    status.publish(&s)?;
    Ok(Instant::now())
}

/// A checkpoint and the curves next to it.
fn save(trainer: &Trainer, run_dir: &Path) -> anyhow::Result<PathBuf> {
    let started = Instant::now();
    let dir = checkpoint::write(trainer, run_dir)?;
    let csv = run_dir.join("curves.csv");
    let tmp = run_dir.join("curves.csv.partial");
    std::fs::write(&tmp, trainer.curves_csv())
        .and_then(|()| std::fs::rename(&tmp, &csv))
        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", csv.display()))?;
    tracing::info!(
        checkpoint = %dir.display(),
        seconds = format!("{:.2}", started.elapsed().as_secs_f64()),
        "checkpoint written"
    );
    Ok(dir)
}
