//! The networks, each held as ONE flat parameter tensor.
//!
//! Why flat: the actor's flat tensor *is* the broadcast layout of `shm_types::policy` (fc1,
//! fc2, mean head, log_std head; weights `[out, in]` row-major, then biases), so a broadcast is
//! one copy; Adam and Polyak averaging are a handful of tensor ops per network instead of a
//! handful per layer; and checkpoints hold one tensor per network. Layers are views (`narrow` +
//! `view`) into the flat tensor, so autograd delivers one flat gradient (TD3 and GPS use that;
//! SAC's hand-written passes in `crate::sac::grad` read and write the same layouts).
//!
//! The twin critics share one flat tensor, stored layer-major (`[critic, out, in]` weights then
//! `[critic, out]` biases per layer), so Adam and Polyak averaging treat both at once, and the
//! two first layers are adjacent: one `[2 * HIDDEN, in]` layer. With `critic_layer_norm` the
//! LayerNorm gains and shifts follow the three layers (`[2, HIDDEN]` gain, then shift, per
//! hidden layer), so the layers' offsets do not depend on it.

use rand::Rng;
use shm_types::policy::{ActorLayout, LOG_STD_MAX, LOG_STD_MIN, LinearSlot};
use shm_types::{ACT_DIM, HIDDEN, OBS_DIM};
use tch::{Device, Kind, Tensor};

/// PyTorch's default `nn.Linear` initialisation (Kaiming-uniform with a = sqrt(5), which is
/// U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for weights and biases), drawn from our own RNG so the
/// initial networks depend only on the configured seed.
fn uniform_fan_in<R: Rng>(rng: &mut R, fan_in: usize, out: &mut [f32]) {
    let bound = 1.0 / (fan_in as f32).sqrt();
    for v in out {
        *v = rng.random_range(-bound..bound);
    }
}

fn leaf(values: &[f32], device: Device) -> Tensor {
    Tensor::from_slice(values)
        .to_device(device)
        .set_requires_grad(true)
}

/// `x W^T + b` for a layer stored in `theta` at `slot`.
fn linear(x: &Tensor, theta: &Tensor, slot: &LinearSlot) -> Tensor {
    let (i, o) = (slot.inputs as i64, slot.outputs as i64);
    let w = theta.narrow(0, slot.weight as i64, i * o).view([o, i]);
    let b = theta.narrow(0, slot.bias as i64, o);
    x.linear(&w, Some(&b))
}

/// The policy: obs -> 256 -> 256 -> (mean, log_std), ReLU, in `ActorLayout::v1()`.
#[derive(Debug)]
pub struct Actor {
    /// Every parameter in one flat leaf tensor (`requires_grad`), in `ActorLayout::v1()` order:
    /// `[param_count]`, 73,220 floats for the 24-d observation and 2x256 layers.
    pub theta: Tensor,
    slots: [LinearSlot; 4],
}

impl Actor {
    /// A freshly initialised actor. `zero_log_std` zeroes the log_std head (TD3 and GPS are
    /// deterministic and never train it).
    pub fn new<R: Rng>(rng: &mut R, device: Device, zero_log_std: bool) -> Self {
        let layout = ActorLayout::v1();
        let mut flat = vec![0.0f32; layout.param_count()];
        let slots = layout.slots();
        for (k, slot) in slots.iter().enumerate() {
            if k == 3 && zero_log_std {
                continue;
            }
            uniform_fan_in(rng, slot.inputs, &mut flat[slot.weight..slot.end()]);
        }
        Self::from_flat(&flat, device)
    }

    /// An actor with the given flat parameters (the broadcast layout).
    pub fn from_flat(flat: &[f32], device: Device) -> Self {
        let layout = ActorLayout::v1();
        assert_eq!(flat.len(), layout.param_count(), "actor parameter count");
        Self {
            theta: leaf(flat, device),
            slots: layout.slots(),
        }
    }

    /// Mean and clamped log std of the pre-squash Gaussian, each `[B, ACT_DIM]`.
    pub fn gaussian(&self, obs: &Tensor) -> (Tensor, Tensor) {
        let h = linear(obs, &self.theta, &self.slots[0]).relu();
        let h = linear(&h, &self.theta, &self.slots[1]).relu();
        let mean = linear(&h, &self.theta, &self.slots[2]);
        let log_std =
            linear(&h, &self.theta, &self.slots[3]).clamp(LOG_STD_MIN as f64, LOG_STD_MAX as f64);
        (mean, log_std)
    }

