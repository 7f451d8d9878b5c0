//! Every payload that crosses a process boundary.
//!
//! Rules that keep the contracts honest:
//! - fixed-size arrays only (no pointers, no `Vec`), so a sample is valid in any address space;
//! - enumerations travel as `u8` codes with a typed accessor, so a corrupt or newer code is a
//!   recoverable `None` rather than undefined behaviour;
//! - physical quantities carry their unit in the field name (`_m`, `_rad`, `_mps`, `_us`).

use iceoryx2::prelude::ZeroCopySend;

use crate::codes::wire_codes;
use crate::{ACT_DIM, OBS_DIM};

wire_codes! {
    /// Who chose the action of a transition.
    pub enum ActionSource {
        /// The NMPC expert drove the episode.
        Mpc = 0 => "mpc",
        /// The learned policy drove the episode.
        Policy = 1 => "policy",
        /// Read back from a recording (replayed transitions keep their original source in MCAP;
        /// this code marks synthetic or unknown origin).
        Replay = 2 => "replay",
    }
}

/// One environment step, published by an actor to the learner.
///
/// `action` is always the normalised action in [-1, 1]^2 that the environment executed, MPC
/// actions included, so the critic sees one action space whatever drove the episode.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("mpcnav.v1.Transition")]
#[repr(C)]
pub struct Transition {
    /// Observation before the step.
    pub observation: [f32; OBS_DIM],
    /// Observation after the step (after a goal respawn it already sees the new goal).
    pub next_observation: [f32; OBS_DIM],
    /// Normalised action in [-1, 1]^2.
    pub action: [f32; ACT_DIM],
    /// Sparse reward: +100 goal, -100 collision or stuck, 0 otherwise.
    pub reward: f32,
    /// Actor that produced the step (0-based).
    pub actor_id: u32,
    /// The actor's episode counter (0-based).
    pub episode: u64,
    /// Step within the episode (0-based).
    pub step: u32,
    /// 1 when the episode ended in a terminal state (collision, stuck): no bootstrap.
    pub terminal: u8,
    /// 1 when the episode was cut by the step limit: bootstrap from `next_observation`.
    pub truncated: u8,
    /// [`ActionSource`] code.
    pub source: u8,
    _reserved: u8,
    /// Version of the policy weights the actor held when it took the step (0 = initial).
    pub policy_version: u64,
}

impl Transition {
    /// Builds a transition; `terminal`/`truncated` become 0/1 codes.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        actor_id: u32,
        episode: u64,
        step: u32,
        observation: [f32; OBS_DIM],
        action: [f32; ACT_DIM],
        reward: f32,
        next_observation: [f32; OBS_DIM],
        terminal: bool,
        truncated: bool,
        source: ActionSource,
        policy_version: u64,
    ) -> Self {
        Self {
            observation,
            next_observation,
            action,
            reward,
            actor_id,
            episode,
            step,
            terminal: terminal as u8,
            truncated: truncated as u8,
            source: source as u8,
            _reserved: 0,
            policy_version,
        }
    }

    /// The decoded source, `None` for an unknown code.
    pub fn action_source(&self) -> Option<ActionSource> {
        ActionSource::from_code(self.source)
    }

    /// Whether the episode ended here without bootstrapping.
    pub fn is_terminal(&self) -> bool {
        self.terminal != 0
    }

    /// Whether the episode was cut by the step limit here.
    pub fn is_truncated(&self) -> bool {
        self.truncated != 0
    }
}

