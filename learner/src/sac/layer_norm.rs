//! Layer normalisation (Ba et al. 2016) for the critics' hidden layers, forward and backward
//! written out for SAC's hand-written passes ([`super::grad`]); TD3 and the tests' oracle
//! use libtorch's own `layer_norm` through autograd ([`crate::nets`]).
//!
//! Why in the critics: RLPD (Ball et al., ICML 2023) found that LayerNorm after each hidden
//! layer keeps the critic's values of actions far from the data bounded, which is what lets
//! an off-policy learner train on demonstrations without the Q extrapolation that otherwise
//! diverges. Placement as RLPD's: `dense -> layer norm -> relu`.
//!
//! Per row and group of `H` units: `xhat = (z - mean) / sqrt(var + eps)` (the biased variance,
//! as PyTorch), `n = gain * xhat + shift`, with a learned gain and shift per unit (initialised
//! to 1 and 0, PyTorch's `elementwise_affine`). Backward, with `g = dn * gain`:
//! `dz = (g - mean(g) - xhat * mean(g * xhat)) / sqrt(var + eps)`, `dgain = sum_rows dn * xhat`,
//! `dshift = sum_rows dn`.
//!
//! On the CPU both passes run as one loop over each row's groups ([`crate::cpu_kernels`]'s reasons:
//! the ten-odd libtorch ops per pass on `[256, 512]` tensors made LayerNorm critics cost SAC a
//! quarter of its update rate); the tensor expressions stay for other devices, and the tests
//! check both paths against libtorch's own `layer_norm` under autograd.

use tch::{Kind, Tensor};

use crate::cpu_kernels;

pub use crate::nets::LAYER_NORM_EPS as EPS;

/// What the backward pass needs from the forward pass.
#[derive(Debug)]
pub struct NormCache {
    /// `[B, G, H]`
    xhat: Tensor,
    /// `1 / sqrt(var + eps)`, `[B, G, 1]`.
    inv_std: Tensor,
}

/// Normalises each of the `G` groups of `H` units of `z` `[B, G * H]` on its own, then scales
/// and shifts them by `gain` and `shift` (`[G, H]`). Returns `[B, G * H]` and the cache.
pub fn forward(z: &Tensor, gain: &Tensor, shift: &Tensor) -> (Tensor, NormCache) {
    let (rows, groups, units) = shape(z, gain);
    if cpu_kernels::usable(&[z, gain, shift]) {
        let n = cpu_kernels::output(&[rows, groups * units]);
        let xhat = cpu_kernels::output(&[rows, groups, units]);
        let inv_std = cpu_kernels::output(&[rows, groups, 1]);
        // SAFETY: the inputs pass `usable` and are only read; the outputs are fresh.
        unsafe {
            let (z, gain, shift) = (
                cpu_kernels::slice(z),
                cpu_kernels::slice(gain),
                cpu_kernels::slice(shift),
            );
            let out = (cpu_kernels::slice_mut(&n), cpu_kernels::slice_mut(&xhat));
            forward_rows(
                z,
                gain,
                shift,
                units as usize,
                out,
                cpu_kernels::slice_mut(&inv_std),
            );
        }
        return (n, NormCache { xhat, inv_std });
    }
    let z = z.view([rows, groups, units]);
    let mean = z.mean_dim(-1, true, Kind::Float);
    let centred = z - mean;
    let var = centred.square().mean_dim(-1, true, Kind::Float);
    let inv_std = (var + EPS).rsqrt();
    let xhat = centred * &inv_std;
    let n = &xhat * gain + shift;
    (n.view([rows, groups * units]), NormCache { xhat, inv_std })
}

