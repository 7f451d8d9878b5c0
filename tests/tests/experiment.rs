//! End-to-end: `launcher experiment` runs a plan's cells x seeds with the real binaries,
//! survives `kill -9` of itself mid-plan (no orphaned runs, the finished runs are kept and the
//! rest run on the next call), skips finished runs, and reports mean +- s.e. with pictures.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use tests::*;

/// Two cells (MPC-guided and pure SAC) x two seeds, with a budget of a few seconds each.
fn write_plan(dir: &Path) -> std::path::PathBuf {
    let text = format!(
        r#"
[plan]
name = "tiny"

[defaults]
seeds = [1, 2]
env_steps = 1200
eval_every_env_steps = 400

[defaults.launcher]
actors = 2
experts = 1
progress_interval_s = 1.0

[defaults.actor]
uniform_warmup_env_steps = 0

[defaults.learner]
learning_starts = 200
batch_size = {TEST_BATCH_SIZE}
broadcast_every_updates = 50
checkpoint_every_updates = 100000
replay_capacity = 20000

[[cell]]
name = "mpc"
group = "tiny"
algo = "sac"
eps0 = 0.5
world = "static"

[[cell]]
name = "rl"
group = "tiny"
algo = "sac"
eps0 = 0.0
world = "static"
"#
    );
    let path = dir.join("tiny.toml");
    std::fs::write(&path, text).expect("write plan");
    path
}

