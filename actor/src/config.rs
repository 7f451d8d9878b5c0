//! The actor process's configuration: one struct, serde-loadable, with the paper's defaults.

use std::time::Duration;

use serde::{Deserialize, Serialize};

use navsim::Worlds;

pub use shm_types::Algorithm;

/// Everything an actor needs besides the run prefix and its id.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActorConfig {
    /// Built-in world name (`static`, `dynamic`, `train1`..`train5`, `unseen`) or a TOML path;
    /// several (an array, or a comma-separated string) for multi-world training, where each
    /// actor takes the worlds in shuffled rounds, one per episode.
    pub world: Worlds,
    /// Base seed of the run; each actor derives its own streams (worlds, goals, noise, MPC
    /// draws) from it, its id and the run episode it starts at.
    pub seed: u64,
    /// The run's learning algorithm (default SAC). It decides how policy steps explore (SAC
    /// samples its squashed Gaussian; TD3 and GPS add `exploration_noise` to the mean
    /// action), and with GPS the MPC drives every episode and is told the policy's action,
    /// which needs `eps0 = eps_decay = 1` ([`set_algorithm`](Self::set_algorithm) sets them,
    /// [`validate`](Self::validate) insists).
    pub algorithm: Algorithm,
    /// MPC rate at the start, eps_0 (the paper: 0.25).
    pub eps0: f64,
    /// Per-period decay factor of the MPC rate (the paper: 0.995).
    pub eps_decay: f64,
    /// Episodes per decay period: eps_n = eps0 * eps_decay^(n / period) (the paper: 4).
    pub eps_decay_period_episodes: f64,
    /// Actors in the run. The schedule counts the run's episodes, estimated as this actor's
    /// episodes times this number, so the MPC share of the run's data does not depend on how
    /// many actors collect it.
    pub run_actors: u32,
    /// Run episodes already done before this actor started (resume).
    pub start_run_episode: u64,
    /// Standard deviation of TD3/GPS exploration noise, in normalised action units.
    pub exploration_noise: f32,
    /// Policy episodes act uniformly at random until the run has taken this many env steps
    /// (counted as this actor's steps times `run_actors`), as TD3's and SAC's reference
    /// implementations do before learning starts (rl-baselines3-zoo: 10,000). MPC episodes
    /// are not affected. 0 turns it off.
    pub uniform_warmup_env_steps: u64,
    /// How an MPC episode waits for the expert: for every answer (the default, the paper's
    /// teacher), or against a deadline (real time).
    pub expert_wait: ExpertWait,
    /// Failed answers in a row (the expert marked them unusable, or, with a deadline, they came
    /// late) after which the policy finishes the MPC episode; below it, the policy takes each
    /// failed step and the next step asks the expert again, cold. 1 hands over at the first.
    pub expert_max_consecutive_failures: u32,
    /// How often to look for experts that joined the run, ms.
    pub expert_rescan_ms: u64,
    /// A learner status older than this means the learner is gone: stop waiting for it, s.
    pub learner_timeout_s: f64,
    /// Stop after this many environment steps (None: until told to stop).
    pub max_env_steps: Option<u64>,
}

impl Default for ActorConfig {
    fn default() -> Self {
        Self {
            world: Worlds::default(),
            seed: 0,
            algorithm: Algorithm::Sac,
            eps0: 0.25,
            eps_decay: 0.995,
            eps_decay_period_episodes: 4.0,
            run_actors: 1,
            start_run_episode: 0,
            exploration_noise: 0.1,
            uniform_warmup_env_steps: 10_000,
            expert_wait: ExpertWait::default(),
            expert_max_consecutive_failures: 3,
            expert_rescan_ms: 1000,
            learner_timeout_s: 5.0,
            max_env_steps: None,
        }
    }
}

