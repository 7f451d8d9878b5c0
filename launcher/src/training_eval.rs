//! Evaluation during training: at every `eval_every_env_steps` the 70-goal protocol runs with
//! the policy the learner last broadcast, on each evaluation world, and the rates land in
//! the run's metrics ([`crate::metrics`]: `evals.csv`, TensorBoard) and the progress line.
//!
//! The launcher already subscribes to nothing heavy, so it takes the broadcast weights itself
//! (libtorch-free, the same [`ActorNetwork`] the actors run) and evaluates them on a worker
//! thread at a lower scheduling priority: the actors and the learner never wait for it. If an
//! evaluation is still running when the next one is due, the next one queues.

use std::sync::mpsc::{Receiver, Sender, channel};
use std::thread::JoinHandle;

use navsim::{EvalReport, Scenario};
use shm_types::endpoints::WeightsReceiver;
use shm_types::policy::ActorNetwork;

use crate::evaluation::MeanPolicy;

/// Nice value of the evaluation thread: it yields to the run's processes.
const EVAL_THREAD_NICE: i32 = 10;

/// One evaluation of one policy on one world.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalRow {
    /// The run's env steps (all actors, earlier launches of a resumed run included) when the
    /// evaluation was started: the first poll at or past its mark, so it can be a little past
    /// the multiple of `eval_every_env_steps`.
    pub env_steps: u64,
    /// The run's wall time at that moment, s, over all its launches.
    pub wall_s: f64,
    /// The broadcast version of the weights evaluated (0: the zero weights before the first
    /// broadcast); for the final policy, the version in its `policy.bin`.
    pub policy_version: u64,
    /// The evaluation world's name (the `world` column).
    pub world: String,
    /// The 70-goal protocol's result: the rates and every goal's outcome.
    pub report: EvalReport,
}

impl EvalRow {
    /// The row as `evals.csv` has it (rates as fractions in [0, 1]).
    pub fn csv(&self) -> String {
        format!(
            "{},{:.1},{},{},{},{:.4},{:.4},{:.4}",
            self.env_steps,
            self.wall_s,
            self.policy_version,
            self.world,
            self.report.goals.len(),
            self.report.success_rate,
            self.report.collision_rate,
            self.report.timeout_rate
        )
    }
}

struct Job {
    env_steps: u64,
    wall_s: f64,
    version: u64,
    network: ActorNetwork,
}

/// Takes the broadcast weights and evaluates them every `every_env_steps` on a worker thread.
pub struct TrainingEvaluator {
    weights: WeightsReceiver,
    newest: (u64, ActorNetwork),
    every_env_steps: u64,
    next_at: u64,
    jobs: Option<Sender<Job>>,
    results: Receiver<Vec<EvalRow>>,
    worker: Option<JoinHandle<()>>,
}

impl TrainingEvaluator {
    /// Evaluates on `scenarios` with goal sequence `seed`, every `every_env_steps` (> 0),
    /// from the first multiple of it above `done_env_steps` (a resumed run's steps so far).
    pub fn new(
        weights: WeightsReceiver,
        scenarios: Vec<Scenario>,
        seed: u64,
        every_env_steps: u64,
        done_env_steps: u64,
    ) -> std::io::Result<Self> {
        assert!(
            every_env_steps > 0,
            "callers skip evaluation when it is off"
        );
        let (jobs, job_rx) = channel::<Job>();
        let (result_tx, results) = channel();
        let worker = std::thread::Builder::new()
            .name("training-eval".into())
            .spawn(move || {
                lower_this_threads_priority();
                for job in job_rx {
                    let rows = evaluate_job(job, &scenarios, seed);
                    if result_tx.send(rows).is_err() {
                        break;
                    }
                }
            })?;
        Ok(Self {
            weights,
            // Before the first broadcast the actors run zero weights; so does the evaluation.
            newest: (0, ActorNetwork::zeros()),
            every_env_steps,
            next_at: (done_env_steps / every_env_steps + 1) * every_env_steps,
            jobs: Some(jobs),
            results,
            worker: Some(worker),
        })
    }

