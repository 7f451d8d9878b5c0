//! SAC's forward and backward passes written out by hand: the squashed-Gaussian actor and the
//! twin critics, each reading its parameters from, and writing its gradient into, one flat
//! tensor in the layouts of [`crate::nets`].
//!
//! Why not autograd, which TD3 and GPS use: at these sizes (batch 256, 256-unit layers) one SAC
//! update is 16 matrix products of 256 x 256 x 256, some small ones and ~100 elementwise ops, and
//! with libtorch's autograd it took 1.4x as long on the CPU (100-106 against 142-148 updates/s,
//! one thread, before the other fixes of `crate::process_settings`). Autograd records a graph node per op and,
//! because every layer is a view of a flat parameter tensor, its backward zero-fills a
//! full-size gradient per view and adds them all up. Written out, each weight gradient is one
//! `mm` straight into its slot of the flat gradient, nothing is computed that no loss needs
//! (the critics' weight gradients in the actor step, the gradient with respect to the
//! observations), and both critics' first layers run as one 26 -> 512 product.
//!
//! Per layer, `z = x W^T + b` and `h = relu(z)`; backward `dW = dz^T x`, `db = sum_rows dz`,
//! `dx = dz W`, with `dz = dh` where `h > 0` and 0 elsewhere (with `critic_layer_norm`, the
//! critics' hidden layers are `h = relu(layer_norm(z))`, `super::layer_norm`). The tests of `crate::sac` check
//! both gradients against libtorch autograd on the same losses, using the autograd versions of
//! the networks that `crate::nets` keeps.

use shm_types::policy::{ActorLayout, LOG_STD_MAX, LOG_STD_MIN, LinearSlot};
use shm_types::{ACT_DIM, HIDDEN, OBS_DIM};
use tch::{Kind, Tensor};

use super::layer_norm::{self, NormCache};
use super::products::Products;
use crate::cpu_kernels;
use crate::nets::{TwinSlot, squashed_log_prob, twin_norm_slots, twin_slots};

/// A dense layer's weight `[out, in]` and bias `[out]`, as views into a flat tensor, and how
/// its products treat their inputs.
#[derive(Debug)]
struct Dense {
    weight: Tensor,
    bias: Tensor,
    products: Products,
}

impl Dense {
    fn view(flat: &Tensor, weight: usize, bias: usize, inputs: usize, outputs: usize) -> Self {
        let (i, o) = (inputs as i64, outputs as i64);
        Self {
            weight: flat.narrow(0, weight as i64, i * o).view([o, i]),
            bias: flat.narrow(0, bias as i64, o),
            products: Products::default(),
        }
    }

    fn of_slot(flat: &Tensor, s: &LinearSlot) -> Self {
        Self::view(flat, s.weight, s.bias, s.inputs, s.outputs)
    }

    fn with(mut self, products: Products) -> Self {
        self.products = products;
        self
    }

    /// `x W^T + b`.
    fn forward(&self, x: &Tensor) -> Tensor {
        self.products.addmm(&self.bias, x, &self.weight.tr())
    }

    /// `dz W`: the gradient with respect to the layer's input.
    fn input_grad(&self, dz: &Tensor) -> Tensor {
        self.products.mm(dz, &self.weight)
    }

    /// Writes this layer's gradient for the output gradient `dz` `[B, out]` and input `x`
    /// `[B, in]` into `grad`; `ones` is `[1, B]` of ones (the bias gradient `ones dz` is then
    /// one product written in place, like the weight's).
    fn write_grad(grad: &Dense, dz: &Tensor, x: &Tensor, ones: &Tensor) {
        grad.products.mm_out(&grad.weight, &dz.tr(), x);
        grad.products.mm_out(&grad.bias.unsqueeze(0), ones, dz);
    }
}

/// `[1, rows]` of ones, for [`Dense::write_grad`].
fn ones_row(rows: i64, like: &Tensor) -> Tensor {
    Tensor::ones([1, rows], (Kind::Float, like.device()))
}

