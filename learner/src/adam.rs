//! Adam (Kingma & Ba 2015) on one flat parameter tensor, written out so that its moments and
//! step count can be checkpointed: tch's `nn::Optimizer` does not expose its state. The update
//! is PyTorch's `torch.optim.Adam` (no weight decay, no amsgrad), op for op.

use tch::Tensor;

#[derive(Debug)]
pub struct Adam {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Steps taken (drives the bias corrections).
    pub step: u64,
    /// First moment (running mean of gradients).
    pub m: Tensor,
    /// Second moment (running mean of squared gradients).
    pub v: Tensor,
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
        }
    }

    /// One step: `param -= lr / bc1 * m / (sqrt(v) / sqrt(bc2) + eps)`.
    pub fn step(&mut self, param: &Tensor, grad: &Tensor) {
        tch::no_grad(|| {
            self.step += 1;
            let t = self.step as i32;
            let _ = self.m.lerp_(grad, 1.0 - self.beta1);
            let _ = self.v.g_mul_scalar_(self.beta2);
            let _ = self.v.addcmul_(&(grad * (1.0 - self.beta2)), grad);
            let bc1 = 1.0 - self.beta1.powi(t);
            let bc2_sqrt = (1.0 - self.beta2.powi(t)).sqrt();
            let denom = self.v.sqrt() / bc2_sqrt + self.eps;
            let _ = param
                .shallow_clone()
                .addcdiv_(&(&self.m * (-self.lr / bc1)), &denom);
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
        assert!(diff < 1e-5, "max difference {diff}");
        assert_eq!(adam.step, 30);
    }
}
