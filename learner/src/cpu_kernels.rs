//! The elementwise parts of an update as single loops over host memory, used when the tensors
//! are on the CPU (every other device keeps libtorch's ops, which each function here mirrors).
//!
//! Why: libtorch runs every elementwise op as its own pass, with its own output allocation and
//! a trip through the dispatcher. On the `[B, 1]` and `[B, 2]` tensors of SAC's squashed
//! Gaussian, Bellman target and min-Q gradient (some 45 ops per update) that is all overhead,
//! and Adam's step was eight passes (one allocating) over 220k parameters. Written as loops,
//! each is one pass that allocates nothing but its outputs. The ReLU backward works in place on
//! the gradient a product just produced instead of allocating another `[B, 256]` tensor.
//!
//! Every kernel has its tensor twin (the libtorch expression it replaces, kept for other
//! devices). The tests below check each kernel against the same expression written out in the
//! test (not by calling the twin in `crate::sac` / `crate::sac::grad`); `crate::sac`'s and
//! `crate::adam`'s tests check the whole gradient against autograd (and Adam against
//! libtorch's) twice, through the kernels and through the twins (`with_tensor_twins`, a test helper, makes a
//! CPU test take the path another device takes), so neither path can drift unseen.

use shm_types::policy::{LOG_STD_MAX, LOG_STD_MIN};
use tch::{Device, Kind, Tensor};

/// Whether every tensor is a contiguous float32 tensor in host memory, which the kernels
/// here read and write directly.
pub fn usable(tensors: &[&Tensor]) -> bool {
    #[cfg(test)]
    if TENSOR_TWINS_ONLY.get() {
        return false;
    }
    tensors
        .iter()
        .all(|t| t.device() == Device::Cpu && t.kind() == Kind::Float && t.is_contiguous())
}

#[cfg(test)]
thread_local! {
    static TENSOR_TWINS_ONLY: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Runs `f` (on this thread) with every kernel replaced by its tensor twin, as on a device other
/// than the CPU.
#[cfg(test)]
pub fn with_tensor_twins<R>(f: impl FnOnce() -> R) -> R {
    TENSOR_TWINS_ONLY.set(true);
    let result = f();
    TENSOR_TWINS_ONLY.set(false);
    result
}

/// `f` through the kernels, then through their tensor twins.
#[cfg(test)]
pub fn on_both_paths(f: impl Fn(&str)) {
    f("host kernels");
    with_tensor_twins(|| f("tensor twins"));
}

/// The elements of `t`.
///
/// # Safety
/// `t` passes [`usable`], and nothing writes its storage while the slice lives.
pub unsafe fn slice(t: &Tensor) -> &[f32] {
    let n = t.numel();
    if n == 0 {
        return &[];
    }
    // SAFETY: a contiguous float32 CPU tensor holds `numel` floats from `data_ptr` (caller's
    // contract), and the tensor handle keeps the storage alive for the borrow.
    unsafe { std::slice::from_raw_parts(t.data_ptr() as *const f32, n) }
}

/// The elements of `t`, for writing.
///
/// # Safety
/// `t` passes [`usable`], and no other slice over its storage lives while this one does.
#[allow(clippy::mut_from_ref)] // a tensor handle is shared; its storage is what is borrowed
pub unsafe fn slice_mut(t: &Tensor) -> &mut [f32] {
    let n = t.numel();
    if n == 0 {
        return &mut [];
    }
    // SAFETY: as in `slice`, and the caller guarantees the storage is not aliased.
    unsafe { std::slice::from_raw_parts_mut(t.data_ptr() as *mut f32, n) }
}

/// A fresh host tensor of `shape`, its elements for the kernels to fill.
pub fn output(shape: &[i64]) -> Tensor {
    Tensor::empty(shape, (Kind::Float, Device::Cpu))
}

/// Panics unless the storages of `tensors` are pairwise disjoint (what [`slice_mut`] needs
/// when a kernel writes some of them in place).
pub fn assert_disjoint(tensors: &[&Tensor]) {
    let range = |t: &Tensor| {
        let start = t.data_ptr() as usize;
        start..start + t.numel() * 4
    };
    for (i, a) in tensors.iter().enumerate() {
        for b in &tensors[i + 1..] {
            let (a, b) = (range(a), range(b));
            assert!(
                a.end <= b.start || b.end <= a.start,
                "tensors written in place overlap"
            );
        }
    }
}

/// The per-step constants of one Adam step (`crate::adam`).
#[derive(Debug, Clone, Copy)]
pub struct AdamStep {
    /// `1 - beta1` (0.1 by default): the first moment's interpolation weight.
    pub one_minus_beta1: f32,
    /// `1 - beta2` (0.001 by default): the second moment's interpolation weight.
    pub one_minus_beta2: f32,
    /// `lr / (1 - beta1^t)`.
    pub step_size: f32,
    /// `sqrt(1 - beta2^t)`.
    pub bias_correction2_sqrt: f32,
    /// Added to `sqrt(v) / sqrt(1 - beta2^t)` in the denominator (1e-8 by default).
    pub eps: f32,
}

/// `m <- lerp(m, g, 1 - beta1)`, `v <- lerp(v, g^2, 1 - beta2)`,
/// `p <- p - step_size * m / (sqrt(v) / sqrt(bc2) + eps)`: PyTorch's Adam, one pass.
pub fn adam(param: &mut [f32], grad: &[f32], m: &mut [f32], v: &mut [f32], k: &AdamStep) {
    assert!(grad.len() == param.len() && m.len() == param.len() && v.len() == param.len());
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just now).
        return unsafe { adam_avx2(param, grad, m, v, k) };
    }
    adam_loop(param, grad, m, v, k)
}