    /// Takes new weights and starts an evaluation when `env_steps` passed the next mark.
    /// Returns the evaluations that finished since the last call, for the caller to record.
    pub fn poll(&mut self, env_steps: u64, wall_s: f64) -> Vec<EvalRow> {
        while let Ok(Some(sample)) = self.weights.receive() {
            let header = *sample.user_header();
            if header.version > self.newest.0 {
                match ActorNetwork::from_flat(header.layout_id, sample.payload()) {
                    Ok(network) => self.newest = (header.version, network),
                    Err(e) => {
                        tracing::warn!(version = header.version, "evaluation ignores weights: {e}")
                    }
                }
            }
        }
        if env_steps >= self.next_at {
            while self.next_at <= env_steps {
                self.next_at += self.every_env_steps;
            }
            let job = Job {
                env_steps,
                wall_s,
                version: self.newest.0,
                network: self.newest.1.clone(),
            };
            if let Some(jobs) = &self.jobs {
                let _ = jobs.send(job);
            }
        }
        self.collect(false)
    }

    /// Waits for the queued evaluations (end of the run) and returns them.
    pub fn finish(mut self) -> Vec<EvalRow> {
        self.jobs = None;
        if let Some(worker) = self.worker.take() {
            let _ = worker.join();
        }
        self.collect(true)
    }

    fn collect(&mut self, all: bool) -> Vec<EvalRow> {
        let mut done = Vec::new();
        loop {
            let next = if all {
                self.results.recv().ok()
            } else {
                self.results.try_recv().ok()
            };
            let Some(rows) = next else { break };
            done.extend(rows);
        }
        done
    }
}

fn evaluate_job(job: Job, scenarios: &[Scenario], seed: u64) -> Vec<EvalRow> {
    scenarios
        .iter()
        .map(|scenario| {
            let mut policy = MeanPolicy(job.network.clone());
            EvalRow {
                env_steps: job.env_steps,
                wall_s: job.wall_s,
                policy_version: job.version,
                world: scenario.name.clone(),
                report: navsim::evaluate_with(scenario, seed, &mut policy),
            }
        })
        .collect()
}

/// Linux keeps a nice value per thread: raising this one's leaves the rest of the launcher
/// (and every child) as it was.
fn lower_this_threads_priority() {
    // SAFETY: setpriority(2) on the calling thread's own id changes only its nice value.
    let rc = unsafe {
        libc::setpriority(
            libc::PRIO_PROCESS,
            libc::gettid() as libc::id_t,
            EVAL_THREAD_NICE,
        )
    };
    if rc != 0 {
        tracing::debug!("could not lower the evaluation thread's priority");
    }
}

/// Short text of an evaluation for the progress line, e.g. `eval static 57 % @ 20000`.
pub fn summary(rows: &[EvalRow]) -> Option<String> {
    let first = rows.first()?;
    let worlds: Vec<String> = rows
        .iter()
        .map(|r| format!("{} {:.0} %", r.world, 100.0 * r.report.success_rate))
        .collect();
    Some(format!("eval {} @ {}", worlds.join(", "), first.env_steps))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::EVALS_CSV_HEADER;
    use navsim::{GoalOutcome, Outcome};

    fn row(world: &str, success: f64) -> EvalRow {
        let goal = |outcome| GoalOutcome {
            goal: (0.0, 0.0),
            outcome,
            steps: 10,
        };
        EvalRow {
            env_steps: 20_004,
            wall_s: 61.25,
            policy_version: 19,
            world: world.into(),
            report: EvalReport {
                scenario_name: world.into(),
                seed: 12345,
                success_rate: success,
                collision_rate: 0.25,
                timeout_rate: 0.75 - success,
                goals: vec![goal(Outcome::Success), goal(Outcome::Collision)],
            },
        }
    }

    #[test]
    fn rows_follow_the_csv_header_and_the_progress_line_names_each_world() {
        let r = row("static", 0.5);
        assert_eq!(
            EVALS_CSV_HEADER.split(',').count(),
            r.csv().split(',').count()
        );
        assert_eq!(r.csv(), "20004,61.2,19,static,2,0.5000,0.2500,0.2500");
        let line = summary(&[row("static", 0.5), row("unseen", 0.125)]).unwrap();
        assert_eq!(line, "eval static 50 %, unseen 12 % @ 20004");
        assert!(summary(&[]).is_none());
    }
}
