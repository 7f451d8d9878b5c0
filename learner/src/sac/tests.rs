//! SAC's tests: the hand-written gradients against libtorch autograd on the same losses (with
//! and without LayerNorm and the cloning term, on the host kernels and their tensor twins), and
//! the temperature's and the targets' updates against their formulas.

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
        agent::rich_batch(64, batch_seed),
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
    crate::cpu_kernels::on_both_paths(critic_gradient_equals_autograd);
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
    crate::cpu_kernels::on_both_paths(|path| {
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
    crate::cpu_kernels::on_both_paths(actor_gradient_equals_autograd);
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
    crate::cpu_kernels::on_both_paths(actor_gradient_with_cloning_equals_autograd);
}

/// The actor's gradient with the behaviour-cloning term (weight 2.5, Q-filter on) against
/// autograd of the whole loss, its filter computed independently from the autograd critics;
/// the term taken at the reparameterised sample and at the mean action.
fn actor_gradient_with_cloning_equals_autograd(path: &str) {
    for action in [BcAction::Sample, BcAction::Mean] {
        actor_gradient_with_cloning_at(action, path);
    }
}

fn actor_gradient_with_cloning_at(action: BcAction, path: &str) {
    let mut cfg = LearnerConfig::default();
    cfg.demonstrations.bc_weight = 2.5;
    cfg.demonstrations.bc_action = action;
    let sac = sac_for_gradients_with(cfg);
    let (b, n1, n2, alpha) = gradient_inputs(24, 15);
    let cloned = tch::no_grad(|| {
        let (_, pi) = sac.sample_policy(&b, &n1, &n2);
        sac.actor_gradient(&b, &pi, &alpha).1
    })
    .expect("the batch has MPC rows");
    let (a, logp) = sac.actor.sample(&b.observation, &n2);
    let q = sac.critic.q(&b.observation, &a).amin(0, false);
    // The policy's action the term compares with the MPC's, by the autograd actor.
    let a_pi = match action {
        BcAction::Sample => a.shallow_clone(),
        BcAction::Mean => sac.actor.gaussian(&b.observation).0.tanh(),
    };
    let (kept, rows) = tch::no_grad(|| {
        let q_mpc = sac.critic.q(&b.observation, &b.action).amin(0, false);
        let q_pi = sac.critic.q(&b.observation, &a_pi).amin(0, false);
        let kept = q_mpc.gt_tensor(&q_pi).to_kind(Kind::Float) * &b.mpc;
        (
            kept.shallow_clone(),
            b.mpc.sum(Kind::Float).double_value(&[]),
        )
    });
    // The fixture must exercise the filter: some MPC rows kept, some dropped.
    let share = kept.sum(Kind::Float).double_value(&[]) / rows;
    assert!(
        (0.1..0.9).contains(&share),
        "{action:?}: kept share {share}"
    );
    let cloning = ((&a_pi - &b.action).square() * &kept).sum(Kind::Float) * (2.5 / 64.0);
    assert!(
        relative_error(&cloned.loss, &cloning) < 1e-5,
        "{path} {action:?}"
    );
    // The filter's pass rate, as the learner status reports it.
    // (a float32 mean: 1/3 is 0.33333334 there)
    let got_share = cloned.kept_share.double_value(&[]);
    assert!(
        (got_share - share).abs() < 1e-6,
        "{action:?}: {got_share} against {share}"
    );
    // The term alone first (keeping the graph the whole loss shares with it).
    let want_term = Tensor::run_backward(&[&cloning], &[&sac.actor.theta], true, false).remove(0);
    let loss = (&alpha * logp - q).mean(Kind::Float) + &cloning;
    let want = autograd(&loss, &sac.actor.theta);
    let err = relative_error(&sac.actor_grad, &want);
    assert!(
        err < 1e-5,
        "{path} {action:?}: actor gradient with cloning, relative error {err}"
    );
    // The term's own share of the gradient, against the same networks without it, so that
    // an error in the term is not hidden under the larger Q and entropy gradients.
    let plain = sac_for_gradients_with(LearnerConfig::default());
    tch::no_grad(|| {
        let (_, pi) = plain.sample_policy(&b, &n1, &n2);
        let _ = plain.actor_gradient(&b, &pi, &alpha);
    });
    let err = relative_error(&(&sac.actor_grad - &plain.actor_grad), &want_term);
    assert!(
        err < 1e-4,
        "{path} {action:?}: the cloning term's gradient, relative error {err}"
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