/// The same loop compiled for 8-wide vectors (the default x86-64 target allows only 4).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn adam_avx2(param: &mut [f32], grad: &[f32], m: &mut [f32], v: &mut [f32], k: &AdamStep) {
    adam_loop(param, grad, m, v, k)
}

#[inline(always)]
fn adam_loop(param: &mut [f32], grad: &[f32], m: &mut [f32], v: &mut [f32], k: &AdamStep) {
    let n = param.len();
    let (grad, m, v) = (&grad[..n], &mut m[..n], &mut v[..n]);
    for i in 0..n {
        let g = grad[i];
        let mi = m[i] + k.one_minus_beta1 * (g - m[i]);
        let vi = v[i] + k.one_minus_beta2 * (g * g - v[i]);
        m[i] = mi;
        v[i] = vi;
        param[i] -= k.step_size * (mi / (vi.sqrt() / k.bias_correction2_sqrt + k.eps));
    }
}

/// `d <- d` where `h > 0`, else 0: ReLU's backward (`threshold_backward(d, h, 0)`), in place.
pub fn relu_backward_in_place(d: &mut [f32], h: &[f32]) {
    assert_eq!(d.len(), h.len());
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just now).
        return unsafe { relu_backward_avx2(d, h) };
    }
    relu_backward_loop(d, h)
}

/// Compare, and, store: written with intrinsics because LLVM turns the portable loop into
/// masked stores (`vmaskmovps`), which AMD's Zen runs in microcode.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn relu_backward_avx2(d: &mut [f32], h: &[f32]) {
    use std::arch::x86_64::{_CMP_GT_OQ, _mm256_and_ps, _mm256_cmp_ps, _mm256_loadu_ps};
    use std::arch::x86_64::{_mm256_setzero_ps, _mm256_storeu_ps};
    let lanes = d.len() / 8 * 8;
    let (d_vec, d_rest) = d.split_at_mut(lanes);
    let (h_vec, h_rest) = h.split_at(lanes);
    for (d, h) in d_vec.chunks_exact_mut(8).zip(h_vec.chunks_exact(8)) {
        // SAFETY: both chunks hold 8 floats; unaligned loads and stores.
        unsafe {
            let keep =
                _mm256_cmp_ps::<_CMP_GT_OQ>(_mm256_loadu_ps(h.as_ptr()), _mm256_setzero_ps());
            let masked = _mm256_and_ps(_mm256_loadu_ps(d.as_ptr()), keep);
            _mm256_storeu_ps(d.as_mut_ptr(), masked);
        }
    }
    relu_backward_loop(d_rest, h_rest)
}

/// A select, not a branch: the signs of a ReLU layer are unpredictable, and a branch per
/// element cost more than all the elementwise work these kernels replace (2.5 ms per update).
#[inline(always)]
fn relu_backward_loop(d: &mut [f32], h: &[f32]) {
    for (d, &h) in d.iter_mut().zip(h) {
        *d = if h > 0.0 { *d } else { 0.0 };
    }
}

/// The squashed Gaussian's outputs for `B` rows of `ACT_DIM` (row-major).
pub struct SquashedSample<'a> {
    /// `exp(clamp(log_std_raw))`, `B x ACT_DIM`; the backward pass reads it again.
    pub std: &'a mut [f32],
    /// `tanh(mean + std * noise)`, `B x ACT_DIM`, in [-1, 1].
    pub action: &'a mut [f32],
    /// One per row.
    pub log_prob: &'a mut [f32],
}

