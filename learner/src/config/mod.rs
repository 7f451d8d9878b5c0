//! Every hyperparameter of the learner, in one serde struct with the paper's defaults.
//!
//! A TOML file passed with `--config` may set any subset; unknown keys are an error (a typo must
//! not silently fall back to a default). Units are in the field names or the doc comments. The
//! per-concern tables (`[demonstrations]`, `[sac]`, `[td3]`, `[gps]`) are in `sections.rs`, the
//! command-line flags that override a configuration in `overrides.rs`.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub use shm_types::Algorithm;

pub use shm_types::Device;

pub use crate::threads::Threads;
pub use overrides::{LearnerOverrides, ResumeOverrides};
pub use sections::{BcAction, DemonstrationConfig, GpsConfig, SacConfig, Td3Config};

mod overrides;
mod sections;

/// Why a configuration could not be read or is refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The `--config` file could not be read (missing, unreadable, not UTF-8).
    #[error("cannot read config {}: {err}", .path.display())]
    Read {
        /// The file given with `--config`.
        path: PathBuf,
        /// What the operating system reported.
        err: std::io::Error,
    },
    /// toml's message spans lines (it quotes the offending line): joined into one.
    #[error("config {}: {}", .path.display(), .err.to_string().replace('\n', " "))]
    Parse {
        /// The file given with `--config`.
        path: PathBuf,
        /// toml's error: a syntax error, a value of the wrong type, or a key that
        /// `LearnerConfig` does not have (unknown keys are refused).
        err: toml::de::Error,
    },
    /// A value outside what the learner can run with; `key` as spelled in the TOML file.
    #[error("invalid config: {key} must be {allowed}")]
    Invalid {
        /// The key with its table, e.g. `demonstrations.bc_weight`.
        key: &'static str,
        /// What the key accepts, completing "must be" (`> 0`, `in [0, 1]`, ...).
        allowed: String,
    },
    /// The rate limiter's lead cannot cover one update's worth of data (see `rate_limit`).
    #[error(
        "invalid config: allowance_lead {lead} is below 1/update_to_data_ratio = {min_lead}: the actors could never reach the next update"
    )]
    LeadTooSmall {
        /// The configured `allowance_lead`, transitions.
        lead: u64,
        /// `ceil(1 / update_to_data_ratio)`: the smallest lead with which the actors can always
        /// bring the learner to its next update.
        min_lead: u64,
    },
}

/// How float32 matrix products may be computed: PyTorch's
/// `torch.set_float32_matmul_precision`, with the same names and meaning.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum MatmulPrecision {
    /// IEEE float32 throughout (PyTorch's and Stable-Baselines3's default).
    Highest,
    /// TensorFloat-32 on NVIDIA GPUs that have it; float32 on the CPU.
    High,
    /// Inputs rounded to bfloat16 (8-bit mantissa), products accumulated in float32: on CPUs
    /// with AMX (Intel Sapphire Rapids and later) through oneDNN, 4x faster matrix products
    /// here; TF32 or bfloat16 on GPUs. Parameters, optimiser and everything else stay float32.
    Medium,
    /// `medium`'s numerics on any CPU, for learning-parity studies where the CPU has no
    /// bfloat16 units: the learner rounds the inputs of each matrix product to bfloat16 itself
    /// and multiplies in float32 (`crate::sac::products`). Slower than `highest`; SAC only (its
    /// products are written out by hand; TD3 and GPS run through autograd).
    #[serde(rename = "medium-emulated")]
    MediumEmulated,
}

impl MatmulPrecision {
    /// The name in configuration files, `--matmul-precision` and logs: PyTorch's (`highest`,
    /// `high`, `medium`), or `medium-emulated`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Highest => "highest",
            Self::High => "high",
            Self::Medium => "medium",
            Self::MediumEmulated => "medium-emulated",
        }
    }

    /// What libtorch is told: the emulation rounds inputs itself, so libtorch stays float32.
    pub fn libtorch_name(self) -> &'static str {
        match self {
            Self::MediumEmulated => Self::Highest.name(),
            other => other.name(),
        }
    }
}

