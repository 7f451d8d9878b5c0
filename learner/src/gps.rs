//! The Guided Policy Search baseline as the paper compares against it: the actor is regressed
//! on the MPC's actions, `minimise mean |tanh(mean(s)) - a_mpc|^2` over MPC transitions drawn
//! from the replay buffer (the states the expert visited). No critic, no reward.
//!
//! The other half of GPS is on the expert side: in a GPS run the actors send their policy's
//! action with every expert request (`ExpertRequest::set_policy_action`) and the expert's cost
//! penalises deviating from it, so teacher and student are pulled towards each other.

use std::collections::HashMap;

use rand_chacha::ChaCha12Rng;
use tch::{Device, Kind, Tensor};

use crate::adam::Adam;
use crate::agent::{self, Agent, TensorBatch, UpdateStats};
use crate::config::{Algorithm, LearnerConfig};
use crate::nets::Actor;
use crate::replay::{Batch, Replay};

/// The GPS baseline's learner: the actor and its optimiser, regressed on the MPC's actions of the
/// main replay buffer once it holds `[gps] min_mpc_transitions` of them.
pub struct Gps {
    batch_size: usize,
    min_mpc: usize,
    device: Device,
    /// The policy that is broadcast; its log_std head stays zero (the actors run `tanh(mean)` plus
    /// their own exploration noise).
    pub actor: Actor,
    /// Adam on `actor.theta`, at `actor_lr`.
    pub actor_opt: Adam,
    last: Option<Tensor>,
}

impl Gps {
    /// A fresh actor drawn from `rng` (log_std head zeroed), with `batch_size`, `actor_lr` and
    /// `[gps] min_mpc_transitions` from `cfg`.
    pub fn new(cfg: &LearnerConfig, rng: &mut ChaCha12Rng, device: Device) -> Self {
        let actor = Actor::new(rng, device, true);
        Self {
            batch_size: cfg.batch_size,
            min_mpc: cfg.gps.min_mpc_transitions as usize,
            device,
            actor_opt: Adam::new(&actor.theta, cfg.actor_lr),
            actor,
            last: None,
        }
    }

    /// One regression step on a batch of MPC transitions.
    pub fn update_with(&mut self, b: &TensorBatch) {
        let loss = (self.actor.deterministic(&b.observation) - &b.action)
            .square()
            .mean(Kind::Float);
        let grad = Tensor::run_backward(&[&loss], &[&self.actor.theta], false, false);
        self.actor_opt.step(&self.actor.theta, &grad[0]);
        self.last = Some(loss.detach());
    }
}

impl Agent for Gps {
    fn algo(&self) -> Algorithm {
        Algorithm::Gps
    }

    fn update(&mut self, replay: &Replay, rng: &mut ChaCha12Rng, scratch: &mut Batch) -> bool {
        if replay.mpc_len() < self.min_mpc.max(1) {
            return false;
        }
        replay
            .sample_mpc_into(rng, self.batch_size, scratch)
            .expect("checked that MPC transitions are held");
        let b = TensorBatch::from_host(scratch, self.device);
        self.update_with(&b);
        true
    }

    fn actor(&self) -> &Actor {
        &self.actor
    }

    fn stats(&self) -> UpdateStats {
        UpdateStats {
            critic_loss: 0.0,
            actor_loss: self.last.as_ref().map(agent::scalar).unwrap_or(0.0),
            alpha: 0.0,
            mean_q: 0.0,
            bc_kept_share: 0.0,
        }
    }

    fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = vec![("actor".to_string(), self.actor.theta.detach())];
        agent::save_adam(&mut out, "actor_opt", &self.actor_opt);
        out
    }

    fn load_state(&mut self, state: &mut HashMap<String, Tensor>) -> Result<(), agent::StateError> {
        agent::load_into(state, "actor", &self.actor.theta)?;
        agent::load_adam(state, "actor_opt", &mut self.actor_opt)
    }
}