fn relu(mut z: Tensor) -> Tensor {
    let _ = z.relu_();
    z
}

/// ReLU's backward for the layer output `h` and the gradient `d` with respect to it (`d` is
/// consumed: on the host it is masked in place).
fn relu_backward(h: &Tensor, d: Tensor) -> Tensor {
    if cpu_kernels::usable(&[h, &d]) && h.size() == d.size() {
        cpu_kernels::assert_disjoint(&[h, &d]);
        // SAFETY: both pass `usable`, are disjoint, and only `d` is written.
        unsafe {
            cpu_kernels::relu_backward_in_place(cpu_kernels::slice_mut(&d), cpu_kernels::slice(h))
        };
        d
    } else {
        h.threshold_backward(&d, 0.0)
    }
}

/// The actor's layers over a flat tensor in `ActorLayout::v1()` (parameters or gradient).
#[derive(Debug)]
pub struct ActorNet {
    fc1: Dense,
    fc2: Dense,
    mean: Dense,
    log_std: Dense,
}

/// What the actor's backward pass needs from its forward pass.
#[derive(Debug)]
pub struct ActorSample {
    obs: Tensor,
    h1: Tensor,
    h2: Tensor,
    log_std_unclamped: Tensor,
    std: Tensor,
    noise: Tensor,
    /// The mean head's output (before the squashing), `[B, ACT_DIM]`: `tanh(mean)` is the
    /// policy's mean action, the one evaluation drives with.
    pub mean: Tensor,
    /// `tanh(mean + std * noise)`, `[B, ACT_DIM]`.
    pub action: Tensor,
    /// `log pi(action | obs)`, `[B, 1]`.
    pub log_prob: Tensor,
}

impl ActorSample {
    /// Rows `start..start + len` of every batched quantity (a view, no copy).
    pub fn rows(&self, start: i64, len: i64) -> ActorSample {
        let r = |t: &Tensor| t.narrow(0, start, len);
        ActorSample {
            obs: r(&self.obs),
            h1: r(&self.h1),
            h2: r(&self.h2),
            log_std_unclamped: r(&self.log_std_unclamped),
            std: r(&self.std),
            noise: r(&self.noise),
            mean: r(&self.mean),
            action: r(&self.action),
            log_prob: r(&self.log_prob),
        }
    }
}

impl ActorNet {
    /// Views into `flat` (the actor's parameters, or a gradient tensor of the same size) whose
    /// matrix products treat their inputs as `products` says.
    pub fn over(flat: &Tensor, products: Products) -> Self {
        let [fc1, fc2, mean, log_std] = ActorLayout::v1()
            .slots()
            .map(|s| Dense::of_slot(flat, &s).with(products));
        Self {
            fc1,
            fc2,
            mean,
            log_std,
        }
    }

    /// A reparameterised sample `tanh(mean + std * noise)` with its log density; the same
    /// function as `nets::Actor::sample`.
    pub fn sample(&self, obs: &Tensor, noise: &Tensor) -> ActorSample {
        let h1 = relu(self.fc1.forward(obs));
        let h2 = relu(self.fc2.forward(&h1));
        let mean = self.mean.forward(&h2);
        let log_std_unclamped = self.log_std.forward(&h2);
        let (std, action, log_prob) = if cpu_kernels::usable(&[&mean, &log_std_unclamped, noise]) {
            let rows = mean.size()[0];
            let [std, action] = [0; 2].map(|_| cpu_kernels::output(&[rows, ACT_DIM as i64]));
            let log_prob = cpu_kernels::output(&[rows, 1]);
            // SAFETY: the inputs pass `usable`; the outputs are fresh, so nothing aliases them.
            unsafe {
                let out = cpu_kernels::SquashedSample {
                    std: cpu_kernels::slice_mut(&std),
                    action: cpu_kernels::slice_mut(&action),
                    log_prob: cpu_kernels::slice_mut(&log_prob),
                };
                let (mean, raw) = (
                    cpu_kernels::slice(&mean),
                    cpu_kernels::slice(&log_std_unclamped),
                );
                cpu_kernels::squashed_gaussian(ACT_DIM, mean, raw, cpu_kernels::slice(noise), out);
            }
            (std, action, log_prob)
        } else {
            let log_std = log_std_unclamped.clamp(LOG_STD_MIN as f64, LOG_STD_MAX as f64);
            let std = log_std.exp();
            let pre = mean.addcmul(&std, noise);
            let log_prob = squashed_log_prob(noise, &log_std, &pre);
            (std, pre.tanh(), log_prob)
        };
        ActorSample {
            obs: obs.shallow_clone(),
            h1,
            h2,
            log_std_unclamped,
            std,
            noise: noise.shallow_clone(),
            mean,
            action,
            log_prob,
        }
    }