impl ActorConfig {
    /// Sets the algorithm; GPS also sets the schedule it requires (eps0 = eps_decay = 1: its
    /// MPC drives every episode).
    pub fn set_algorithm(&mut self, algorithm: Algorithm) {
        self.algorithm = algorithm;
        if algorithm == Algorithm::Gps {
            self.eps0 = 1.0;
            self.eps_decay = 1.0;
        }
    }

    /// The MPC rate for the run's episode `n` (1 throughout for GPS, whose validated schedule
    /// is eps0 = eps_decay = 1).
    pub fn mpc_rate(&self, run_episode: u64) -> f64 {
        let periods = run_episode as f64 / self.eps_decay_period_episodes;
        (self.eps0 * self.eps_decay.powf(periods)).clamp(0.0, 1.0)
    }

    /// Rejects values that would make the run meaningless, with the field's name.
    pub fn validate(&self) -> Result<(), String> {
        let check = |ok: bool, msg: &str| if ok { Ok(()) } else { Err(msg.to_string()) };
        check((0.0..=1.0).contains(&self.eps0), "eps0 must be in [0, 1]")?;
        check(
            self.eps_decay > 0.0 && self.eps_decay <= 1.0,
            "eps_decay must be in (0, 1]",
        )?;
        check(
            self.eps_decay_period_episodes > 0.0,
            "eps_decay_period_episodes must be positive",
        )?;
        check(self.run_actors >= 1, "run_actors must be at least 1")?;
        check(
            self.algorithm != Algorithm::Gps || (self.eps0 == 1.0 && self.eps_decay == 1.0),
            "eps0 and eps_decay must be 1 with algorithm gps: its MPC drives every episode",
        )?;
        check(
            self.exploration_noise >= 0.0 && self.exploration_noise.is_finite(),
            "exploration_noise must be finite and >= 0",
        )?;
        self.expert_wait.validate()?;
        check(
            self.expert_max_consecutive_failures >= 1,
            "expert_max_consecutive_failures must be >= 1 (1 hands over at the first failure)",
        )?;
        check(
            self.learner_timeout_s > 0.0,
            "learner_timeout_s must be positive",
        )
    }
}

/// How an MPC episode waits for the expert's answer to each step. In a run file:
/// `expert_wait = { mode = "answer", dead_after_s = 10.0 }` or
/// `expert_wait = { mode = "deadline", timeout_ms = 200, cold_timeout_ms = 1000 }`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "mode", rename_all = "snake_case", deny_unknown_fields)]
pub enum ExpertWait {
    /// The episode does not advance until the answer arrives: a simulated step has no
    /// deadline, so however loaded the machine, every step of an MPC episode is the MPC's.
    /// Only a dead expert ends the MPC's turn (the policy finishes the episode, counted as
    /// `expert_lost`): its process gone (no server, or the request dropped unanswered), or no
    /// answer within `dead_after_s`.
    Answer {
        /// An expert silent this long is taken for dead, s (default 10: a cold solve takes
        /// milliseconds, a stopped or starved expert seconds).
        #[serde(default = "default_dead_after_s")]
        dead_after_s: f64,
    },
    /// Real time: an answer later than the deadline lets the policy take that step (a
    /// fallback, counted) and the next step asks again, cold. What a robot that cannot wait
    /// needs; in training it hands MPC steps to the policy whenever the machine is busy.
    Deadline {
        /// Deadline of a warm-started request, ms.
        timeout_ms: u64,
        /// Deadline of a cold request (the first of an episode, after a goal or a failure),
        /// when the expert iterates to convergence, ms.
        cold_timeout_ms: u64,
    },
}

fn default_dead_after_s() -> f64 {
    10.0
}

impl Default for ExpertWait {
    fn default() -> Self {
        ExpertWait::Answer {
            dead_after_s: default_dead_after_s(),
        }
    }
}

