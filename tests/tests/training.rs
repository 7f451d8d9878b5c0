//! End-to-end: the real launcher, learner, experts and actors over real shared memory.

use std::os::unix::fs::PermissionsExt;
use std::process::Command;
use std::time::{Duration, Instant};

use tests::*;

// What the short run leaves for TensorBoard and Foxglove, checked with their readers.
#[path = "training/viewers.rs"]
mod viewers;
use transition_log::{RunMetadata, TranscriptReader, TranscriptWriter};

#[test]
fn a_short_run_trains_with_both_actors_and_sources_and_ends_with_an_evaluation() {
    let _serial = serial();
    let scratch = Scratch::new("short");
    let run_file = write_run_file(&scratch.0, 2500, 2, 1, 0.5);
    let mut launcher = Launcher::start(&run_file, &[]);
    let prefix = launcher.prefix();
    let run_dir = launcher.run_dir();
    let (code, launcher_cpu_s) = launcher.wait_exit_with_cpu(Duration::from_secs(400));
    assert_eq!(
        code,
        Some(0),
        "launcher failed; stdout: {:#?}",
        launcher.stdout
    );

    let table = launcher
        .stdout
        .iter()
        .find(|l| l.contains("| static | 70 |"));
    assert!(
        table.is_some(),
        "no evaluation table in {:#?}",
        launcher.stdout
    );

    let episodes = read_csv(&run_dir.join("episodes.csv"));
    assert!(!episodes.is_empty(), "no episodes recorded");
    for actor in ["0", "1"] {
        assert!(
            episodes.iter().any(|e| e["actor_id"] == actor),
            "no episode from actor {actor}"
        );
    }
    for source in ["mpc", "policy"] {
        assert!(
            episodes.iter().any(|e| e["source"] == source),
            "no {source} episode"
        );
    }
    // Each actor ran with newer and newer weights as the learner broadcast them.
    for actor in ["0", "1"] {
        let versions: Vec<u64> = episodes
            .iter()
            .filter(|e| e["actor_id"] == actor)
            .map(|e| e["policy_version"].parse().unwrap())
            .collect();
        assert!(
            versions.windows(2).all(|w| w[0] <= w[1]),
            "actor {actor} went back to older weights: {versions:?}"
        );
        assert!(
            versions.last().unwrap() > versions.first().unwrap() || versions.len() == 1,
            "actor {actor} never received newer weights: {versions:?}"
        );
    }
    let newest: u64 = episodes
        .iter()
        .map(|e| e["policy_version"].parse::<u64>().unwrap())
        .max()
        .unwrap();
    assert!(
        newest >= 3,
        "policy versions never increased beyond {newest}"
    );
    let learner = read_csv(&run_dir.join("learner.csv"));
    let accepted: u64 = learner.last().unwrap()["transitions_accepted"]
        .parse()
        .unwrap();
    assert!(
        accepted >= 2000,
        "learner accepted only {accepted} transitions"
    );
    assert!(run_dir.join("eval.json").is_file());
    // The learning curve: evaluations at the 1000 and 2000 marks with the broadcast policy,
    // then the final policy's; steps and policy versions only go forward.
    let evals = read_csv(&run_dir.join("evals.csv"));
    assert!(evals.len() >= 3, "evals.csv: {evals:?}");
    let steps: Vec<u64> = evals
        .iter()
        .map(|r| r["env_steps"].parse().unwrap())
        .collect();
    assert!(steps[0] >= 1000 && steps[1] >= 2000, "{steps:?}");
    assert!(steps.windows(2).all(|w| w[0] <= w[1]), "{steps:?}");
    let versions: Vec<u64> = evals
        .iter()
        .map(|r| r["policy_version"].parse().unwrap())
        .collect();
    assert!(versions.windows(2).all(|w| w[0] <= w[1]), "{versions:?}");
    assert!(
        versions[0] >= 1,
        "the first evaluation ran before any broadcast: {versions:?}"
    );
    for r in &evals {
        assert_eq!((r["world"].as_str(), r["goals"].as_str()), ("static", "70"));
        let sum: f64 = ["success", "collision", "timeout"]
            .iter()
            .map(|k| r[*k].parse::<f64>().unwrap())
            .sum();
        assert!((sum - 1.0).abs() < 1e-3, "rates do not add up: {r:?}");
    }
    viewers::check_tensorboard(&run_dir, &episodes, &learner, &evals);
    let log = std::fs::read_to_string(&launcher.stderr_log).unwrap();
    assert!(
        log.contains("| eval static "),
        "no evaluation in the progress line"
    );
    check_cpu_table(&run_dir, launcher_cpu_s, &launcher.stdout);
    // `launcher eval` on the run's checkpoint takes a world list as training does: one table
    // row per world.
    let out = Command::new(bin_dir().join("launcher"))
        .args(["eval", "--checkpoint", run_dir.to_str().unwrap()])
        .args(["--world", "static,dynamic"])
        .output()
        .expect("launcher eval");
    assert!(out.status.success(), "{out:?}");
    let text = String::from_utf8(out.stdout).unwrap();
    for world in ["static", "dynamic"] {
        assert!(
            text.lines()
                .any(|l| l.contains(&format!("| {world} | 70 |"))),
            "no {world} row in {text}"
        );
    }
    viewers::check_scene(&run_dir);
    let mode = std::fs::metadata(&run_dir).unwrap().permissions().mode();
    assert_eq!(
        mode & 0o077,
        0,
        "run directory is readable by others: {mode:o}"
    );
    assert_no_files_left(&prefix);
}

