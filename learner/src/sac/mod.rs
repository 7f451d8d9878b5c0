//! Soft Actor-Critic (Haarnoja et al. 2018) with twin critics, Polyak-averaged targets and
//! automatic temperature tuning (target entropy -|A|), as the paper trains it.
//!
//! One update, top to bottom (the order of CleanRL's `sac_continuous_action.py`):
//! 1. critic: `y = r + gamma (1 - d) (min_i Q'_i(s', a') - alpha log pi(a'|s'))`, `a' ~ pi(s')`;
//!    minimise `sum_i mean (Q_i(s, a) - y)^2`;
//! 2. actor: minimise `mean (alpha log pi(a~|s) - min_i Q_i(s, a~))`, `a~ ~ pi(s)`
//!    reparameterised (gradients flow only into the actor), plus, when configured, the
//!    Q-filtered behaviour-cloning term of [`crate::bc`] on the MPC's rows, at `a~` or (with
//!    `bc_action = "mean"`) at the mean action `tanh(mean)`;
//! 3. temperature: minimise `-log(alpha) mean(log pi(a~|s) + target_entropy)`;
//! 4. targets: `theta' <- (1 - tau) theta' + tau theta`.
//!
//! The gradients of 1. and 2. come from the hand-written passes of [`grad`] (1.4x as fast as
//! autograd here; `tests.rs` checks them against autograd on these losses), their matrix
//! products from [`products`] and the critics' optional LayerNorm from [`layer_norm`].

pub mod grad;
pub mod layer_norm;
pub mod products;

use std::collections::HashMap;

use rand_chacha::ChaCha12Rng;
use tch::{Device, Kind, Tensor};

use crate::adam::Adam;
use crate::agent::{self, Agent, TensorBatch, UpdateStats};
use crate::bc::{BehaviourCloning, ClonedTerm};
use crate::config::{Algorithm, BcAction, LearnerConfig};
use crate::cpu_kernels;
use crate::nets::{Actor, TwinCritic, polyak_update, target_copy};
use crate::replay::{Batch, Replay};
use grad::{ActorNet, ActorSample, TwinNet, TwinValues};
use products::Products;

/// SAC's networks, target critics, temperature and optimisers, with the settings of an update
/// copied from the configuration. The parameters are flat tensors; the hand-written passes work on
/// layer views into them (and into the gradients) that share their storage.
pub struct Sac {
    gamma: f64,
    tau: f64,
    batch_size: usize,
    target_entropy: f64,
    autotune: bool,
    bc: Option<BehaviourCloning>,
    device: Device,
    /// The squashed-Gaussian policy that is broadcast; both its mean and its log_std heads are
    /// trained.
    pub actor: Actor,
    /// The twin critics `Q_1`, `Q_2` in one flat tensor (with LayerNorm gains and shifts when
    /// `critic_layer_norm`).
    pub critic: TwinCritic,
    /// The target critics `theta'`: a Polyak-averaged copy of `critic.theta` (the same layout),
    /// moved by `tau` after every update.
    pub critic_target: Tensor,
    /// log(alpha), shape `[1]`; optimised in log space so alpha stays positive.
    pub log_alpha: Tensor,
    /// Adam on `actor.theta`, at `actor_lr`.
    pub actor_opt: Adam,
    /// Adam on `critic.theta`, at `critic_lr`.
    pub critic_opt: Adam,
    /// Adam on `log_alpha`, at `[sac] alpha_lr`; steps only with `autotune_alpha`.
    pub alpha_opt: Adam,
    /// Flat gradients, filled by the hand-written backward passes of [`grad`].
    pub actor_grad: Tensor,
    /// The critics' flat gradient, in the layout of `critic.theta`.
    pub critic_grad: Tensor,
    nets: Views,
    last: Option<Last>,
}

/// Layer views into the flat parameter and gradient tensors (they share their storage).
struct Views {
    actor: ActorNet,
    actor_grad: ActorNet,
    critic: TwinNet,
    critic_grad: TwinNet,
    critic_target: TwinNet,
}

/// What the latest update's losses are computed from, when someone asks (`stats`).
struct Last {
    critic_errors: [Tensor; 2],
    log_prob: Tensor,
    q_min: Tensor,
    alpha: Tensor,
    /// The behaviour-cloning term (when it is on and the batch had MPC rows).
    bc: Option<ClonedTerm>,
}

