//! The actor network's flat weight layout and a libtorch-free forward pass over it.
//!
//! The learner owns the network in libtorch; actors only need its forward pass, a few
//! matrix-vector products, and must not link libtorch. The learner therefore flattens the
//! actor into one `f32` slice in the order below and broadcasts it; [`ActorNetwork`] reads the
//! slice back and evaluates it with nalgebra.
//!
//! Layout 1 (`ActorLayout::v1()`): `obs -> Linear(24, 256) -> ReLU -> Linear(256, 256) -> ReLU`,
//! then two heads `mean = Linear(256, 2)` and `log_std = Linear(256, 2)`. Each `Linear` is stored
//! as libtorch stores it, weight `[out, in]` row-major followed by its bias `[out]`, in the order
//! fc1, fc2, mean, log_std. The action is `tanh(mean)` (deterministic) or
//! `tanh(mean + exp(clamp(log_std, -20, 2)) * noise)` with standard-normal `noise`
//! (stochastic, SAC's squashed Gaussian). TD3's deterministic actor uses the same layout with a
//! zero log_std head.

use nalgebra::{DMatrixView, DVector, DVectorView};

use crate::{ACT_DIM, HIDDEN, OBS_DIM};

/// Lower clamp of the log standard deviation (as Stable-Baselines3 and CleanRL).
pub const LOG_STD_MIN: f32 = -20.0;
/// Upper clamp of the log standard deviation.
pub const LOG_STD_MAX: f32 = 2.0;

/// Shape of a flat actor network.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ActorLayout {
    /// Identifies this layout on the wire (see [`crate::WeightsHeader`]).
    pub layout_id: u32,
    /// Input width of fc1: the observation length.
    pub obs_dim: usize,
    /// Width of both hidden layers (fc1's outputs, fc2's inputs and outputs).
    pub hidden: usize,
    /// Output width of each head (mean and log_std): the action length.
    pub act_dim: usize,
}

/// One `Linear` layer's place in the flat slice.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinearSlot {
    /// Offset of the weight (`[out, in]`, row-major).
    pub weight: usize,
    /// Offset of the bias (`[out]`).
    pub bias: usize,
    /// The layer's input width (the weight's columns).
    pub inputs: usize,
    /// The layer's output width (the weight's rows and the bias's length).
    pub outputs: usize,
}

impl LinearSlot {
    fn after(offset: usize, inputs: usize, outputs: usize) -> Self {
        Self {
            weight: offset,
            bias: offset + inputs * outputs,
            inputs,
            outputs,
        }
    }

    /// First offset past this layer.
    pub fn end(&self) -> usize {
        self.bias + self.outputs
    }
}

impl ActorLayout {
    /// The layout every process of this version uses.
    pub const fn v1() -> Self {
        Self {
            layout_id: 1,
            obs_dim: OBS_DIM,
            hidden: HIDDEN,
            act_dim: ACT_DIM,
        }
    }

    /// The four layers in storage order: fc1, fc2, mean head, log_std head.
    pub fn slots(&self) -> [LinearSlot; 4] {
        let fc1 = LinearSlot::after(0, self.obs_dim, self.hidden);
        let fc2 = LinearSlot::after(fc1.end(), self.hidden, self.hidden);
        let mean = LinearSlot::after(fc2.end(), self.hidden, self.act_dim);
        let log_std = LinearSlot::after(mean.end(), self.hidden, self.act_dim);
        [fc1, fc2, mean, log_std]
    }

    /// Total number of `f32` values.
    pub fn param_count(&self) -> usize {
        self.slots()[3].end()
    }
}

/// Why a weight slice cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WeightsError {
    /// The weights name a layout this build cannot evaluate: the learner (or the file) comes
    /// from another version.
    #[error(
        "policy layout {found} is not supported by this build (expects {expected}): rebuild the actors and the learner from the same version"
    )]
    UnknownLayout {
        /// The layout id the weights carry.
        found: u32,
        /// The one layout this build knows ([`ActorLayout::v1`]'s id).
        expected: u32,
    },
    /// The slice does not hold exactly as many values as its layout needs (for a policy
    /// file: as its header announces, i.e. the file is truncated or padded).
    #[error("policy weights have {found} values, layout {layout} needs {expected}")]
    WrongLength {
        /// The layout id the weights carry.
        layout: u32,
        /// Values present.
        found: usize,
        /// Values needed.
        expected: usize,
    },
    /// A NaN or an infinity among the weights: the network would act with NaNs.
    #[error("policy weights contain a non-finite value at index {index}")]
    NonFinite {
        /// Position of the first non-finite value in the flat slice.
        index: usize,
    },
}