impl ExpertWait {
    /// How long to wait for the answer to a warm and to a cold request.
    pub fn limits(&self) -> (Duration, Duration) {
        match *self {
            ExpertWait::Answer { dead_after_s } => {
                let d = Duration::from_secs_f64(dead_after_s);
                (d, d)
            }
            ExpertWait::Deadline {
                timeout_ms,
                cold_timeout_ms,
            } => (
                Duration::from_millis(timeout_ms),
                Duration::from_millis(cold_timeout_ms),
            ),
        }
    }

    /// Whether an answer past the limit means the expert is dead (rather than late).
    pub fn late_means_dead(&self) -> bool {
        matches!(self, ExpertWait::Answer { .. })
    }

    fn validate(&self) -> Result<(), String> {
        match *self {
            ExpertWait::Answer { dead_after_s }
                if !(dead_after_s.is_finite() && dead_after_s >= 0.1) =>
            {
                Err(format!(
                    "expert_wait.dead_after_s must be a finite number >= 0.1 s (got {dead_after_s})"
                ))
            }
            ExpertWait::Deadline {
                timeout_ms,
                cold_timeout_ms,
            } if timeout_ms == 0 || cold_timeout_ms == 0 => {
                Err("expert_wait.timeout_ms and expert_wait.cold_timeout_ms must be >= 1".into())
            }
            _ => Ok(()),
        }
    }
}

