//! End-to-end: the learner's options of learning more from the expert's transitions reach a
//! real learner through a run file's `[learner]` table, train, and leave in its checkpoint
//! what `--resume` needs: the expert buffer with every MPC transition the learner accepted,
//! and critics with their LayerNorm parameters.

use std::time::Duration;

use tests::*;

/// `(key, shape)` of each tensor in a safetensors file's header.
fn tensor_shapes(path: &std::path::Path) -> serde_json::Map<String, serde_json::Value> {
    let bytes = std::fs::read(path).unwrap();
    let len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + len]).unwrap();
    header
        .as_object()
        .unwrap()
        .iter()
        .filter(|(k, _)| *k != "__metadata__")
        .map(|(k, v)| (k.clone(), v["shape"].clone()))
        .collect()
}

#[test]
fn expert_replay_layer_norm_and_cloning_train_and_are_checkpointed() {
    let _serial = serial();
    let scratch = Scratch::new("demonstrations");
    let run_file = write_run_file(&scratch.0, 1500, 1, 1, 0.5);
    // [learner] is the run file's last table.
    let mut text = std::fs::read_to_string(&run_file).unwrap();
    text.push_str(
        "critic_layer_norm = true\n\n[learner.demonstrations]\nbatch_fraction = 0.5\ncapacity = 50000\nbc_weight = 1.0\n",
    );
    std::fs::write(&run_file, text).unwrap();
    let mut launcher = Launcher::start(&run_file, &["--no-eval"]);
    let prefix = launcher.prefix();
    let run_dir = launcher.run_dir();
    let code = launcher.wait_exit(Duration::from_secs(400));
    assert_eq!(code, Some(0), "stdout: {:#?}", launcher.stdout);

    let newest = newest_checkpoint(&run_dir);
    let state = checkpoint_state(&newest);
    // The keys reached the learner...
    assert_eq!(state["config"]["critic_layer_norm"], true);
    assert_eq!(state["config"]["demonstrations"]["batch_fraction"], 0.5);
    assert_eq!(state["config"]["demonstrations"]["bc_weight"], 1.0);
    let accepted_mpc = state["ingest"]["accepted_mpc"].as_u64().unwrap();
    assert!(accepted_mpc > 0, "no MPC transition accepted: {state}");
    assert!(state["updates"].as_u64().unwrap() > 500, "{state}");
    // ... the expert buffer holds every MPC transition accepted (its header: magic, format,
    // dimensions, then capacity and length as u64) ...
    let expert = std::fs::read(newest.join("expert_replay.bin")).unwrap();
    assert_eq!(&expert[..8], b"MPCNAVRB");
    let u64_at = |at: usize| u64::from_le_bytes(expert[at..at + 8].try_into().unwrap());
    assert_eq!((u64_at(20), u64_at(28)), (50_000, accepted_mpc));
    // The learner's status says the same as it trains: in every row of learner.csv the expert
    // buffer holds as many transitions as the main buffer holds MPC ones (nothing is evicted
    // yet), and the cloning term's Q-filter passes a share of the MPC rows in [0, 1].
    let learner = read_csv(&run_dir.join("learner.csv"));
    let column = |row: &std::collections::HashMap<String, String>, key: &str| -> f64 {
        row[key].parse().unwrap()
    };
    for row in &learner {
        assert_eq!(
            column(row, "expert_buffer_len"),
            column(row, "mpc_in_buffer"),
            "{row:?}"
        );
        assert!(
            (0.0..=1.0).contains(&column(row, "bc_kept_share")),
            "{row:?}"
        );
    }
    let last = learner.last().expect("learner.csv has rows");
    assert!(column(last, "expert_buffer_len") > 0.0, "{last:?}");
    assert!(
        learner.iter().any(|r| column(r, "bc_kept_share") > 0.0),
        "the Q-filter never kept a row: {learner:?}"
    );
    // ... and the critics carry a LayerNorm gain and shift per hidden unit, both critics, both
    // hidden layers: 145,922 parameters of the plain twin critics and 2 x 2 x 2 x 256 more.
    let shapes = tensor_shapes(&newest.join("agent.safetensors"));
    for critic in ["critic", "critic_target"] {
        assert_eq!(
            shapes[critic],
            serde_json::json!([145_922 + 2048]),
            "{critic}"
        );
    }
    assert_no_files_left(&prefix);
}
