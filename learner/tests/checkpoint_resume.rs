//! Resume continues a run exactly: a learner stopped, checkpointed and resumed produces the
//! same buffer, networks and random stream as one that never stopped.

mod common;

use common::{bandit_transition, rng};
use learner::checkpoint::{self, ResumeOverrides};
use learner::threads::Threads;
use learner::{Algorithm, LearnerConfig, Trainer};
use shm_types::ActionSource;

fn config(algo: Algorithm) -> LearnerConfig {
    LearnerConfig {
        algo,
        replay_capacity: 300,
        batch_size: 32,
        learning_starts: 20,
        curve_every_updates: 10,
        // Bit for bit needs one thread count throughout: `auto` may change it mid-run.
        threads: Threads::Fixed(1),
        ..LearnerConfig::default()
    }
}

fn feed(trainer: &mut Trainer, r: &mut rand_chacha::ChaCha8Rng, from: u64, n: u64) {
    for k in from..from + n {
        let src = if k % 3 == 0 {
            ActionSource::Mpc
        } else {
            ActionSource::Policy
        };
        trainer.offer(&bandit_transition(r, k, None, src)).unwrap();
        while trainer.may_update() {
            trainer.update();
        }
    }
}

/// Both buffers' bytes (the expert buffer's empty when there is none).
fn buffer_bytes(t: &Trainer) -> Vec<u8> {
    let mut v = Vec::new();
    t.replay.main.write_to(&mut v).unwrap();
    if let Some(expert) = &t.replay.expert {
        expert.write_to(&mut v).unwrap();
    }
    v
}

/// `algo` with every option of learning more from the expert's transitions on: half of each
/// batch from an expert buffer small enough to wrap, LayerNorm critics, Q-filtered cloning.
fn with_demonstrations(algo: Algorithm) -> LearnerConfig {
    let mut cfg = config(algo);
    cfg.critic_layer_norm = true;
    cfg.demonstrations.batch_fraction = 0.5;
    cfg.demonstrations.capacity = 100;
    cfg.demonstrations.bc_weight = 1.0;
    cfg
}

#[test]
fn resumed_run_is_bit_identical_to_an_uninterrupted_one() {
    let configs = [
        config(Algorithm::Sac),
        config(Algorithm::Td3),
        config(Algorithm::Gps),
        with_demonstrations(Algorithm::Sac),
        with_demonstrations(Algorithm::Td3),
    ];
    for cfg in configs {
        let algo = cfg.algo;
        let demonstrations = cfg.demonstrations.batch_fraction > 0.0;
        let dir = tempfile::tempdir().unwrap();
        let mut data = rng(3);
        let mut a = Trainer::new(cfg).unwrap();
        // 400 transitions into a 300-slot ring: the checkpoint holds a wrapped buffer.
        feed(&mut a, &mut data, 0, 400);
        a.next_weights();
        let written = checkpoint::write(&a, dir.path()).unwrap();

        let mut b = checkpoint::resume(dir.path(), &ResumeOverrides::default()).unwrap();
        assert_eq!(written.join("expert_replay.bin").exists(), demonstrations);
        if demonstrations {
            // 134 MPC transitions went into a 100-slot expert ring: it wrapped too.
            assert_eq!(b.replay.expert.as_ref().unwrap().len(), 100);
        }
        assert_eq!(
            buffer_bytes(&a),
            buffer_bytes(&b),
            "{algo:?}: buffer differs after resume"
        );
        assert_eq!(b.updates, a.updates);
        assert_eq!(b.policy_version, 1);
        assert_eq!(b.ingest.counters, a.ingest.counters);
        assert_eq!(b.curves, a.curves);

        // Both continue on the same new data: every parameter must stay bit-identical, which
        // needs the networks, targets, Adam moments and steps, alpha and the RNG all restored.
        let mut data_b = data.clone();
        feed(&mut a, &mut data, 400, 100);
        feed(&mut b, &mut data_b, 400, 100);
        assert_eq!(
            a.agent.actor().to_flat(),
            b.agent.actor().to_flat(),
            "{algo:?}: actor diverged"
        );
        for ((na, ta), (nb, tb)) in a.agent.state().iter().zip(b.agent.state().iter()) {
            assert_eq!(na, nb);
            assert!(ta.equal(tb), "{algo:?}: {na} diverged after resume");
        }
        assert_eq!(buffer_bytes(&a), buffer_bytes(&b));
        assert!(
            written
                .file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("ckpt-")
        );
    }
}

