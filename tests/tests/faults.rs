//! Fault injection with the real binaries: a launcher killed without a word, processes stopped
//! and continued, a learner killed while it records, a soak of many producers. Each test is
//! bounded in time. (A stopped or starved expert: `expert_wait.rs`.)

use std::process::Command;
use std::time::{Duration, Instant};

use shm_types::RunNamespace;
use shm_types::cleanup::leftover_files;
use tests::*;
use transition_log::TranscriptReader;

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

#[test]
fn an_expert_and_a_learner_stopped_and_continued_go_on() {
    // Ctrl-Z and `fg`, a debugger, a frozen cgroup: SIGSTOP, then SIGCONT. Linux fails a
    // blocking epoll_wait with EINTR when the process continues; the expert and the learner took
    // that for SIGINT and stopped: the run went on without an expert (it exited 0, so nothing
    // restarted it), or ended with its learner. Both must be in that wait when stopped: an
    // idle expert (no MPC episodes here) nearly always is, and the learner is once the actor
    // is stopped first (no transitions, so no updates allowed). The budget is more than any
    // machine trains in the test's seconds: a run that finished its budget would end its
    // learner too, and say nothing about SIGCONT. The actor waits for the learner however long
    // it is silent: one that went on unthrottled while the learner was slow to start (a loaded
    // machine) would leave it a backlog of thousands of updates, and the learner would not run
    // out of work within the test.
    let _serial = serial();
    let scratch = Scratch::new("stop-continue");
    let run_file = write_run_file_with(
        &scratch.0,
        1_000_000,
        1,
        1,
        0.0,
        "learner_timeout_s = 3600.0",
    );
    let mut launcher = Launcher::start(&run_file, &["--no-eval"]);
    let prefix = launcher.prefix();
    let learner_csv = launcher.run_dir().join("learner.csv");
    let updates = || {
        read_csv(&learner_csv)
            .last()
            .map_or(0, |row| row["updates"].parse::<u64>().unwrap_or(0))
    };
    wait_until(
        Duration::from_secs(120),
        "the learner's first updates",
        || updates() > 0,
    );
    let roles = ["actor", "mpc-expert", "learner"];
    let pids: Vec<u32> = roles
        .iter()
        .flat_map(|role| pids_with_args(&[role, &prefix]))
        .collect();
    assert_eq!(pids.len(), 3, "one process per role: {pids:?}");
    for _ in 0..3 {
        signal_pid(pids[0], libc::SIGSTOP);
        // The learner works off the transitions it was sent, then waits for more.
        wait_until_explained(
            Duration::from_secs(60),
            "the learner to run out of work",
            || {
                let before = updates();
                std::thread::sleep(Duration::from_millis(1500));
                updates() == before
            },
            || format!("learner.csv ends with {:?}", read_csv(&learner_csv).last()),
        );
        pids[1..]
            .iter()
            .for_each(|&pid| signal_pid(pid, libc::SIGSTOP));
        std::thread::sleep(Duration::from_millis(300));
        pids.iter().for_each(|&pid| signal_pid(pid, libc::SIGCONT));
        std::thread::sleep(Duration::from_millis(300));
    }
    // The run trains on: new updates need the actor's transitions and the learner's work.
    let continued = updates();
    wait_until(
        Duration::from_secs(60),
        "updates after the last SIGCONT",
        || updates() > continued,
    );
    // The learner first: an actor whose learner ended stops too.
    for (role, pid) in roles.iter().zip(&pids).rev() {
        assert_eq!(
            pids_with_args(&[role, &prefix]),
            [*pid],
            "the {role} did not go on after SIGCONT"
        );
    }
    launcher.signal(libc::SIGINT);
    let code = launcher.wait_exit(Duration::from_secs(30));
    assert_eq!(code, Some(130), "stdout: {:#?}", launcher.stdout);
    assert_no_files_left(&prefix);
}