    /// Writes into `grad` the gradient of a loss whose gradients with respect to the sample's
    /// action and log density are `d_action` `[B, ACT_DIM]` and `d_log_prob` (broadcast to
    /// `[B, 1]`), plus `d_mean`, a gradient with respect to the mean head's output directly
    /// (a term of the mean action `tanh(mean)`), when there is one.
    pub fn sample_backward(
        &self,
        s: &ActorSample,
        d_action: &Tensor,
        d_log_prob: &Tensor,
        d_mean: Option<&Tensor>,
        grad: &ActorNet,
    ) {
        let (mut d_pre, d_log_std) = squashed_backward(s, d_action, d_log_prob);
        if let Some(d_mean) = d_mean {
            // The sample is mean + std * noise before the squashing: d/dmean of it is 1, so a
            // gradient on the mean head's output adds to the sample's.
            d_pre += d_mean;
        }
        let ones = ones_row(s.obs.size()[0], &s.obs);
        Dense::write_grad(&grad.mean, &d_pre, &s.h2, &ones);
        Dense::write_grad(&grad.log_std, &d_log_std, &s.h2, &ones);
        let mut dh2 = self.mean.input_grad(&d_pre);
        let log_std = &self.log_std;
        log_std
            .products
            .add_mm_to(&mut dh2, &d_log_std, &log_std.weight);
        let dz2 = relu_backward(&s.h2, dh2);
        Dense::write_grad(&grad.fc2, &dz2, &s.h1, &ones);
        let dz1 = relu_backward(&s.h1, self.fc2.input_grad(&dz2));
        Dense::write_grad(&grad.fc1, &dz1, &s.obs, &ones);
    }
}

/// The gradients with respect to the mean head's and the log-std head's outputs, from those
/// with respect to the sample's action (`[B, ACT_DIM]`) and log density (one value, `[1]`).
fn squashed_backward(s: &ActorSample, d_action: &Tensor, d_log_prob: &Tensor) -> (Tensor, Tensor) {
    let inputs = [
        d_action,
        d_log_prob,
        &s.action,
        &s.std,
        &s.noise,
        &s.log_std_unclamped,
    ];
    if cpu_kernels::usable(&inputs) && d_log_prob.numel() == 1 {
        let shape = s.action.size();
        let [d_pre, d_log_std] = [0; 2].map(|_| cpu_kernels::output(&shape));
        // SAFETY: the inputs pass `usable` and are only read; the outputs are fresh.
        unsafe {
            cpu_kernels::squashed_gaussian_backward(
                cpu_kernels::slice(d_action),
                cpu_kernels::slice(d_log_prob)[0],
                cpu_kernels::slice(&s.action),
                cpu_kernels::slice(&s.std),
                cpu_kernels::slice(&s.noise),
                cpu_kernels::slice(&s.log_std_unclamped),
                cpu_kernels::SquashedGradient {
                    d_pre: cpu_kernels::slice_mut(&d_pre),
                    d_log_std_raw: cpu_kernels::slice_mut(&d_log_std),
                },
            );
        }
        return (d_pre, d_log_std);
    }
    // With u = mean + std * noise and a = tanh(u): da/du = 1 - a^2, and the density's
    // -log(1 - tanh(u)^2) term has d/du = 2 tanh(u) = 2 a.
    let d_pre = d_action * (1.0 - s.action.square()) + &s.action * (d_log_prob * 2.0);
    // log std enters through u (du/dlog_std = std * noise) and directly (-1); the clamp
    // passes the gradient inside [min, max], bounds included, like torch.clamp.
    let raw = &s.log_std_unclamped;
    let inside = raw
        .ge(LOG_STD_MIN as f64)
        .logical_and(&raw.le(LOG_STD_MAX as f64));
    let d_log_std = ((&d_pre * &s.std * &s.noise) - d_log_prob) * inside;
    (d_pre, d_log_std)
}