impl Sac {
    /// Fresh networks drawn from `rng` (the actor first, then the critics; the target starts as a
    /// copy), `log_alpha = ln([sac] initial_alpha)`, and an update's settings from `cfg`, including
    /// the precision of the hand-written matrix products.
    pub fn new(cfg: &LearnerConfig, rng: &mut ChaCha12Rng, device: Device) -> Self {
        let actor = Actor::new(rng, device, false);
        let critic = TwinCritic::new(rng, device, cfg.critic_layer_norm);
        let critic_target = target_copy(&critic.theta);
        let actor_grad = actor.theta.detach().zeros_like();
        let critic_grad = critic.theta.detach().zeros_like();
        let products = Products::of(cfg.matmul_precision);
        let ln = cfg.critic_layer_norm;
        let nets = Views {
            actor: ActorNet::over(&actor.theta.detach(), products),
            actor_grad: ActorNet::over(&actor_grad, products),
            critic: TwinNet::over(&critic.theta.detach(), products, ln),
            critic_grad: TwinNet::over(&critic_grad, products, ln),
            critic_target: TwinNet::over(&critic_target, products, ln),
        };
        let log_alpha = Tensor::from_slice(&[cfg.sac.initial_alpha.ln() as f32]).to_device(device);
        Self {
            gamma: cfg.gamma,
            tau: cfg.tau,
            batch_size: cfg.batch_size,
            target_entropy: cfg.target_entropy(),
            autotune: cfg.sac.autotune_alpha,
            bc: BehaviourCloning::from_config(&cfg.demonstrations),
            device,
            actor_opt: Adam::new(&actor.theta, cfg.actor_lr),
            critic_opt: Adam::new(&critic.theta, cfg.critic_lr),
            alpha_opt: Adam::new(&log_alpha, cfg.sac.alpha_lr),
            actor,
            critic,
            critic_target,
            log_alpha,
            actor_grad,
            critic_grad,
            nets,
            last: None,
        }
    }

    /// The update on a given batch and given standard-normal noise (`[B, 2]` each), so tests
    /// can drive it deterministically.
    pub fn update_with(&mut self, b: &TensorBatch, noise_next: &Tensor, noise_pi: &Tensor) {
        tch::no_grad(|| {
            let alpha = self.log_alpha.exp();
            let (next, pi) = self.sample_policy(b, noise_next, noise_pi);
            // 1. Critic regression onto the soft Bellman target.
            let critic_errors = self.critic_gradient(b, &next, &alpha);
            self.critic_opt.step(&self.critic.theta, &self.critic_grad);
            // 2. Actor, against the critics just updated.
            let (q_min, bc) = self.actor_gradient(b, &pi, &alpha);
            self.actor_opt.step(&self.actor.theta, &self.actor_grad);
            // 3. Temperature: d/d(log alpha) of -log_alpha * mean(logp + H) is -mean(logp + H).
            if self.autotune {
                let g = -(pi.log_prob.mean(Kind::Float) + self.target_entropy);
                self.alpha_opt.step(&self.log_alpha, &g.reshape([1]));
            }
            // 4. Slow-moving targets.
            polyak_update(&self.critic_target, &self.critic.theta, self.tau);
            self.last = Some(Last {
                critic_errors,
                log_prob: pi.log_prob,
                q_min,
                alpha,
                bc,
            });
        })
    }

    /// `a' ~ pi(s')` for the critics' target and `a~ ~ pi(s)` for the actor's loss. The actor
    /// does not change between the two, so both come from one forward pass over `[s'; s]`
    /// (larger products run closer to the CPU's peak).
    pub fn sample_policy(
        &self,
        b: &TensorBatch,
        noise_next: &Tensor,
        noise_pi: &Tensor,
    ) -> (ActorSample, ActorSample) {
        let rows = b.observation.size()[0];
        let both = self.nets.actor.sample(
            &Tensor::cat(&[&b.next_observation, &b.observation], 0),
            &Tensor::cat(&[noise_next, noise_pi], 0),
        );
        (both.rows(0, rows), both.rows(rows, rows))
    }

