//! Fault injection with the real binaries: what happens to a run's processes when the one
//! that supervises them dies without a word.

use std::process::Command;
use std::time::{Duration, Instant};

use shm_types::RunNamespace;
use shm_types::cleanup::leftover_files;
use tests::*;

#[test]
fn after_kill_9_of_the_launcher_its_children_and_a_hand_attached_expert_exit() {
    let _serial = serial();
    let scratch = Scratch::new("launcher-kill9");
    // No launcher-started expert: the only expert is the hand-attached one.
    let run_file = write_run_file(&scratch.0, 1_000_000, 1, 0, 1.0);
    let mut launcher = Launcher::start(&run_file, &["--no-eval"]);
    let prefix = launcher.prefix();
    let run_dir = launcher.run_dir();
    let mut expert = Command::new(bin_dir().join("mpc-expert"))
        .args(["--run", &prefix])
        .spawn()
        .expect("start an expert by hand");
    wait_until(
        Duration::from_secs(120),
        "an MPC episode from the attached expert",
        || {
            read_csv(&run_dir.join("episodes.csv"))
                .iter()
                .any(|e| e["source"] == "mpc")
        },
    );
    let children = |what: &str| pids_with_args(&[what, &prefix]);
    assert!(!children("learner").is_empty() && !children("actor").is_empty());

    let killed = Instant::now();
    kill9(launcher.child.id());
    let _ = launcher.child.wait();
    // The launcher's children get SIGTERM from the kernel (PR_SET_PDEATHSIG) and stop
    // cleanly; the expert sees the launcher's node dead and stops too.
    let status = wait_child(
        &mut expert,
        Duration::from_secs(10),
        "the expert attached to a killed launcher",
    );
    let took = killed.elapsed();
    assert!(status.success(), "the attached expert failed: {status}");
    assert!(
        took < Duration::from_secs(2),
        "the attached expert took {took:?} to notice"
    );
    wait_until(
        Duration::from_secs(5),
        "the launcher's children to exit",
        || children("learner").is_empty() && children("actor").is_empty(),
    );
    // Nobody was left to remove the run's files: `launcher clean` (which every launcher start
    // also runs) finds the run dead and removes them, and nothing of a live run.
    let live = RunNamespace::unique("live");
    let bystander = live.node("bystander").expect("a live run's node");
    assert!(!leftover_files(live.prefix(), &live.root_dir()).is_empty());
    assert!(!leftover_files(&prefix, &live.root_dir()).is_empty());
    let out = Command::new(bin_dir().join("launcher"))
        .arg("clean")
        .output()
        .expect("run launcher clean");
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "launcher clean failed: {said}");
    assert!(
        said.contains(&prefix),
        "launcher clean did not name the dead run: {said}"
    );
    assert_no_files_left(&prefix);
    assert!(
        !leftover_files(live.prefix(), &live.root_dir()).is_empty(),
        "launcher clean removed a live run's files"
    );
    drop(bystander);
    let _ = live.remove_files();
}
