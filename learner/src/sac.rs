//! Soft Actor-Critic (Haarnoja et al. 2018) with twin critics, Polyak-averaged targets and
//! automatic temperature tuning (target entropy -|A|), as the paper trains it.
//!
//! One update, top to bottom (the order of CleanRL's `sac_continuous_action.py`):
//! 1. critic: `y = r + gamma (1 - d) (min_i Q'_i(s', a') - alpha log pi(a'|s'))`, `a' ~ pi(s')`;
//!    minimise `sum_i mean (Q_i(s, a) - y)^2`;
//! 2. actor: minimise `mean (alpha log pi(a~|s) - min_i Q_i(s, a~))`, `a~ ~ pi(s)`
//!    reparameterised (gradients flow only into the actor);
//! 3. temperature: minimise `-log(alpha) mean(log pi(a~|s) + target_entropy)`;
//! 4. targets: `theta' <- (1 - tau) theta' + tau theta`.

use std::collections::HashMap;

use rand_chacha::ChaCha12Rng;
use tch::{Device, Kind, Tensor};

use crate::adam::Adam;
use crate::agent::{self, Agent, TensorBatch, UpdateStats};
use crate::config::{Algo, LearnerConfig};
use crate::nets::{Actor, TwinCritic, polyak_update, target_copy};
use crate::replay::{Batch, ReplayBuffer};

pub struct Sac {
    gamma: f64,
    tau: f64,
    batch_size: usize,
    target_entropy: f64,
    autotune: bool,
    device: Device,
    pub actor: Actor,
    pub critic: TwinCritic,
    pub critic_target: Tensor,
    /// log(alpha), shape `[1]`; optimised in log space so alpha stays positive.
    pub log_alpha: Tensor,
    pub actor_opt: Adam,
    pub critic_opt: Adam,
    pub alpha_opt: Adam,
    last: Option<[Tensor; 2]>,
}

impl Sac {
    pub fn new(cfg: &LearnerConfig, rng: &mut ChaCha12Rng, device: Device) -> Self {
        let actor = Actor::new(rng, device, false);
        let critic = TwinCritic::new(rng, device);
        let critic_target = target_copy(&critic.theta);
        let log_alpha = Tensor::from_slice(&[cfg.sac.initial_alpha.ln() as f32]).to_device(device);
        Self {
            gamma: cfg.gamma,
            tau: cfg.tau,
            batch_size: cfg.batch_size,
            target_entropy: cfg.target_entropy(),
            autotune: cfg.sac.autotune_alpha,
            device,
            actor_opt: Adam::new(&actor.theta, cfg.actor_lr),
            critic_opt: Adam::new(&critic.theta, cfg.critic_lr),
            alpha_opt: Adam::new(&log_alpha, cfg.sac.alpha_lr),
            actor,
            critic,
            critic_target,
            log_alpha,
            last: None,
        }
    }

    /// The update on a given batch and given standard-normal noise (`[B, 2]` each), so tests
    /// can drive it deterministically.
    pub fn update_with(&mut self, b: &TensorBatch, noise_next: &Tensor, noise_pi: &Tensor) {
        let alpha = self.log_alpha.exp();

        // 1. Critic regression onto the soft Bellman target.
        let y: Tensor = tch::no_grad(|| {
            let (a_next, logp_next) = self.actor.sample(&b.next_observation, noise_next);
            let q_next = self
                .critic
                .q_with(&self.critic_target, &b.next_observation, &a_next)
                .amin(0, false);
            &b.reward + (1.0 - &b.done) * self.gamma * (q_next - &alpha * logp_next)
        });
        let q = self.critic.q(&b.observation, &b.action);
        // Sum over the two critics of each one's mean squared error.
        let critic_loss = (q - y.unsqueeze(0))
            .square()
            .mean_dim(1, false, Kind::Float)
            .sum(Kind::Float);
        let grad = Tensor::run_backward(&[&critic_loss], &[&self.critic.theta], false, false);
        self.critic_opt.step(&self.critic.theta, &grad[0]);

        // 2. Actor: only the actor's gradient is requested, so autograd skips the critics'
        // weight gradients (PyTorch code freezes the critic for the same effect).
        let (a_pi, logp_pi) = self.actor.sample(&b.observation, noise_pi);
        let q_pi = self.critic.q(&b.observation, &a_pi).amin(0, false);
        let actor_loss = (&alpha * &logp_pi - q_pi).mean(Kind::Float);
        let grad = Tensor::run_backward(&[&actor_loss], &[&self.actor.theta], false, false);
        self.actor_opt.step(&self.actor.theta, &grad[0]);

        // 3. Temperature: d/d(log alpha) of -log_alpha * mean(logp + H) is -mean(logp + H).
        if self.autotune {
            let g = -(logp_pi.detach().mean(Kind::Float) + self.target_entropy);
            self.alpha_opt.step(&self.log_alpha, &g.reshape([1]));
        }

        // 4. Slow-moving targets.
        polyak_update(&self.critic_target, &self.critic.theta, self.tau);
        self.last = Some([critic_loss.detach(), actor_loss.detach()]);
    }

    pub fn alpha(&self) -> f64 {
        self.log_alpha.exp().double_value(&[0])
    }
}

impl Agent for Sac {
    fn algo(&self) -> Algo {
        Algo::Sac
    }