    /// `tanh(mean)`: the deterministic action (TD3, GPS, evaluation).
    pub fn deterministic(&self, obs: &Tensor) -> Tensor {
        let h = linear(obs, &self.theta, &self.slots[0]).relu();
        let h = linear(&h, &self.theta, &self.slots[1]).relu();
        linear(&h, &self.theta, &self.slots[2]).tanh()
    }

    /// A reparameterised squashed-Gaussian sample `tanh(mean + std * noise)` and its log
    /// density `[B, 1]` (with the tanh change of variables).
    pub fn sample(&self, obs: &Tensor, noise: &Tensor) -> (Tensor, Tensor) {
        let (mean, log_std) = self.gaussian(obs);
        let pre = &mean + log_std.exp() * noise;
        let log_prob = squashed_log_prob(noise, &log_std, &pre);
        (pre.tanh(), log_prob)
    }

    /// The flat parameters in the broadcast layout.
    pub fn to_flat(&self) -> Vec<f32> {
        tensor_to_vec(&self.theta)
    }
}

/// `log pi(tanh(pre))`, `[B, 1]`, for `pre = mean + exp(log_std) * noise`: the Gaussian density
/// of `pre` with the tanh change of variables.
pub fn squashed_log_prob(noise: &Tensor, log_std: &Tensor, pre: &Tensor) -> Tensor {
    // log N(pre; mean, std) with (pre - mean) / std == noise exactly.
    let gauss = noise.square() * -0.5 - log_std - 0.5 * (2.0 * std::f64::consts::PI).ln();
    // log(1 - tanh(u)^2) = 2 (ln 2 - u - softplus(-2u)), stable for large |u|.
    let squash = ((pre * -2.0).softplus() + pre - std::f64::consts::LN_2) * -2.0;
    (gauss - squash).sum_dim_intlist(-1, true, Kind::Float)
}

/// The critics' LayerNorm epsilon: PyTorch's default of `nn.LayerNorm`.
pub const LAYER_NORM_EPS: f64 = 1e-5;

/// Critic input width: observation and action concatenated.
const Q_IN: usize = OBS_DIM + ACT_DIM;

/// Offsets of the twin critics' layers, layer-major: `[2, out, in]` weights then `[2, out]`
/// biases per layer.
#[derive(Debug, Clone, Copy)]
pub(crate) struct TwinSlot {
    pub weight: i64,
    pub bias: i64,
    pub inputs: i64,
    pub outputs: i64,
}

pub(crate) fn twin_slots() -> [TwinSlot; 3] {
    let mut offset = 0i64;
    let mut slot = |inputs: usize, outputs: usize| {
        let (i, o) = (inputs as i64, outputs as i64);
        let s = TwinSlot {
            weight: offset,
            bias: offset + 2 * i * o,
            inputs: i,
            outputs: o,
        };
        offset = s.bias + 2 * o;
        s
    };
    [slot(Q_IN, HIDDEN), slot(HIDDEN, HIDDEN), slot(HIDDEN, 1)]
}

/// Offsets of both critics' LayerNorm parameters of one hidden layer: a `[2, HIDDEN]` gain,
/// then a `[2, HIDDEN]` shift.
#[derive(Debug, Clone, Copy)]
pub(crate) struct NormSlot {
    pub gain: i64,
    pub shift: i64,
}

impl NormSlot {
    /// The gain and shift `[2, HIDDEN]` as views into `theta`.
    pub fn views(&self, theta: &Tensor) -> (Tensor, Tensor) {
        let h = HIDDEN as i64;
        let at = |offset: i64| theta.narrow(0, offset, 2 * h).view([2, h]);
        (at(self.gain), at(self.shift))
    }
}

/// The LayerNorm parameters of the two hidden layers, after the layers' own.
pub(crate) fn twin_norm_slots() -> [NormSlot; 2] {
    let base = twin_param_count(false) as i64;
    let h = HIDDEN as i64;
    [0, 1].map(|k| NormSlot {
        gain: base + k * 4 * h,
        shift: base + k * 4 * h + 2 * h,
    })
}

/// Number of parameters of both critics together.
pub fn twin_param_count(layer_norm: bool) -> usize {
    let last = twin_slots()[2];
    let layers = (last.bias + 2 * last.outputs) as usize;
    // Per hidden layer a gain and a shift for each unit of both critics.
    layers + if layer_norm { 2 * 2 * 2 * HIDDEN } else { 0 }
}

