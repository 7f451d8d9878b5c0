//! What the three algorithms have in common: a batch on the device, one update step, the actor
//! to broadcast, and a named state for checkpoints.

use std::collections::HashMap;

use rand::Rng;
use rand_chacha::ChaCha12Rng;
use rand_distr::StandardNormal;
use shm_types::{ACT_DIM, OBS_DIM};
use tch::{Device, Kind, Tensor};

use crate::adam::Adam;
use crate::config::Algorithm;
use crate::nets::Actor;
use crate::replay::{Batch, Replay};

/// A sampled batch as tensors on the learner's device.
#[derive(Debug)]
pub struct TensorBatch {
    /// `[B, OBS_DIM]`: the state `s` the action was taken in.
    pub observation: Tensor,
    /// `[B, ACT_DIM]`: the executed action `a` (the MPC's or the policy's), in [-1, 1].
    pub action: Tensor,
    /// `[B, 1]`
    pub reward: Tensor,
    /// `[B, OBS_DIM]`: the state `s'` after the step, bootstrapped from unless `done`.
    pub next_observation: Tensor,
    /// `[B, 1]`, 1.0 where terminal.
    pub done: Tensor,
    /// `[B, 1]`, 1.0 where the MPC chose the action.
    pub mpc: Tensor,
}

impl TensorBatch {
    /// Copies a host batch of `b.size` rows into `[B, columns]` float32 tensors on `device`.
    pub fn from_host(b: &Batch, device: Device) -> Self {
        let n = b.size as i64;
        let t = |v: &[f32], cols: usize| {
            Tensor::from_slice(v)
                .view([n, cols as i64])
                .to_device(device)
        };
        Self {
            observation: t(&b.observation, OBS_DIM),
            action: t(&b.action, ACT_DIM),
            reward: t(&b.reward, 1),
            next_observation: t(&b.next_observation, OBS_DIM),
            done: t(&b.done, 1),
            mpc: t(&b.mpc, 1),
        }
    }
}

/// Losses of the latest update (read back lazily: a device sync per status, not per update).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct UpdateStats {
    /// SAC and TD3: `sum_i mean (Q_i(s, a) - y)^2` over both critics; 0 for GPS.
    pub critic_loss: f32,
    /// SAC: `mean (alpha log pi(a~|s) - min_i Q_i(s, a~))`; TD3: `-mean Q_1(s, pi(s))` of its
    /// latest delayed actor update; both plus the behaviour-cloning term when it is on. GPS: the
    /// regression's mean squared error.
    pub actor_loss: f32,
    /// SAC's temperature; 0 for the others.
    pub alpha: f32,
    /// Mean over the batch of the critic's value of the policy's action: the quantity the
    /// actor climbs (SAC: min(Q1, Q2); TD3: Q1). 0 for GPS, which has no critic.
    pub mean_q: f32,
    /// Of the batch's MPC rows, the share the behaviour-cloning term was kept on (the
    /// Q-filter's pass rate; TD3: of its latest actor update); 0 when the term is off or the
    /// batch had no MPC row.
    pub bc_kept_share: f32,
}

/// One learning algorithm.
pub trait Agent {
    /// The algorithm this agent implements (the configuration's `algo`).
    fn algo(&self) -> Algorithm;
    /// One gradient update from `replay`. Returns false when the algorithm had nothing to learn
    /// from (GPS before enough MPC data); the caller still counts the update slot so the rate
    /// limiter never stalls the actors.
    fn update(&mut self, replay: &Replay, rng: &mut ChaCha12Rng, scratch: &mut Batch) -> bool;
    /// The policy that actors run.
    fn actor(&self) -> &Actor;
    /// The losses of the latest update (all 0 before the first). Reading them back waits for the
    /// device, so the learner asks once per status or curve point, not per update.
    fn stats(&self) -> UpdateStats;
    /// Every tensor needed to resume (parameters, targets, optimiser moments and steps).
    fn state(&self) -> Vec<(String, Tensor)>;
    /// Restores what [`Agent::state`] produced; names and shapes must match.
    fn load_state(&mut self, state: &mut HashMap<String, Tensor>) -> Result<(), StateError>;
}

/// Why a saved agent state does not fit this build's agent.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum StateError {
    /// The checkpoint holds no tensor of this name: usually one written by another algorithm.
    #[error("checkpoint lacks tensor {tensor} (written by another algorithm?)")]
    Missing {
        /// The missing tensor's name, e.g. `critic_opt.m`.
        tensor: String,
    },
    /// A tensor's shape differs from the one this build's agent holds: a checkpoint of other
    /// network sizes, or a malformed Adam step (expected `[1]`).
    #[error("checkpoint tensor {tensor} has shape {found:?}, this build expects {expected:?}")]
    Shape {
        /// The tensor's name in the checkpoint.
        tensor: String,
        /// Its shape in the checkpoint.
        found: Vec<i64>,
        /// The shape this build's agent has.
        expected: Vec<i64>,
    },
    /// A tensor holds a value no training produces (e.g. a negative Adam step count): the file
    /// is corrupt or was edited.
    #[error("checkpoint tensor {tensor} holds {reason}, which no training writes")]
    Value {
        /// The tensor's name in the checkpoint.
        tensor: String,
        /// What it holds, as the message says it (`a step count of -5`).
        reason: String,
    },
}