    fn update(
        &mut self,
        replay: &ReplayBuffer,
        rng: &mut ChaCha12Rng,
        scratch: &mut Batch,
    ) -> bool {
        replay.sample_into(rng, self.batch_size, scratch);
        let b = TensorBatch::from_host(scratch, self.device);
        let noise_next = agent::normal_noise(rng, self.batch_size, self.device);
        let noise_pi = agent::normal_noise(rng, self.batch_size, self.device);
        self.update_with(&b, &noise_next, &noise_pi);
        true
    }

    fn actor(&self) -> &Actor {
        &self.actor
    }

    fn stats(&self) -> UpdateStats {
        let (critic_loss, actor_loss) = match &self.last {
            Some([c, a]) => (agent::scalar(c), agent::scalar(a)),
            None => (0.0, 0.0),
        };
        UpdateStats {
            critic_loss,
            actor_loss,
            alpha: self.alpha() as f32,
        }
    }

    fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = vec![
            ("actor".to_string(), self.actor.theta.detach()),
            ("critic".to_string(), self.critic.theta.detach()),
            (
                "critic_target".to_string(),
                self.critic_target.shallow_clone(),
            ),
            ("log_alpha".to_string(), self.log_alpha.shallow_clone()),
        ];
        agent::save_adam(&mut out, "actor_opt", &self.actor_opt);
        agent::save_adam(&mut out, "critic_opt", &self.critic_opt);
        agent::save_adam(&mut out, "alpha_opt", &self.alpha_opt);
        out
    }

    fn load_state(&mut self, state: &mut HashMap<String, Tensor>) -> anyhow::Result<()> {
        agent::load_into(state, "actor", &self.actor.theta)?;
        agent::load_into(state, "critic", &self.critic.theta)?;
        agent::load_into(state, "critic_target", &self.critic_target)?;
        agent::load_into(state, "log_alpha", &self.log_alpha)?;
        agent::load_adam(state, "actor_opt", &mut self.actor_opt)?;
        agent::load_adam(state, "critic_opt", &mut self.critic_opt)?;
        agent::load_adam(state, "alpha_opt", &mut self.alpha_opt)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use shm_types::policy::ActorLayout;
    use shm_types::{ACT_DIM, OBS_DIM};

    fn batch(n: i64) -> TensorBatch {
        let opts = (Kind::Float, Device::Cpu);
        TensorBatch {
            observation: Tensor::rand([n, OBS_DIM as i64], opts),
            action: Tensor::rand([n, ACT_DIM as i64], opts) * 2.0 - 1.0,
            reward: Tensor::zeros([n, 1], opts),
            next_observation: Tensor::rand([n, OBS_DIM as i64], opts),
            done: Tensor::zeros([n, 1], opts),
        }
    }

    /// A SAC whose policy has log std `log_std` everywhere (weights of that head zeroed).
    fn sac_with_log_std(log_std: f32) -> Sac {
        let mut rng = ChaCha12Rng::seed_from_u64(5);
        let sac = Sac::new(&LearnerConfig::default(), &mut rng, Device::Cpu);
        let slot = ActorLayout::v1().slots()[3];
        let mut flat = sac.actor.to_flat();
        flat[slot.weight..slot.bias].fill(0.0);
        flat[slot.bias..slot.end()].fill(log_std);
        tch::no_grad(|| {
            sac.actor
                .theta
                .shallow_clone()
                .copy_(&Tensor::from_slice(&flat))
        });
        sac
    }

    fn alpha_after_updates(log_std: f32) -> f64 {
        let mut sac = sac_with_log_std(log_std);
        let b = batch(64);
        let mut rng = ChaCha12Rng::seed_from_u64(6);
        for _ in 0..20 {
            let n1 = agent::normal_noise(&mut rng, 64, Device::Cpu);
            let n2 = agent::normal_noise(&mut rng, 64, Device::Cpu);
            sac.update_with(&b, &n1, &n2);
        }
        sac.alpha()
    }

    #[test]
    fn temperature_falls_when_entropy_is_above_target_and_rises_below() {
        // std = 1 per dimension: the squashed entropy (~1.1 nats) is far above the target of
        // -2 nats -> alpha must shrink. (A much wider std would saturate tanh and *lower* the
        // squashed entropy.)
        let high = alpha_after_updates(0.0);
        // std = e^-4: entropy far below the target -> alpha must grow.
        let low = alpha_after_updates(-4.0);
        assert!(high < 1.0, "alpha {high} should fall from 1.0");
        assert!(low > 1.0, "alpha {low} should rise from 1.0");
        // Adam moves log(alpha) by about lr per step when the gradient's sign is consistent:
        // 20 steps of 3e-4.
        let step = 20.0 * 3e-4;
        assert!((0.5 * step..1.5 * step).contains(&-high.ln()), "{high}");
        assert!((0.5 * step..1.5 * step).contains(&low.ln()), "{low}");
    }

    #[test]
    fn target_critic_moves_by_tau_towards_the_online_critic() {
        let mut sac = sac_with_log_std(0.0);
        let before_target = crate::nets::tensor_to_vec(&sac.critic_target);
        let b = batch(32);
        let n = Tensor::zeros([32, ACT_DIM as i64], (Kind::Float, Device::Cpu));
        sac.update_with(&b, &n, &n);
        let online = crate::nets::tensor_to_vec(&sac.critic.theta);
        let target = crate::nets::tensor_to_vec(&sac.critic_target);
        for ((t0, o), t) in before_target.iter().zip(&online).zip(&target) {
            let want = 0.995 * t0 + 0.005 * o;
            assert!((want - t).abs() < 1e-6);
        }
    }
}