#[test]
fn a_learner_killed_while_recording_comes_back_and_records_on_in_a_new_segment() {
    let _serial = serial();
    let scratch = Scratch::new("record-kill9");
    let run_file = write_run_file(&scratch.0, 2500, 1, 1, 0.5);
    let mut launcher = Launcher::start(&run_file, &["--no-eval", "--record", "rec.mcap"]);
    let prefix = launcher.prefix();
    let run_dir = launcher.run_dir();
    let checkpoints = run_dir.join("learner").join("checkpoints");
    // After a complete checkpoint (every 500 updates here), so the restart resumes from it: one
    // still being written is a hidden `.tmp-` directory (a kill then means a fresh restart).
    wait_until(Duration::from_secs(200), "a learner checkpoint", || {
        std::fs::read_dir(&checkpoints).is_ok_and(|d| {
            d.flatten()
                .any(|e| e.file_name().to_string_lossy().starts_with("ckpt-"))
        })
    });
    let learners = pids_with_args(&["learner", &prefix]);
    assert_eq!(learners.len(), 1, "{learners:?}");
    kill9(learners[0]);
    wait_until(Duration::from_secs(30), "a restarted learner", || {
        let now = pids_with_args(&["learner", &prefix]);
        !now.is_empty() && now != learners
    });
    let code = launcher.wait_exit(Duration::from_secs(300));
    assert_eq!(code, Some(0), "stdout: {:#?}", launcher.stdout);

    // The killed learner's segment is cut off but readable; the restarted one's is whole.
    let (before, cut) = TranscriptReader::read_all(run_dir.join("rec.mcap")).unwrap();
    let (after, whole) = TranscriptReader::read_all(run_dir.join("rec.1.mcap")).unwrap();
    assert!(cut.recovered_from_truncated, "{cut:?}");
    assert!(!whole.recovered_from_truncated, "{whole:?}");
    assert!(!before.is_empty() && !after.is_empty());
    assert!(!run_dir.join("rec.2.mcap").exists());
    // The restarted learner took its checkpoint and the write-ahead log: what the killed one
    // accepted (the first segment, flushed at the same 1 s as the log) is in its buffer, give
    // or take that second.
    let learner = read_csv(&run_dir.join("learner.csv"));
    let accepted: usize = learner.last().unwrap()["transitions_accepted"]
        .parse()
        .unwrap();
    let recorded = before.len() + after.len();
    assert!(
        accepted + 200 >= recorded,
        "the learner ends with {accepted} transitions, the recording has {recorded}"
    );
    let log = std::fs::read_to_string(run_dir.join("logs").join("learner.log")).unwrap();
    assert!(
        log.contains("transitions recovered from the write-ahead log"),
        "{log}"
    );
    assert_no_files_left(&prefix);
}