/// `cpu.csv` names every role with its processes and adds up to the kernel's count
/// ([`cpu_table`]); its per-step column is CPU over the run's env steps.
fn check_cpu_table(run_dir: &std::path::Path, kernel_total_s: f64, stdout: &[String]) {
    let rows = cpu_table(run_dir, kernel_total_s);
    let roles: Vec<(&str, &str)> = rows
        .iter()
        .map(|r| (r["role"].as_str(), r["processes"].as_str()))
        .collect();
    assert_eq!(
        roles,
        [
            ("learner", "1"),
            ("actors", "2"),
            ("experts", "1"),
            ("launcher", "1")
        ]
    );
    let learner = &rows[0];
    let env_steps: f64 = learner["env_steps"].parse().unwrap();
    assert!(env_steps >= 2500.0, "{learner:?}");
    let per_step: f64 = learner["cpu_ms_per_env_step"].parse().unwrap();
    let cpu_s: f64 = learner["cpu_s"].parse().unwrap();
    assert!(
        (per_step - cpu_s * 1e3 / env_steps).abs() < 1e-3,
        "{learner:?}"
    );
    assert!(
        stdout
            .iter()
            .any(|l| l.starts_with("cpu per env step: learner ")),
        "no CPU line in {stdout:#?}"
    );
}

