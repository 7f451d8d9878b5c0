//! TD3 (Fujimoto et al. 2018) with the authors' defaults: twin critics, target-policy smoothing
//! (noise 0.2 clipped at 0.5), policy and target updates every 2 critic updates, Adam 3e-4,
//! batch 256, tau 0.005. The actor is deterministic (`tanh(mean)`; its log_std head stays zero).
//! Exploration noise (0.1) is added by the actors, not here: see the actor's
//! `ActorConfig::exploration_noise` (`[actor] exploration_noise` in a run file).
//!
//! One update, top to bottom:
//! 1. `a' = clip(pi'(s') + clip(N(0, 0.2), -0.5, 0.5), -1, 1)`,
//!    `y = r + gamma (1 - d) min_i Q'_i(s', a')`; minimise `sum_i mean (Q_i(s, a) - y)^2`;
//! 2. every `policy_delay` updates: minimise `-mean Q_1(s, pi(s))` (plus, when configured, the
//!    Q-filtered behaviour-cloning term of [`crate::bc`] on the MPC's rows at `pi(s)`, filtered
//!    by Q_1), then Polyak-average both the actor and critic targets.

use std::collections::HashMap;

use rand_chacha::ChaCha12Rng;
use tch::{Device, Kind, Tensor};

use crate::adam::Adam;
use crate::agent::{self, Agent, TensorBatch, UpdateStats};
use crate::bc::BehaviourCloning;
use crate::config::{Algorithm, LearnerConfig};
use crate::nets::{Actor, TwinCritic, polyak_update, target_copy};
use crate::replay::{Batch, Replay};

/// TD3's networks, target networks and optimisers, with the settings of an update copied from the
/// configuration.
pub struct Td3 {
    gamma: f64,
    tau: f64,
    batch_size: usize,
    policy_delay: u64,
    target_noise: f64,
    target_noise_clip: f64,
    bc: Option<BehaviourCloning>,
    device: Device,
    /// The deterministic policy `tanh(mean)` that is broadcast; its log_std head is zero and never
    /// trained.
    pub actor: Actor,
    /// Polyak-averaged copy of `actor` that gives the target action `a'`; moves with the actor,
    /// every `policy_delay` critic updates.
    pub actor_target: Actor,
    /// The twin critics `Q_1`, `Q_2` in one flat tensor.
    pub critic: TwinCritic,
    /// Polyak-averaged copy of `critic.theta` (the same layout) for the Bellman target; updated
    /// together with `actor_target`.
    pub critic_target: Tensor,
    /// Adam on `actor.theta`, at `actor_lr`; steps every `policy_delay` updates.
    pub actor_opt: Adam,
    /// Adam on `critic.theta`, at `critic_lr`; its step count is the critic-update count that the
    /// policy delay is timed by.
    pub critic_opt: Adam,
    /// Critic loss, actor loss and mean Q1 of the policy's action of the latest update. (The
    /// policy delay counts critic updates through `critic_opt.step`, so it is checkpointed
    /// with the optimiser.)
    last: Option<[Tensor; 4]>,
}

impl Td3 {
    /// Fresh networks drawn from `rng` (the actor first, then the critics; the targets start as
    /// copies), and an update's settings from `cfg`.
    pub fn new(cfg: &LearnerConfig, rng: &mut ChaCha12Rng, device: Device) -> Self {
        let actor = Actor::new(rng, device, true);
        let actor_target = Actor::from_flat(&actor.to_flat(), device);
        let critic = TwinCritic::new(rng, device, cfg.critic_layer_norm);
        let critic_target = target_copy(&critic.theta);
        Self {
            gamma: cfg.gamma,
            tau: cfg.tau,
            batch_size: cfg.batch_size,
            policy_delay: cfg.td3.policy_delay,
            target_noise: cfg.td3.target_noise,
            target_noise_clip: cfg.td3.target_noise_clip,
            bc: BehaviourCloning::from_config(&cfg.demonstrations),
            device,
            actor_opt: Adam::new(&actor.theta, cfg.actor_lr),
            critic_opt: Adam::new(&critic.theta, cfg.critic_lr),
            actor,
            actor_target,
            critic,
            critic_target,
            last: None,
        }
    }