/// The learner's configuration. Defaults follow the paper's table (SAC: Adam, lr 3e-4,
/// gamma 0.99, buffer 10^6, 2x256 hidden, batch 256) and Fujimoto's TD3.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerConfig {
    /// The algorithm trained: `sac` (default, the paper's agent), `td3` or `gps`.
    pub algo: Algorithm,
    /// Seeds network initialisation and the learner's random stream (batch indices, noise).
    pub seed: u64,
    /// Replay buffer capacity in transitions (preallocated at start).
    pub replay_capacity: usize,
    /// Transitions per gradient update.
    pub batch_size: usize,
    /// Discount factor.
    pub gamma: f64,
    /// Polyak coefficient of the target networks: `target <- (1 - tau) target + tau online`.
    pub tau: f64,
    /// Adam learning rate of the actor.
    pub actor_lr: f64,
    /// Adam learning rate of the critics.
    pub critic_lr: f64,
    /// Accepted transitions before the first update (updates then follow the ratio).
    pub learning_starts: u64,
    /// Gradient updates per accepted transition after `learning_starts` (Reverb's
    /// samples-per-insert divided by the batch size). 1.0 = one update per environment step.
    pub update_to_data_ratio: f64,
    /// How many transitions actors may run ahead of the learner's allowance (see
    /// `shm_types::LearnerStatus`). Small keeps the ratio tight; too small starves the pipeline.
    pub allowance_lead: u64,
    /// Broadcast the actor's weights every this many updates (and once at start).
    pub broadcast_every_updates: u64,
    /// Write a checkpoint every this many updates (0 = only at shutdown and on request).
    pub checkpoint_every_updates: u64,
    /// Also write one when this many seconds of wall time have passed since the last, if
    /// anything was accepted or learned since (0 = off). A learner that crashes loses at most
    /// this much of the run, also before the first update-count checkpoint.
    pub checkpoint_every_s: f64,
    /// Every accepted transition reaches the write-ahead log in `<run dir>/wal/` within this
    /// many milliseconds; a restarted learner takes the logged transitions its checkpoint lacks
    /// (see `learner::wal`). A crash then loses at most this window of accepted transitions
    /// (0 = no log: a crash loses everything since the newest checkpoint).
    pub wal_flush_interval_ms: u64,
    /// Checkpoints kept on disk (the newest ones); at least 1.
    pub checkpoints_kept: usize,
    /// Actor ids must be below this (at most `shm_types::MAX_ACTORS`).
    pub max_actors: u32,
    /// Torch intra-op threads: `"auto"` times the updates and keeps the fastest count as the
    /// neighbours' load changes (see `learner::threads`); a count fixes it, and a run with a
    /// fixed count repeats bit for bit.
    pub threads: Threads,
    /// Flush subnormal floats to zero on the CPU: Adam's moments of dead units otherwise turn
    /// subnormal in long runs and slow every update many times over (see
    /// `learner::process_settings`).
    pub flush_denormals: bool,
    /// Precision of float32 matrix products; `medium` trades mantissa bits for speed.
    pub matmul_precision: MatmulPrecision,
    /// Where the networks and batches live: `cpu` (default), `cuda` (an error where libtorch sees
    /// no GPU) or `auto` (CUDA when one is visible, else the CPU).
    pub device: Device,
    /// Stop after this many updates (0 = no limit).
    pub total_updates: u64,
    /// Accept at most this many transitions, finish the updates they allow, then stop (0 = no
    /// limit).
    pub max_transitions: u64,
    /// Record a point of the learning curve every this many updates.
    pub curve_every_updates: u64,
    /// LayerNorm after each hidden layer of the critics (Ball et al. 2023, RLPD), before the
    /// ReLU, with a learned scale and shift per unit; false = the paper's plain MLP critics.
    pub critic_layer_norm: bool,
    /// How much the learner makes of the MPC's transitions beyond the paper's one uniform
    /// buffer (SAC and TD3).
    pub demonstrations: DemonstrationConfig,
    /// `[sac]`: the temperature (initial value, automatic tuning, its learning rate, the target
    /// entropy).
    pub sac: SacConfig,
    /// `[td3]`: the policy delay and the target-policy smoothing (Fujimoto's defaults).
    pub td3: Td3Config,
    /// `[gps]`: how much MPC data the GPS baseline waits for before it regresses.
    pub gps: GpsConfig,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            algo: Algorithm::Sac,
            seed: 0,
            replay_capacity: 1_000_000,
            batch_size: 256,
            gamma: 0.99,
            tau: 0.005,
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            learning_starts: 1_000,
            update_to_data_ratio: 1.0,
            allowance_lead: 64,
            broadcast_every_updates: 1_000,
            checkpoint_every_updates: 100_000,
            checkpoint_every_s: 300.0,
            wal_flush_interval_ms: 1000,
            checkpoints_kept: 2,
            max_actors: shm_types::MAX_ACTORS as u32,
            threads: Threads::Auto,
            flush_denormals: true,
            matmul_precision: MatmulPrecision::Highest,
            device: Device::Cpu,
            total_updates: 0,
            max_transitions: 0,
            curve_every_updates: 1_000,
            critic_layer_norm: false,
            demonstrations: DemonstrationConfig::default(),
            sac: SacConfig::default(),
            td3: Td3Config::default(),
            gps: GpsConfig::default(),
        }
    }
}

