//! Soft Actor-Critic (Haarnoja et al. 2018) with twin critics, Polyak-averaged targets and
//! automatic temperature tuning (target entropy -|A|), as the paper trains it.
//!
//! One update, top to bottom (the order of CleanRL's `sac_continuous_action.py`):
//! 1. critic: `y = r + gamma (1 - d) (min_i Q'_i(s', a') - alpha log pi(a'|s'))`, `a' ~ pi(s')`;
//!    minimise `sum_i mean (Q_i(s, a) - y)^2`;
//! 2. actor: minimise `mean (alpha log pi(a~|s) - min_i Q_i(s, a~))`, `a~ ~ pi(s)`
//!    reparameterised (gradients flow only into the actor), plus, when configured, the
//!    Q-filtered behaviour-cloning term of [`crate::bc`] on the MPC's rows at `a~`;
//! 3. temperature: minimise `-log(alpha) mean(log pi(a~|s) + target_entropy)`;
//! 4. targets: `theta' <- (1 - tau) theta' + tau theta`.
//!
//! The gradients of 1. and 2. come from the hand-written passes of [`crate::sac_grad`] (1.4x as
//! fast as autograd here; the tests below check them against autograd on these losses).

use std::collections::HashMap;

use rand_chacha::ChaCha12Rng;
use tch::{Device, Kind, Tensor};

use crate::adam::Adam;
use crate::agent::{self, Agent, TensorBatch, UpdateStats};
use crate::bc::BehaviourCloning;
use crate::config::{Algorithm, LearnerConfig};
use crate::host;
use crate::nets::{Actor, TwinCritic, polyak_update, target_copy};
use crate::products::Products;
use crate::replay::{Batch, Replay};
use crate::sac_grad::{ActorNet, ActorSample, TwinNet, TwinValues};

pub struct Sac {
    gamma: f64,
    tau: f64,
    batch_size: usize,
    target_entropy: f64,
    autotune: bool,
    bc: Option<BehaviourCloning>,
    device: Device,
    pub actor: Actor,
    pub critic: TwinCritic,
    pub critic_target: Tensor,
    /// log(alpha), shape `[1]`; optimised in log space so alpha stays positive.
    pub log_alpha: Tensor,
    pub actor_opt: Adam,
    pub critic_opt: Adam,
    pub alpha_opt: Adam,
    /// Flat gradients, filled by the hand-written backward passes of [`crate::sac_grad`].
    pub actor_grad: Tensor,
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
    /// The behaviour-cloning term's value (when it is on and the batch had MPC rows).
    bc_loss: Option<Tensor>,
}