    /// The update on a given batch with given standard-normal smoothing noise `[B, 2]`.
    pub fn update_with(&mut self, b: &TensorBatch, noise: &Tensor) {
        let y: Tensor = tch::no_grad(|| {
            let eps =
                (noise * self.target_noise).clamp(-self.target_noise_clip, self.target_noise_clip);
            let a_next =
                (self.actor_target.deterministic(&b.next_observation) + eps).clamp(-1.0, 1.0);
            let q_next = self
                .critic
                .q_with(&self.critic_target, &b.next_observation, &a_next)
                .amin(0, false);
            &b.reward + (1.0 - &b.done) * self.gamma * q_next
        });
        let q = self.critic.q(&b.observation, &b.action);
        let critic_loss = (q - y.unsqueeze(0))
            .square()
            .mean_dim(1, false, Kind::Float)
            .sum(Kind::Float);
        let grad = Tensor::run_backward(&[&critic_loss], &[&self.critic.theta], false, false);
        self.critic_opt.step(&self.critic.theta, &grad[0]);

        let [actor_loss, mean_q, kept] = if self.critic_opt.step.is_multiple_of(self.policy_delay) {
            let (actor_loss, mean_q, kept) = self.actor_loss(b);
            let grad = Tensor::run_backward(&[&actor_loss], &[&self.actor.theta], false, false);
            self.actor_opt.step(&self.actor.theta, &grad[0]);
            polyak_update(&self.actor_target.theta, &self.actor.theta, self.tau);
            polyak_update(&self.critic_target, &self.critic.theta, self.tau);
            let kept = kept.unwrap_or_else(|| Tensor::from(0.0f32).to_device(self.device));
            [actor_loss.detach(), mean_q, kept]
        } else {
            // Keep reporting the latest actor update's figures between delayed updates.
            match &self.last {
                Some([_, a, q, k]) => [a, q, k].map(|t| t.shallow_clone()),
                None => [0; 3].map(|_| Tensor::from(0.0f32).to_device(self.device)),
            }
        };
        self.last = Some([critic_loss.detach(), actor_loss, mean_q, kept]);
    }

    /// `-mean Q_1(s, pi(s))` plus the behaviour-cloning term when it is on (differentiable in
    /// the actor), the mean Q_1 of the policy's action, and the share of the MPC rows the term
    /// was kept on (`None` when it is off or the batch had no MPC row).
    pub fn actor_loss(&self, b: &TensorBatch) -> (Tensor, Tensor, Option<Tensor>) {
        let a = self.actor.deterministic(&b.observation);
        let q1 = self.critic.q1(&b.observation, &a);
        let mean_q = q1.mean(Kind::Float);
        let mut loss = -&mean_q;
        if let Some(bc) = self.bc {
            let q_expert = |index: &Tensor| {
                let pick = |t: &Tensor| t.index_select(0, index);
                tch::no_grad(|| self.critic.q1(&pick(&b.observation), &pick(&b.action)))
            };
            if let Some(rows) = bc.rows(&b.mpc, q_expert, |index| q1.index_select(0, index)) {
                loss += bc.loss(&rows, &a, &b.action);
                return (loss, mean_q.detach(), Some(rows.kept_share()));
            }
        }
        (loss, mean_q.detach(), None)
    }
}

impl Agent for Td3 {
    fn algo(&self) -> Algorithm {
        Algorithm::Td3
    }

    fn update(&mut self, replay: &Replay, rng: &mut ChaCha12Rng, scratch: &mut Batch) -> bool {
        replay.sample_into(rng, self.batch_size, scratch);
        let b = TensorBatch::from_host(scratch, self.device);
        let noise = agent::normal_noise(rng, self.batch_size, self.device);
        self.update_with(&b, &noise);
        true
    }

    fn actor(&self) -> &Actor {
        &self.actor
    }

    fn stats(&self) -> UpdateStats {
        match &self.last {
            Some([c, a, q, k]) => UpdateStats {
                critic_loss: agent::scalar(c),
                actor_loss: agent::scalar(a),
                alpha: 0.0,
                mean_q: agent::scalar(q),
                bc_kept_share: agent::scalar(k),
            },
            None => UpdateStats::default(),
        }
    }

    fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = vec![
            ("actor".to_string(), self.actor.theta.detach()),
            ("actor_target".to_string(), self.actor_target.theta.detach()),
            ("critic".to_string(), self.critic.theta.detach()),
            (
                "critic_target".to_string(),
                self.critic_target.shallow_clone(),
            ),
        ];
        agent::save_adam(&mut out, "actor_opt", &self.actor_opt);
        agent::save_adam(&mut out, "critic_opt", &self.critic_opt);
        out
    }

    fn load_state(&mut self, state: &mut HashMap<String, Tensor>) -> Result<(), agent::StateError> {
        agent::load_into(state, "actor", &self.actor.theta)?;
        agent::load_into(state, "actor_target", &self.actor_target.theta)?;
        agent::load_into(state, "critic", &self.critic.theta)?;
        agent::load_into(state, "critic_target", &self.critic_target)?;
        agent::load_adam(state, "actor_opt", &mut self.actor_opt)?;
        agent::load_adam(state, "critic_opt", &mut self.critic_opt)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn td3(bc_weight: f64, q_filter: bool) -> Td3 {
        let mut cfg = LearnerConfig {
            algo: Algorithm::Td3,
            ..LearnerConfig::default()
        };
        cfg.demonstrations.bc_weight = bc_weight;
        cfg.demonstrations.q_filter = q_filter;
        Td3::new(&cfg, &mut ChaCha12Rng::seed_from_u64(3), Device::Cpu)
    }

    /// The cloning term adds `weight * sum kept |pi(s) - a|^2 / B` to the actor's loss, kept
    /// where `Q1(s, a) > Q1(s, pi(s))` on the MPC's rows (all of them without the filter),
    /// as computed here from the networks directly.
    #[test]
    fn cloning_adds_the_q_filtered_term_to_the_actor_loss() {
        let b = agent::rich_batch(128, 9);
        let (plain, _, no_term) = td3(0.0, true).actor_loss(&b);
        assert!(no_term.is_none());
        for q_filter in [true, false] {
            let agent = td3(1.5, q_filter);
            let (loss, _, kept_share) = agent.actor_loss(&b);
            let kept_share = kept_share
                .expect("the batch has MPC rows")
                .double_value(&[]);
            let want = tch::no_grad(|| {
                let a = agent.actor.deterministic(&b.observation);
                let q = agent.critic.q(&b.observation, &a).get(0);
                let q_mpc = agent.critic.q(&b.observation, &b.action).get(0);
                let kept = if q_filter {
                    q_mpc.gt_tensor(&q).to_kind(Kind::Float) * &b.mpc
                } else {
                    b.mpc.shallow_clone()
                };
                let share = kept.sum(Kind::Float).double_value(&[])
                    / b.mpc.sum(Kind::Float).double_value(&[]);
                if q_filter {
                    assert!((0.1..0.9).contains(&share), "kept share {share}");
                }
                assert!(
                    (kept_share - share).abs() < 1e-6,
                    "{kept_share} against {share}"
                );
                ((a - &b.action).square() * kept).sum(Kind::Float) * (1.5 / 128.0)
            });
            let added = (&loss - &plain).double_value(&[]);
            let want = want.double_value(&[]);
            assert!(want > 0.0);
            assert!(
                (added - want).abs() < 1e-5 * want.max(1.0),
                "filter {q_filter}: {added} vs {want}"
            );
            // The term reaches the actor's gradient.
            let g = Tensor::run_backward(&[&loss], &[&agent.actor.theta], false, false);
            let plain_agent = td3(0.0, true);
            let (plain_loss, ..) = plain_agent.actor_loss(&b);
            let g_plain =
                Tensor::run_backward(&[&plain_loss], &[&plain_agent.actor.theta], false, false);
            let moved = (&g[0] - &g_plain[0]).abs().max().double_value(&[]);
            assert!(moved > 1e-6, "the cloning term left the gradient unchanged");
        }
    }
}