#[test]
fn newest_checkpoint_is_found_and_old_ones_pruned() {
    let dir = tempfile::tempdir().unwrap();
    let mut data = rng(4);
    let mut t = Trainer::new(config(Algorithm::Sac)).unwrap();
    let mut written = Vec::new();
    for round in 0..3 {
        feed(&mut t, &mut data, round * 50, 50);
        written.push(checkpoint::write(&t, dir.path()).unwrap());
    }
    let kept: Vec<_> = std::fs::read_dir(dir.path().join("checkpoints"))
        .unwrap()
        .flatten()
        .collect();
    assert_eq!(kept.len(), 2, "checkpoints_kept = 2");
    assert_eq!(checkpoint::locate(dir.path()).unwrap(), written[2]);
    let resumed = checkpoint::resume(&written[2], &ResumeOverrides::default()).unwrap();
    assert_eq!(resumed.updates, t.updates);
}

#[test]
fn other_versions_layouts_and_corruption_are_refused_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let mut t = Trainer::new(config(Algorithm::Sac)).unwrap();
    feed(&mut t, &mut rng(5), 0, 60);
    let ckpt = checkpoint::write(&t, dir.path()).unwrap();
    let state_path = ckpt.join("state.json");
    let original = std::fs::read_to_string(&state_path).unwrap();
    let err = |text: String| {
        std::fs::write(&state_path, text).unwrap();
        let e = checkpoint::resume(&ckpt, &ResumeOverrides::default())
            .err()
            .expect("must fail");
        format!("{e:#}")
    };
    let e = err(original.replace("\"format_version\": 1", "\"format_version\": 99"));
    assert!(
        e.contains("format version 99") && e.contains("reads version 1"),
        "{e}"
    );
    let e = err(original.replace("\"layout_id\": 1", "\"layout_id\": 7"));
    assert!(e.contains("actor layout 7"), "{e}");
    // The top-level `algo` comes first in the file; `config.algo` stays "sac".
    assert!(original.contains("\"algo\": \"sac\""), "{original}");
    let e = err(original.replacen("\"algo\": \"sac\"", "\"algo\": \"td3\"", 1));
    assert!(
        e.contains("algo is \"td3\" but config.algo is \"sac\""),
        "{e}"
    );
    std::fs::write(&state_path, &original).unwrap();

    let replay = ckpt.join("replay.bin");
    let mut bytes = std::fs::read(&replay).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    std::fs::write(&replay, &bytes).unwrap();
    let e = format!(
        "{:#}",
        checkpoint::resume(&ckpt, &ResumeOverrides::default())
            .err()
            .unwrap()
    );
    assert!(e.contains("checksum"), "{e}");

    let empty = tempfile::tempdir().unwrap();
    let e = format!(
        "{:#}",
        checkpoint::resume(empty.path(), &ResumeOverrides::default())
            .err()
            .unwrap()
    );
    assert!(e.contains("no checkpoint in"), "{e}");
}

/// A checkpoint of a run with an expert buffer whose `expert_replay.bin` is gone is refused
/// with the file's name, not resumed with an empty expert buffer.
#[test]
fn a_missing_expert_buffer_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let mut t = Trainer::new(with_demonstrations(Algorithm::Sac)).unwrap();
    feed(&mut t, &mut rng(6), 0, 60);
    let ckpt = checkpoint::write(&t, dir.path()).unwrap();
    std::fs::remove_file(ckpt.join("expert_replay.bin")).unwrap();
    let e = format!(
        "{:#}",
        checkpoint::resume(&ckpt, &ResumeOverrides::default())
            .err()
            .unwrap()
    );
    assert!(e.contains("expert_replay.bin"), "{e}");
}
