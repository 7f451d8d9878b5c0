//! Adam (Kingma & Ba 2015) on one flat parameter tensor, written out so that its moments and
//! step count can be checkpointed: tch's `nn::Optimizer` does not expose its state. The update
//! is PyTorch's `torch.optim.Adam` (no weight decay, no amsgrad), op for op.

use tch::Tensor;

use crate::cpu_kernels;

/// Adam's state for one flat parameter tensor. A checkpoint stores the moments and the step
/// (`<prefix>.m`, `.v`, `.step`, see [`crate::agent::save_adam`]); the hyperparameters come from
/// the configuration again.
#[derive(Debug)]
pub struct Adam {
    /// Step size: the configuration's `actor_lr`, `critic_lr` or `[sac] alpha_lr` (3e-4 by
    /// default).
    pub lr: f64,
    /// Decay of the first moment, 0.9 (PyTorch's default).
    pub beta1: f64,
    /// Decay of the second moment, 0.999 (PyTorch's default).
    pub beta2: f64,
    /// Added to the bias-corrected `sqrt(v)` in the denominator, 1e-8 (PyTorch's default).
    pub eps: f64,
    /// Steps taken (drives the bias corrections).
    pub step: u64,
    /// First moment (running mean of gradients).
    pub m: Tensor,
    /// Second moment (running mean of squared gradients).
    pub v: Tensor,
    /// Scratch for the step's denominator, kept so a step allocates only `grad^2`.
    denom: Tensor,
}

impl Adam {
    /// PyTorch's defaults: betas (0.9, 0.999), eps 1e-8.
    pub fn new(param: &Tensor, lr: f64) -> Self {
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            step: 0,
            m: param.detach().zeros_like(),
            v: param.detach().zeros_like(),
            denom: param.detach().zeros_like(),
        }
    }

    /// One step: `param -= lr / bc1 * m / (sqrt(v) / sqrt(bc2) + eps)`; one pass over host
    /// memory on the CPU ([`cpu_kernels::adam`]), elsewhere tensor ops with both sides of the
    /// division scaled by `-bc1 / lr` so the last is one in-place `addcdiv_`.
    pub fn step(&mut self, param: &Tensor, grad: &Tensor) {
        tch::no_grad(|| {
            self.step += 1;
            let t = self.step as i32;
            let bc1 = 1.0 - self.beta1.powi(t);
            let bc2_sqrt = (1.0 - self.beta2.powi(t)).sqrt();
            let tensors = [param, grad, &self.m, &self.v];
            if cpu_kernels::usable(&tensors) && tensors.iter().all(|t| t.numel() == param.numel()) {
                cpu_kernels::assert_disjoint(&tensors);
                let k = cpu_kernels::AdamStep {
                    one_minus_beta1: (1.0 - self.beta1) as f32,
                    one_minus_beta2: (1.0 - self.beta2) as f32,
                    step_size: (self.lr / bc1) as f32,
                    bias_correction2_sqrt: bc2_sqrt as f32,
                    eps: self.eps as f32,
                };
                // SAFETY: all four pass `usable` and are pairwise disjoint (checked above).
                unsafe {
                    let (m, v) = (
                        cpu_kernels::slice_mut(&self.m),
                        cpu_kernels::slice_mut(&self.v),
                    );
                    cpu_kernels::adam(
                        cpu_kernels::slice_mut(param),
                        cpu_kernels::slice(grad),
                        m,
                        v,
                        &k,
                    );
                }
                return;
            }
            let _ = self.m.lerp_(grad, 1.0 - self.beta1);
            let _ = self.v.lerp_(&grad.square(), 1.0 - self.beta2);
            let scale = -bc1 / self.lr;
            // sqrt of the smallest normal float rather than of an exact 0 (a weight that never
            // received gradient): the result differs by 1e-19, MKL's sqrt took ~10x longer on
            // vectors with zeros.
            let _ = self
                .v
                .add_scalar_out(&self.denom, f32::MIN_POSITIVE as f64)
                .sqrt_();
            let _ = self.denom.g_mul_scalar_(scale / bc2_sqrt);
            let _ = self.denom.g_add_scalar_(scale * self.eps);
            let _ = param.shallow_clone().addcdiv_(&self.m, &self.denom);
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn::OptimizerConfig;
    use tch::{Device, Kind, nn};

    /// libtorch's own Adam is the independent reference.
    #[test]
    fn matches_libtorch_adam_over_many_steps() {
        crate::cpu_kernels::on_both_paths(matches_libtorch_adam);
    }

    fn matches_libtorch_adam(path: &str) {
        let vs = nn::VarStore::new(Device::Cpu);
        let reference = vs.root().var("w", &[50], nn::Init::Const(0.0));
        tch::no_grad(|| {
            reference
                .shallow_clone()
                .copy_(&Tensor::randn([50], (Kind::Float, Device::Cpu)))
        });
        let mut opt = nn::Adam::default().build(&vs, 1e-2).unwrap();
        let ours = reference.detach().copy().set_requires_grad(true);
        let mut adam = Adam::new(&ours, 1e-2);
        for i in 0..30 {
            // A loss whose gradient changes sign and scale, so both moments matter.
            let target = Tensor::randn([50], (Kind::Float, Device::Cpu)) * (1 + i % 3);
            let loss = (&reference - &target).pow_tensor_scalar(4).sum(Kind::Float);
            opt.zero_grad();
            loss.backward();
            opt.step();
            let loss = (&ours - &target).pow_tensor_scalar(4).sum(Kind::Float);
            let grad = Tensor::run_backward(&[loss], &[&ours], false, false).remove(0);
            adam.step(&ours, &grad);
        }
        let diff = (&reference - &ours).abs().max().double_value(&[]);
        assert!(diff < 1e-5, "{path}: max difference {diff}");
        assert_eq!(adam.step, 30);
    }
}