/// Two Q networks (obs, action) -> 256 -> 256 -> 1 in one flat tensor, with LayerNorm after
/// each hidden layer when `layer_norm` (`crate::sac::layer_norm` writes it out for SAC).
#[derive(Debug)]
pub struct TwinCritic {
    /// Both critics' parameters in one flat leaf tensor (`requires_grad`),
    /// `[twin_param_count(layer_norm)]`, in the layer-major layout the module describes.
    pub theta: Tensor,
    slots: [TwinSlot; 3],
    norm: Option<[NormSlot; 2]>,
}

impl TwinCritic {
    /// Fresh critics: PyTorch's default initialisation of the layers (the same draws with and
    /// without LayerNorm), LayerNorm gains 1 and shifts 0.
    pub fn new<R: Rng>(rng: &mut R, device: Device, layer_norm: bool) -> Self {
        let mut flat = vec![0.0f32; twin_param_count(layer_norm)];
        for s in twin_slots() {
            let end = (s.bias + 2 * s.outputs) as usize;
            uniform_fan_in(rng, s.inputs as usize, &mut flat[s.weight as usize..end]);
        }
        if layer_norm {
            for n in twin_norm_slots() {
                flat[n.gain as usize..n.shift as usize].fill(1.0);
            }
        }
        Self::from_flat(&flat, device, layer_norm)
    }

    /// Critics with the given flat parameters in the twin layout; panics unless `flat` holds
    /// [`twin_param_count`]`(layer_norm)` values.
    pub fn from_flat(flat: &[f32], device: Device, layer_norm: bool) -> Self {
        assert_eq!(
            flat.len(),
            twin_param_count(layer_norm),
            "critic parameter count"
        );
        Self {
            theta: leaf(flat, device),
            slots: twin_slots(),
            norm: layer_norm.then(twin_norm_slots),
        }
    }

    /// Q values of both critics, `[2, B, 1]`, computed with parameters `theta` (the online
    /// tensor or a target copy of the same layout).
    pub fn q_with(&self, theta: &Tensor, obs: &Tensor, action: &Tensor) -> Tensor {
        let x = Tensor::cat(&[obs, action], 1);
        // One plain `addmm` per critic and layer: measured ~20 % faster on the CPU than a
        // batched matmul over both critics (libtorch's CPU bmm path is slower at these shapes).
        Tensor::stack(&[self.one(theta, &x, 0), self.one(theta, &x, 1)], 0)
    }

    /// Q values of the first critic only, `[B, 1]` (TD3's actor loss needs no more).
    pub fn q1(&self, obs: &Tensor, action: &Tensor) -> Tensor {
        self.one(&self.theta, &Tensor::cat(&[obs, action], 1), 0)
    }

    /// Critic `c` (0 or 1) on the concatenated input `x`.
    fn one(&self, theta: &Tensor, x: &Tensor, c: i64) -> Tensor {
        let mut h = x.shallow_clone();
        for (k, s) in self.slots.iter().enumerate() {
            let w = theta
                .narrow(0, s.weight, 2 * s.inputs * s.outputs)
                .view([2, s.outputs, s.inputs])
                .get(c);
            let b = theta
                .narrow(0, s.bias, 2 * s.outputs)
                .view([2, s.outputs])
                .get(c);
            h = h.linear(&w, Some(&b));
            if k < 2 {
                if let Some(norm) = &self.norm {
                    let (gain, shift) = norm[k].views(theta);
                    let (gain, shift) = (gain.get(c), shift.get(c));
                    let eps = LAYER_NORM_EPS;
                    h = h.layer_norm([HIDDEN as i64], Some(&gain), Some(&shift), eps, false);
                }
                h = h.relu();
            }
        }
        h
    }

    /// Q values of both critics with the online parameters, `[2, B, 1]`.
    pub fn q(&self, obs: &Tensor, action: &Tensor) -> Tensor {
        self.q_with(&self.theta, obs, action)
    }
}

/// A detached copy of a parameter tensor: the target network of Polyak averaging.
pub fn target_copy(theta: &Tensor) -> Tensor {
    theta.detach().copy()
}

