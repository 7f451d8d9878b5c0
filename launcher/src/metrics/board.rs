//! The run's TensorBoard series, in `RUN_DIR/tb/`: `tensorboard --logdir RUN_DIR` shows the
//! run, `--logdir` on an experiment's results every cell and seed (`<cell>/seed-<s>/tb`).
//!
//! The launcher writes them because every figure already reaches it (the actors' episode
//! summaries and the learner's status over shared memory, the evaluations it runs itself), and
//! TensorBoard follows only the newest event file of a directory: one writer per run keeps a
//! live view whole. The x-axis is the run's env steps throughout, so curves of runs with
//! different speeds line up. Each launch of a run (a resume) opens a new file that continues
//! the series (see [`tensorboard_events::EventWriter::resume`]).

use std::path::Path;
use std::time::Instant;

use shm_types::{ActionSource, EpisodeSummary, LearnerStatus};
use tensorboard_events::EventWriter;

use crate::training_eval::EvalRow;

/// The subdirectory of a run that holds its event files.
pub const TB_DIR: &str = "tb";

/// Writes the run's series; the tags are listed in launcher/README.md (TensorBoard).
pub struct RunBoard {
    writer: EventWriter,
    /// The previous learner row's time and env steps: env steps/s between two rows.
    last_rate_point: Option<(Instant, u64)>,
}

impl RunBoard {
    /// A new event file in `run_dir/tb`; for a resumed run, `prior_env_steps` is where the
    /// earlier launches stopped: steps up to it are theirs.
    pub fn open(run_dir: &Path, prior_env_steps: Option<u64>) -> std::io::Result<Self> {
        let dir = run_dir.join(TB_DIR);
        let writer = match prior_env_steps {
            Some(steps) => EventWriter::resume(&dir, steps + 1)?,
            None => EventWriter::create(&dir)?,
        };
        Ok(Self {
            writer,
            last_rate_point: None,
        })
    }

    /// `episode/<source>/{return,goals,length}` and `train/mpc_rate` (the actor's eps for it).
    pub fn episode(&mut self, e: &EpisodeSummary, env_steps: u64) -> std::io::Result<()> {
        let source = e.action_source().map_or("unknown", ActionSource::name);
        let tag = |what: &str| format!("episode/{source}/{what}");
        let (ret, goals, length) = (tag("return"), tag("goals"), tag("length"));
        self.writer.scalars(
            env_steps,
            &[
                (ret.as_str(), f64::from(e.episode_return)),
                (goals.as_str(), f64::from(e.goals_reached)),
                (length.as_str(), f64::from(e.steps)),
                ("train/mpc_rate", f64::from(e.mpc_rate)),
            ],
        )
    }

    /// `learner/*` from its status, and `train/env_steps_per_s` since the previous status.
    pub fn learner(&mut self, s: &LearnerStatus, env_steps: u64) -> std::io::Result<()> {
        let now = Instant::now();
        let rate = self.last_rate_point.and_then(|(at, steps)| {
            let dt = now.duration_since(at).as_secs_f64();
            (dt > 0.0).then(|| env_steps.saturating_sub(steps) as f64 / dt)
        });
        self.last_rate_point = Some((now, env_steps));
        let mpc_share = if s.buffer_len == 0 {
            0.0
        } else {
            s.mpc_in_buffer as f64 / s.buffer_len as f64
        };
        let mut values = vec![
            ("learner/critic_loss", f64::from(s.critic_loss)),
            ("learner/actor_loss", f64::from(s.actor_loss)),
            ("learner/alpha", f64::from(s.alpha)),
            ("learner/mean_q", f64::from(s.mean_q)),
            ("learner/updates", s.updates as f64),
            ("learner/updates_per_s", f64::from(s.updates_per_s)),
            ("learner/buffer_len", s.buffer_len as f64),
            ("learner/buffer_mpc_share", mpc_share),
            ("learner/expert_buffer_len", s.expert_buffer_len as f64),
            ("learner/bc_kept_share", f64::from(s.bc_kept_share)),
        ];
        if let Some(rate) = rate {
            values.push(("train/env_steps_per_s", rate));
        }
        self.writer.scalars(env_steps, &values)
    }

    /// `eval/<world>/{success,collision,timeout}` at the env steps each evaluation began.
    pub fn evals(&mut self, rows: &[EvalRow]) -> std::io::Result<()> {
        for row in rows {
            let tag = |what: &str| format!("eval/{}/{what}", row.world);
            let (s, c, t) = (tag("success"), tag("collision"), tag("timeout"));
            let r = &row.report;
            self.writer.scalars(
                row.env_steps,
                &[
                    (s.as_str(), r.success_rate),
                    (c.as_str(), r.collision_rate),
                    (t.as_str(), r.timeout_rate),
                ],
            )?;
        }
        Ok(())
    }
}