    /// Writes into `critic_grad` the gradient of `sum_i mean (Q_i(s, a) - y)^2` with
    /// `y = r + gamma (1 - d) (min_i Q'_i(s', a') - alpha log pi(a'|s'))` for the sample
    /// `next` (`a' ~ pi(s')`). Returns each critic's `Q_i(s, a) - y`.
    pub fn critic_gradient(
        &self,
        b: &TensorBatch,
        next: &ActorSample,
        alpha: &Tensor,
    ) -> [Tensor; 2] {
        let n = &self.nets;
        let q_next = n.critic_target.q(&b.next_observation, &next.action);
        let q = n.critic.q(&b.observation, &b.action);
        let scale = 2.0 / b.observation.size()[0] as f64;
        let (errors, d_q) = self.td_errors(b, &q, &q_next, &next.log_prob, alpha, scale);
        n.critic
            .backward(&q, [&d_q[0], &d_q[1]], Some(&n.critic_grad), false);
        errors
    }

    /// Each critic's `Q_i(s, a) - y` and `scale` times it, for the soft Bellman target `y`.
    fn td_errors(
        &self,
        b: &TensorBatch,
        q: &TwinValues,
        q_next: &TwinValues,
        log_prob_next: &Tensor,
        alpha: &Tensor,
        scale: f64,
    ) -> ([Tensor; 2], [Tensor; 2]) {
        let inputs = [&q.q[0], &q.q[1], &q_next.q[0], &q_next.q[1], log_prob_next];
        if cpu_kernels::usable(&inputs) && cpu_kernels::usable(&[&b.reward, &b.done, alpha]) {
            let rows = b.reward.size()[0];
            let [e0, e1, d0, d1] = [0; 4].map(|_| cpu_kernels::output(&[rows, 1]));
            // SAFETY: the inputs pass `usable` and are only read; the outputs are fresh.
            unsafe {
                let bellman = cpu_kernels::Bellman {
                    q: [cpu_kernels::slice(&q.q[0]), cpu_kernels::slice(&q.q[1])],
                    q_next_target: [
                        cpu_kernels::slice(&q_next.q[0]),
                        cpu_kernels::slice(&q_next.q[1]),
                    ],
                    log_prob_next: cpu_kernels::slice(log_prob_next),
                    reward: cpu_kernels::slice(&b.reward),
                    done: cpu_kernels::slice(&b.done),
                    alpha: cpu_kernels::slice(alpha)[0],
                    gamma: self.gamma as f32,
                };
                let errors = [cpu_kernels::slice_mut(&e0), cpu_kernels::slice_mut(&e1)];
                let d_q = [cpu_kernels::slice_mut(&d0), cpu_kernels::slice_mut(&d1)];
                cpu_kernels::twin_td_errors(&bellman, scale as f32, errors, d_q);
            }
            return ([e0, e1], [d0, d1]);
        }
        let y = &b.reward + (1.0 - &b.done) * self.gamma * (q_next.min() - alpha * log_prob_next);
        let errors = [&q.q[0] - &y, &q.q[1] - &y];
        let d_q = [&errors[0] * scale, &errors[1] * scale];
        (errors, d_q)
    }

