//! While the run goes on, and its end: keeping the children alive, following the episodes
//! and the learner, evaluating at intervals, and stopping everything.

use std::time::{Duration, Instant};

use shm_types::ControlCommand;

use super::Signals;
use super::setup::{Ports, RunDir};
use crate::actor_args::ActorArgs;
use crate::children::{ChildEvent, Role, Supervisor};
use crate::config::LauncherConfig;
use crate::cpu_time::CpuTime;
use crate::metrics::MetricsWriter;
use crate::progress::{ProgressView, RunStats};
use crate::training_eval::TrainingEvaluator;

/// The run's wall clock, which goes on from where a resumed run stopped.
#[derive(Clone, Copy)]
pub(super) struct RunClock {
    offset_s: f64,
    started: Instant,
}

impl RunClock {
    pub fn start(offset_s: f64) -> Self {
        Self {
            offset_s,
            started: Instant::now(),
        }
    }

    pub fn wall_s(&self) -> f64 {
        self.offset_s + self.this_launch_s()
    }

    /// Wall time of this launch alone (a resumed run's earlier parts left out), s.
    pub fn this_launch_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }
}

/// Everything the launcher holds while the children run.
pub(super) struct LiveRun<'a> {
    pub l: &'a LauncherConfig,
    pub dir: &'a RunDir,
    pub supervisor: Supervisor,
    pub ports: Ports,
    pub actor_args: ActorArgs,
    pub stats: RunStats,
    pub evaluator: Option<TrainingEvaluator>,
    pub metrics: MetricsWriter,
    pub clock: RunClock,
}

/// Why the supervision stopped.
pub(super) struct Ended {
    /// A signal cut the run short.
    pub interrupted: bool,
    /// A child that could not be kept alive, and where its log is.
    pub failed: Option<String>,
}

