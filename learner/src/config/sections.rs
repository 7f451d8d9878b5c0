//! The learner configuration's tables of one concern each: `[demonstrations]` (what the
//! learner makes of the MPC's transitions), and each algorithm's own `[sac]`, `[td3]`, `[gps]`.

use serde::{Deserialize, Serialize};

/// Learning more from the expert's transitions. Every default is the paper's recipe: one
/// buffer sampled uniformly, no imitation term.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DemonstrationConfig {
    /// Share of every batch drawn from a second buffer that holds only the MPC's transitions
    /// and never evicts them for the policy's (symmetric sampling, Ball et al. 2023, uses 0.5);
    /// the rest comes from the main buffer as before. 0 = the paper: one buffer, uniform.
    pub batch_fraction: f64,
    /// Capacity of that expert buffer in transitions (preallocated only when
    /// `batch_fraction > 0`). The default holds every MPC transition of a paper-length run.
    pub capacity: usize,
    /// Weight of a behaviour-cloning term in the actor's loss on the batch's MPC rows,
    /// `bc_weight * sum_MPC rows filter * |a_pi - a_mpc|^2 / B` (Nair et al. 2018), with
    /// `a_pi` the policy's action as `bc_action` says (TD3: its deterministic action). 0 = off.
    pub bc_weight: f64,
    /// Which of SAC's actions the cloning term (and its Q-filter) takes as the policy's.
    pub bc_action: BcAction,
    /// Keep the behaviour-cloning term only on rows where the critic rates the MPC's action
    /// above the policy's (Nair et al.'s Q-filter: SAC compares min(Q1, Q2), TD3 Q1); false
    /// clones every MPC row.
    pub q_filter: bool,
}

impl Default for DemonstrationConfig {
    fn default() -> Self {
        Self {
            batch_fraction: 0.0,
            capacity: 1_000_000,
            bc_weight: 0.0,
            bc_action: BcAction::Sample,
            q_filter: true,
        }
    }
}

/// The policy action a behaviour-cloning term compares with the MPC's, for SAC (TD3's actor has
/// one action, its deterministic one, so only `sample`, the default, applies to it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BcAction {
    /// The reparameterised sample `tanh(mean + std * noise)` the actor's loss is taken at.
    /// Its expected square error to the MPC's action includes the policy's variance, so the
    /// term also pulls the std down, and SAC's temperature rises to hold the target entropy
    /// (measured: experiments/results/efficiency/findings.md).
    Sample,
    /// The mean action `tanh(mean)`, the one evaluation drives with: the term shapes what is
    /// evaluated and leaves the std to the entropy term.
    Mean,
}

/// SAC's temperature (Haarnoja et al. 2018b, automatic entropy tuning).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    /// Initial temperature alpha.
    pub initial_alpha: f64,
    /// Tune alpha towards `target_entropy`; false keeps `initial_alpha` fixed.
    pub autotune_alpha: bool,
    /// Adam learning rate of log(alpha).
    pub alpha_lr: f64,
    /// Target policy entropy in nats; `None` = -|A| = -2 (the paper's heuristic).
    pub target_entropy: Option<f64>,
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            initial_alpha: 1.0,
            autotune_alpha: true,
            alpha_lr: 3e-4,
            target_entropy: None,
        }
    }
}

/// TD3 (Fujimoto et al. 2018).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Td3Config {
    /// Actor and target updates happen every this many critic updates.
    pub policy_delay: u64,
    /// Std of the target-policy smoothing noise (normalised action units).
    pub target_noise: f64,
    /// Clip of the target-policy smoothing noise.
    pub target_noise_clip: f64,
}

impl Default for Td3Config {
    fn default() -> Self {
        Self {
            policy_delay: 2,
            target_noise: 0.2,
            target_noise_clip: 0.5,
        }
    }
}

/// The Guided Policy Search baseline: the actor is regressed on the MPC's actions by MSE over
/// the MPC transitions in the buffer. The other half of GPS lives on the expert side: with the
/// GPS algorithm the actors send their policy's action with each expert request
/// (`ExpertRequest::set_policy_action`) and the expert's cost penalises deviating from it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GpsConfig {
    /// Minimum number of MPC transitions in the buffer before regression starts.
    pub min_mpc_transitions: u64,
}

impl Default for GpsConfig {
    fn default() -> Self {
        Self {
            min_mpc_transitions: 256,
        }
    }
}