#[test]
fn a_run_whose_launcher_was_killed_resumes_once_and_finishes_its_own_budget() {
    let _serial = serial();
    let scratch = Scratch::new("resume");
    let run_file = write_run_file(&scratch.0, 2500, 1, 1, 0.5);
    let mut first = Launcher::start(&run_file, &["--no-eval"]);
    let prefix = first.prefix();
    let run_dir = first.run_dir();
    let accepted = |dir: &std::path::Path| -> u64 {
        read_csv(&dir.join("learner.csv"))
            .last()
            .map_or(0, |r| r["transitions_accepted"].parse().unwrap())
    };
    wait_until(
        Duration::from_secs(200),
        "1,000 accepted transitions",
        || accepted(&run_dir) >= 1000,
    );
    let resume = |dir: &std::path::Path| {
        Command::new(bin_dir().join("launcher"))
            .arg("--resume")
            .arg(dir)
            .env("MPCNAV_BIN_DIR", bin_dir())
            .output()
            .expect("run launcher --resume")
    };
    // A live run is not resumed a second time.
    let busy = resume(&run_dir);
    let said = String::from_utf8_lossy(&busy.stderr);
    assert_eq!(busy.status.code(), Some(2), "{said}");
    assert!(said.contains("in use"), "{said}");

    kill9(first.child.id());
    let _ = first.child.wait();
    wait_until(
        Duration::from_secs(10),
        "the killed run's children to exit",
        || pids_with_args(&["learner", &prefix]).is_empty(),
    );
    let before = accepted(&run_dir);
    let evals_before = read_csv(&run_dir.join("evals.csv")).len();

    let mut second = Launcher::start_with(&["--resume", run_dir.to_str().unwrap()]);
    second.wait_line("resuming", Duration::from_secs(30));
    let prefix2 = second.prefix();
    assert_eq!(
        second.run_dir(),
        run_dir,
        "a resumed run keeps its directory"
    );
    // The actor goes on with the run's episode count (its MPC-rate schedule), not from 0.
    wait_until(Duration::from_secs(60), "a resumed actor", || {
        !pids_with_args(&["actor", &prefix2]).is_empty()
    });
    assert!(
        !pids_with_args(&["actor", &prefix2, "--start-run-episode"]).is_empty(),
        "the resumed actor starts the MPC-rate schedule over"
    );
    assert_eq!(second.wait_exit(Duration::from_secs(300)), Some(0));

    // The budget counted on: the learner ends at the run's 2,500, not 2,500 more.
    let learner = read_csv(&run_dir.join("learner.csv"));
    let after = accepted(&run_dir);
    assert!(before >= 1000 && after == 2500, "{before} then {after}");
    let walls: Vec<f64> = learner
        .iter()
        .map(|r| r["wall_s"].parse().unwrap())
        .collect();
    assert!(
        walls.windows(2).all(|w| w[1] >= w[0] - 1.0),
        "the appended CSV's clock went back: {walls:?}"
    );
    // One evaluation per 1,000 steps over both parts, none repeated at the resume.
    let evals: Vec<u64> = read_csv(&run_dir.join("evals.csv"))
        .iter()
        .map(|r| r["env_steps"].parse::<u64>().unwrap() / 1000)
        .collect();
    assert!(evals.len() > evals_before, "{evals:?}");
    let mut marks = evals.clone();
    marks.dedup();
    assert_eq!(marks, evals, "an evaluation mark ran twice: {evals:?}");

    // TensorBoard's own reader sees both launches as one run (one event file each) whose
    // series never step back, as a stretch recorded twice would; every evaluation is there at
    // its env steps, every episode and the learner's last update count too.
    let tb_dir = run_dir.join("tb");
    assert_eq!(
        std::fs::read_dir(&tb_dir).unwrap().count(),
        2,
        "one event file per launch"
    );
    let tb = tensorboard_scalars(&tb_dir);
    let board = tb["."].as_object().expect("the run's series");
    for (tag, points) in board {
        let steps: Vec<u64> = series(points).iter().map(|p| p.0).collect();
        assert!(
            steps.windows(2).all(|w| w[1] >= w[0]),
            "{tag} steps back: {steps:?}"
        );
    }
    let eval_rows = read_csv(&run_dir.join("evals.csv"));
    let world = &eval_rows[0]["world"];
    let on_board: Vec<(u64, f64)> = series(&board[&format!("eval/{world}/success")]);
    let in_csv: Vec<(u64, f64)> = eval_rows
        .iter()
        .map(|r| {
            (
                r["env_steps"].parse().unwrap(),
                r["success"].parse().unwrap(),
            )
        })
        .collect();
    assert_eq!(on_board.len(), in_csv.len(), "{on_board:?} vs {in_csv:?}");
    for ((s1, v1), (s2, v2)) in on_board.iter().zip(&in_csv) {
        assert!(
            s1 == s2 && (v1 - v2).abs() < 1e-4,
            "{on_board:?} vs {in_csv:?}"
        );
    }
    let episodes = read_csv(&run_dir.join("episodes.csv")).len();
    let episode_points = series(&board["train/mpc_rate"]).len();
    // kill -9 between an episode's CSV row and its event would lose that one event.
    assert!(
        episode_points == episodes || episode_points + 1 == episodes,
        "{episode_points} episodes on the board, {episodes} in episodes.csv"
    );
    let last_updates: f64 = learner.last().unwrap()["updates"].parse().unwrap();
    assert_eq!(
        series(&board["learner/updates"]).last().unwrap().1,
        last_updates
    );

    // The same command again trains nothing.
    let again = resume(&run_dir);
    assert_eq!(again.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&again.stdout).contains("nothing to resume"));
    assert_eq!(read_csv(&run_dir.join("learner.csv")).len(), learner.len());
    assert_no_files_left(&prefix2);
}