fn experiment(plan: &Path, out: &Path, extra: &[&str]) -> Launcher {
    let mut args = vec![
        "experiment",
        plan.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    Launcher::start_with(&args)
}

#[test]
fn a_plan_runs_resumes_after_kill_9_skips_finished_runs_and_reports() {
    let _serial = serial();
    let scratch = Scratch::new("experiment");
    let plan = write_plan(&scratch.0);
    let out = scratch.0.join("results");
    let out_s = out.to_str().unwrap().to_string();

    // First call: kill -9 the runner as soon as the first run has finished.
    let mut first = experiment(&plan, &out, &[]);
    first.wait_line("4 runs, 0 done, 4 to run", Duration::from_secs(30));
    let first_result = out.join("mpc/seed-1/result.json");
    wait_until(Duration::from_secs(300), "the first run to finish", || {
        first_result.is_file()
    });
    // ... and the second has trained a while, so that there is something to resume.
    let second_learning = || {
        let Ok(scratches) = std::fs::read_dir(out.join("runs")) else {
            return false;
        };
        scratches
            .flatten()
            .filter(|s| s.file_name() != "mpc-seed-1")
            .filter_map(|s| std::fs::read_dir(s.path()).ok())
            .flatten()
            .flatten()
            .any(|run| read_csv(&run.path().join("learner.csv")).len() >= 2)
    };
    wait_until(
        Duration::from_secs(120),
        "the second run to learn",
        second_learning,
    );
    kill9(first.child.id());
    let _ = first.wait_exit(Duration::from_secs(10));
    // Its launcher and that launcher's children get SIGTERM from the kernel and stop.
    wait_until(
        Duration::from_secs(20),
        "the killed plan's runs to stop",
        || pids_with_args(&[&out_s]).is_empty(),
    );

    // Second call: the finished run is kept, the interrupted one goes on where it stopped and
    // the missing ones run.
    let mut second = experiment(&plan, &out, &[]);
    second.wait_line("4 runs, 1 done, 3 to run", Duration::from_secs(30));
    let code = second.wait_exit(Duration::from_secs(600));
    assert_eq!(code, Some(0), "stdout: {:#?}", second.stdout);
    for cell in ["mpc", "rl"] {
        for seed in [1, 2] {
            let dir = out.join(format!("{cell}/seed-{seed}"));
            for file in [
                "result.json",
                "config.toml",
                "evals.csv",
                "episodes.csv",
                "eval.json",
                "cpu.csv",
            ] {
                assert!(
                    dir.join(file).is_file(),
                    "{} missing",
                    dir.join(file).display()
                );
            }
            let evals = read_csv(&dir.join("evals.csv"));
            // Marks at 400 and 800 (1200 may race the end of the run) and the final one.
            assert!(evals.len() >= 3, "{}: {evals:?}", dir.display());
            assert!(
                evals
                    .iter()
                    .all(|r| r["world"] == "static" && r["goals"] == "70")
            );
            let result: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(dir.join("result.json")).unwrap())
                    .unwrap();
            assert!(result["wall_s"].as_f64().unwrap() > 0.0, "{result}");
            assert_eq!(result["seed"].as_u64(), Some(seed), "{result}");
            assert!(!result["commit"].as_str().unwrap().is_empty(), "{result}");
            assert_eq!(
                result["final_eval"][0]["goals"].as_u64(),
                Some(70),
                "{result}"
            );
            // The final rates are the last row of the learning curve.
            let last = evals.last().unwrap();
            let success: f64 = last["success"].parse().unwrap();
            let reported = result["final_eval"][0]["success"].as_f64().unwrap();
            assert!((success - reported).abs() < 1e-4, "{success} vs {reported}");
        }
    }
    let resumed: Vec<String> = ["mpc/seed-1", "mpc/seed-2", "rl/seed-1", "rl/seed-2"]
        .into_iter()
        .filter(|run| {
            std::fs::read_to_string(out.join(run).join("launcher.log"))
                .unwrap()
                .contains("resuming")
        })
        .map(String::from)
        .collect();
    assert_eq!(resumed.len(), 1, "resumed runs: {resumed:?}");
    // The seed reaches every process: the two seeds of a cell ran different episodes.
    let e1 = std::fs::read_to_string(out.join("rl/seed-1/episodes.csv")).unwrap();
    let e2 = std::fs::read_to_string(out.join("rl/seed-2/episodes.csv")).unwrap();
    assert_ne!(e1, e2);

    let report = std::fs::read_to_string(out.join("report.md")).expect("report.md");
    assert!(
        report.contains("| mpc | MPC_SAC | static | static | 2 of 2 |"),
        "{report}"
    );
    assert!(
        report.contains("| rl | SAC | static | static | 2 of 2 |"),
        "{report}"
    );
    assert!(report.contains(" ± "), "{report}");
    assert!(
        report.contains("Every cell x seed of the plan has finished."),
        "{report}"
    );
    // The return curve needs an episode that ended before its run did; with 600 steps per
    // actor and 1,000-step episodes that takes a collision, which is likely but not certain.
    let ended = ["mpc", "rl"].iter().any(|cell| {
        [1, 2].iter().any(|seed| {
            read_csv(&out.join(format!("{cell}/seed-{seed}/episodes.csv")))
                .iter()
                .any(|e| e["end"] != "interrupted")
        })
    });
    let mut pictures = vec!["curve-tiny.png"];
    if ended {
        pictures.push("returns-tiny.png");
    } else {
        assert!(report.contains("No training return curve"), "{report}");
    }
    for png in pictures {
        let bytes = std::fs::read(out.join(png)).expect(png);
        assert_eq!(&bytes[1..4], b"PNG");
    }
    assert_eq!(
        std::fs::read_to_string(out.join(".gitignore"))
            .unwrap()
            .lines()
            .last(),
        Some("runs/")
    );

    // Third call: nothing left to run.
    let mut third = experiment(&plan, &out, &[]);
    third.wait_line("4 runs, 4 done, 0 to run", Duration::from_secs(30));
    assert_eq!(third.wait_exit(Duration::from_secs(60)), Some(0));

    // A bad plan is refused with one line naming the cell, before anything runs.
    let bad = scratch.0.join("bad.toml");
    std::fs::write(
        &bad,
        std::fs::read_to_string(&plan).unwrap().replace(
            "world = \"static\"\n\n[[cell]]",
            "world = \"atlantis\"\n\n[[cell]]",
        ),
    )
    .unwrap();
    let output = Command::new(bin_dir().join("launcher"))
        .args(["experiment", bad.to_str().unwrap(), "--out", &out_s])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("cell \"mpc\"") && stderr.contains("atlantis"),
        "{stderr}"
    );
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
}
