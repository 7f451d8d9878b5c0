//! The expert process answers a real client over iceoryx2 and stops cleanly on SIGTERM.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use mpc_expert::expert_world::static_world;
use shm_types::cleanup::RunFilesGuard;
use shm_types::endpoints::ExpertClient;
use shm_types::{ExpertObstacle, ExpertRequest, ExpertStatus, RunNamespace};

/// Kills the child if the test fails before it is stopped, so no process outlives the test.
struct ChildGuard(Option<Child>);
impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

const DEADLINE: Duration = Duration::from_secs(30);

/// `mpc-expert --run PREFIX`, its log on the test's stderr.
fn spawn_expert(ns: &RunNamespace) -> ChildGuard {
    ChildGuard(Some(
        Command::new(env!("CARGO_BIN_EXE_mpc-expert"))
            .args(["--run", ns.prefix()])
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn mpc-expert"),
    ))
}

#[test]
fn expert_answers_a_client_and_exits_on_sigterm() {
    set_log_level(LogLevel::Warn);
    // Dropped last: removes the prefix's files even when an assertion fails.
    let guard = RunFilesGuard::new(RunNamespace::unique("mpcexp"));
    let ns = guard.namespace().clone();
    let mut child = spawn_expert(&ns);
    {
        let node = ns.node("test-client").unwrap();
        let client = ExpertClient::open(&ns, &node, 0).unwrap();
        let start = Instant::now();
        let mut req = ExpertRequest::new(42, 5, static_world(), [-2.0, 0.0, 0.0], [2.0, 0.0]);
        req.reset_warm_start = 1;
        req.set_obstacles(&[ExpertObstacle::disc(0.0, 0.0, 0.5, 0.0, 0.0)]);
        let ask = |req: ExpertRequest| {
            let pending = loop {
                if let Some(pending) = client.send(&req).unwrap() {
                    break pending;
                }
                assert!(start.elapsed() < DEADLINE, "no expert server appeared");
                std::thread::sleep(Duration::from_millis(20));
            };
            loop {
                if let Some(r) = pending.receive().unwrap() {
                    break *r;
                }
                assert!(start.elapsed() < DEADLINE, "no response");
                std::thread::sleep(Duration::from_micros(50));
            }
        };
        let r = ask(req);
        assert_eq!(r.request_id, 42);
        assert_eq!(r.expert_id, 0);
        assert_eq!(r.expert_status(), Some(ExpertStatus::Solved));
        assert!(
            r.action[0] > 0.1,
            "should drive towards the goal: {:?}",
            r.action
        );
        // A malformed request gets an error status back and the server keeps serving.
        let bad = ExpertRequest::new(43, 5, static_world(), [f32::INFINITY, 0.0, 0.0], [2.0, 0.0]);
        assert_eq!(ask(bad).expert_status(), Some(ExpertStatus::Rejected));
        let mut again = req;
        again.request_id = 44;
        again.reset_warm_start = 0;
        assert_eq!(ask(again).expert_status(), Some(ExpertStatus::Solved));
    }
    let pid = child.0.as_ref().unwrap().id().to_string();
    assert!(
        Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .unwrap()
            .success()
    );
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.0.as_mut().unwrap().try_wait().unwrap() {
            break s;
        }
        assert!(start.elapsed() < DEADLINE, "expert did not stop on SIGTERM");
        std::thread::sleep(Duration::from_millis(20));
    };
    child.0 = None;
    assert!(status.success(), "expert exited with {status}");
    drop(guard);
    let left = shm_types::cleanup::leftover_files(ns.prefix(), &ns.root_dir());
    assert!(left.is_empty(), "files left behind: {left:?}");
}

/// CPU seconds (user + system) the kernel has counted for `pid` so far.
fn cpu_seconds(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).expect("/proc/PID/stat");
    // Fields after the command name (which may hold spaces) in parentheses; utime and stime
    // are fields 14 and 15, in clock ticks.
    let after = &stat[stat.rfind(')').expect("comm") + 2..];
    let fields: Vec<&str> = after.split_whitespace().collect();
    let ticks: f64 = fields[11].parse::<f64>().unwrap() + fields[12].parse::<f64>().unwrap();
    // SAFETY: sysconf(3) only reads a system constant.
    ticks / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64
}

#[test]
fn an_idle_expert_sleeps_between_polls() {
    set_log_level(LogLevel::Warn);
    let guard = RunFilesGuard::new(RunNamespace::unique("mpcidle"));
    let ns = guard.namespace().clone();
    let child = spawn_expert(&ns);
    let pid = child.0.as_ref().unwrap().id();
    let node = ns.node("test-client").unwrap();
    let client = ExpertClient::open(&ns, &node, 0).unwrap();
    let start = Instant::now();
    // Serving: one answered request, so the server is past its start-up work.
    let req = ExpertRequest::new(1, 0, static_world(), [-2.0, 0.0, 0.0], [2.0, 0.0]);
    let pending = loop {
        if let Some(pending) = client.send(&req).unwrap() {
            break pending;
        }
        assert!(start.elapsed() < DEADLINE, "no expert server appeared");
        std::thread::sleep(Duration::from_millis(20));
    };
    while pending.receive().unwrap().is_none() {
        assert!(start.elapsed() < DEADLINE, "no response");
        std::thread::sleep(Duration::from_millis(1));
    }
    // Then no requests for two seconds: it polls every millisecond and must sleep in between.
    let (cpu_before, wall) = (cpu_seconds(pid), Instant::now());
    std::thread::sleep(Duration::from_secs(2));
    let share = (cpu_seconds(pid) - cpu_before) / wall.elapsed().as_secs_f64();
    assert!(
        share < 0.1,
        "an idle expert kept {:.0} % of a core busy",
        share * 100.0
    );
    drop((pending, client, node, child));
    drop(guard);
}