/// The gradient with respect to `z` for the output gradient `dn` `[B, G * H]`; writes the
/// gain's and shift's gradients (`[G, H]`) into `grads` when given.
pub fn backward(
    cache: &NormCache,
    dn: &Tensor,
    gain: &Tensor,
    grads: Option<(&Tensor, &Tensor)>,
) -> Tensor {
    let (rows, groups, units) = (
        cache.xhat.size()[0],
        cache.xhat.size()[1],
        cache.xhat.size()[2],
    );
    if cpu_kernels::usable(&[&cache.xhat, &cache.inv_std, dn, gain])
        && grads.is_none_or(|(g, s)| cpu_kernels::usable(&[g, s]))
    {
        let dz = cpu_kernels::output(&[rows, groups * units]);
        if let Some((g, s)) = grads {
            cpu_kernels::assert_disjoint(&[g, s]);
        }
        // SAFETY: the inputs pass `usable` and are only read; `dz` is fresh and the two
        // gradient views are disjoint slots of the gradient tensor.
        unsafe {
            let grads = grads.map(|(g, s)| (cpu_kernels::slice_mut(g), cpu_kernels::slice_mut(s)));
            backward_rows(
                cpu_kernels::slice(dn),
                cpu_kernels::slice(&cache.xhat),
                cpu_kernels::slice(&cache.inv_std),
                cpu_kernels::slice(gain),
                units as usize,
                cpu_kernels::slice_mut(&dz),
                grads,
            );
        }
        return dz;
    }
    let dn = dn.view([rows, groups, units]);
    if let Some((d_gain, d_shift)) = grads {
        d_gain
            .shallow_clone()
            .copy_(&(&dn * &cache.xhat).sum_dim_intlist(0, false, Kind::Float));
        d_shift
            .shallow_clone()
            .copy_(&dn.sum_dim_intlist(0, false, Kind::Float));
    }
    let g = dn * gain;
    let mean_g = g.mean_dim(-1, true, Kind::Float);
    let mean_gx = (&g * &cache.xhat).mean_dim(-1, true, Kind::Float);
    let dz = (g - mean_g - &cache.xhat * mean_gx) * &cache.inv_std;
    dz.view([rows, groups * units])
}

/// The forward pass over row-major `[rows, groups * units]` inputs: `n` and `xhat` like `z`,
/// `inv_std` one per row and group.
fn forward_rows(
    z: &[f32],
    gain: &[f32],
    shift: &[f32],
    units: usize,
    (n, xhat): (&mut [f32], &mut [f32]),
    inv_std: &mut [f32],
) {
    let per_unit = |g: usize| {
        (
            &gain[g * units..(g + 1) * units],
            &shift[g * units..(g + 1) * units],
        )
    };
    let groups_per_row = gain.len() / units;
    let rows = z.chunks_exact(units).zip(n.chunks_exact_mut(units));
    for (i, ((z, n), xhat)) in rows.zip(xhat.chunks_exact_mut(units)).enumerate() {
        let mean = lane_sum(z) / units as f32;
        // Centred values first, then the variance over them: two passes keep it exact enough
        // where z is large against its spread.
        for (x, &v) in xhat.iter_mut().zip(z) {
            *x = v - mean;
        }
        let inv = 1.0 / (lane_dot(xhat, xhat) / units as f32 + EPS as f32).sqrt();
        inv_std[i] = inv;
        let (gain, shift) = per_unit(i % groups_per_row);
        for (((x, o), &g), &s) in xhat.iter_mut().zip(n.iter_mut()).zip(gain).zip(shift) {
            *x *= inv;
            *o = *x * g + s;
        }
    }
}

/// The backward pass over row-major `[rows, groups * units]` inputs; the gain's and shift's
/// gradients (`groups * units` each) are summed over the rows when given.
fn backward_rows(
    dn: &[f32],
    xhat: &[f32],
    inv_std: &[f32],
    gain: &[f32],
    units: usize,
    dz: &mut [f32],
    mut grads: Option<(&mut [f32], &mut [f32])>,
) {
    let groups_per_row = gain.len() / units;
    if let Some((d_gain, d_shift)) = grads.as_mut() {
        d_gain.fill(0.0);
        d_shift.fill(0.0);
    }
    let rows = dn.chunks_exact(units).zip(xhat.chunks_exact(units));
    for (i, ((dn, x), dz)) in rows.zip(dz.chunks_exact_mut(units)).enumerate() {
        let g = (i % groups_per_row) * units;
        let gain = &gain[g..g + units];
        // dz first holds dn * gain, the gradient with respect to xhat.
        for ((d, &a), &b) in dz.iter_mut().zip(dn).zip(gain) {
            *d = a * b;
        }
        let mean_g = lane_sum(dz) / units as f32;
        let mean_gx = lane_dot(dz, x) / units as f32;
        let inv = inv_std[i];
        for (d, &x) in dz.iter_mut().zip(x) {
            *d = (*d - mean_g - x * mean_gx) * inv;
        }
        if let Some((d_gain, d_shift)) = grads.as_mut() {
            let (d_gain, d_shift) = (&mut d_gain[g..g + units], &mut d_shift[g..g + units]);
            for (((dg, ds), &a), &x) in d_gain.iter_mut().zip(d_shift.iter_mut()).zip(dn).zip(x) {
                *dg += a * x;
                *ds += a;
            }
        }
    }
}

/// `sum(v)` in eight interleaved partial sums: the compiler keeps float additions in order, so
/// one accumulator is one add per cycle at best, where eight fill a vector register.
fn lane_sum(v: &[f32]) -> f32 {
    let mut lanes = [0.0f32; 8];
    let mut chunks = v.chunks_exact(8);
    for c in &mut chunks {
        for (l, x) in lanes.iter_mut().zip(c) {
            *l += x;
        }
    }
    lanes.iter().sum::<f32>() + chunks.remainder().iter().sum::<f32>()
}