/// Both critics' layers over a flat tensor in the twin layout of `crate::nets` (parameters,
/// target parameters or gradient). The first layers of the two critics are stacked into one
/// `[2 * HIDDEN, OBS_DIM + ACT_DIM]` layer: the layout stores them adjacently.
#[derive(Debug)]
pub struct TwinNet {
    fc1: Dense,
    fc2: [Dense; 2],
    out: [Dense; 2],
    /// Each hidden layer's LayerNorm gain and shift, `[2, HIDDEN]` (both critics).
    norm: Option<[(Tensor, Tensor); 2]>,
}

/// What the critics' backward pass needs from their forward pass.
#[derive(Debug)]
pub struct TwinValues {
    x: Tensor,
    /// `[B, 2 * HIDDEN]`: critic 0's first hidden layer, then critic 1's.
    h1: Tensor,
    h2: [Tensor; 2],
    /// The LayerNorms' caches: the stacked first layer's, then each critic's second.
    norm: Option<(NormCache, [NormCache; 2])>,
    /// Each critic's `Q(s, a)`, `[B, 1]`.
    pub q: [Tensor; 2],
}

/// Critic `c`'s half of the stacked first hidden layer `[B, 2 * HIDDEN]` (a view).
fn half(h1: &Tensor, critic: usize) -> Tensor {
    h1.narrow(1, (critic * HIDDEN) as i64, HIDDEN as i64)
}

impl TwinValues {
    fn h1_of(&self, critic: usize) -> Tensor {
        half(&self.h1, critic)
    }

    /// `min(Q_1, Q_2)`, `[B, 1]`.
    pub fn min(&self) -> Tensor {
        self.q[0].minimum(&self.q[1])
    }
}

impl TwinNet {
    /// Views into `flat` (critic parameters, a target copy, or a gradient tensor) whose matrix
    /// products treat their inputs as `products` says; `layer_norm` as the critics were built.
    pub fn over(flat: &Tensor, products: Products, layer_norm: bool) -> Self {
        let [l1, l2, l3] = twin_slots();
        let per_critic = |s: TwinSlot, c: usize| {
            let (i, o) = (s.inputs as usize, s.outputs as usize);
            Dense::view(
                flat,
                s.weight as usize + c * i * o,
                s.bias as usize + c * o,
                i,
                o,
            )
            .with(products)
        };
        Self {
            fc1: Dense::view(
                flat,
                l1.weight as usize,
                l1.bias as usize,
                l1.inputs as usize,
                2 * l1.outputs as usize,
            )
            .with(products),
            fc2: [per_critic(l2, 0), per_critic(l2, 1)],
            out: [per_critic(l3, 0), per_critic(l3, 1)],
            norm: layer_norm.then(|| twin_norm_slots().map(|n| n.views(flat))),
        }
    }

    /// Critic `c`'s half of a `[2, HIDDEN]` LayerNorm parameter, `[1, HIDDEN]` (a view).
    fn of_critic(t: &Tensor, c: usize) -> Tensor {
        t.narrow(0, c as i64, 1)
    }