/// `rows x ACT_DIM` standard-normal noise from the learner's own RNG: all randomness of an
/// update comes from one checkpointable stream, none from libtorch's global generator.
pub fn normal_noise(rng: &mut ChaCha12Rng, rows: usize, device: Device) -> Tensor {
    let v: Vec<f32> = (0..rows * ACT_DIM)
        .map(|_| rng.sample::<f32, _>(StandardNormal))
        .collect();
    Tensor::from_slice(&v)
        .view([rows as i64, ACT_DIM as i64])
        .to_device(device)
}

/// A 0-d float tensor read back to the host.
pub fn scalar(t: &Tensor) -> f32 {
    t.detach().to_device(Device::Cpu).double_value(&[]) as f32
}

/// Appends an optimiser's moments and step under `prefix`.
pub fn save_adam(out: &mut Vec<(String, Tensor)>, prefix: &str, adam: &Adam) {
    out.push((format!("{prefix}.m"), adam.m.shallow_clone()));
    out.push((format!("{prefix}.v"), adam.v.shallow_clone()));
    out.push((
        format!("{prefix}.step"),
        Tensor::from_slice(&[adam.step as i64]),
    ));
}

/// Restores an optimiser saved by [`save_adam`].
pub fn load_adam(
    state: &mut HashMap<String, Tensor>,
    prefix: &str,
    adam: &mut Adam,
) -> Result<(), StateError> {
    load_into(state, &format!("{prefix}.m"), &adam.m)?;
    load_into(state, &format!("{prefix}.v"), &adam.v)?;
    let name = format!("{prefix}.step");
    let step = take(state, &name)?;
    if step.size() != [1] {
        return Err(StateError::Shape {
            tensor: name,
            found: step.size(),
            expected: vec![1],
        });
    }
    let value = step.to_kind(Kind::Int64).int64_value(&[0]);
    adam.step = u64::try_from(value).map_err(|_| StateError::Value {
        tensor: name,
        reason: format!("a step count of {value}"),
    })?;
    Ok(())
}

/// Copies the saved tensor `name` into `dst` (same shape required), keeping `dst`'s device.
pub fn load_into(
    state: &mut HashMap<String, Tensor>,
    name: &str,
    dst: &Tensor,
) -> Result<(), StateError> {
    let src = take(state, name)?;
    if src.size() != dst.size() {
        return Err(StateError::Shape {
            tensor: name.to_string(),
            found: src.size(),
            expected: dst.size(),
        });
    }
    tch::no_grad(|| dst.shallow_clone().copy_(&src.to_kind(Kind::Float)));
    Ok(())
}

fn take(state: &mut HashMap<String, Tensor>, name: &str) -> Result<Tensor, StateError> {
    state.remove(name).ok_or_else(|| StateError::Missing {
        tensor: name.to_string(),
    })
}

/// A batch with rewards, terminals, MPC rows and actions spread out, so every term of the
/// losses contributes to the gradients the algorithms' tests compare.
#[cfg(test)]
pub(crate) fn rich_batch(n: i64, seed: u64) -> TensorBatch {
    use rand::SeedableRng;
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A malformed step tensor is a one-line error, not a panic inside libtorch.
    #[test]
    fn a_malformed_adam_step_is_an_error() {
        let param = Tensor::zeros([3], (Kind::Float, Device::Cpu));
        let saved = Adam::new(&param, 1e-3);
        let mut adam = Adam::new(&param, 1e-3);
        let state = |step: Tensor| {
            let mut out = vec![];
            save_adam(&mut out, "opt", &saved);
            out.retain(|(name, _)| name != "opt.step");
            out.push(("opt.step".to_owned(), step));
            out.into_iter().collect::<HashMap<_, _>>()
        };
        let mut empty = state(Tensor::from_slice::<i64>(&[]));
        let err = load_adam(&mut empty, "opt", &mut adam).unwrap_err();
        assert!(matches!(err, StateError::Shape { .. }), "{err}");
        let mut negative = state(Tensor::from_slice(&[-5i64]));
        let err = load_adam(&mut negative, "opt", &mut adam).unwrap_err();
        assert!(err.to_string().contains("a step count of -5"), "{err}");
        let mut fine = state(Tensor::from_slice(&[42i64]));
        load_adam(&mut fine, "opt", &mut adam).unwrap();
        assert_eq!(adam.step, 42);
    }
}
