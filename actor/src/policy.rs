//! The policy as the actor runs it: the latest broadcast weights, evaluated without libtorch.

use rand::Rng;
use rand_distr::StandardNormal;
use shm_types::endpoints::WeightsReceiver;
use shm_types::policy::ActorNetwork;
use shm_types::{ACT_DIM, OBS_DIM};

use crate::config::Algorithm;

/// The actor's copy of the policy, refreshed from the weights service without ever blocking.
pub struct PolicyRunner {
    weights: WeightsReceiver,
    network: ActorNetwork,
    version: u64,
    algorithm: Algorithm,
    exploration_noise: f32,
    rejected_broadcasts: u64,
}

impl PolicyRunner {
    /// A runner on `weights` that explores as `algorithm` does (`exploration_noise`: the
    /// standard deviation of TD3's and GPS's Gaussian noise, normalised action units). Until
    /// the first broadcast it runs a network of zero weights, as version 0.
    pub fn new(weights: WeightsReceiver, algorithm: Algorithm, exploration_noise: f32) -> Self {
        Self {
            weights,
            // Until the first broadcast: zero weights, i.e. SAC's N(0, 1) before tanh, a
            // uniform-ish random policy, which is what off-policy RL starts from anyway.
            network: ActorNetwork::zeros(),
            version: 0,
            algorithm,
            exploration_noise,
            rejected_broadcasts: 0,
        }
    }

    /// Takes the newest weights if any arrived; returns whether the policy changed.
    pub fn refresh(&mut self) -> bool {
        let mut newest = None;
        // Drain: only the last broadcast matters.
        while let Ok(Some(sample)) = self.weights.receive() {
            let header = *sample.user_header();
            if header.version > self.version {
                newest = Some((
                    header,
                    ActorNetwork::from_flat(header.layout_id, sample.payload()),
                ));
            }
        }
        match newest {
            Some((header, Ok(network))) => {
                self.network = network;
                self.version = header.version;
                true
            }
            Some((header, Err(e))) => {
                self.rejected_broadcasts += 1;
                tracing::warn!(version = header.version, "ignoring policy weights: {e}");
                false
            }
            None => false,
        }
    }

    /// Version of the weights in use (0 before the first broadcast).
    pub fn version(&self) -> u64 {
        self.version
    }

    /// Broadcasts that failed validation and were ignored.
    pub fn rejected_broadcasts(&self) -> u64 {
        self.rejected_broadcasts
    }

    /// The mean action, in [-1, 1]^2 (evaluation, and the GPS hint to the expert).
    pub fn act_deterministic(&mut self, obs: &[f32; OBS_DIM]) -> [f32; ACT_DIM] {
        self.network.act_deterministic(obs)
    }

    /// The exploring action the algorithm prescribes, in [-1, 1]^2.
    pub fn act_exploring(&mut self, obs: &[f32; OBS_DIM], rng: &mut impl Rng) -> [f32; ACT_DIM] {
        let noise: [f32; ACT_DIM] = std::array::from_fn(|_| rng.sample(StandardNormal));
        match self.algorithm {
            Algorithm::Sac => self.network.act_stochastic(obs, noise),
            Algorithm::Td3 | Algorithm::Gps => {
                let mean = self.network.act_deterministic(obs);
                std::array::from_fn(|i| {
                    (mean[i] + self.exploration_noise * noise[i]).clamp(-1.0, 1.0)
                })
            }
        }
    }
}
