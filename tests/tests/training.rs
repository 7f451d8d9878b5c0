//! End-to-end: the real launcher, learner, experts and actors over real shared memory.

use std::os::unix::fs::PermissionsExt;
use std::process::Command;
use std::time::{Duration, Instant};

use shm_types::cleanup::leftover_files;
use tests::*;

fn assert_no_files_left(prefix: &str) {
    let left = leftover_files(prefix, std::path::Path::new("/tmp/iceoryx2"));
    assert!(left.is_empty(), "run {prefix} left files behind: {left:?}");
}

#[test]
fn a_short_run_trains_with_both_actors_and_sources_and_ends_with_an_evaluation() {
    let _serial = serial();
    let scratch = Scratch::new("short");
    let run_file = write_run_file(&scratch.0, 2500, 2, 1, 0.5);
    let mut launcher = Launcher::start(&run_file, &[]);
    let prefix = launcher.prefix();
    let run_dir = launcher.run_dir();
    let code = launcher.wait_exit(Duration::from_secs(400));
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
    // The actors ran with newer and newer weights as the learner broadcast them.
    let versions: Vec<u64> = episodes
        .iter()
        .map(|e| e["policy_version"].parse().unwrap())
        .collect();
    assert_eq!(
        versions.first(),
        Some(&0),
        "the first episode runs the initial policy"
    );
    assert!(
        *versions.iter().max().unwrap() >= 2,
        "policy versions never increased: {versions:?}"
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
    let mode = std::fs::metadata(&run_dir).unwrap().permissions().mode();
    assert_eq!(
        mode & 0o077,
        0,
        "run directory is readable by others: {mode:o}"
    );
    assert_no_files_left(&prefix);
}

#[test]
fn killed_actor_and_expert_are_restarted_and_the_run_goes_on() {
    let _serial = serial();
    let scratch = Scratch::new("kill");
    let run_file = write_run_file(&scratch.0, 6000, 2, 1, 0.5);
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
    let episodes = read_csv(&run_dir.join("episodes.csv"));
    let restarted_actor_episodes = episodes
        .iter()
        .filter(|e| e["actor_id"] == "0")
        .map(|e| e["episode"].parse::<u64>().unwrap())
        .collect::<Vec<_>>();
    assert!(
        restarted_actor_episodes.windows(2).any(|w| w[1] < w[0]),
        "actor 0's episode counter never restarted: {restarted_actor_episodes:?}"
    );
    assert_no_files_left(&prefix);
}

#[test]
fn an_expert_attached_by_hand_serves_and_sigint_stops_everything_cleanly() {
    let _serial = serial();
    let scratch = Scratch::new("attach");
    // No expert of its own and every episode wants the MPC: all fall back until one attaches.
    let run_file = write_run_file(&scratch.0, 1_000_000, 2, 0, 1.0);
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

    // Stop our hand-started expert first: what is left after the launcher's SIGINT is then
    // entirely the launcher's responsibility.
    // SAFETY: kill(2) on our own child.
    unsafe {
        libc::kill(expert.id() as libc::pid_t, libc::SIGINT);
    }
    let status = expert.wait().expect("wait for the attached expert");
    assert!(
        status.success(),
        "the attached expert did not stop cleanly: {status}"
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
    let checkpoints = run_dir.join("learner").join("checkpoints");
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
