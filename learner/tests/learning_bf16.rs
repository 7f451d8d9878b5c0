//! SAC still learns when matrix products round their inputs to bfloat16
//! (`matmul_precision = "medium"`, the fast mode on CPUs with AMX). Its own test binary: the
//! precision is process-wide, and the other learning tests must run at full precision.

mod common;

use common::bandit::{config, train};
use learner::{Algorithm, LearnerConfig, MatmulPrecision, Trainer};
use shm_types::ActionSource;
use tch::{Kind, Tensor};

#[test]
fn sac_solves_the_contextual_bandit_with_bfloat16_products() {
    let cfg = LearnerConfig {
        matmul_precision: MatmulPrecision::Medium,
        ..config(Algorithm::Sac)
    };
    let (before, after) = train(cfg, 1_500, ActionSource::Policy, false);
    assert!(
        after < 0.1 && after < before / 3.0,
        "SAC (bf16 products) policy error {before:.3} -> {after:.3}"
    );
}

/// On a CPU with AMX the mode really rounds: a float32 product then carries bfloat16-sized
/// errors (~1e-3 relative) instead of float32-sized ones (~1e-6). Elsewhere libtorch computes
/// in float32 and there is nothing to see.
#[test]
fn medium_precision_rounds_products_on_amx_cpus() {
    let amx = std::fs::read_to_string("/proc/cpuinfo").is_ok_and(|s| s.contains(" amx_bf16"));
    if !amx {
        eprintln!("no AMX bf16 on this CPU: medium precision computes in float32 here");
        return;
    }
    let _trainer = Trainer::new(LearnerConfig {
        matmul_precision: MatmulPrecision::Medium,
        replay_capacity: 16,
        ..config(Algorithm::Sac)
    })
    .unwrap();
    let a = Tensor::randn([256, 256], (Kind::Float, tch::Device::Cpu));
    let b = Tensor::randn([256, 256], (Kind::Float, tch::Device::Cpu));
    let exact = a.to_kind(Kind::Double).mm(&b.to_kind(Kind::Double));
    let err = (a.mm(&b).to_kind(Kind::Double) - &exact)
        .abs()
        .max()
        .double_value(&[])
        / exact.abs().max().double_value(&[]);
    assert!(
        err > 1e-4,
        "relative error {err:e}: products were not rounded to bfloat16"
    );
}