/// User header of a policy-weights sample; the payload is a `[f32]` slice in the layout
/// `layout_id` names (see [`crate::policy::ActorLayout`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("mpcnav.v1.WeightsHeader")]
#[repr(C)]
pub struct WeightsHeader {
    /// Monotonic policy version; transitions record the version that produced them.
    pub version: u64,
    /// Learner update count when the weights were taken.
    pub updates: u64,
    /// Identifies the flat layout; a reader rejects layouts it does not know.
    pub layout_id: u32,
    /// Input width of the layout ([`OBS_DIM`] for layout 1). Like `act_dim` and `hidden` it
    /// describes the payload for tools; receivers check `layout_id` and the slice length.
    pub obs_dim: u32,
    /// Output width of each head ([`ACT_DIM`] for layout 1).
    pub act_dim: u32,
    /// Width of both hidden layers ([`HIDDEN`](crate::HIDDEN) for layout 1).
    pub hidden: u32,
    /// Number of f32 values in the payload.
    pub param_count: u32,
    _reserved: u32,
}

impl WeightsHeader {
    /// The header the learner sends with version `version` of the weights, taken after
    /// `updates` gradient updates and flattened in `layout` (its id, widths and length).
    pub fn new(version: u64, updates: u64, layout: &crate::policy::ActorLayout) -> Self {
        Self {
            version,
            updates,
            layout_id: layout.layout_id,
            obs_dim: layout.obs_dim as u32,
            act_dim: layout.act_dim as u32,
            hidden: layout.hidden as u32,
            param_count: layout.param_count() as u32,
            _reserved: 0,
        }
    }
}

/// The learner's periodic state: progress for the launcher and the rate limiter's allowance for
/// the actors (published at least every 100 ms and whenever the allowance grows).
///
/// Rate-limiter contract: an actor may publish a transition while
/// `transitions_accepted + (its own sends since this status) < transitions_allowed`, and
/// restarts counting its own sends at every new status. The learner's target is
/// `learning_starts + ceil(updates / update_to_data_ratio) + lead`; it publishes one feeder's
/// fair share of the headroom, `accepted + ceil((target - accepted) / shares)` with `shares` the
/// connected publishers plus one, so N actors together cannot overshoot the target by more
/// than two shares each: the share, and once more what an actor sent between the learner's
/// last read of the transitions and this status (counted by neither; a race of microseconds,
/// seen at the end of a run as `past_budget`). A status older than the feeder's `learner_timeout` means the learner is
/// gone: the feeder stops waiting for it (a checkpoint of a full buffer pauses the heartbeat
/// for 1-2 s, so use several seconds).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("mpcnav.v4.LearnerStatus")]
#[repr(C)]
pub struct LearnerStatus {
    /// Wall clock (Unix epoch, nanoseconds) when published: a heartbeat.
    pub published_unix_ns: u64,
    /// Gradient updates done.
    pub updates: u64,
    /// Transitions accepted into the replay buffer, over the whole run (resumes included).
    pub transitions_accepted: u64,
    /// Transitions rejected by validation.
    pub transitions_rejected: u64,
    /// Upper bound on `transitions_accepted` the learner currently allows.
    pub transitions_allowed: u64,
    /// Transitions currently held by the replay buffer.
    pub buffer_len: u64,
    /// Of `buffer_len`, the transitions the MPC expert drove.
    pub mpc_in_buffer: u64,
    /// Transitions held by the expert buffer that batches also draw from (`[demonstrations]
    /// batch_fraction > 0`): every MPC transition, never evicted by the policy's; 0 without one.
    pub expert_buffer_len: u64,
    /// Latest broadcast policy version.
    pub policy_version: u64,
    /// Updates per second over the last reporting interval.
    pub updates_per_s: f32,
    /// SAC temperature (0 for algorithms without one).
    pub alpha: f32,
    /// Critic loss of the latest update: the squared TD errors of both Q networks, each
    /// averaged over the batch, summed (0 for GPS, which has no critic).
    pub critic_loss: f32,
    /// Actor loss of the latest update, averaged over the batch (SAC: `alpha * log_prob - Q`,
    /// TD3: `-Q1`, each plus the behaviour-cloning term when it is on; GPS: the regression
    /// loss on the MPC's actions). TD3 updates its actor every `policy_delay` critic updates
    /// and repeats the latest value in between.
    pub actor_loss: f32,
    /// Mean over the latest batch of the critic's value of the policy's action (SAC: the
    /// smaller of its two Q estimates; TD3: Q1); 0 for algorithms without a critic.
    pub mean_q: f32,
    /// Of the latest batch's MPC rows, the share the behaviour-cloning term was kept on: the
    /// rows where the critic rates the MPC's action above the policy's (1 without the Q-filter);
    /// 0 when the term is off or the batch had no MPC row. TD3 repeats its latest actor update's.
    pub bc_kept_share: f32,
    /// 1 once the learner has finished (step budget reached or told to stop).
    pub finished: u8,
    _reserved: [u8; 7],
    /// `transitions_rejected` by reason, in the order of [`Rejection::ALL`].
    pub rejected_by_reason: [u64; REJECTION_REASONS],
}

