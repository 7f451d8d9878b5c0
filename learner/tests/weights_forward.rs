//! The broadcast layout means the same network on both sides: shm-types' nalgebra forward
//! (what actors run) equals the learner's libtorch forward on random weights and inputs.

use learner::nets::{Actor, tensor_to_vec};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shm_types::policy::{ActorLayout, ActorNetwork};
use shm_types::{ACT_DIM, OBS_DIM};
use tch::{Device, Tensor};

#[test]
fn nalgebra_forward_matches_libtorch_forward() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let layout = ActorLayout::v1();
    for trial in 0..5 {
        // Random weights, larger than the initialisation so activations are not tiny, and a
        // log_std head that sometimes hits the clamps.
        let scale = 0.5 + trial as f32 * 0.3;
        let flat: Vec<f32> = (0..layout.param_count())
            .map(|_| rng.random_range(-scale..scale) / 4.0)
            .collect();
        let actor = Actor::from_flat(&flat, Device::Cpu);
        assert_eq!(actor.to_flat(), flat, "flat tensor is the broadcast layout");
        let mut net = ActorNetwork::from_flat(layout.layout_id, &flat).unwrap();

        let rows = 16;
        let obs: Vec<[f32; OBS_DIM]> = (0..rows)
            .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
            .collect();
        let noise: Vec<[f32; ACT_DIM]> = (0..rows)
            .map(|_| std::array::from_fn(|_| rng.random_range(-2.5..2.5)))
            .collect();
        let x = Tensor::from_slice(&obs.concat()).view([rows as i64, OBS_DIM as i64]);
        let eps = Tensor::from_slice(&noise.concat()).view([rows as i64, ACT_DIM as i64]);
        let (det, (sto, _)) = tch::no_grad(|| (actor.deterministic(&x), actor.sample(&x, &eps)));
        let (det, sto) = (tensor_to_vec(&det), tensor_to_vec(&sto));
        for r in 0..rows {
            let d = net.act_deterministic(&obs[r]);
            let s = net.act_stochastic(&obs[r], noise[r]);
            for c in 0..ACT_DIM {
                let k = r * ACT_DIM + c;
                assert!(
                    (d[c] - det[k]).abs() < 1e-5,
                    "deterministic {r},{c}: {} vs {}",
                    d[c],
                    det[k]
                );
                assert!(
                    (s[c] - sto[k]).abs() < 1e-5,
                    "stochastic {r},{c}: {} vs {}",
                    s[c],
                    sto[k]
                );
            }
        }
    }
}