/// The number after `key` (`key: N` or `key=N`) on the last line of `log` that has `event`.
fn logged_number(log: &str, event: &str, key: &str) -> Option<u64> {
    let line = log.lines().rev().find(|l| l.contains(event))?;
    let at = line.find(key)? + key.len();
    let rest = line[at..].trim_start_matches([':', '=', ' ']);
    rest.split(|c: char| !c.is_ascii_digit())
        .next()?
        .parse()
        .ok()
}

#[test]
fn eight_actors_and_two_experts_on_two_cores_lose_no_transition() {
    let _serial = serial();
    let scratch = Scratch::new("soak");
    let run_file = write_run_file(&scratch.0, 6000, 8, 2, 0.25);
    let mut launcher = Launcher::start(&run_file, &["--no-eval"]);
    let prefix = launcher.prefix();
    let run_dir = launcher.run_dir();
    assert_eq!(launcher.wait_exit(Duration::from_secs(400)), Some(0));

    // Every transition an actor published reached the learner: accepted + rejected + those
    // past the budget = sent. The throttle holds the fleet to at most two fair shares per actor
    // beyond the budget (`shm_types::LearnerStatus`: one share, plus what an actor sent between
    // the learner's last read and its status), each share at most ceil(lead / (actors + 1)).
    let mut sent = 0;
    // Actors that heard no learner status for the learner timeout and went on unthrottled
    // (a starved learner on a loaded machine): more than one of theirs may come past the budget.
    let mut unthrottled = Vec::new();
    for id in 0..8 {
        let log = std::fs::read_to_string(run_dir.join(format!("logs/actor-{id}.log"))).unwrap();
        sent += logged_number(&log, "actor stopped", "transitions_published")
            .unwrap_or_else(|| panic!("actor {id} logged no report: {log}"));
        if log.contains("going on without rate limiting") {
            unthrottled.push(id);
        }
    }
    let learner = read_csv(&run_dir.join("learner.csv"));
    let last = learner.last().unwrap();
    let accepted: u64 = last["transitions_accepted"].parse().unwrap();
    let rejected: u64 = last["transitions_rejected"].parse().unwrap();
    let log = std::fs::read_to_string(run_dir.join("logs/learner.log")).unwrap();
    let past_budget = logged_number(&log, "learner finished", "past_budget")
        .unwrap_or_else(|| panic!("the learner logged no summary: {log}"));
    assert_eq!(
        accepted + rejected + past_budget,
        sent,
        "sent {sent}: accepted {accepted}, rejected {rejected}, past the budget {past_budget}"
    );
    assert_eq!((accepted, rejected), (6000, 0));
    // The learner's `allowance_lead` (its default here), the most headroom a status can give,
    // as the final checkpoint records it.
    let lead = checkpoint_state(&newest_checkpoint(&run_dir))["config"]["allowance_lead"]
        .as_u64()
        .expect("allowance_lead in the checkpoint's config");
    let bound = 2 * 8 * lead.div_ceil(8 + 1);
    assert!(
        past_budget <= bound,
        "{past_budget} transitions past the budget (at most {bound}); actors that went on unthrottled: {unthrottled:?}"
    );

    // The actors act with fresh weights: an episode's policy version is at most a few
    // broadcasts (50 updates each) behind the learner's newest at that moment.
    let versions: Vec<(f64, u64)> = learner
        .iter()
        .map(|r| {
            (
                r["wall_s"].parse().unwrap(),
                r["policy_version"].parse().unwrap(),
            )
        })
        .collect();
    let mut worst = 0;
    for e in read_csv(&run_dir.join("episodes.csv")) {
        let at: f64 = e["wall_s"].parse().unwrap();
        let used: u64 = e["policy_version"].parse().unwrap();
        let newest = versions
            .iter()
            .take_while(|(t, _)| *t <= at)
            .last()
            .map_or(0, |v| v.1);
        worst = worst.max(newest.saturating_sub(used));
    }
    assert!(
        worst <= 10,
        "an episode ran {worst} versions behind the learner"
    );
    assert_no_files_left(&prefix);
}