/// What is left once the children are gone.
pub(super) struct Stopped {
    pub stats: RunStats,
    pub clock: RunClock,
    /// Where the final evaluation's rows go.
    pub metrics: MetricsWriter,
    /// Every child's role, processes started and CPU time, all of them reaped.
    pub children_cpu: Vec<(&'static str, u32, CpuTime)>,
}

impl LiveRun<'_> {
    /// Polls the children, the episodes, the learner and the evaluator every 50 ms until the
    /// learner is done, a child gave up, an offline replay drained, or a signal came.
    pub fn supervise(&mut self, signals: &Signals) -> Ended {
        let l = self.l;
        let mut view =
            ProgressView::new(l.env_steps, Duration::from_secs_f64(l.progress_interval_s));
        let mut failed: Option<String> = None;
        let mut interrupted = false;
        // Offline replay: when the feeder is done, the learner may never reach its budget if it
        // rejected some transitions; stop once its update count has not moved for 10 s.
        let mut feeder_done_at: Option<(Instant, u64)> = None;
        loop {
            self.handle_child_events(&mut failed, &mut feeder_done_at);
            self.take_messages();
            self.poll_evaluator();
            view.update(&self.stats);
            let learner_done = self.stats.learner.is_some_and(|s| s.finished != 0)
                || self.supervisor.pid(Role::Learner).is_none()
                    && !self.supervisor.restart_pending(Role::Learner);
            let updates = self.stats.learner.map_or(0, |s| s.updates);
            if let Some((at, last)) = &mut feeder_done_at
                && updates != *last
            {
                (*at, *last) = (Instant::now(), updates);
            }
            let replay_drained = l.actors == 0
                && feeder_done_at.is_some_and(|(at, _)| at.elapsed() > Duration::from_secs(10));
            if learner_done || failed.is_some() || replay_drained {
                break;
            }
            if signals.count() > 0 {
                interrupted = true;
                break;
            }
            if signals.take_checkpoint_request() {
                match self.ports.control.send(ControlCommand::Checkpoint) {
                    Ok(()) => tracing::info!(
                        "SIGUSR1: the learner writes a checkpoint now, and training goes on"
                    ),
                    Err(e) => {
                        tracing::warn!("SIGUSR1: cannot ask the learner for a checkpoint: {e}")
                    }
                }
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        view.finish();
        Ended {
            interrupted,
            failed,
        }
    }

    /// The restart policy's events: logs deaths and restarts, and notes a child that gave up
    /// and when the feeder finished.
    fn handle_child_events(
        &mut self,
        failed: &mut Option<String>,
        feeder_done_at: &mut Option<(Instant, u64)>,
    ) {
        for event in self.supervisor.poll() {
            match event {
                ChildEvent::Died {
                    role,
                    status,
                    after,
                } => tracing::warn!(
                    "{} died ({status}); restarting in {:.1} s (log: {})",
                    role.name(),
                    after.as_secs_f64(),
                    self.dir.log_of(&role.name()).display()
                ),
                ChildEvent::Restarted { role, pid } => {
                    tracing::info!("{} restarted (pid {pid})", role.name())
                }
                ChildEvent::GaveUp(role) => {
                    *failed = Some(format!(
                        "{} keeps dying; see {}",
                        role.name(),
                        self.dir.log_of(&role.name()).display()
                    ))
                }
                ChildEvent::Finished(Role::Feeder) => {
                    *feeder_done_at =
                        Some((Instant::now(), self.stats.learner.map_or(0, |s| s.updates)));
                }
                ChildEvent::Finished(role) => tracing::debug!("{} finished", role.name()),
            }
        }
    }

    /// Episode summaries and learner status into the stats and the metrics CSVs; each episode
    /// also moves its actor's restart command line on.
    fn take_messages(&mut self) {
        while let Ok(Some(sample)) = self.ports.episodes.receive() {
            self.stats.on_episode(&sample);
            let _ = self.metrics.episode(&sample, self.stats.env_steps());
            let id = sample.actor_id;
            self.supervisor.set_args(
                Role::Actor(id),
                self.actor_args.of(id, self.stats.episodes_of(id)),
            );
        }
        while let Ok(Some(status)) = self.ports.status.receive() {
            self.stats.learner = Some(status);
            let _ = self.metrics.learner(&status, self.stats.env_steps());
        }
    }

    /// Starts the evaluations that are due and shows the latest one in the progress line.
    fn poll_evaluator(&mut self) {
        if let Some(evaluator) = &mut self.evaluator {
            let rows = evaluator.poll(self.stats.env_steps(), self.clock.wall_s());
            if !rows.is_empty() {
                self.stats.eval = crate::training_eval::summary(&rows);
                if let Err(e) = self.metrics.evals(&rows) {
                    tracing::warn!("cannot record an evaluation in evals.csv and tb/: {e}");
                }
            }
        }
    }

    /// Shutdown: tell everyone, then SIGTERM (the learner writes its final checkpoint), then
    /// kill what is left after the grace period. A second signal skips the waiting. Then the
    /// queued evaluations finish, the ports close and the shared memory goes.
    pub fn shut_down(mut self, signals: &Signals) -> Stopped {
        self.supervisor.stop_restarting();
        let _ = self.ports.control.send(ControlCommand::Stop);
        let signals_at_stop = signals.count();
        let grace = Duration::from_secs_f64(self.l.shutdown_grace_s);
        let stopping = Instant::now();
        let second_signal = || signals.count() > signals_at_stop.max(1);
        let mut left = self
            .supervisor
            .wait_all(Duration::from_millis(500).min(grace), second_signal);
        if !left.is_empty() {
            self.supervisor.signal_all(libc::SIGTERM);
            left = self
                .supervisor
                .wait_all(grace.saturating_sub(stopping.elapsed()), second_signal);
        }
        if !left.is_empty() {
            let names: Vec<String> = left.iter().map(|r| r.name()).collect();
            tracing::warn!("killing {} after the grace period", names.join(", "));
        }
        self.supervisor.kill_all();
        let children_cpu = self.supervisor.cpu_by_role().collect();
        // Evaluations still queued belong to the curve: let them finish.
        let queued = self.evaluator.map(TrainingEvaluator::finish);
        if let Err(e) = self.metrics.evals(&queued.unwrap_or_default()) {
            tracing::warn!("cannot record an evaluation in evals.csv and tb/: {e}");
        }
        drop(self.ports);
        let _ = self.metrics.flush();
        self.dir.remove_shared_memory();
        Stopped {
            stats: self.stats,
            clock: self.clock,
            metrics: self.metrics,
            children_cpu,
        }
    }
}