/// `sum(a * b)`, as [`lane_sum`].
fn lane_dot(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0.0f32; 8];
    let (mut ca, mut cb) = (a.chunks_exact(8), b.chunks_exact(8));
    for (x, y) in (&mut ca).zip(&mut cb) {
        for ((l, x), y) in lanes.iter_mut().zip(x).zip(y) {
            *l += x * y;
        }
    }
    let rest: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    lanes.iter().sum::<f32>() + rest
}

fn shape(z: &Tensor, gain: &Tensor) -> (i64, i64, i64) {
    let (g, h) = (gain.size()[0], gain.size()[1]);
    let size = z.size();
    assert_eq!(size[1], g * h, "layer norm over {g} groups of {h} units");
    (size[0], g, h)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn inputs() -> (Tensor, Tensor, Tensor) {
        let opts = (Kind::Float, Device::Cpu);
        let z = Tensor::randn([7, 2 * 5], opts) * 3.0 + 1.0;
        let gain = Tensor::randn([2, 5], opts) + 1.0;
        let shift = Tensor::randn([2, 5], opts);
        (z, gain, shift)
    }

    /// The forward pass against a computation by hand in f64, group by group.
    #[test]
    fn forward_normalises_each_group_by_hand() {
        crate::cpu_kernels::on_both_paths(forward_by_hand);
    }

    fn forward_by_hand(path: &str) {
        tch::manual_seed(1);
        let (z, gain, shift) = inputs();
        let (n, _) = forward(&z, &gain, &shift);
        let z: Vec<f32> = Vec::try_from(z.view([-1])).unwrap();
        let gain: Vec<f32> = Vec::try_from(gain.view([-1])).unwrap();
        let shift: Vec<f32> = Vec::try_from(shift.view([-1])).unwrap();
        let n: Vec<f32> = Vec::try_from(n.view([-1])).unwrap();
        for row in 0..7 {
            for group in 0..2 {
                let at = |u: usize| row * 10 + group * 5 + u;
                let values: Vec<f64> = (0..5).map(|u| f64::from(z[at(u)])).collect();
                let mean = values.iter().sum::<f64>() / 5.0;
                let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 5.0;
                for u in 0..5 {
                    let xhat = (values[u] - mean) / (var + EPS).sqrt();
                    let want =
                        f64::from(gain[group * 5 + u]) * xhat + f64::from(shift[group * 5 + u]);
                    assert!(
                        (want - f64::from(n[at(u)])).abs() < 1e-5,
                        "{path}: {want} vs {}",
                        n[at(u)]
                    );
                }
            }
        }
    }

    /// Forward and every gradient against libtorch's `layer_norm` under autograd, one group
    /// at a time (it normalises the last dimension with one gain and shift).
    #[test]
    fn forward_and_gradients_equal_libtorch_autograd() {
        crate::cpu_kernels::on_both_paths(equal_libtorch_autograd);
    }

    fn equal_libtorch_autograd(path: &str) {
        tch::manual_seed(2);
        let (z, gain, shift) = inputs();
        let dn = Tensor::randn([7, 10], (Kind::Float, Device::Cpu));
        let (n, cache) = forward(&z, &gain, &shift);
        let (d_gain, d_shift) = (gain.zeros_like(), shift.zeros_like());
        let dz = backward(&cache, &dn, &gain, Some((&d_gain, &d_shift)));
        for group in 0..2i64 {
            let cols = |t: &Tensor| t.narrow(1, group * 5, 5);
            let z_g = cols(&z).detach().set_requires_grad(true);
            let gain_g = gain.get(group).detach().set_requires_grad(true);
            let shift_g = shift.get(group).detach().set_requires_grad(true);
            let want = z_g.layer_norm([5], Some(&gain_g), Some(&shift_g), EPS, false);
            assert!((cols(&n) - &want).abs().max().double_value(&[]) < 1e-5);
            let loss = (&want * cols(&dn)).sum(Kind::Float);
            let grads = Tensor::run_backward(&[&loss], &[&z_g, &gain_g, &shift_g], false, false);
            let close = |got: &Tensor, want: &Tensor| {
                let scale = want.abs().max().double_value(&[]);
                (got - want).abs().max().double_value(&[]) / scale < 1e-5
            };
            assert!(close(&cols(&dz), &grads[0]), "{path}: dz, group {group}");
            assert!(
                close(&d_gain.get(group), &grads[1]),
                "{path}: dgain, group {group}"
            );
            assert!(
                close(&d_shift.get(group), &grads[2]),
                "{path}: dshift, group {group}"
            );
        }
    }
}