/// Why the learner refused a transition (it validates every one: actors and recordings are
/// untrusted input).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Rejection {
    /// A NaN or an infinity in `observation`, `next_observation`, `action` or `reward`: one
    /// would poison every network through the critic's targets.
    #[error("non-finite value in observation, next observation, action or reward")]
    NonFinite,
    /// An action component outside [-1, 1]: the producer sent physical units, or did not
    /// clamp.
    #[error("action outside [-1, 1] (actions travel normalised)")]
    ActionOutOfRange,
    /// `actor_id` at or above the learner's `max_actors` setting.
    #[error("actor id at or above the configured max_actors")]
    UnknownActor,
    /// A `source` byte that is no [`ActionSource`] code of this build.
    #[error("unknown action source code")]
    UnknownSource,
    /// A `terminal` or `truncated` byte other than 0 or 1.
    #[error("terminal/truncated flag is neither 0 nor 1")]
    BadFlag,
}

impl Rejection {
    /// Every reason, in the order the learner checks them (a transition counts under the
    /// first it fails) and of [`LearnerStatus::rejected_by_reason`].
    pub const ALL: [Rejection; REJECTION_REASONS] = [
        Self::NonFinite,
        Self::ActionOutOfRange,
        Self::UnknownActor,
        Self::UnknownSource,
        Self::BadFlag,
    ];

    /// Position in [`Rejection::ALL`] (and in [`LearnerStatus::rejected_by_reason`]).
    pub fn index(self) -> usize {
        Self::ALL.iter().position(|&r| r == self).unwrap()
    }