    /// Writes into `actor_grad` the gradient of `mean (alpha log pi(a~|s) - min_i Q_i(s, a~))`
    /// (plus the behaviour-cloning term at `a~` when it is on) for the reparameterised sample
    /// `pi` (`a~ ~ pi(s)`); the critics are differentiated through, not trained. Returns
    /// `min_i Q_i(s, a~)` and the behaviour-cloning term's value.
    pub fn actor_gradient(
        &self,
        b: &TensorBatch,
        pi: &ActorSample,
        alpha: &Tensor,
    ) -> (Tensor, Option<ClonedTerm>) {
        let n = &self.nets;
        let q = n.critic.q(&b.observation, &pi.action);
        let (d_q, q_min) = min_q_gradient(&q);
        let d_action = n
            .critic
            .backward(&q, [&d_q[0], &d_q[1]], None, true)
            .expect("the action gradient was requested");
        let mut d_mean = None;
        let cloned = self.bc.and_then(|bc| {
            let pick = |t: &Tensor, index: &Tensor| t.index_select(0, index);
            // The filter's Q of the MPC's actions, by the critics just updated, on its rows only.
            let q_expert = |index: &Tensor| {
                n.critic
                    .q(&pick(&b.observation, index), &pick(&b.action, index))
                    .min()
            };
            let (rows, loss) = match bc.action {
                BcAction::Sample => {
                    let rows = bc.rows(&b.mpc, q_expert, |index| pick(&q_min, index))?;
                    let loss = bc.add_gradient(&rows, &pi.action, &b.action, &d_action);
                    (rows, loss)
                }
                BcAction::Mean => {
                    let mean_action = pi.mean.tanh();
                    let q_mean = |index: &Tensor| {
                        n.critic
                            .q(&pick(&b.observation, index), &pick(&mean_action, index))
                            .min()
                    };
                    let rows = bc.rows(&b.mpc, q_expert, q_mean)?;
                    let d_mean_action = mean_action.zeros_like();
                    let loss = bc.add_gradient(&rows, &mean_action, &b.action, &d_mean_action);
                    // d tanh(m) / dm = 1 - tanh(m)^2.
                    d_mean = Some(d_mean_action * (1.0 - mean_action.square()));
                    (rows, loss)
                }
            };
            Some(ClonedTerm {
                loss,
                kept_share: rows.kept_share(),
            })
        });
        let inv_b = 1.0 / b.observation.size()[0] as f64;
        n.actor.sample_backward(
            pi,
            &d_action,
            &(alpha * inv_b),
            d_mean.as_ref(),
            &n.actor_grad,
        );
        (q_min, cloned)
    }

    /// The temperature `alpha = exp(log_alpha)` now, read back from the device.
    pub fn alpha(&self) -> f64 {
        self.log_alpha.exp().double_value(&[0])
    }
}

/// d/dQ_i of `-mean(min(Q_1, Q_2))` (`-1/B` on whichever critic is smaller, per sample), and
/// the minimum.
fn min_q_gradient(q: &TwinValues) -> ([Tensor; 2], Tensor) {
    if cpu_kernels::usable(&[&q.q[0], &q.q[1]]) {
        let rows = q.q[0].size()[0];
        let [d0, d1, q_min] = [0; 3].map(|_| cpu_kernels::output(&[rows, 1]));
        // SAFETY: the inputs pass `usable` and are only read; the outputs are fresh.
        unsafe {
            let d_q = [cpu_kernels::slice_mut(&d0), cpu_kernels::slice_mut(&d1)];
            let q = [cpu_kernels::slice(&q.q[0]), cpu_kernels::slice(&q.q[1])];
            cpu_kernels::min_q_gradient(q, d_q, cpu_kernels::slice_mut(&q_min));
        }
        return ([d0, d1], q_min);
    }
    let inv_b = 1.0 / q.q[0].size()[0] as f64;
    let first = q.q[0].le_tensor(&q.q[1]).to_kind(Kind::Float) * -inv_b;
    let second = -(&first) - inv_b;
    ([first, second], q.min())
}

impl Agent for Sac {
    fn algo(&self) -> Algorithm {
        Algorithm::Sac
    }

    fn update(&mut self, replay: &Replay, rng: &mut ChaCha12Rng, scratch: &mut Batch) -> bool {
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
        let (critic_loss, actor_loss, mean_q, bc_kept_share) = match &self.last {
            Some(l) => tch::no_grad(|| {
                let [e1, e2] = &l.critic_errors;
                let critic = e1.square().mean(Kind::Float) + e2.square().mean(Kind::Float);
                let mut actor = (&l.alpha * &l.log_prob - &l.q_min).mean(Kind::Float);
                if let Some(bc) = &l.bc {
                    actor += &bc.loss;
                }
                let q = l.q_min.mean(Kind::Float);
                (
                    agent::scalar(&critic),
                    agent::scalar(&actor),
                    agent::scalar(&q),
                    l.bc.as_ref()
                        .map_or(0.0, |bc| agent::scalar(&bc.kept_share)),
                )
            }),
            None => (0.0, 0.0, 0.0, 0.0),
        };
        UpdateStats {
            critic_loss,
            actor_loss,
            alpha: self.alpha() as f32,
            mean_q,
            bc_kept_share,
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

    fn load_state(&mut self, state: &mut HashMap<String, Tensor>) -> Result<(), agent::StateError> {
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
mod tests;
