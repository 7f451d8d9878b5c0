//! The learner without IPC: transitions in, gradient updates, weights and checkpoints out.
//!
//! [`crate::process`] wraps this in iceoryx2 services; tests and benchmarks drive it directly.

use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha12Rng;
use serde::{Deserialize, Serialize};
use shm_types::{LearnerStatus, Transition};
use tch::Device;

use crate::agent::{Agent, UpdateStats};
use crate::config::{Algorithm, ConfigError, LearnerConfig};
use crate::ingest::{Ingest, Rejection};
use crate::process_settings::MatmulPrecisionError;
use crate::rate_limit::RateLimiter;
use crate::replay::{Batch, Replay};
use crate::threads::{ThreadTuner, Threads};

/// One point of the learning curve (also written to `curves.csv`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Update slots run so far (skipped ones included).
    pub updates: u64,
    /// Transitions accepted so far.
    pub accepted: u64,
    /// Transitions rejected so far, every reason together.
    pub rejected: u64,
    /// Transitions in the main replay buffer.
    pub buffer_len: u64,
    /// Of those, the MPC's.
    pub mpc_in_buffer: u64,
    /// Version of the latest broadcast weights.
    pub policy_version: u64,
    /// Training wall time, seconds, summed over resumed segments.
    pub wall_s: f64,
    /// Updates per second of wall time since the previous point of this segment (a resume restarts
    /// the clock).
    pub updates_per_s: f64,
    /// The latest update's critic loss ([`UpdateStats::critic_loss`]).
    pub critic_loss: f32,
    /// The latest update's actor loss ([`UpdateStats::actor_loss`]).
    pub actor_loss: f32,
    /// SAC's temperature then; 0 for TD3 and GPS.
    pub alpha: f32,
}

/// Resolves `--device`; `cuda` without a GPU is an error, `auto` falls back to the CPU.
/// `Device` in this module is libtorch's; the user's choice is spelled `shm_types::Device`.
pub fn resolve_device(choice: shm_types::Device) -> Result<Device, DeviceError> {
    match choice {
        shm_types::Device::Cpu => Ok(Device::Cpu),
        shm_types::Device::Cuda if tch::Cuda::is_available() => Ok(Device::Cuda(0)),
        shm_types::Device::Cuda => Err(DeviceError::CudaUnavailable),
        shm_types::Device::Auto => Ok(Device::cuda_if_available()),
    }
}

/// The configured device cannot be used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DeviceError {
    /// `device = "cuda"` but libtorch sees no CUDA device (a CPU-only libtorch, or no GPU visible).
    #[error("--device cuda: no CUDA device is visible to libtorch (use --device cpu or auto)")]
    CudaUnavailable,
}