shm_types::overrides! {
    /// The actor's flags that override its configuration (file or defaults); each is `None`
    /// when not given. The algorithm is set as given: a GPS schedule must come with it
    /// (`validate` says so), not be implied.
    #[derive(Debug, Clone, Default, PartialEq, clap::Args)]
    pub struct ActorOverrides for ActorConfig {
        /// World: a built-in name (static, dynamic, train1..train5, unseen) or a TOML path;
        /// several, comma-separated, taken in shuffled rounds of one episode each.
        #[arg(long)]
        world: Option<Worlds> => set (world),
        /// Base seed of the run; each actor derives its own streams from it, its id and the run
        /// episode it starts at.
        #[arg(long)]
        seed: Option<u64> => set (seed),
        /// sac, td3 or gps.
        #[arg(long = "algo", value_name = "ALGO")]
        algorithm: Option<Algorithm> => set (algorithm),
        /// Initial MPC rate eps_0.
        #[arg(long)]
        eps0: Option<f64> => set (eps0),
        /// Number of actors in the run (the MPC-rate schedule counts the run's episodes).
        #[arg(long = "actors", value_name = "ACTORS")]
        run_actors: Option<u32> => set (run_actors),
        /// Run episodes done before this actor started (resume).
        #[arg(long)]
        start_run_episode: Option<u64> => set (start_run_episode),
        /// Stop after this many environment steps.
        #[arg(long = "max-steps", value_name = "MAX_STEPS")]
        max_env_steps: Option<u64> => some (max_env_steps),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mpc_rate_follows_the_paper_formula() {
        let c = ActorConfig::default();
        assert_eq!(c.mpc_rate(0), 0.25);
        // After 4 episodes one decay period has passed.
        assert!((c.mpc_rate(4) - 0.25 * 0.995).abs() < 1e-12);
        // 0.995^(n/4) halves after 4 * ln 2 / -ln 0.995 = 553 episodes.
        let half = (4.0 * 2f64.ln() / -(0.995f64.ln())).round() as u64;
        assert!((c.mpc_rate(half) - 0.125).abs() < 1e-3);
        let mut c = c;
        c.eps0 = 1.0;
        c.eps_decay = 1.0;
        assert_eq!(c.mpc_rate(10_000), 1.0);
    }

    #[test]
    fn validation_names_the_field() {
        let c = ActorConfig {
            eps0: 1.5,
            ..ActorConfig::default()
        };
        assert!(c.validate().unwrap_err().contains("eps0"));
        assert!(ActorConfig::default().validate().is_ok());
        let gps = ActorConfig {
            algorithm: Algorithm::Gps,
            ..ActorConfig::default()
        };
        assert!(gps.validate().unwrap_err().contains("gps"));
        let gps = ActorConfig {
            eps0: 1.0,
            eps_decay: 1.0,
            ..gps
        };
        assert!(gps.validate().is_ok());
        assert_eq!(gps.mpc_rate(100_000), 1.0);
        assert_eq!("TD3".parse::<Algorithm>(), Ok(Algorithm::Td3));
        assert!("ppo".parse::<Algorithm>().is_err());
    }

    #[test]
    fn expert_wait_reads_both_modes_and_refuses_keys_of_the_other() {
        let parse = |text: &str| toml::from_str::<ActorConfig>(text).map_err(|e| e.to_string());
        let c = parse("").unwrap();
        assert_eq!(c.expert_wait, ExpertWait::Answer { dead_after_s: 10.0 });
        assert!(c.expert_wait.late_means_dead());
        let c = parse("expert_wait = { mode = \"answer\", dead_after_s = 3.5 }").unwrap();
        assert_eq!(c.expert_wait.limits().1, Duration::from_millis(3500));
        let c =
            parse("expert_wait = { mode = \"deadline\", timeout_ms = 200, cold_timeout_ms = 900 }")
                .unwrap();
        assert_eq!(
            c.expert_wait.limits(),
            (Duration::from_millis(200), Duration::from_millis(900))
        );
        assert!(!c.expert_wait.late_means_dead());
        // A key of the other mode is an error, not a silent no-op.
        let e = parse("expert_wait = { mode = \"answer\", timeout_ms = 200 }").unwrap_err();
        assert!(e.contains("timeout_ms"), "{e}");
        let e = parse("expert_wait = { mode = \"deadline\", timeout_ms = 200 }").unwrap_err();
        assert!(e.contains("cold_timeout_ms"), "{e}");
        let e = parse("expert_wait = { mode = \"soon\" }").unwrap_err();
        assert!(e.contains("soon"), "{e}");
        let bad = ActorConfig {
            expert_wait: ExpertWait::Answer { dead_after_s: 0.0 },
            ..ActorConfig::default()
        };
        assert!(bad.validate().unwrap_err().contains("dead_after_s"));
        // The old flat keys are gone: a run file that has them is told so by name.
        let e = parse("expert_timeout_ms = 200").unwrap_err();
        assert!(e.contains("expert_timeout_ms"), "{e}");
        // Round trip, as the launcher hands the config to its actors.
        let c = parse("expert_wait = { mode = \"deadline\", timeout_ms = 5, cold_timeout_ms = 6 }")
            .unwrap();
        assert_eq!(parse(&toml::to_string(&c).unwrap()).unwrap(), c);
    }

    #[test]
    fn each_override_flag_sets_its_own_field_and_nothing_else() {
        let d = ActorConfig::default;
        let cases: Vec<(&[&str], ActorConfig)> = vec![
            (
                &["--world", "dynamic"],
                ActorConfig {
                    world: "dynamic".parse().unwrap(),
                    ..d()
                },
            ),
            (&["--seed", "7"], ActorConfig { seed: 7, ..d() }),
            // As given, without GPS's schedule (see `apply`).
            (
                &["--algo", "gps"],
                ActorConfig {
                    algorithm: Algorithm::Gps,
                    ..d()
                },
            ),
            (&["--eps0", "0.5"], ActorConfig { eps0: 0.5, ..d() }),
            (
                &["--actors", "4"],
                ActorConfig {
                    run_actors: 4,
                    ..d()
                },
            ),
            (
                &["--start-run-episode", "9"],
                ActorConfig {
                    start_run_episode: 9,
                    ..d()
                },
            ),
            (
                &["--max-steps", "100"],
                ActorConfig {
                    max_env_steps: Some(100),
                    ..d()
                },
            ),
        ];
        shm_types::cli::assert_each_flag_sets::<ActorOverrides>(&d(), &cases);
    }
}