const HALF_LN_2PI: f32 = 0.918_938_5;

/// `log_std = clamp(raw)`, `std = exp(log_std)`, `u = mean + std * noise`, `a = tanh(u)` and
/// `log pi(a) = sum_j [log N(u_j; mean_j, std_j) - log(1 - tanh(u_j)^2)]`, the latter as
/// `2 (ln 2 - u - softplus(-2u))` (stable for large `|u|`): `crate::nets::squashed_log_prob`.
pub fn squashed_gaussian(
    act_dim: usize,
    mean: &[f32],
    log_std_raw: &[f32],
    noise: &[f32],
    out: SquashedSample<'_>,
) {
    let n = mean.len();
    assert!(log_std_raw.len() == n && noise.len() == n && out.std.len() == n);
    assert!(out.action.len() == n && out.log_prob.len() * act_dim == n);
    for (row, log_prob) in out.log_prob.iter_mut().enumerate() {
        let mut sum = 0.0f32;
        for i in row * act_dim..(row + 1) * act_dim {
            let log_std = log_std_raw[i].clamp(LOG_STD_MIN, LOG_STD_MAX);
            let std = log_std.exp();
            let u = mean[i] + std * noise[i];
            out.std[i] = std;
            out.action[i] = u.tanh();
            let gauss = -0.5 * noise[i] * noise[i] - log_std - HALF_LN_2PI;
            let log_one_minus_tanh2 = -2.0 * (softplus(-2.0 * u) + u - std::f32::consts::LN_2);
            sum += gauss - log_one_minus_tanh2;
        }
        *log_prob = sum;
    }
}

/// `ln(1 + e^x)` without overflow.
fn softplus(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

/// What the actor's backward pass needs from [`squashed_gaussian`], and gets back.
pub struct SquashedGradient<'a> {
    /// Gradient with respect to `u = mean + std * noise` (the mean head's output).
    pub d_pre: &'a mut [f32],
    /// Gradient with respect to the log-std head's output (before the clamp).
    pub d_log_std_raw: &'a mut [f32],
}

/// Backward of [`squashed_gaussian`] for a loss with gradient `d_action` with respect to the
/// action and `d_log_prob` (the same for every row) with respect to the log density:
/// `da/du = 1 - a^2`; the density's `-log(1 - tanh(u)^2)` has `d/du = 2a`; log std enters
/// through `u` (`du/dlog_std = std * noise`) and directly (`-1`), and the clamp passes the
/// gradient inside `[min, max]`, bounds included, like `torch.clamp`.
pub fn squashed_gaussian_backward(
    d_action: &[f32],
    d_log_prob: f32,
    action: &[f32],
    std: &[f32],
    noise: &[f32],
    log_std_raw: &[f32],
    out: SquashedGradient<'_>,
) {
    let n = action.len();
    assert!(d_action.len() == n && std.len() == n && noise.len() == n);
    assert!(log_std_raw.len() == n && out.d_pre.len() == n && out.d_log_std_raw.len() == n);
    for i in 0..n {
        let a = action[i];
        let d_pre = d_action[i] * (1.0 - a * a) + a * (d_log_prob * 2.0);
        out.d_pre[i] = d_pre;
        let inside = (LOG_STD_MIN..=LOG_STD_MAX).contains(&log_std_raw[i]);
        out.d_log_std_raw[i] = if inside {
            d_pre * std[i] * noise[i] - d_log_prob
        } else {
            0.0
        };
    }
}