    /// Both critics' forward pass on `obs` `[B, OBS_DIM]` and `action` `[B, ACT_DIM]`, keeping what
    /// [`Self::backward`] needs; each critic's `Q(s, a)` is in `q`.
    pub fn q(&self, obs: &Tensor, action: &Tensor) -> TwinValues {
        let x = Tensor::cat(&[obs, action], 1);
        let z1 = self.fc1.forward(&x);
        let Some([(g1, s1), (g2, s2)]) = &self.norm else {
            let h1 = relu(z1);
            let h2: [Tensor; 2] = std::array::from_fn(|c| relu(self.fc2[c].forward(&half(&h1, c))));
            let q = std::array::from_fn(|c| self.out[c].forward(&h2[c]));
            return TwinValues {
                x,
                h1,
                h2,
                norm: None,
                q,
            };
        };
        let (n1, cache1) = layer_norm::forward(&z1, g1, s1);
        let h1 = relu(n1);
        let second: [(Tensor, NormCache); 2] = std::array::from_fn(|c| {
            let z2 = self.fc2[c].forward(&half(&h1, c));
            let (n2, cache) =
                layer_norm::forward(&z2, &Self::of_critic(g2, c), &Self::of_critic(s2, c));
            (relu(n2), cache)
        });
        let [(h2a, c2a), (h2b, c2b)] = second;
        let h2 = [h2a, h2b];
        let q = std::array::from_fn(|c| self.out[c].forward(&h2[c]));
        TwinValues {
            x,
            h1,
            h2,
            norm: Some((cache1, [c2a, c2b])),
            q,
        }
    }

    /// Backward from `d_q` (each critic's output gradient, `[B, 1]`). Writes the weight
    /// gradients into `grad` when given; returns the gradient with respect to the action when
    /// `want_d_action`.
    pub fn backward(
        &self,
        v: &TwinValues,
        d_q: [&Tensor; 2],
        grad: Option<&TwinNet>,
        want_d_action: bool,
    ) -> Option<Tensor> {
        let ones = grad.map(|_| ones_row(v.x.size()[0], &v.x));
        // Both critics' gradients with respect to h1, side by side like h1 itself.
        let dh1 = v.h1.empty_like();
        for (c, d_q) in d_q.into_iter().enumerate() {
            let h1 = v.h1_of(c);
            if let (Some(g), Some(ones)) = (grad, &ones) {
                Dense::write_grad(&g.out[c], d_q, &v.h2[c], ones);
            }
            let mut dz2 = relu_backward(&v.h2[c], self.out[c].input_grad(d_q));
            if let (Some([_, (gain, _)]), Some((_, caches))) = (&self.norm, &v.norm) {
                let grads = grad
                    .and_then(|g| g.norm.as_ref())
                    .map(|[_, (dg, ds)]| (Self::of_critic(dg, c), Self::of_critic(ds, c)));
                let grads = grads.as_ref().map(|(dg, ds)| (dg, ds));
                dz2 = layer_norm::backward(&caches[c], &dz2, &Self::of_critic(gain, c), grads);
            }
            if let (Some(g), Some(ones)) = (grad, &ones) {
                Dense::write_grad(&g.fc2[c], &dz2, &h1, ones);
            }
            self.fc2[c].products.mm_out(
                &dh1.narrow(1, (c * HIDDEN) as i64, HIDDEN as i64),
                &dz2,
                &self.fc2[c].weight,
            );
        }
        let mut dz1 = relu_backward(&v.h1, dh1);
        if let (Some([(gain, _), _]), Some((cache, _))) = (&self.norm, &v.norm) {
            let grads = grad
                .and_then(|g| g.norm.as_ref())
                .map(|[(dg, ds), _]| (dg, ds));
            dz1 = layer_norm::backward(cache, &dz1, gain, grads);
        }
        if let (Some(g), Some(ones)) = (grad, &ones) {
            Dense::write_grad(&g.fc1, &dz1, &v.x, ones);
        }
        want_d_action.then(|| {
            let action_columns = self.fc1.weight.narrow(1, OBS_DIM as i64, ACT_DIM as i64);
            self.fc1.products.mm(&dz1, &action_columns)
        })
    }
}
