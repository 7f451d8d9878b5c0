//! What an actor did, counted while it runs and returned when it stops.

/// What an actor did, reported when it stops.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ActorReport {
    /// Environment steps taken, over all episodes.
    pub env_steps: u64,
    /// Episodes reported (one `EpisodeSummary` each): those that took at least one step, the
    /// interrupted last one included.
    pub episodes: u64,
    /// Of `episodes`, those the MPC was drawn to drive with an expert known, including those
    /// the policy finished.
    pub mpc_episodes: u64,
    /// Goals reached over all episodes.
    pub goals_reached: u64,
    /// Steps of episodes drawn for the MPC that the policy took (failed, late or lost
    /// expert), summed over the episodes.
    pub expert_fallbacks: u64,
    /// MPC episodes the policy finished because the expert died (or none was there).
    pub experts_lost: u64,
    /// Transitions sent without a port error (a send while no learner is connected counts).
    pub transitions_published: u64,
    /// Version of the policy weights held when the actor stopped (0: none ever arrived).
    pub final_policy_version: u64,
    /// Why the actor stopped: "signal", "learner finished", "control stop", "step budget".
    pub stop_reason: &'static str,
}