    /// A few words for progress lines and summaries.
    pub fn label(self) -> &'static str {
        match self {
            Self::NonFinite => "non-finite",
            Self::ActionOutOfRange => "action out of range",
            Self::UnknownActor => "unknown actor",
            Self::UnknownSource => "unknown source",
            Self::BadFlag => "bad flag",
        }
    }

    /// `reason n, reason n` for the reasons with a count (in the order of [`Self::ALL`]), as
    /// progress lines and summaries print them.
    pub fn breakdown(by_reason: &[u64; REJECTION_REASONS]) -> String {
        Self::ALL
            .iter()
            .filter(|r| by_reason[r.index()] > 0)
            .map(|r| format!("{} {}", r.label(), by_reason[r.index()]))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// Number of [`Rejection`] reasons.
pub const REJECTION_REASONS: usize = 5;

impl LearnerStatus {
    /// Marks the status as the learner's last (it is shutting down on purpose).
    pub fn set_finished(&mut self, finished: bool) {
        self.finished = finished as u8;
    }
}

wire_codes! {
    /// How an episode ended.
    pub enum EpisodeEnd {
        /// The robot touched an obstacle or a wall.
        Collision = 0 => "collision",
        /// The stuck rule fired: too little progress over its window.
        Stuck = 1 => "stuck",
        /// The step limit was reached.
        Truncated = 2 => "truncated",
        /// The actor stopped mid-episode (shutdown).
        Interrupted = 3 => "interrupted",
    }
}

/// One finished episode, published by an actor for progress and metrics.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("mpcnav.v1.EpisodeSummary")]
#[repr(C)]
pub struct EpisodeSummary {
    /// The actor's episode counter, from 0: the `episode` of the episode's transitions.
    pub episode: u64,
    /// Environment steps this actor has taken in total.
    pub actor_env_steps: u64,
    /// Policy version at the end of the episode.
    pub policy_version: u64,
    /// Actor that ran the episode (0-based, its `--id`).
    pub actor_id: u32,
    /// Environment steps of the episode (actors report only episodes that took one).
    pub steps: u32,
    /// Goals reached during the episode: a reached goal respawns elsewhere and the episode
    /// goes on, so there can be several.
    pub goals_reached: u32,
    /// Steps of an episode drawn for the MPC that the policy took: failed or late expert
    /// answers, and every step after a hand-over (0 when the MPC drove it all).
    pub expert_fallbacks: u32,
    /// Undiscounted sum of the episode's rewards.
    pub episode_return: f32,
    /// Median expert round trip over the episode in microseconds (0 without expert).
    pub expert_latency_p50_us: f32,
    /// MPC rate the episode was drawn with.
    pub mpc_rate: f32,
    /// [`ActionSource`] code of the episode.
    pub source: u8,
    /// [`EpisodeEnd`] code.
    pub end: u8,
    /// Index of the episode's world in the run's world list (0 in a single-world run; the
    /// byte was reserved and zero before multi-world runs, so the layout is unchanged).
    pub world: u8,
    /// 1 when the expert died during this MPC episode (or none was there when it was drawn)
    /// and the policy finished it (a reserved byte before, so the layout is unchanged).
    pub expert_lost: u8,
    _reserved: [u8; 4],
}

impl EpisodeSummary {
    /// A summary with the given counts; `expert_fallbacks`, `expert_latency_p50_us`,
    /// `mpc_rate`, `world` and `expert_lost` start at 0 for the caller to set.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        actor_id: u32,
        episode: u64,
        source: ActionSource,
        end: EpisodeEnd,
        steps: u32,
        goals_reached: u32,
        episode_return: f32,
        actor_env_steps: u64,
        policy_version: u64,
    ) -> Self {
        Self {
            episode,
            actor_env_steps,
            policy_version,
            actor_id,
            steps,
            goals_reached,
            expert_fallbacks: 0,
            episode_return,
            expert_latency_p50_us: 0.0,
            mpc_rate: 0.0,
            source: source as u8,
            end: end as u8,
            world: 0,
            expert_lost: 0,
            _reserved: [0; 4],
        }
    }

    /// Who drove the episode from its first step, decoded (an MPC episode that the policy
    /// took over still reads `Mpc`); `None` for an unknown code.
    pub fn action_source(&self) -> Option<ActionSource> {
        ActionSource::from_code(self.source)
    }

    /// How the episode ended, decoded; `None` for an unknown code.
    pub fn episode_end(&self) -> Option<EpisodeEnd> {
        EpisodeEnd::from_code(self.end)
    }
}

/// Run-wide commands from the launcher.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum ControlCommand {
    /// Finish the current work, write what must be written (checkpoint) and exit.
    Stop = 1,
    /// Write a checkpoint now and go on.
    Checkpoint = 2,
}

/// A launcher command, broadcast to every process of the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("mpcnav.v1.ControlMessage")]
#[repr(C)]
pub struct ControlMessage {
    /// Increases with every message, so a receiver can ignore repeats.
    pub sequence: u64,
    /// [`ControlCommand`] code.
    pub command: u32,
    _reserved: u32,
}

impl ControlMessage {
    /// Message number `sequence` (the publisher's count, from 1) carrying `command`.
    pub fn new(sequence: u64, command: ControlCommand) -> Self {
        Self {
            sequence,
            command: command as u32,
            _reserved: 0,
        }
    }

    /// The decoded command; `None` for a code this build does not know (a newer launcher).
    pub fn control_command(&self) -> Option<ControlCommand> {
        match self.command {
            1 => Some(ControlCommand::Stop),
            2 => Some(ControlCommand::Checkpoint),
            _ => None,
        }
    }
}