/// Why [`Trainer::new`] could not build a learner.
#[derive(Debug, thiserror::Error)]
pub enum TrainerError {
    /// The configuration is refused: by [`LearnerConfig::validate`], or the rate limiter's lead is
    /// too small for the ratio.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The configured device cannot be used.
    #[error(transparent)]
    Device(#[from] DeviceError),
    /// libtorch refused the configured matrix-product precision.
    #[error(transparent)]
    MatmulPrecision(#[from] MatmulPrecisionError),
}

/// Everything the learner owns, and the only state a checkpoint needs.
pub struct Trainer {
    /// The run's configuration (a resumed run's is its checkpoint's, with the
    /// [`crate::config::ResumeOverrides`] applied).
    pub cfg: LearnerConfig,
    /// libtorch's device for the networks and batches, resolved from `cfg.device`.
    pub device: Device,
    /// The configured algorithm: [`crate::sac::Sac`], [`crate::td3::Td3`] or [`crate::gps::Gps`].
    pub agent: Box<dyn Agent>,
    /// Where every accepted transition goes: the main buffer, and the expert buffer when batches
    /// mix.
    pub replay: Replay,
    /// Validation, and the run's counters of what was offered.
    pub ingest: Ingest,
    /// The update-to-data arithmetic of `update_to_data_ratio`, `learning_starts` and
    /// `allowance_lead`.
    pub limiter: RateLimiter,
    /// The learner's one random stream: batch indices and all noise.
    pub rng: ChaCha12Rng,
    /// Update slots run over the whole run (resumes included), skipped ones counted: what the rate
    /// limiter and `total_updates` hold against.
    pub updates: u64,
    /// Update slots in which the algorithm had nothing to learn from (GPS without MPC data).
    pub skipped_updates: u64,
    /// Latest broadcast policy version (0 = none yet).
    pub policy_version: u64,
    /// The learning curve, a point every `curve_every_updates` over the whole run; checkpointed,
    /// and written to `curves.csv`.
    pub curves: Vec<CurvePoint>,
    /// Wall time of earlier segments (before the last resume).
    pub wall_before_s: f64,
    started: Instant,
    rate_mark: (Instant, u64),
    segment_start_updates: u64,
    scratch: Batch,
    /// `threads = "auto"`'s measurements (none for a fixed count).
    thread_tuner: Option<ThreadTuner>,
}

impl Trainer {
    /// A fresh learner. Sets torch's intra-op thread count (the first of `auto`'s).
    pub fn new(cfg: LearnerConfig) -> Result<Self, TrainerError> {
        cfg.validate()?;
        let device = resolve_device(cfg.device)?;
        crate::process_settings::tune(cfg.flush_denormals, cfg.matmul_precision)?;
        if device == Device::Cpu {
            let (level, path) =
                crate::process_settings::Bf16Units::detect().describe(cfg.matmul_precision);
            if level == tracing::Level::WARN {
                tracing::warn!("{path}");
            } else {
                tracing::info!("{path}");
            }
        }
        let thread_tuner = match cfg.threads {
            Threads::Fixed(n) => {
                tch::set_num_threads(n as i32);
                None
            }
            Threads::Auto => {
                let tuner = ThreadTuner::new(crate::threads::usable_cores());
                tracing::info!(among = ?tuner.ladder(), "threads: auto, timing the updates");
                tch::set_num_threads(tuner.threads() as i32);
                Some(tuner)
            }
        };
        let limiter = RateLimiter::new(
            cfg.update_to_data_ratio,
            cfg.learning_starts,
            cfg.allowance_lead,
        )?;
        let mut rng = ChaCha12Rng::seed_from_u64(cfg.seed);
        let agent = build_agent(&cfg, &mut rng, device);
        let now = Instant::now();
        Ok(Self {
            replay: Replay::for_config(&cfg),
            ingest: Ingest::new(cfg.max_actors),
            device,
            agent,
            limiter,
            rng,
            updates: 0,
            skipped_updates: 0,
            policy_version: 0,
            curves: Vec::new(),
            wall_before_s: 0.0,
            started: now,
            rate_mark: (now, 0),
            segment_start_updates: 0,
            scratch: Batch::default(),
            thread_tuner,
            cfg,
        })
    }

    /// Whether more transitions may be accepted (`max_transitions`).
    pub fn accepting(&self) -> bool {
        self.cfg.max_transitions == 0 || self.ingest.counters.accepted < self.cfg.max_transitions
    }

    /// Validates and stores one transition. Transitions past `max_transitions` are dropped
    /// (counted as `past_budget`, not as rejected).
    pub fn offer(&mut self, t: &Transition) -> Result<bool, Rejection> {
        if !self.accepting() {
            self.ingest.counters.past_budget += 1;
            return Ok(false);
        }
        self.ingest.offer(t, &mut self.replay).map(|()| true)
    }

    /// Whether the rate limiter and the update budget allow another update now.
    pub fn may_update(&self) -> bool {
        let budget = self.cfg.total_updates == 0 || self.updates < self.cfg.total_updates;
        budget
            && !self.replay.is_empty()
            && self
                .limiter
                .may_update(self.updates, self.ingest.counters.accepted)
    }

    /// Done: the update budget is spent, or no more data will come and its updates are done.
    pub fn finished(&self) -> bool {
        (self.cfg.total_updates != 0 && self.updates >= self.cfg.total_updates)
            || (!self.accepting() && !self.may_update())
    }

    /// One gradient update (call only when [`Self::may_update`]).
    pub fn update(&mut self) {
        let started = Instant::now();
        let learned = self
            .agent
            .update(&self.replay, &mut self.rng, &mut self.scratch);
        if !learned {
            self.skipped_updates += 1;
        } else if let Some(tuner) = self.thread_tuner.as_mut()
            && let Some(threads) = tuner.record(started.elapsed())
        {
            tch::set_num_threads(threads as i32);
        }
        self.updates += 1;
        if self.updates.is_multiple_of(self.cfg.curve_every_updates) {
            self.record_curve_point();
        }
    }

    /// The allowance to publish (see [`RateLimiter::transitions_allowed`]).
    pub fn transitions_allowed(&self) -> u64 {
        let allowed = self.limiter.transitions_allowed(self.updates);
        if self.cfg.max_transitions == 0 {
            allowed
        } else {
            allowed.min(self.cfg.max_transitions)
        }
    }

    /// The actor's flat weights for a new broadcast; bumps the policy version.
    pub fn next_weights(&mut self) -> (u64, Vec<f32>) {
        self.policy_version += 1;
        (self.policy_version, self.agent.actor().to_flat())
    }

    /// `threads = "auto"`'s state; `None` for a fixed count.
    pub fn thread_tuner(&self) -> Option<&ThreadTuner> {
        self.thread_tuner.as_ref()
    }

    /// Wall time of the run, seconds: the earlier segments plus this one since [`Trainer::new`] or
    /// the resume (waiting included, not only updates).
    pub fn wall_s(&self) -> f64 {
        self.wall_before_s + self.started.elapsed().as_secs_f64()
    }

    /// Updates per second since the previous call (the status reporting interval; the curve
    /// keeps its own rate).
    pub fn take_update_rate(&mut self) -> f64 {
        let (t0, u0) = self.rate_mark;
        let dt = t0.elapsed().as_secs_f64();
        self.rate_mark = (Instant::now(), self.updates);
        if dt > 0.0 {
            (self.updates - u0) as f64 / dt
        } else {
            0.0
        }
    }

    fn record_curve_point(&mut self) {
        let stats = self.agent.stats();
        let wall_s = self.wall_s();
        // Rate since the previous point (of this segment: a resume restarts the clock).
        let (u0, t0) = match self.curves.last() {
            Some(p) if p.wall_s >= self.wall_before_s => (p.updates, p.wall_s),
            _ => (self.segment_start_updates, self.wall_before_s),
        };
        let updates_per_s = (self.updates - u0) as f64 / (wall_s - t0).max(1e-9);
        let point = CurvePoint {
            updates: self.updates,
            accepted: self.ingest.counters.accepted,
            rejected: self.ingest.counters.rejected(),
            buffer_len: self.replay.len() as u64,
            mpc_in_buffer: self.replay.mpc_len() as u64,
            policy_version: self.policy_version,
            wall_s,
            updates_per_s,
            critic_loss: stats.critic_loss,
            actor_loss: stats.actor_loss,
            alpha: stats.alpha,
        };
        tracing::info!(
            updates = point.updates,
            accepted = point.accepted,
            rejected = point.rejected,
            updates_per_s = format!("{:.0}", point.updates_per_s),
            critic_loss = point.critic_loss,
            actor_loss = point.actor_loss,
            alpha = point.alpha,
            "progress"
        );
        self.curves.push(point);
    }

    /// The status for the actors and the launcher, stamped now. `transitions_allowed` is the
    /// fleet-wide target; the process replaces it with one actor's share before publishing.
    pub fn status(&self, stats: UpdateStats, updates_per_s: f32, finished: bool) -> LearnerStatus {
        let c = &self.ingest.counters;
        let mut s = LearnerStatus::default();
        s.published_unix_ns = unix_ns();
        s.updates = self.updates;
        s.transitions_accepted = c.accepted;
        s.transitions_rejected = c.rejected();
        s.rejected_by_reason = c.rejected_by_reason;
        s.transitions_allowed = self.transitions_allowed();
        s.buffer_len = self.replay.len() as u64;
        s.mpc_in_buffer = self.replay.mpc_len() as u64;
        s.expert_buffer_len = self.replay.expert_len() as u64;
        s.policy_version = self.policy_version;
        s.updates_per_s = updates_per_s;
        s.alpha = stats.alpha;
        s.critic_loss = stats.critic_loss;
        s.actor_loss = stats.actor_loss;
        s.mean_q = stats.mean_q;
        s.bc_kept_share = stats.bc_kept_share;
        s.set_finished(finished);
        s
    }

    /// `curves.csv` text: a header and one line per point.
    pub fn curves_csv(&self) -> String {
        let mut out = String::from(
            "updates,accepted,rejected,buffer_len,mpc_in_buffer,policy_version,wall_s,updates_per_s,critic_loss,actor_loss,alpha\n",
        );
        for p in &self.curves {
            out.push_str(&format!(
                "{},{},{},{},{},{},{:.3},{:.1},{},{},{}\n",
                p.updates,
                p.accepted,
                p.rejected,
                p.buffer_len,
                p.mpc_in_buffer,
                p.policy_version,
                p.wall_s,
                p.updates_per_s,
                p.critic_loss,
                p.actor_loss,
                p.alpha
            ));
        }
        out
    }

    /// Restarts the wall clock of this segment (after a resume).
    pub(crate) fn restart_clock(&mut self, wall_before_s: f64) {
        self.wall_before_s = wall_before_s;
        self.started = Instant::now();
        self.rate_mark = (self.started, self.updates);
        self.segment_start_updates = self.updates;
    }
}

/// The configured algorithm with freshly initialised networks.
fn build_agent(cfg: &LearnerConfig, rng: &mut ChaCha12Rng, device: Device) -> Box<dyn Agent> {
    match cfg.algo {
        Algorithm::Sac => Box::new(crate::sac::Sac::new(cfg, rng, device)),
        Algorithm::Td3 => Box::new(crate::td3::Td3::new(cfg, rng, device)),
        Algorithm::Gps => Box::new(crate::gps::Gps::new(cfg, rng, device)),
    }
}

/// Nanoseconds since the Unix epoch by the system clock (0 if the clock reads before 1970): the
/// status's `published_unix_ns` and, in milliseconds, checkpoint names.
pub fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}
