//! The short training run's TensorBoard series and its `launcher eval --scene`, read back with
//! TensorBoard's own reader and the official `mcap` reader.

use std::process::Command;

use tests::*;

/// The run's TensorBoard series, read by TensorBoard's own reader, hold what the CSVs hold:
/// every series of launcher/README.md's table, one point per episode of each source, every
/// evaluation at its env steps, the learner's figures.
pub fn check_tensorboard(
    run_dir: &std::path::Path,
    episodes: &[std::collections::HashMap<String, String>],
    learner: &[std::collections::HashMap<String, String>],
    evals: &[std::collections::HashMap<String, String>],
) {
    let tb = tensorboard_scalars(run_dir);
    let board = tb["tb"].as_object().expect("the run's series under tb/");
    let tags = [
        "eval/static/success",
        "eval/static/collision",
        "eval/static/timeout",
        "episode/mpc/return",
        "episode/mpc/goals",
        "episode/mpc/length",
        "episode/policy/return",
        "episode/policy/goals",
        "episode/policy/length",
        "train/mpc_rate",
        "train/env_steps_per_s",
        "learner/critic_loss",
        "learner/actor_loss",
        "learner/alpha",
        "learner/mean_q",
        "learner/updates",
        "learner/updates_per_s",
        "learner/buffer_len",
        "learner/buffer_mpc_share",
        "learner/expert_buffer_len",
        "learner/bc_kept_share",
    ];
    for tag in tags {
        assert!(board.contains_key(tag), "no {tag} in {:?}", board.keys());
    }
    assert_eq!(board.len(), tags.len(), "{:?}", board.keys());
    for source in ["mpc", "policy"] {
        let lengths: Vec<f64> = episodes
            .iter()
            .filter(|e| e["source"] == source)
            .map(|e| e["steps"].parse().unwrap())
            .collect();
        let points: Vec<f64> = series(&board[&format!("episode/{source}/length")])
            .iter()
            .map(|p| p.1)
            .collect();
        assert_eq!(points, lengths, "{source} episode lengths");
    }
    let on_board = series(&board["eval/static/success"]);
    assert_eq!(on_board.len(), evals.len());
    for ((step, v), row) in on_board.iter().zip(evals) {
        assert_eq!(*step, row["env_steps"].parse::<u64>().unwrap());
        assert!((v - row["success"].parse::<f64>().unwrap()).abs() < 1e-4);
    }
    let last = learner.last().unwrap();
    let (held, mpc): (f64, f64) = (
        last["buffer_len"].parse().unwrap(),
        last["mpc_in_buffer"].parse().unwrap(),
    );
    assert!(mpc > 0.0 && mpc < held, "{mpc} MPC transitions of {held}");
    let share = series(&board["learner/buffer_mpc_share"]).last().unwrap().1;
    assert!(
        (share - mpc / held).abs() < 1e-6,
        "{share} vs {mpc} / {held}"
    );
    let mean_q = series(&board["learner/mean_q"]).last().unwrap().1;
    let csv_q: f64 = last["mean_q"].parse().unwrap();
    assert!(
        mean_q != 0.0 && (mean_q - csv_q).abs() < 1e-3,
        "{mean_q} vs {csv_q}"
    );
    // The paper's recipe: no expert buffer, no cloning term.
    for (tag, column) in [
        ("learner/expert_buffer_len", "expert_buffer_len"),
        ("learner/bc_kept_share", "bc_kept_share"),
    ] {
        let on_board = series(&board[tag]).last().unwrap().1;
        assert_eq!(
            (on_board, last[column].parse::<f64>().unwrap()),
            (0.0, 0.0),
            "{tag}"
        );
    }
    assert!(
        series(&board["train/env_steps_per_s"])
            .iter()
            .all(|p| p.1 >= 0.0)
    );
}

/// `launcher eval --scene` records the policy's evaluation as a Foxglove scene whose outcomes
/// are the evaluation's (the table's success share); a world list is refused for one file.
pub fn check_scene(run_dir: &std::path::Path) {
    let path = run_dir.join("eval-static.mcap");
    let eval = |worlds: &str| {
        Command::new(bin_dir().join("launcher"))
            .args(["eval", "--checkpoint", run_dir.to_str().unwrap()])
            .args(["--world", worlds, "--scene", path.to_str().unwrap()])
            .output()
            .expect("launcher eval --scene")
    };
    let two = eval("static,dynamic");
    assert_eq!(two.status.code(), Some(2));
    let err = String::from_utf8_lossy(&two.stderr);
    assert!(err.contains("--scene records one world"), "{err}");
    assert!(!path.exists());

    let out = eval("static");
    assert!(out.status.success(), "{out:?}");
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains(&format!("scene: {}", path.display())),
        "{text}"
    );
    let success_pct: f64 = text
        .lines()
        .find(|l| l.contains("| static | 70 |"))
        .and_then(|l| l.split('|').nth(4))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("no static row in {text}"));
    // The outcomes are all this checks of the messages; the other channels are counted.
    let scene = read_scene(&path, &[foxglove_scene::topics::OUTCOMES]);
    let channels = scene["channels"].as_object().unwrap();
    let mut topics: Vec<&str> = channels.keys().map(String::as_str).collect();
    topics.sort_unstable();
    assert_eq!(
        topics,
        ["/goal", "/lidar", "/outcomes", "/scene", "/tf"],
        "no MPC drives: no plan"
    );
    let outcomes = scene["messages"]["/outcomes"].as_array().unwrap();
    assert_eq!(outcomes.len(), 70);
    let successes = outcomes
        .iter()
        .filter(|m| m[1]["message"].as_str().unwrap().contains(": success in"))
        .count();
    assert!(
        (100.0 * successes as f64 / 70.0 - success_pct).abs() < 0.06,
        "{successes} successes in the scene, {success_pct} % in the table"
    );
    let steps = channels["/tf"]["count"].as_u64().unwrap();
    assert!(
        channels
            .values()
            .filter(|c| c["schema"] != "foxglove.Log")
            .all(|c| c["count"] == steps)
    );
}