#[test]
fn killed_actor_and_expert_are_restarted_and_the_run_goes_on() {
    let _serial = serial();
    let scratch = Scratch::new("kill");
    let run_file = write_decaying_run_file(&scratch.0, 6000, 2, 1, 0.5);
    let mut launcher = Launcher::start(&run_file, &["--no-eval"]);
    let prefix = launcher.prefix();
    let run_dir = launcher.run_dir();
    let accepted = || {
        read_csv(&run_dir.join("learner.csv"))
            .last()
            .map(|r| r["transitions_accepted"].parse::<u64>().unwrap())
            .unwrap_or(0)
    };
    wait_until(Duration::from_secs(120), "the learner to ingest", || {
        accepted() > 500
    });

    let actor0_episodes = || {
        read_csv(&run_dir.join("episodes.csv"))
            .iter()
            .filter(|e| e["actor_id"] == "0")
            .count()
    };
    wait_until(
        Duration::from_secs(120),
        "actor 0 to finish 2 episodes",
        || actor0_episodes() >= 2,
    );
    let actor0_before = actor0_episodes();
    let actor = pids_with_args(&["actor", &prefix, "--id 0"]);
    assert_eq!(actor.len(), 1, "actor 0 not found: {actor:?}");
    kill9(actor[0]);
    let expert = pids_with_args(&["mpc-expert", &prefix]);
    assert_eq!(expert.len(), 1, "the expert not found: {expert:?}");
    kill9(expert[0]);
    let before = accepted();

    wait_until(Duration::from_secs(60), "actor 0 to be restarted", || {
        pids_with_args(&["actor", &prefix, "--id 0"])
            .iter()
            .any(|p| *p != actor[0])
    });
    wait_until(
        Duration::from_secs(60),
        "the learner to keep ingesting",
        || accepted() > before + 500,
    );
    let code = launcher.wait_exit(Duration::from_secs(400));
    assert_eq!(code, Some(0), "stdout: {:#?}", launcher.stdout);
    let actor0_after = actor0_episodes();
    assert!(
        actor0_after > actor0_before,
        "the restarted actor 0 finished no episode ({actor0_before} before the kill, {actor0_after} after)"
    );
    // The replacement continued the run's MPC-rate schedule: actor 0's rate never rises again
    // (it would jump back to eps_0 = 0.5 had the schedule started over).
    let rates: Vec<f64> = read_csv(&run_dir.join("episodes.csv"))
        .iter()
        .filter(|e| e["actor_id"] == "0")
        .map(|e| e["mpc_rate"].parse().unwrap())
        .collect();
    assert_eq!(
        rates[0], 0.5,
        "actor 0's first episode runs at eps_0: {rates:?}"
    );
    assert!(
        rates.windows(2).all(|w| w[1] <= w[0]),
        "actor 0's MPC rate rose again after its restart: {rates:?}"
    );
    assert_no_files_left(&prefix);
}

#[test]
fn an_expert_attached_by_hand_serves_and_sigint_stops_everything_cleanly() {
    let _serial = serial();
    let scratch = Scratch::new("attach");
    // No expert of its own and every episode wants the MPC: all fall back until one attaches.
    let run_file = write_run_file(&scratch.0, 1_000_000, 2, 0, 1.0);
    // No periodic checkpoints (the timed ones are 5 minutes apart): the first is SIGUSR1's.
    let text = std::fs::read_to_string(&run_file).unwrap();
    let text = text.replace(
        "checkpoint_every_updates = 500",
        "checkpoint_every_updates = 0",
    );
    std::fs::write(&run_file, text).unwrap();
    let mut launcher = Launcher::start(&run_file, &[]);
    let prefix = launcher.prefix();
    let run_dir = launcher.run_dir();
    let attach = launcher.wait_line("attach another expert:", Duration::from_secs(10));
    assert!(attach.contains(&format!("mpc-expert --run {prefix}")));
    let episodes = || read_csv(&run_dir.join("episodes.csv"));
    wait_until(
        Duration::from_secs(120),
        "policy episodes without an expert",
        || {
            episodes()
                .iter()
                .filter(|e| e["source"] == "policy")
                .count()
                >= 2
        },
    );
    assert!(episodes().iter().all(|e| e["source"] == "policy"));

    let mut expert = Command::new(bin_dir().join("mpc-expert"))
        .args(["--run", &prefix])
        .spawn()
        .expect("start an expert by hand");
    wait_until(
        Duration::from_secs(180),
        "an MPC episode after attaching",
        || episodes().iter().any(|e| e["source"] == "mpc"),
    );

    // SIGUSR1: a checkpoint now, and the run goes on.
    let checkpoints = run_dir.join("learner").join("checkpoints");
    let checkpoints_now = || {
        std::fs::read_dir(&checkpoints)
            .map(|d| {
                d.flatten()
                    .filter(|e| e.file_name().to_string_lossy().starts_with("ckpt-"))
                    .count()
            })
            .unwrap_or(0)
    };
    assert_eq!(checkpoints_now(), 0);
    launcher.signal(libc::SIGUSR1);
    wait_until(
        Duration::from_secs(30),
        "a checkpoint after SIGUSR1",
        || checkpoints_now() == 1,
    );
    assert!(
        launcher.child.try_wait().unwrap().is_none(),
        "SIGUSR1 stopped the run"
    );

    let stopped = Instant::now();
    launcher.signal(libc::SIGINT);
    let code = launcher.wait_exit(Duration::from_secs(30));
    let took = stopped.elapsed();
    assert!(
        took < Duration::from_secs(5),
        "SIGINT took {took:?} to stop the run"
    );
    assert_eq!(code, Some(130), "stdout: {:#?}", launcher.stdout);
    // The expert started by hand is not the launcher's child, yet it notices that its run is
    // over and exits by itself, cleanly.
    let status = wait_child(
        &mut expert,
        Duration::from_secs(8),
        "the expert attached to a stopped run",
    );
    assert!(
        status.success(),
        "the attached expert did not stop cleanly: {status}"
    );
    let has_checkpoint = std::fs::read_dir(&checkpoints)
        .map(|d| {
            d.flatten()
                .any(|e| e.file_name().to_string_lossy().starts_with("ckpt-"))
        })
        .unwrap_or(false);
    assert!(
        has_checkpoint,
        "no final checkpoint in {}",
        checkpoints.display()
    );
    assert_no_files_left(&prefix);
}