impl LearnerConfig {
    /// Reads a TOML file; missing keys keep their defaults.
    pub fn from_toml_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|err| ConfigError::Read {
            path: path.to_path_buf(),
            err,
        })?;
        let config: Self = toml::from_str(&text).map_err(|err| ConfigError::Parse {
            path: path.to_path_buf(),
            err,
        })?;
        config.validate()?;
        Ok(config)
    }

    /// Rejects values that would make the learner misbehave, with the field's name.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let check = |ok: bool, key: &'static str, allowed: &str| {
            if ok {
                Ok(())
            } else {
                Err(ConfigError::Invalid {
                    key,
                    allowed: allowed.to_string(),
                })
            }
        };
        check(self.replay_capacity > 0, "replay_capacity", "> 0")?;
        check(self.batch_size > 0, "batch_size", "> 0")?;
        check((0.0..=1.0).contains(&self.gamma), "gamma", "in [0, 1]")?;
        check(self.tau > 0.0 && self.tau <= 1.0, "tau", "in (0, 1]")?;
        check(self.actor_lr > 0.0, "actor_lr", "> 0")?;
        check(self.critic_lr > 0.0, "critic_lr", "> 0")?;
        check(
            self.update_to_data_ratio > 0.0 && self.update_to_data_ratio.is_finite(),
            "update_to_data_ratio",
            "a positive number",
        )?;
        check(self.allowance_lead >= 1, "allowance_lead", ">= 1")?;
        check(
            self.broadcast_every_updates >= 1,
            "broadcast_every_updates",
            ">= 1",
        )?;
        check(self.checkpoints_kept >= 1, "checkpoints_kept", ">= 1")?;
        check(
            self.checkpoint_every_s >= 0.0 && self.checkpoint_every_s.is_finite(),
            "checkpoint_every_s",
            "a finite number >= 0",
        )?;
        check(
            self.max_actors >= 1 && self.max_actors as usize <= shm_types::MAX_ACTORS,
            "max_actors",
            &format!("in 1..={}", shm_types::MAX_ACTORS),
        )?;
        check(
            self.threads != Threads::Fixed(0),
            "threads",
            "a count >= 1 or \"auto\"",
        )?;
        check(
            self.matmul_precision != MatmulPrecision::MediumEmulated || self.algo == Algorithm::Sac,
            "matmul_precision",
            "highest, high or medium with algo td3 or gps (medium-emulated is implemented for sac only)",
        )?;
        check(self.curve_every_updates >= 1, "curve_every_updates", ">= 1")?;
        let d = &self.demonstrations;
        check(
            (0.0..1.0).contains(&d.batch_fraction),
            "demonstrations.batch_fraction",
            "in [0, 1) (the rest of each batch comes from the main buffer)",
        )?;
        check(d.capacity > 0, "demonstrations.capacity", "> 0")?;
        check(
            d.bc_weight >= 0.0 && d.bc_weight.is_finite(),
            "demonstrations.bc_weight",
            "a finite number >= 0",
        )?;
        check(
            d.bc_action == BcAction::Sample || d.bc_weight > 0.0,
            "demonstrations.bc_action",
            "\"sample\" (the default) unless bc_weight > 0 (without the cloning term it has nothing to choose)",
        )?;
        check(
            d.bc_action == BcAction::Sample || self.algo == Algorithm::Sac,
            "demonstrations.bc_action",
            "\"sample\" with algo td3 or gps (\"mean\" is SAC's: TD3's one action is its deterministic one)",
        )?;
        let gps = self.algo == Algorithm::Gps;
        check(
            !gps || d.batch_fraction == 0.0,
            "demonstrations.batch_fraction",
            "0 with algo gps (GPS already learns from the MPC's transitions only)",
        )?;
        check(
            !gps || d.bc_weight == 0.0,
            "demonstrations.bc_weight",
            "0 with algo gps (its actor is all behaviour cloning already)",
        )?;
        check(
            !gps || !self.critic_layer_norm,
            "critic_layer_norm",
            "false with algo gps (GPS has no critic)",
        )?;
        check(self.sac.initial_alpha > 0.0, "sac.initial_alpha", "> 0")?;
        check(self.sac.alpha_lr > 0.0, "sac.alpha_lr", "> 0")?;
        check(self.td3.policy_delay >= 1, "td3.policy_delay", ">= 1")?;
        check(self.td3.target_noise >= 0.0, "td3.target_noise", ">= 0")?;
        check(
            self.td3.target_noise_clip >= 0.0,
            "td3.target_noise_clip",
            ">= 0",
        )?;
        Ok(())
    }

    /// SAC's target entropy: the configured value or -|A|.
    pub fn target_entropy(&self) -> f64 {
        self.sac
            .target_entropy
            .unwrap_or(-(shm_types::ACT_DIM as f64))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn partial_toml_keeps_defaults_and_typos_fail() {
        let c: LearnerConfig = toml::from_str("algo = \"td3\"\n[td3]\npolicy_delay = 3\n").unwrap();
        assert_eq!(c.algo, Algorithm::Td3);
        assert_eq!(c.td3.policy_delay, 3);
        assert_eq!(c.td3.target_noise, 0.2);
        assert_eq!(c.batch_size, 256);
        assert!(toml::from_str::<LearnerConfig>("batch_sise = 3").is_err());
        assert_eq!(LearnerConfig::default().target_entropy(), -2.0);
        // PyTorch's names for the matmul precision; anything else is refused.
        assert_eq!(c.matmul_precision, MatmulPrecision::Highest);
        let c: LearnerConfig = toml::from_str("matmul_precision = \"medium\"").unwrap();
        assert_eq!(c.matmul_precision, MatmulPrecision::Medium);
        assert!(toml::from_str::<LearnerConfig>("matmul_precision = \"bf16\"").is_err());
        let c: LearnerConfig = toml::from_str("matmul_precision = \"medium-emulated\"").unwrap();
        assert_eq!(c.matmul_precision, MatmulPrecision::MediumEmulated);
        assert_eq!(c.matmul_precision.libtorch_name(), "highest");
        assert!(c.validate().is_ok());
        let td3 = LearnerConfig {
            algo: Algorithm::Td3,
            ..c
        };
        let err = td3.validate().unwrap_err().to_string();
        assert!(err.contains("sac only"), "{err}");
    }

    #[test]
    fn an_invalid_value_is_refused_with_its_key_and_what_is_allowed() {
        let cfg = LearnerConfig {
            critic_lr: 0.0,
            ..LearnerConfig::default()
        };
        let e = cfg.validate().unwrap_err().to_string();
        assert_eq!(e, "invalid config: critic_lr must be > 0");
    }

    /// The demonstration options are refused where they cannot act (GPS has no critic and
    /// clones everything already) and outside their range, each with its key.
    #[test]
    fn demonstration_options_are_refused_where_they_do_not_apply() {
        let gps = |f: fn(&mut LearnerConfig)| {
            let mut cfg = LearnerConfig {
                algo: Algorithm::Gps,
                ..LearnerConfig::default()
            };
            f(&mut cfg);
            cfg.validate().unwrap_err().to_string()
        };
        let e = gps(|c| c.demonstrations.bc_weight = 1.0);
        assert!(
            e.contains("demonstrations.bc_weight") && e.contains("gps"),
            "{e}"
        );
        let e = gps(|c| c.demonstrations.batch_fraction = 0.5);
        assert!(
            e.contains("demonstrations.batch_fraction") && e.contains("gps"),
            "{e}"
        );
        let e = gps(|c| c.critic_layer_norm = true);
        assert!(
            e.contains("critic_layer_norm") && e.contains("no critic"),
            "{e}"
        );
        for fraction in [1.0, -0.1, f64::NAN] {
            let mut cfg = LearnerConfig::default();
            cfg.demonstrations.batch_fraction = fraction;
            let e = cfg.validate().unwrap_err().to_string();
            assert!(e.contains("batch_fraction must be in [0, 1)"), "{e}");
        }
        let text =
            "critic_layer_norm = true\n[demonstrations]\nbatch_fraction = 0.5\nbc_weight = 2.0\n";
        let cfg: LearnerConfig = toml::from_str(text).unwrap();
        cfg.validate().unwrap();
        assert!(cfg.critic_layer_norm && cfg.demonstrations.q_filter);
        assert_eq!(cfg.demonstrations.bc_weight, 2.0);
        assert!(toml::from_str::<LearnerConfig>("[demonstrations]\nbc = 1.0").is_err());
        // The cloning target: SAC's mean with the term on; refused without it and for TD3.
        let mean = |algo: &str, weight: f64| {
            let text = format!(
                "algo = \"{algo}\"\n[demonstrations]\nbc_weight = {weight:?}\nbc_action = \"mean\"\n"
            );
            let cfg: LearnerConfig = toml::from_str(&text).unwrap();
            cfg.validate().map(|()| cfg.demonstrations.bc_action)
        };
        assert_eq!(mean("sac", 2.0).unwrap(), BcAction::Mean);
        for (algo, weight, words) in [("sac", 0.0, "bc_weight > 0"), ("td3", 2.0, "td3")] {
            let e = mean(algo, weight).unwrap_err().to_string();
            assert!(
                e.contains("demonstrations.bc_action") && e.contains(words),
                "{e}"
            );
        }
        assert!(
            toml::from_str::<LearnerConfig>("[demonstrations]\nbc_action = \"median\"").is_err()
        );
    }

    #[test]
    fn configs_written_before_the_shared_device_enum_still_load() {
        for (text, device) in [
            ("device = \"cpu\"", Device::Cpu),
            ("device = \"cuda\"", Device::Cuda),
            ("device = \"auto\"", Device::Auto),
        ] {
            let c: LearnerConfig = toml::from_str(text).unwrap();
            assert_eq!(c.device, device);
            // Checkpoints hold the config as JSON: the same spelling round-trips there.
            let json = serde_json::to_value(&c).unwrap();
            assert_eq!(json["device"], device.name());
            assert_eq!(serde_json::from_value::<LearnerConfig>(json).unwrap(), c);
        }
        assert!(toml::from_str::<LearnerConfig>("device = \"CPU\"").is_err());
        assert!(toml::from_str::<LearnerConfig>("device = \"gpu\"").is_err());
    }

    fn overridden(args: &[&str]) -> LearnerConfig {
        shm_types::cli::apply_flags::<LearnerOverrides>(LearnerConfig::default(), args)
            .unwrap_or_else(|e| panic!("{args:?}: {e}"))
    }

    #[test]
    fn each_override_flag_sets_its_own_field_and_nothing_else() {
        let d = LearnerConfig::default;
        let cases: Vec<(&[&str], LearnerConfig)> = vec![
            (
                &["--algo", "td3"],
                LearnerConfig {
                    algo: Algorithm::Td3,
                    ..d()
                },
            ),
            (&["--seed", "7"], LearnerConfig { seed: 7, ..d() }),
            (
                &["--device", "auto"],
                LearnerConfig {
                    device: Device::Auto,
                    ..d()
                },
            ),
            (
                &["--threads", "3"],
                LearnerConfig {
                    threads: Threads::Fixed(3),
                    ..d()
                },
            ),
            (
                &["--matmul-precision", "medium"],
                LearnerConfig {
                    matmul_precision: MatmulPrecision::Medium,
                    ..d()
                },
            ),
            (
                &["--total-updates", "11"],
                LearnerConfig {
                    total_updates: 11,
                    ..d()
                },
            ),
            (
                &["--max-transitions", "12"],
                LearnerConfig {
                    max_transitions: 12,
                    ..d()
                },
            ),
            (
                &["--checkpoint-every", "13"],
                LearnerConfig {
                    checkpoint_every_updates: 13,
                    ..d()
                },
            ),
        ];
        shm_types::cli::assert_each_flag_sets::<LearnerOverrides>(&d(), &cases);
        assert_eq!(
            overridden(&["--matmul-precision", "medium-emulated"]).matmul_precision,
            MatmulPrecision::MediumEmulated
        );
        // A resume takes only what does not change what is learned.
        let resumed = |args: &[&str]| shm_types::cli::apply_flags::<ResumeOverrides>(d(), args);
        assert!(resumed(&["--algo", "td3"]).is_err());
        assert!(resumed(&["--seed", "7"]).is_err());
        assert_eq!(
            resumed(&["--threads", "3"]).unwrap(),
            LearnerConfig {
                threads: Threads::Fixed(3),
                ..d()
            }
        );
        let e = resumed(&["--threads", "0"]).unwrap_err().to_string();
        assert!(
            e.contains("threads must be a count >= 1 or \"auto\""),
            "{e}"
        );
    }
}
