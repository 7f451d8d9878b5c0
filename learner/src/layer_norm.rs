//! Layer normalisation (Ba et al. 2016) for the critics' hidden layers, forward and backward
//! written out for SAC's hand-written passes ([`crate::sac_grad`]); TD3 and the tests' oracle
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

use tch::{Kind, Tensor};

/// PyTorch's default epsilon of `nn.LayerNorm`.
pub const EPS: f64 = 1e-5;

/// What the backward pass needs from the forward pass.
#[derive(Debug)]
pub struct NormCache {
    /// `[B, G, H]`
    xhat: Tensor,
    /// `1 / sqrt(var + eps)`, `[B, G, 1]`.
    inv_std: Tensor,
}

impl NormCache {
    /// Rows `start..start + len` (views).
    pub fn rows(&self, start: i64, len: i64) -> NormCache {
        NormCache {
            xhat: self.xhat.narrow(0, start, len),
            inv_std: self.inv_std.narrow(0, start, len),
        }
    }
}

/// Normalises each of the `G` groups of `H` units of `z` `[B, G * H]` on its own, then scales
/// and shifts them by `gain` and `shift` (`[G, H]`). Returns `[B, G * H]` and the cache.
pub fn forward(z: &Tensor, gain: &Tensor, shift: &Tensor) -> (Tensor, NormCache) {
    let (rows, groups, units) = shape(z, gain);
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
                        "{want} vs {}",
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
            assert!(close(&cols(&dz), &grads[0]), "dz, group {group}");
            assert!(close(&d_gain.get(group), &grads[1]), "dgain, group {group}");
            assert!(
                close(&d_shift.get(group), &grads[2]),
                "dshift, group {group}"
            );
        }
    }
}
