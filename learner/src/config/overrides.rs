//! The learner's command-line flags that override its configuration (`--config` and the
//! checkpoint's come first): one `Option` per flag, applied over a `LearnerConfig`.

use super::{Algorithm, Device, LearnerConfig, MatmulPrecision, Threads};

shm_types::overrides! {
    /// The learner's flags that change settings without changing what is learned: a resumed
    /// run takes these over its checkpoint's configuration, and nothing else.
    #[derive(Debug, Clone, Copy, Default, PartialEq, clap::Args)]
    pub struct ResumeOverrides for LearnerConfig {
        /// `--device`; `None` keeps the configuration's (or the checkpoint's) `device`.
        #[arg(long, value_enum, help = format!(
            "Where the networks live; cuda is an error without a GPU (default {})",
            LearnerConfig::default().device
        ))]
        device: Option<Device> => set (device),
        /// `--threads`; `None` keeps the configuration's (or the checkpoint's) `threads`.
        #[arg(long, help = format!(
            "Torch intra-op threads: a count, or auto (time the updates, keep the fastest count) \
             (default {})",
            LearnerConfig::default().threads
        ))]
        threads: Option<Threads> => set (threads),
        /// `--matmul-precision`; `None` keeps the configuration's (or the checkpoint's) value.
        #[arg(long, value_enum, help = format!(
            "Float32 matrix-product precision: highest (IEEE float32), high or medium (bfloat16 \
             inputs, float32 sums: ~1.5x faster SAC updates on CPUs with AMX), as in PyTorch; or \
             medium-emulated (medium's numerics on any CPU, SAC only, slower) (default {})",
            LearnerConfig::default().matmul_precision.name()
        ))]
        matmul_precision: Option<MatmulPrecision> => set (matmul_precision),
        /// Stop after this many updates in total (0 = no limit).
        #[arg(long)]
        total_updates: Option<u64> => set (total_updates),
        /// Accept at most this many transitions in total, finish their updates, stop (0 = no limit).
        #[arg(long)]
        max_transitions: Option<u64> => set (max_transitions),
        /// Checkpoint every N updates (0 = only at shutdown and on request).
        #[arg(long = "checkpoint-every", value_name = "CHECKPOINT_EVERY")]
        checkpoint_every_updates: Option<u64> => set (checkpoint_every_updates),
    }
}

shm_types::overrides! {
    /// Every flag of the learner that overrides its configuration: what a resumed run may
    /// change, plus the settings that shape what is learned (a resume refuses those).
    #[derive(Debug, Clone, Copy, Default, PartialEq, clap::Args)]
    pub struct LearnerOverrides for LearnerConfig {
        /// sac, td3 or gps.
        #[arg(long, value_enum)]
        algo: Option<Algorithm> => set (algo),
        /// Seeds network initialisation and the learner's random stream (batch indices, noise).
        #[arg(long)]
        seed: Option<u64> => set (seed),
        /// The flags a resumed run may also take (`--device` to `--checkpoint-every`).
        #[command(flatten)]
        resumable: ResumeOverrides => nested (),
    }
}