#[test]
fn a_recorded_run_replays_into_a_fresh_learner_and_bad_files_are_refused() {
    let _serial = serial();
    let scratch = Scratch::new("record");
    let run_file = write_run_file(&scratch.0, 1500, 1, 1, 0.5);
    let mut launcher = Launcher::start(&run_file, &["--no-eval", "--record", "rec.mcap"]);
    let run_dir = launcher.run_dir();
    let code = launcher.wait_exit(Duration::from_secs(300));
    assert_eq!(code, Some(0), "stdout: {:#?}", launcher.stdout);
    let recording = run_dir.join("rec.mcap");

    // Offline training from the file alone: a learner and a feeder, no actors.
    let mut replay = Launcher::start_with(&[
        "replay",
        "--mcap",
        recording.to_str().unwrap(),
        "--runs-root",
        scratch.0.join("replays").to_str().unwrap(),
        "--no-eval",
    ]);
    let announced = replay.wait_line("replaying", Duration::from_secs(30));
    let recorded: u64 = announced
        .split_whitespace()
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    // The learner accepts exactly its budget, and records each transition it accepts.
    assert_eq!(recorded, 1500, "the recording holds {recorded} transitions");
    let replay_dir = replay.run_dir();
    let code = replay.wait_exit(Duration::from_secs(300));
    assert_eq!(code, Some(0), "stdout: {:#?}", replay.stdout);
    let learner = read_csv(&replay_dir.join("learner.csv"));
    let replayed: u64 = learner.last().unwrap()["transitions_accepted"]
        .parse()
        .unwrap();
    assert_eq!(
        replayed, recorded,
        "the learner did not receive every recorded transition"
    );

    // A recording with bad transitions (every 10th observation NaN) beside a good one: the
    // learner refuses exactly those, and the replay says so per file.
    let bad = scratch.0.join("bad.mcap");
    {
        let (good, _) = TranscriptReader::read_all(&recording).unwrap();
        let meta = RunMetadata::new("static", 1, "sac", 0.5);
        let mut writer = TranscriptWriter::create(&bad, &meta).unwrap();
        for (i, t) in good.iter().enumerate() {
            let mut t = *t;
            if i % 10 == 0 {
                t.observation[0] = f32::NAN;
            }
            writer.write(&t).unwrap();
        }
        writer.finish().unwrap();
    }
    let mut replay = Launcher::start_with(&[
        "replay",
        "--mcap",
        recording.to_str().unwrap(),
        "--mcap",
        bad.to_str().unwrap(),
        "--runs-root",
        scratch.0.join("replays").to_str().unwrap(),
        "--no-eval",
    ]);
    let code = replay.wait_exit(Duration::from_secs(300));
    assert_eq!(code, Some(0), "stdout: {:#?}", replay.stdout);
    let said = replay.stdout.join("\n");
    assert!(
        said.contains("rec.mcap: published 1500 of 1500 transitions; the learner refused none"),
        "{said}"
    );
    assert!(
        said.contains(
            "bad.mcap: published 1500 of 1500 transitions; the learner refused 150 (non-finite 150)"
        ),
        "{said}"
    );

    // A file that is not MCAP: one line naming it, exit code 2, nothing started.
    let garbage = scratch.0.join("garbage.mcap");
    std::fs::write(&garbage, b"this is not an mcap file at all").unwrap();
    let out = Command::new(bin_dir().join("launcher"))
        .args(["replay", "--mcap", garbage.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("garbage.mcap"), "{stderr}");
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
}

#[test]
fn gps_on_two_worlds_is_driven_by_the_mpc_in_both_and_evaluated_on_an_unseen_one() {
    let _serial = serial();
    let scratch = Scratch::new("worlds");
    // 5000 steps: the MPC drives every episode and, since it plans around boxes as boxes, no
    // longer collides in these worlds, so episodes run to the worlds' 1000-step limit; two
    // finished episodes per actor need 2000 steps each.
    let run_file = write_run_file(&scratch.0, 5000, 2, 1, 0.25);
    let mut launcher = Launcher::start(
        &run_file,
        &[
            "--algo",
            "gps",
            "--world",
            "train1,train2",
            "--eval-world",
            "unseen",
        ],
    );
    let prefix = launcher.prefix();
    let run_dir = launcher.run_dir();
    let code = launcher.wait_exit(Duration::from_secs(400));
    assert_eq!(code, Some(0), "stdout: {:#?}", launcher.stdout);
    assert!(
        launcher
            .stdout
            .iter()
            .any(|l| l.contains("| GPS | unseen | 70 |")),
        "no GPS row for the unseen world in {:#?}",
        launcher.stdout
    );
    let episodes = read_csv(&run_dir.join("episodes.csv"));
    assert!(episodes.len() >= 4, "{episodes:?}");
    // GPS: the MPC drives every episode (eps = 1), whatever the run file's eps0 said.
    assert!(
        episodes
            .iter()
            .all(|e| e["source"] == "mpc" && e["mpc_rate"] == "1.00000"),
        "{episodes:?}"
    );
    // Every episode drew one of the training worlds, and both were drawn; the expert served
    // both (MPC episodes that reach goals in each world).
    for world in ["train1", "train2"] {
        assert!(
            episodes
                .iter()
                .any(|e| e["world"] == world && e["goals"].parse::<u32>().unwrap() > 0),
            "no MPC episode reached a goal in {world}: {episodes:?}"
        );
    }
    assert!(
        episodes
            .iter()
            .all(|e| e["world"] == "train1" || e["world"] == "train2")
    );
    let evals = read_csv(&run_dir.join("evals.csv"));
    assert!(
        !evals.is_empty() && evals.iter().all(|r| r["world"] == "unseen"),
        "{evals:?}"
    );
    let run_toml = std::fs::read_to_string(run_dir.join("run.toml")).unwrap();
    assert!(
        run_toml.contains("\"train1\"") && run_toml.contains("\"train2\""),
        "{run_toml}"
    );
    assert_no_files_left(&prefix);
}