impl Sac {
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
            let (q_min, bc_loss) = self.actor_gradient(b, &pi, &alpha);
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
                bc_loss,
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
        if host::usable(&inputs) && host::usable(&[&b.reward, &b.done, alpha]) {
            let rows = b.reward.size()[0];
            let [e0, e1, d0, d1] = [0; 4].map(|_| host::output(&[rows, 1]));
            // SAFETY: the inputs pass `usable` and are only read; the outputs are fresh.
            unsafe {
                let bellman = host::Bellman {
                    q: [host::slice(&q.q[0]), host::slice(&q.q[1])],
                    q_next_target: [host::slice(&q_next.q[0]), host::slice(&q_next.q[1])],
                    log_prob_next: host::slice(log_prob_next),
                    reward: host::slice(&b.reward),
                    done: host::slice(&b.done),
                    alpha: host::slice(alpha)[0],
                    gamma: self.gamma as f32,
                };
                let errors = [host::slice_mut(&e0), host::slice_mut(&e1)];
                let d_q = [host::slice_mut(&d0), host::slice_mut(&d1)];
                host::twin_td_errors(&bellman, scale as f32, errors, d_q);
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
    ) -> (Tensor, Option<Tensor>) {
        let n = &self.nets;
        let q = n.critic.q(&b.observation, &pi.action);
        let (d_q, q_min) = min_q_gradient(&q);
        let d_action = n
            .critic
            .backward(&q, [&d_q[0], &d_q[1]], None, true)
            .expect("the action gradient was requested");
        let bc_loss = self.bc.and_then(|bc| {
            // The filter's Q of the MPC's actions, by the critics just updated, on its rows only.
            let q_expert = |index: &Tensor| {
                let pick = |t: &Tensor| t.index_select(0, index);
                n.critic.q(&pick(&b.observation), &pick(&b.action)).min()
            };
            let rows = bc.rows(&b.mpc, q_expert, &q_min)?;
            bc.add_gradient(&rows, &pi.action, &b.action, &d_action);
            Some(bc.loss(&rows, &pi.action, &b.action))
        });
        let inv_b = 1.0 / b.observation.size()[0] as f64;
        n.actor
            .sample_backward(pi, &d_action, &(alpha * inv_b), &n.actor_grad);
        (q_min, bc_loss)
    }

    pub fn alpha(&self) -> f64 {
        self.log_alpha.exp().double_value(&[0])
    }
}

/// d/dQ_i of `-mean(min(Q_1, Q_2))` (`-1/B` on whichever critic is smaller, per sample), and
/// the minimum.
fn min_q_gradient(q: &TwinValues) -> ([Tensor; 2], Tensor) {
    if host::usable(&[&q.q[0], &q.q[1]]) {
        let rows = q.q[0].size()[0];
        let [d0, d1, q_min] = [0; 3].map(|_| host::output(&[rows, 1]));
        // SAFETY: the inputs pass `usable` and are only read; the outputs are fresh.
        unsafe {
            let d_q = [host::slice_mut(&d0), host::slice_mut(&d1)];
            let q = [host::slice(&q.q[0]), host::slice(&q.q[1])];
            host::min_q_gradient(q, d_q, host::slice_mut(&q_min));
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
        let (critic_loss, actor_loss, mean_q) = match &self.last {
            Some(l) => tch::no_grad(|| {
                let [e1, e2] = &l.critic_errors;
                let critic = e1.square().mean(Kind::Float) + e2.square().mean(Kind::Float);
                let mut actor = (&l.alpha * &l.log_prob - &l.q_min).mean(Kind::Float);
                if let Some(bc) = &l.bc_loss {
                    actor += bc;
                }
                let q = l.q_min.mean(Kind::Float);
                (
                    agent::scalar(&critic),
                    agent::scalar(&actor),
                    agent::scalar(&q),
                )
            }),
            None => (0.0, 0.0, 0.0),
        };
        UpdateStats {
            critic_loss,
            actor_loss,
            alpha: self.alpha() as f32,
            mean_q,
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
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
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
            mpc: Tensor::zeros([n, 1], opts),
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

    /// A batch with rewards, terminals and actions spread out, so every term of the losses
    /// contributes to the gradients being compared.
    fn rich_batch(n: i64, seed: u64) -> TensorBatch {
        let mut rng = ChaCha12Rng::seed_from_u64(seed);
        let mut t = |cols: usize, f: &mut dyn FnMut(&mut ChaCha12Rng) -> f32| {
            let v: Vec<f32> = (0..n as usize * cols).map(|_| f(&mut rng)).collect();
            Tensor::from_slice(&v).view([n, cols as i64])
        };
        TensorBatch {
            observation: t(OBS_DIM, &mut |r| r.random_range(0.0..1.0)),
            action: t(ACT_DIM, &mut |r| r.random_range(-1.0..1.0)),
            reward: t(1, &mut |r| r.random_range(-10.0..10.0)),
            next_observation: t(OBS_DIM, &mut |r| r.random_range(0.0..1.0)),
            done: t(1, &mut |r| f32::from(r.random_bool(0.3))),
            mpc: t(1, &mut |r| f32::from(r.random_bool(0.4))),
        }
    }

    /// A SAC whose critics and target differ and whose log-std head pushes some outputs past the
    /// clamp at LOG_STD_MAX (so the clamp's gradient mask is exercised).
    fn sac_for_gradients() -> Sac {
        sac_for_gradients_at(crate::MatmulPrecision::Highest)
    }

    fn sac_for_gradients_at(matmul_precision: crate::MatmulPrecision) -> Sac {
        sac_for_gradients_with(LearnerConfig {
            matmul_precision,
            ..LearnerConfig::default()
        })
    }

    fn sac_for_gradients_with(cfg: LearnerConfig) -> Sac {
        let mut rng = ChaCha12Rng::seed_from_u64(11);
        let sac = Sac::new(&cfg, &mut rng, Device::Cpu);
        let slot = ActorLayout::v1().slots()[3];
        let mut flat = sac.actor.to_flat();
        for w in &mut flat[slot.weight..slot.bias] {
            *w *= 40.0;
        }
        // Centred on the bound: about half of the outputs clamp.
        flat[slot.bias..slot.end()].fill(shm_types::policy::LOG_STD_MAX);
        tch::no_grad(|| {
            sac.actor
                .theta
                .shallow_clone()
                .copy_(&Tensor::from_slice(&flat));
            sac.critic_target
                .shallow_clone()
                .copy_(&(sac.critic.theta.detach() * 0.9 + 0.01));
        });
        sac
    }

    /// A rich batch of 64, the two noise draws of an update and a temperature of 0.3.
    fn gradient_inputs(batch_seed: u64, noise_seed: u64) -> (TensorBatch, Tensor, Tensor, Tensor) {
        let mut rng = ChaCha12Rng::seed_from_u64(noise_seed);
        (
            rich_batch(64, batch_seed),
            agent::normal_noise(&mut rng, 64, Device::Cpu),
            agent::normal_noise(&mut rng, 64, Device::Cpu),
            Tensor::from_slice(&[0.3f32]),
        )
    }

    /// `max |got - want| / max |want|`.
    fn relative_error(got: &Tensor, want: &Tensor) -> f64 {
        let scale = want.abs().max().double_value(&[]);
        assert!(scale > 0.0, "reference gradient is all zero");
        (got - want).abs().max().double_value(&[]) / scale
    }

    fn autograd(loss: &Tensor, wrt: &Tensor) -> Tensor {
        Tensor::run_backward(&[loss], &[wrt], false, false).remove(0)
    }

    #[test]
    fn hand_written_critic_gradient_equals_autograd() {
        crate::host::on_both_paths(critic_gradient_equals_autograd);
    }

    fn critic_gradient_equals_autograd(path: &str) {
        critic_gradient_matches_autograd(&sac_for_gradients(), path);
    }

    /// A SAC with LayerNorm in its critics, their gains and shifts moved off 1 and 0.
    fn sac_with_layer_norm() -> Sac {
        let sac = sac_for_gradients_with(LearnerConfig {
            critic_layer_norm: true,
            ..LearnerConfig::default()
        });
        let mut rng = ChaCha12Rng::seed_from_u64(12);
        tch::no_grad(|| {
            for n in crate::nets::twin_norm_slots() {
                let (gain, shift) = n.views(&sac.critic.theta);
                let mut jitter = |t: &Tensor, scale: f32| {
                    let v: Vec<f32> = (0..t.numel())
                        .map(|_| rng.random_range(-scale..scale))
                        .collect();
                    let _ = t.shallow_clone().g_add_(&Tensor::from_slice(&v).view_as(t));
                };
                jitter(&gain, 0.5);
                jitter(&shift, 0.5);
            }
        });
        sac
    }

    #[test]
    fn hand_written_gradients_with_layer_norm_equal_autograd() {
        crate::host::on_both_paths(|path| {
            let sac = sac_with_layer_norm();
            critic_gradient_matches_autograd(&sac, path);
            actor_gradient_matches_autograd(&sac, path);
        });
    }

    fn critic_gradient_matches_autograd(sac: &Sac, path: &str) {
        let (b, n1, n2, alpha) = gradient_inputs(21, 12);
        tch::no_grad(|| {
            let (next, _) = sac.sample_policy(&b, &n1, &n2);
            let _errors = sac.critic_gradient(&b, &next, &alpha);
        });
        // The same loss through libtorch autograd and the autograd networks of `nets`.
        let y: Tensor = tch::no_grad(|| {
            let (a_next, logp_next) = sac.actor.sample(&b.next_observation, &n1);
            let q_next = sac
                .critic
                .q_with(&sac.critic_target, &b.next_observation, &a_next)
                .amin(0, false);
            &b.reward + (1.0 - &b.done) * sac.gamma * (q_next - &alpha * logp_next)
        });
        let loss = (sac.critic.q(&b.observation, &b.action) - y.unsqueeze(0))
            .square()
            .mean_dim(1, false, Kind::Float)
            .sum(Kind::Float);
        let want = autograd(&loss, &sac.critic.theta);
        let err = relative_error(&sac.critic_grad, &want);
        assert!(err < 1e-5, "{path}: critic gradient relative error {err}");
    }

    #[test]
    fn hand_written_actor_gradient_equals_autograd() {
        crate::host::on_both_paths(actor_gradient_equals_autograd);
    }

    fn actor_gradient_equals_autograd(path: &str) {
        actor_gradient_matches_autograd(&sac_for_gradients(), path);
    }

    fn actor_gradient_matches_autograd(sac: &Sac, path: &str) {
        let (b, n1, n2, alpha) = gradient_inputs(22, 13);
        let (pi, q_min) = tch::no_grad(|| {
            let (_, pi) = sac.sample_policy(&b, &n1, &n2);
            let (q_min, _) = sac.actor_gradient(&b, &pi, &alpha);
            (pi, q_min)
        });
        let (a, logp) = sac.actor.sample(&b.observation, &n2);
        // The fixture must exercise the clamp: some log stds above the bound, some inside.
        let (_, log_std) = sac.actor.gaussian(&b.observation);
        let clamped = log_std
            .eq(shm_types::policy::LOG_STD_MAX as f64)
            .to_kind(Kind::Float);
        let share = clamped.mean(Kind::Float).double_value(&[]);
        assert!((0.02..0.98).contains(&share), "clamped share {share}");
        // Same forward values as the autograd networks...
        assert!(relative_error(&pi.action, &a) < 1e-6, "{path}");
        assert!(relative_error(&pi.log_prob, &logp) < 1e-5, "{path}");
        let q = sac.critic.q(&b.observation, &a).amin(0, false);
        assert!(relative_error(&q_min, &q) < 1e-5, "{path}");
        // ... and the same gradient.
        let loss = (&alpha * logp - q).mean(Kind::Float);
        let want = autograd(&loss, &sac.actor.theta);
        let err = relative_error(&sac.actor_grad, &want);
        assert!(err < 1e-5, "{path}: actor gradient relative error {err}");
    }

    #[test]
    fn hand_written_actor_gradient_with_q_filtered_cloning_equals_autograd() {
        crate::host::on_both_paths(actor_gradient_with_cloning_equals_autograd);
    }

    /// The actor's gradient with the behaviour-cloning term (weight 2.5, Q-filter on) against
    /// autograd of the whole loss, its filter computed independently from the autograd critics.
    fn actor_gradient_with_cloning_equals_autograd(path: &str) {
        let mut cfg = LearnerConfig::default();
        cfg.demonstrations.bc_weight = 2.5;
        let sac = sac_for_gradients_with(cfg);
        let (b, n1, n2, alpha) = gradient_inputs(24, 15);
        let bc_loss = tch::no_grad(|| {
            let (_, pi) = sac.sample_policy(&b, &n1, &n2);
            sac.actor_gradient(&b, &pi, &alpha).1
        });
        let (a, logp) = sac.actor.sample(&b.observation, &n2);
        let q = sac.critic.q(&b.observation, &a).amin(0, false);
        let (kept, rows) = tch::no_grad(|| {
            let q_mpc = sac.critic.q(&b.observation, &b.action).amin(0, false);
            let kept = q_mpc.gt_tensor(&q).to_kind(Kind::Float) * &b.mpc;
            (
                kept.shallow_clone(),
                b.mpc.sum(Kind::Float).double_value(&[]),
            )
        });
        // The fixture must exercise the filter: some MPC rows kept, some dropped.
        let share = kept.sum(Kind::Float).double_value(&[]) / rows;
        assert!((0.1..0.9).contains(&share), "kept share {share}");
        let cloning = ((&a - &b.action).square() * &kept).sum(Kind::Float) * (2.5 / 64.0);
        let got_bc = bc_loss.expect("the batch has MPC rows");
        assert!(relative_error(&got_bc, &cloning) < 1e-5, "{path}");
        let loss = (&alpha * logp - q).mean(Kind::Float) + cloning;
        let want = autograd(&loss, &sac.actor.theta);
        let err = relative_error(&sac.actor_grad, &want);
        assert!(
            err < 1e-5,
            "{path}: actor gradient with cloning, relative error {err}"
        );
    }

    /// `medium-emulated` reaches both passes: its gradients carry bfloat16-sized differences
    /// from the float32 ones (inputs rounded to 8 mantissa bits: ~1e-3 relative), not float32's
    /// ~1e-7 and not more than rounding explains.
    #[test]
    fn emulated_bfloat16_gradients_differ_from_float32_by_rounding_only() {
        let gradients = |precision| {
            let sac = sac_for_gradients_at(precision);
            let (b, n1, n2, alpha) = gradient_inputs(23, 14);
            tch::no_grad(|| {
                let (next, pi) = sac.sample_policy(&b, &n1, &n2);
                let _errors = sac.critic_gradient(&b, &next, &alpha);
                let _ = sac.actor_gradient(&b, &pi, &alpha);
            });
            (sac.critic_grad.copy(), sac.actor_grad.copy())
        };
        let (critic, actor) = gradients(crate::MatmulPrecision::Highest);
        let (critic_bf16, actor_bf16) = gradients(crate::MatmulPrecision::MediumEmulated);
        for (what, got, want) in [
            ("critic", &critic_bf16, &critic),
            ("actor", &actor_bf16, &actor),
        ] {
            let err = relative_error(got, want);
            assert!(
                (1e-4..5e-2).contains(&err),
                "{what} gradient under medium-emulated off float32's by {err:e}"
            );
        }
    }
}