/// The inputs of the critics' regression onto the soft Bellman target, one value per row.
pub struct Bellman<'a> {
    /// `Q_i(s, a)` of each online critic, one per row.
    pub q: [&'a [f32]; 2],
    /// `Q'_i(s', a')` of each target critic at the sampled next action `a' ~ pi(s')`.
    pub q_next_target: [&'a [f32]; 2],
    /// `log pi(a' | s')` of that next action.
    pub log_prob_next: &'a [f32],
    /// The step's reward `r`.
    pub reward: &'a [f32],
    /// 1.0 where `s'` is terminal (no bootstrap), else 0.0.
    pub done: &'a [f32],
    /// This update's temperature `exp(log_alpha)`.
    pub alpha: f32,
    /// The discount (`gamma`, 0.99 by default).
    pub gamma: f32,
}

/// `y = r + gamma (1 - d) (min_i Q'_i - alpha log pi')`; writes each critic's error `Q_i - y`
/// and its loss gradient `d_scale (Q_i - y)`.
pub fn twin_td_errors(
    b: &Bellman<'_>,
    d_scale: f32,
    errors: [&mut [f32]; 2],
    d_q: [&mut [f32]; 2],
) {
    let n = b.reward.len();
    let [e0, e1] = errors;
    let [d0, d1] = d_q;
    for s in [
        b.q[0],
        b.q[1],
        b.q_next_target[0],
        b.q_next_target[1],
        b.log_prob_next,
        b.done,
    ] {
        assert_eq!(s.len(), n);
    }
    assert!(e0.len() == n && e1.len() == n && d0.len() == n && d1.len() == n);
    for i in 0..n {
        let q_next = b.q_next_target[0][i].min(b.q_next_target[1][i]);
        let y = b.reward[i] + (1.0 - b.done[i]) * b.gamma * (q_next - b.alpha * b.log_prob_next[i]);
        e0[i] = b.q[0][i] - y;
        e1[i] = b.q[1][i] - y;
        d0[i] = e0[i] * d_scale;
        d1[i] = e1[i] * d_scale;
    }
}

/// The gradient of `-mean_rows min(Q_0, Q_1)` with respect to each critic's output (`-1/B` on
/// whichever is smaller, ties to the first), and the minimum itself.
pub fn min_q_gradient(q: [&[f32]; 2], d_q: [&mut [f32]; 2], q_min: &mut [f32]) {
    let n = q_min.len();
    let [d0, d1] = d_q;
    assert!(q[0].len() == n && q[1].len() == n && d0.len() == n && d1.len() == n);
    let inv_b = 1.0 / n as f32;
    for i in 0..n {
        let first = q[0][i] <= q[1][i];
        d0[i] = if first { -inv_b } else { 0.0 };
        d1[i] = if first { 0.0 } else { -inv_b };
        q_min[i] = q[0][i].min(q[1][i]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn randn(shape: &[i64]) -> Tensor {
        Tensor::randn(shape, (Kind::Float, Device::Cpu))
    }

    fn max_abs_diff(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    #[test]
    fn adam_equals_the_tensor_ops_it_replaces() {
        let param = randn(&[1000]);
        let (m, v) = (randn(&[1000]) * 0.1, randn(&[1000]).square() * 0.01);
        let grad = randn(&[1000]);
        let (lr, b1, b2, eps, t) = (3e-4f64, 0.9f64, 0.999f64, 1e-8f64, 7);
        let (bc1, bc2_sqrt) = (1.0 - b1.powi(t), (1.0 - b2.powi(t)).sqrt());
        // PyTorch's Adam as tensor ops.
        let want_m = m.lerp(&grad, 1.0 - b1);
        let want_v = v.lerp(&grad.square(), 1.0 - b2);
        let want_p = &param - (&want_m / (want_v.sqrt() / bc2_sqrt + eps)) * (lr / bc1);
        let k = AdamStep {
            one_minus_beta1: (1.0 - b1) as f32,
            one_minus_beta2: (1.0 - b2) as f32,
            step_size: (lr / bc1) as f32,
            bias_correction2_sqrt: bc2_sqrt as f32,
            eps: eps as f32,
        };
        // SAFETY: four distinct fresh CPU tensors.
        unsafe {
            adam(
                slice_mut(&param),
                slice(&grad),
                slice_mut(&m),
                slice_mut(&v),
                &k,
            )
        };
        assert!(max_abs_diff(&m, &want_m) < 1e-6);
        assert!(max_abs_diff(&v, &want_v) < 1e-7);
        assert!(max_abs_diff(&param, &want_p) < 1e-6);
    }

    #[test]
    fn relu_backward_equals_threshold_backward() {
        let h = randn(&[64, 32]).relu();
        let d = randn(&[64, 32]);
        let want = h.threshold_backward(&d, 0.0);
        // SAFETY: distinct CPU tensors.
        unsafe { relu_backward_in_place(slice_mut(&d), slice(&h)) };
        assert_eq!(max_abs_diff(&d, &want), 0.0);
    }

    #[test]
    fn squashed_gaussian_and_its_backward_equal_autograd() {
        let rows = 300;
        let mean = randn(&[rows, 2]);
        // Spread past both clamp bounds, so the clamp's mask matters.
        let raw = randn(&[rows, 2]) * 3.0 - 1.0;
        let noise = randn(&[rows, 2]);
        let (std, action, log_prob) = (output(&[rows, 2]), output(&[rows, 2]), output(&[rows, 1]));
        // SAFETY: fresh distinct CPU tensors.
        unsafe {
            let out = SquashedSample {
                std: slice_mut(&std),
                action: slice_mut(&action),
                log_prob: slice_mut(&log_prob),
            };
            squashed_gaussian(2, slice(&mean), slice(&raw), slice(&noise), out);
        }
        let mean_v = mean.set_requires_grad(true);
        let raw_v = raw.set_requires_grad(true);
        let log_std = raw_v.clamp(LOG_STD_MIN as f64, LOG_STD_MAX as f64);
        let pre = mean_v.addcmul(&log_std.exp(), &noise);
        let want_action = pre.tanh();
        let want_log_prob = crate::nets::squashed_log_prob(&noise, &log_std, &pre);
        assert!(max_abs_diff(&action, &want_action) < 1e-6);
        assert!(max_abs_diff(&std, &log_std.exp()) < 1e-6);
        assert!(max_abs_diff(&log_prob, &want_log_prob) < 1e-4);
        // A loss with both kinds of gradient: sum(w * a) + c * sum(log pi).
        let w = randn(&[rows, 2]);
        let c = 0.37f32;
        let loss = (&want_action * &w).sum(Kind::Float) + want_log_prob.sum(Kind::Float) * c as f64;
        let grads = Tensor::run_backward(&[loss], &[&mean_v, &raw_v], false, false);
        let (d_pre, d_raw) = (output(&[rows, 2]), output(&[rows, 2]));
        // SAFETY: fresh distinct CPU tensors.
        unsafe {
            squashed_gaussian_backward(
                slice(&w),
                c,
                slice(&action),
                slice(&std),
                slice(&noise),
                slice(&raw),
                SquashedGradient {
                    d_pre: slice_mut(&d_pre),
                    d_log_std_raw: slice_mut(&d_raw),
                },
            );
        }
        assert!(max_abs_diff(&d_pre, &grads[0]) < 1e-4);
        assert!(max_abs_diff(&d_raw, &grads[1]) < 1e-4);
        let clamped = raw
            .gt(LOG_STD_MAX as f64)
            .logical_or(&raw.lt(LOG_STD_MIN as f64));
        let share = clamped
            .to_kind(Kind::Float)
            .mean(Kind::Float)
            .double_value(&[]);
        assert!((0.05..0.95).contains(&share), "clamped share {share}");
    }

    #[test]
    fn td_errors_and_min_q_gradient_equal_the_tensor_ops() {
        let n = 100;
        let col = || randn(&[n, 1]);
        let (q0, q1, t0, t1, lp) = (col(), col(), col(), col(), col());
        let reward = col() * 10.0;
        let done = Tensor::rand([n, 1], (Kind::Float, Device::Cpu))
            .gt(0.7)
            .to_kind(Kind::Float);
        let (alpha, gamma, scale) = (0.2f32, 0.99f32, 2.0 / n as f32);
        let y = &reward + (1.0 - &done) * gamma as f64 * (t0.minimum(&t1) - &lp * alpha as f64);
        let [e0, e1, d0, d1] = std::array::from_fn(|_| output(&[n, 1]));
        // SAFETY: fresh distinct CPU tensors, the inputs only read.
        unsafe {
            let b = Bellman {
                q: [slice(&q0), slice(&q1)],
                q_next_target: [slice(&t0), slice(&t1)],
                log_prob_next: slice(&lp),
                reward: slice(&reward),
                done: slice(&done),
                alpha,
                gamma,
            };
            twin_td_errors(
                &b,
                scale,
                [slice_mut(&e0), slice_mut(&e1)],
                [slice_mut(&d0), slice_mut(&d1)],
            );
        }
        assert!(max_abs_diff(&e0, &(&q0 - &y)) < 1e-5);
        assert!(max_abs_diff(&e1, &(&q1 - &y)) < 1e-5);
        assert!(max_abs_diff(&d1, &((&q1 - &y) * scale as f64)) < 1e-6);
        let [g0, g1, q_min] = std::array::from_fn(|_| output(&[n, 1]));
        // SAFETY: as above.
        unsafe {
            min_q_gradient(
                [slice(&q0), slice(&q1)],
                [slice_mut(&g0), slice_mut(&g1)],
                slice_mut(&q_min),
            );
        }
        let first = q0.le_tensor(&q1).to_kind(Kind::Float) * -(1.0 / n as f64);
        let second = -(&first) - 1.0 / n as f64;
        assert!(max_abs_diff(&g0, &first) < 1e-9);
        assert!(max_abs_diff(&g1, &second) < 1e-7);
        assert_eq!(max_abs_diff(&q_min, &q0.minimum(&q1)), 0.0);
    }

    #[test]
    #[should_panic(expected = "overlap")]
    fn overlapping_tensors_are_refused() {
        let t = randn(&[10]);
        assert_disjoint(&[&t, &t.narrow(0, 5, 5)]);
    }
}
