//! The nalgebra forward pass against a second, naive implementation written straight from the
//! layout description (f64 loops over the flat slice).

use rand::{Rng, SeedableRng};
use shm_types::policy::{ActorLayout, ActorNetwork, LOG_STD_MAX, LOG_STD_MIN, WeightsError};
use shm_types::{ACT_DIM, OBS_DIM};

fn naive_linear(params: &[f32], offset: usize, x: &[f64], outputs: usize) -> (Vec<f64>, usize) {
    let inputs = x.len();
    let bias = offset + inputs * outputs;
    let y = (0..outputs)
        .map(|o| {
            let row = &params[offset + o * inputs..offset + (o + 1) * inputs];
            params[bias + o] as f64 + row.iter().zip(x).map(|(w, v)| *w as f64 * v).sum::<f64>()
        })
        .collect();
    (y, bias + outputs)
}

fn naive_gaussian(params: &[f32], obs: &[f32; OBS_DIM]) -> (Vec<f64>, Vec<f64>) {
    let x: Vec<f64> = obs.iter().map(|v| *v as f64).collect();
    let relu = |v: Vec<f64>| v.into_iter().map(|a| a.max(0.0)).collect::<Vec<_>>();
    let (h1, next) = naive_linear(params, 0, &x, 256);
    let h1 = relu(h1);
    let (h2, next) = naive_linear(params, next, &h1, 256);
    let h2 = relu(h2);
    let (mean, next) = naive_linear(params, next, &h2, ACT_DIM);
    let (log_std, end) = naive_linear(params, next, &h2, ACT_DIM);
    assert_eq!(end, params.len());
    let log_std = log_std
        .into_iter()
        .map(|v| v.clamp(LOG_STD_MIN as f64, LOG_STD_MAX as f64))
        .collect();
    (mean, log_std)
}

#[test]
fn forward_matches_a_naive_implementation() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let layout = ActorLayout::v1();
    for _ in 0..5 {
        let params: Vec<f32> = (0..layout.param_count())
            .map(|_| rng.random_range(-0.15..0.15))
            .collect();
        let mut net = ActorNetwork::from_flat(1, &params).unwrap();
        for _ in 0..20 {
            let obs: [f32; OBS_DIM] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            let noise: [f32; ACT_DIM] = std::array::from_fn(|_| rng.random_range(-2.0..2.0));
            let (mean, log_std) = naive_gaussian(&params, &obs);
            let det = net.act_deterministic(&obs);
            let sto = net.act_stochastic(&obs, noise);
            for i in 0..ACT_DIM {
                assert!((det[i] as f64 - mean[i].tanh()).abs() < 1e-5);
                let expected = (mean[i] + log_std[i].exp() * noise[i] as f64).tanh();
                assert!((sto[i] as f64 - expected).abs() < 1e-5);
            }
        }
    }
}

#[test]
fn log_std_is_clamped() {
    let layout = ActorLayout::v1();
    let mut params = vec![0.0; layout.param_count()];
    let log_std_bias = layout.slots()[3].bias;
    params[log_std_bias] = 50.0;
    params[log_std_bias + 1] = -50.0;
    let mut net = ActorNetwork::from_flat(1, &params).unwrap();
    let (_, log_std) = net.gaussian(&[0.0; OBS_DIM]);
    assert_eq!(log_std, [LOG_STD_MAX, LOG_STD_MIN]);
}

#[test]
fn bad_weights_are_rejected_with_a_reason() {
    let n = ActorLayout::v1().param_count();
    assert!(matches!(
        ActorNetwork::from_flat(2, &vec![0.0; n]),
        Err(WeightsError::UnknownLayout { found: 2, .. })
    ));
    assert!(matches!(
        ActorNetwork::from_flat(1, &vec![0.0; n - 1]),
        Err(WeightsError::WrongLength { .. })
    ));
    let mut p = vec![0.0; n];
    p[10] = f32::NAN;
    assert_eq!(
        ActorNetwork::from_flat(1, &p).unwrap_err(),
        WeightsError::NonFinite { index: 10 }
    );
    assert_eq!(
        ActorNetwork::zeros().act_deterministic(&[0.3; OBS_DIM]),
        [0.0, 0.0]
    );
}

#[test]
fn policy_files_round_trip_and_reject_garbage() {
    use shm_types::policy_file::{PolicyFile, PolicyFileError};
    let dir = std::env::temp_dir().join(format!("mpcnav-policy-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let layout = ActorLayout::v1();
    let params: Vec<f32> = (0..layout.param_count()).map(|i| i as f32 * 1e-4).collect();
    let path = dir.join("policy.bin");
    PolicyFile::write(&path, 7, 7000, &layout, &params).unwrap();
    let back = PolicyFile::read(&dir).unwrap();
    assert_eq!((back.version, back.updates, back.layout_id), (7, 7000, 1));
    assert_eq!(back.params, params);
    assert!(back.network().is_ok());
    std::fs::write(&path, b"not a policy at all, just some text").unwrap();
    assert!(matches!(
        PolicyFile::read(&path),
        Err(PolicyFileError::BadMagic { .. })
    ));
    let err = PolicyFile::read(&dir.join("missing.bin")).unwrap_err();
    assert!(err.to_string().contains("missing.bin"));
    std::fs::remove_dir_all(&dir).unwrap();
}