/// The actor network evaluated with nalgebra from a flat weight slice.
#[derive(Debug, Clone)]
pub struct ActorNetwork {
    layout: ActorLayout,
    params: Vec<f32>,
    // Scratch activations, reused so a forward pass does not allocate.
    h1: DVector<f32>,
    h2: DVector<f32>,
}

impl ActorNetwork {
    /// Takes a copy of `params` after checking it against `layout_id` and `layout`.
    pub fn from_flat(layout_id: u32, params: &[f32]) -> Result<Self, WeightsError> {
        let layout = ActorLayout::v1();
        if layout_id != layout.layout_id {
            return Err(WeightsError::UnknownLayout {
                found: layout_id,
                expected: layout.layout_id,
            });
        }
        if params.len() != layout.param_count() {
            return Err(WeightsError::WrongLength {
                layout: layout_id,
                found: params.len(),
                expected: layout.param_count(),
            });
        }
        if let Some(index) = params.iter().position(|v| !v.is_finite()) {
            return Err(WeightsError::NonFinite { index });
        }
        Ok(Self {
            layout,
            params: params.to_vec(),
            h1: DVector::zeros(layout.hidden),
            h2: DVector::zeros(layout.hidden),
        })
    }

    /// A network of all zeros: a policy that stands still (deterministic) or explores with unit
    /// standard deviation (stochastic). Actors use it until the first broadcast arrives.
    pub fn zeros() -> Self {
        let layout = ActorLayout::v1();
        Self::from_flat(layout.layout_id, &vec![0.0; layout.param_count()])
            .expect("zero weights are valid")
    }

    /// The flat weights.
    pub fn params(&self) -> &[f32] {
        &self.params
    }

    /// Mean and log standard deviation (clamped) of the pre-squash Gaussian.
    pub fn gaussian(&mut self, observation: &[f32; OBS_DIM]) -> ([f32; ACT_DIM], [f32; ACT_DIM]) {
        let [fc1, fc2, mean_slot, log_std_slot] = self.layout.slots();
        let x = DVectorView::from_slice(observation, OBS_DIM);
        linear_relu(&self.params, fc1, &x, &mut self.h1);
        let h1 = self
            .h1
            .as_view::<nalgebra::Dyn, nalgebra::U1, nalgebra::U1, nalgebra::Dyn>();
        linear_relu(&self.params, fc2, &h1, &mut self.h2);
        let mut mean = [0.0; ACT_DIM];
        let mut log_std = [0.0; ACT_DIM];
        head(&self.params, mean_slot, &self.h2, &mut mean);
        head(&self.params, log_std_slot, &self.h2, &mut log_std);
        for v in &mut log_std {
            *v = v.clamp(LOG_STD_MIN, LOG_STD_MAX);
        }
        (mean, log_std)
    }

    /// The deterministic action `tanh(mean)`, in [-1, 1]^2 (used for evaluation).
    pub fn act_deterministic(&mut self, observation: &[f32; OBS_DIM]) -> [f32; ACT_DIM] {
        let (mean, _) = self.gaussian(observation);
        mean.map(f32::tanh)
    }

    /// A squashed-Gaussian sample `tanh(mean + std * noise)` for standard-normal `noise`
    /// (the caller owns the random source, so runs stay reproducible).
    pub fn act_stochastic(
        &mut self,
        observation: &[f32; OBS_DIM],
        noise: [f32; ACT_DIM],
    ) -> [f32; ACT_DIM] {
        let (mean, log_std) = self.gaussian(observation);
        std::array::from_fn(|i| (mean[i] + log_std[i].exp() * noise[i]).tanh())
    }
}

/// `out = relu(W x + b)` for the layer in `slot`.
fn linear_relu(params: &[f32], slot: LinearSlot, x: &DVectorView<f32>, out: &mut DVector<f32>) {
    // libtorch's row-major [out, in] weight is nalgebra's column-major [in, out], i.e. W^T.
    let w_t = DMatrixView::from_slice(&params[slot.weight..slot.bias], slot.inputs, slot.outputs);
    let bias = DVectorView::from_slice(&params[slot.bias..slot.end()], slot.outputs);
    w_t.tr_mul_to(x, out);
    *out += bias;
    out.apply(|v| *v = v.max(0.0));
}

fn head(params: &[f32], slot: LinearSlot, x: &DVector<f32>, out: &mut [f32; ACT_DIM]) {
    for (o, value) in out.iter_mut().enumerate() {
        let row = &params[slot.weight + o * slot.inputs..slot.weight + (o + 1) * slot.inputs];
        *value = params[slot.bias + o] + row.iter().zip(x.iter()).map(|(w, h)| w * h).sum::<f32>();
    }
}