/// `target <- (1 - tau) target + tau online`, in place.
pub fn polyak_update(target: &Tensor, online: &Tensor, tau: f64) {
    tch::no_grad(|| {
        let _ = target.shallow_clone().lerp_(online, tau);
    });
}

/// Copies a flat f32 tensor (any device) to host memory.
pub fn tensor_to_vec(t: &Tensor) -> Vec<f32> {
    let t = t
        .detach()
        .to_device(Device::Cpu)
        .to_kind(Kind::Float)
        .contiguous();
    let n = t.numel();
    let mut out = vec![0.0f32; n];
    t.copy_data(&mut out, n);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn polyak_update_matches_the_formula() {
        let online = Tensor::from_slice(&[1.0f32, 2.0, -4.0]);
        let target = Tensor::from_slice(&[0.0f32, 10.0, 4.0]);
        polyak_update(&target, &online, 0.25);
        let got = tensor_to_vec(&target);
        let want = [0.25f32, 8.0, 2.0]; // 0.75 * target + 0.25 * online
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-6, "{got:?}");
        }
        // The online network is untouched.
        assert_eq!(tensor_to_vec(&online), vec![1.0, 2.0, -4.0]);
    }

    #[test]
    fn twin_critics_are_two_independent_mlps() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let critic = TwinCritic::new(&mut rng, Device::Cpu, false);
        let flat = tensor_to_vec(&critic.theta);
        let obs = Tensor::randn([5, OBS_DIM as i64], (Kind::Float, Device::Cpu));
        let act = Tensor::randn([5, ACT_DIM as i64], (Kind::Float, Device::Cpu));
        let q = critic.q(&obs, &act);
        assert_eq!(q.size(), vec![2, 5, 1]);
        // Recompute critic 1 by hand from its slices of the flat layout.
        let x: Vec<f32> = tensor_to_vec(&Tensor::cat(&[&obs, &act], 1));
        let mut q1 = Vec::new();
        for row in x.chunks(Q_IN) {
            let mut h = row.to_vec();
            for (k, s) in twin_slots().iter().enumerate() {
                let (i, o) = (s.inputs as usize, s.outputs as usize);
                let w = &flat[s.weight as usize + i * o..s.weight as usize + 2 * i * o];
                let b = &flat[s.bias as usize + o..s.bias as usize + 2 * o];
                let next: Vec<f32> = (0..o)
                    .map(|r| {
                        let z = b[r] + (0..i).map(|c| w[r * i + c] * h[c]).sum::<f32>();
                        if k < 2 { z.max(0.0) } else { z }
                    })
                    .collect();
                h = next;
            }
            q1.push(h[0]);
        }
        assert!(critic.q1(&obs, &act).equal(&q.get(0)));
        let got = tensor_to_vec(&q.get(1));
        for (g, w) in got.iter().zip(&q1) {
            assert!((g - w).abs() < 1e-4, "{got:?} vs {q1:?}");
        }
    }

    #[test]
    #[allow(clippy::needless_range_loop)] // rows index four parallel arrays
    fn sample_log_prob_matches_the_change_of_variables() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let actor = Actor::new(&mut rng, Device::Cpu, false);
        let obs = Tensor::randn([4, OBS_DIM as i64], (Kind::Float, Device::Cpu));
        let noise = Tensor::randn([4, ACT_DIM as i64], (Kind::Float, Device::Cpu));
        let (a, logp) = actor.sample(&obs, &noise);
        let (mean, log_std) = actor.gaussian(&obs);
        let (a, logp) = (tensor_to_vec(&a), tensor_to_vec(&logp));
        let (mean, log_std, noise) = (
            tensor_to_vec(&mean),
            tensor_to_vec(&log_std),
            tensor_to_vec(&noise),
        );
        for r in 0..4 {
            let mut want = 0.0f64;
            for c in 0..ACT_DIM {
                let k = r * ACT_DIM + c;
                let std = f64::from(log_std[k]).exp();
                let u = f64::from(mean[k]) + std * f64::from(noise[k]);
                assert!((u.tanh() - f64::from(a[k])).abs() < 1e-5);
                let z = (u - f64::from(mean[k])) / std;
                want += -0.5 * z * z
                    - std.ln()
                    - 0.5 * (2.0 * std::f64::consts::PI).ln()
                    - (1.0 - u.tanh().powi(2)).ln();
            }
            assert!(
                (want - f64::from(logp[r])).abs() < 1e-3,
                "{want} vs {}",
                logp[r]
            );
        }
    }
}
