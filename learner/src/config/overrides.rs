//! The learner's command-line flags that override its configuration (`--config` and the
//! checkpoint's come first): one `Option` per flag, applied over a `LearnerConfig`.

use shm_types::cli::{Overrides, set_if_given};

use super::{Algorithm, Device, LearnerConfig, MatmulPrecision, Threads};

/// The learner's flags that change settings without changing what is learned: a resumed run
/// takes these over its checkpoint's configuration, and nothing else.
#[derive(Debug, Clone, Copy, Default, PartialEq, clap::Args)]
pub struct ResumeOverrides {
    #[arg(long, value_enum, help = format!(
        "Where the networks live; cuda is an error without a GPU (default {})",
        LearnerConfig::default().device
    ))]
    pub device: Option<Device>,
    #[arg(long, help = format!(
        "Torch intra-op threads: a count, or auto (time the updates, keep the fastest count) \
         (default {})",
        LearnerConfig::default().threads
    ))]
    pub threads: Option<Threads>,
    #[arg(long, value_enum, help = format!(
        "Float32 matrix-product precision: highest (IEEE float32), high or medium (bfloat16 \
         inputs, float32 sums: ~1.5x faster SAC updates on CPUs with AMX); as in PyTorch \
         (default {})",
        LearnerConfig::default().matmul_precision.name()
    ))]
    pub matmul_precision: Option<MatmulPrecision>,
    /// Stop after this many updates in total (0 = no limit).
    #[arg(long)]
    pub total_updates: Option<u64>,
    /// Accept at most this many transitions in total, finish their updates, stop (0 = no limit).
    #[arg(long)]
    pub max_transitions: Option<u64>,
    /// Checkpoint every N updates (0 = only at shutdown and on request).
    #[arg(long = "checkpoint-every", value_name = "CHECKPOINT_EVERY")]
    pub checkpoint_every_updates: Option<u64>,
}

impl Overrides for ResumeOverrides {
    type Config = LearnerConfig;

    /// Sets every field that was given; the others keep what `cfg` has.
    fn apply(self, cfg: &mut LearnerConfig) {
        let Self {
            device,
            threads,
            matmul_precision,
            total_updates,
            max_transitions,
            checkpoint_every_updates,
        } = self;
        set_if_given(&mut cfg.device, device);
        set_if_given(&mut cfg.threads, threads);
        set_if_given(&mut cfg.matmul_precision, matmul_precision);
        set_if_given(&mut cfg.total_updates, total_updates);
        set_if_given(&mut cfg.max_transitions, max_transitions);
        set_if_given(&mut cfg.checkpoint_every_updates, checkpoint_every_updates);
    }
}

/// Every flag of the learner that overrides its configuration: what a resumed run may change,
/// plus the settings that shape what is learned (a resume refuses those).
#[derive(Debug, Clone, Copy, Default, PartialEq, clap::Args)]
pub struct LearnerOverrides {
    #[arg(long, value_enum)]
    pub algo: Option<Algorithm>,
    #[arg(long)]
    pub seed: Option<u64>,
    #[command(flatten)]
    pub resumable: ResumeOverrides,
}

impl Overrides for LearnerOverrides {
    type Config = LearnerConfig;

    /// Sets every field that was given; the others keep what `cfg` has.
    fn apply(self, cfg: &mut LearnerConfig) {
        let Self {
            algo,
            seed,
            resumable,
        } = self;
        set_if_given(&mut cfg.algo, algo);
        set_if_given(&mut cfg.seed, seed);
        resumable.apply(cfg);
    }
}
