//! Solve-time and IPC benchmarks of the expert (run with `cargo bench -p mpc-expert`).
//!
//! 1. Over a fixed, seeded set of instances (random start, goal and 3-6 discs, some moving),
//!    a closed loop on the exact unicycle: every step is timed in RTI mode (warm start) and,
//!    at the same state, in converged mode from a cold start. Each RTI step is also solved
//!    `RTI_REPEATS` times from the same guess (a deterministic solve: same result) and the
//!    fastest kept: on a shared VM a single timing includes the neighbours' preemptions (the
//!    slowest steps differed from run to run), the fastest of three is the solver's own tail.
//! 2. The planner's field build (Dijkstra), which moving obstacles pay every step.
//! 3. The client-to-expert round trip over iceoryx2 against the real `mpc-expert` process,
//!    minus the solve time the expert reports.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use mpc_expert::config::{MpcParams, SolveMode};
use mpc_expert::dynamics::rk4;
use mpc_expert::eval::percentile;
use mpc_expert::expert_world::static_world;
use mpc_expert::obstacle::Obstacle;
use mpc_expert::planner::GoalField;
use mpc_expert::sqp::{Expert, Problem, WarmStart};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shm_types::cleanup::RunFilesGuard;
use shm_types::endpoints::ExpertClient;
use shm_types::{ExpertObstacle, ExpertRequest, RunNamespace};

struct Case {
    x0: [f64; 3],
    goal: [f64; 2],
    obstacles: Vec<Obstacle>,
}

fn cases(n: usize) -> Vec<Case> {
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    (0..n)
        .map(|i| {
            let x0 = [
                rng.random_range(-2.5..-1.5),
                rng.random_range(-2.5..2.5),
                rng.random_range(-3.1..3.1),
            ];
            let goal = [rng.random_range(1.5..2.5), rng.random_range(-2.5..2.5)];
            let count = rng.random_range(3..=6);
            let obstacles = (0..count)
                .map(|_| Obstacle {
                    x: rng.random_range(-1.0..1.0),
                    y: rng.random_range(-2.0..2.0),
                    r: rng.random_range(0.15..0.4),
                    vx: if i % 2 == 1 {
                        rng.random_range(-0.2..0.2)
                    } else {
                        0.0
                    },
                    vy: if i % 2 == 1 {
                        rng.random_range(-0.2..0.2)
                    } else {
                        0.0
                    },
                    ..Obstacle::fixed(0.0, 0.0, 0.0)
                })
                .collect();
            Case {
                x0,
                goal,
                obstacles,
            }
        })
        .collect()
}

/// CPU time of this thread, microseconds: on a loaded shared machine wall time measures the
/// neighbours too, CPU time measures the solver.
fn cpu_us() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec through a valid pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as u64 * 1_000_000 + ts.tv_nsec as u64 / 1000
}

fn report(name: &str, v: Vec<u64>) {
    report_in(name, v, "us");
}

fn report_in(name: &str, mut v: Vec<u64>, unit: &str) {
    v.sort_unstable();
    println!(
        "{name:<36} n={:<5} p50={:>6} {unit}  p99={:>6} {unit}  max={:>6} {unit}",
        v.len(),
        percentile(&v, 50.0),
        percentile(&v, 99.0),
        v.last().copied().unwrap_or(0)
    );
}

/// Solves per RTI step for the "fastest of" statistic.
const RTI_REPEATS: usize = 3;

fn solve_times() {
    let p = MpcParams::default();
    let w = static_world();
    let steps = 40;
    let mut rti = Vec::new();
    let mut rti_cpu = Vec::new();
    let mut rti_static = Vec::new();
    let mut rti_best = Vec::new();
    let mut conv = Vec::new();
    let mut conv_cpu = Vec::new();
    let mut conv_iters = Vec::new();
    let mut e_rti = Expert::new(p.clone()).unwrap();
    let mut e_conv = Expert::new(p.clone()).unwrap();
    for (i, c) in cases(20).iter().enumerate() {
        let mut ws = WarmStart::default();
        let mut x = c.x0;
        for k in 0..steps {
            let t = k as f64 * p.dt_s();
            let obs: Vec<Obstacle> = c
                .obstacles
                .iter()
                .map(|o| {
                    let q = o.centre_at(t);
                    Obstacle {
                        x: q[0],
                        y: q[1],
                        ..*o
                    }
                })
                .collect();
            let pb = Problem {
                world: &w,
                x0: x,
                goal: c.goal,
                obstacles: &obs,
                policy_action: None,
            };
            let guess = ws.guess(x, c.goal, &w, &p);
            let warm = guess.is_some();
            let c0 = cpu_us();
            let s = e_rti.solve_with_mode(&pb, guess.clone(), SolveMode::Rti);
            let c1 = cpu_us();
            if warm {
                // The single timing above comes first, so the repeats cannot warm its caches.
                let mut best = s.solve_us;
                for _ in 1..RTI_REPEATS {
                    let again = e_rti.solve_with_mode(&pb, guess.clone(), SolveMode::Rti);
                    best = best.min(again.solve_us);
                }
                rti_best.push(best);
                rti.push(s.solve_us);
                rti_cpu.push(c1 - c0);
                if i % 2 == 0 {
                    rti_static.push(s.solve_us);
                }
            }
            ws.update(&s, c.goal, &w);
            let c0 = cpu_us();
            let sc = e_conv.solve_with_mode(&pb, None, SolveMode::Converged);
            conv_cpu.push(cpu_us() - c0);
            conv.push(sc.solve_us);
            conv_iters.push(sc.iterations as u64);
            x = rk4(&x, &s.action, p.dt_s());
        }
    }
    println!(
        "solve time, N = {}, {} RTI iterations, 20 instances x {steps} closed-loop steps",
        p.horizon_steps, p.rti_iterations
    );
    report("RTI (warm), all instances", rti);
    report("RTI (warm), CPU time", rti_cpu);
    report("RTI (warm), static instances", rti_static);
    report(&format!("RTI (warm), fastest of {RTI_REPEATS}"), rti_best);
    report("converged (cold start)", conv);
    report("converged (cold start), CPU time", conv_cpu);
    report_in("converged: SQP iterations", conv_iters, "it");
}

/// One QP (update + solve) in isolation, on the linearisation of a cold start.
fn qp_times() {
    use mpc_expert::ocp::{Ocp, Trajectory, heading_reference};
    use mpc_expert::qp::{Linearisation, QpSolver};
    let p = MpcParams::default();
    let w = static_world();
    let c = &cases(1)[0];
    let traj = Trajectory::standing(c.x0, p.horizon_steps);
    let reference = [c.goal[0], c.goal[1], heading_reference(&c.x0, c.goal)];
    let ocp = Ocp {
        params: &p,
        world: &w,
        x0: c.x0,
        reference,
        obstacles: &c.obstacles,
        policy_action: None,
    };
    let mut lin = Linearisation::default();
    let mut qp = QpSolver::new(&p);
    let (mut wall, mut cpu, mut ipm) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..200 {
        let (t0, c0) = (Instant::now(), cpu_us());
        lin.build(&ocp, &traj);
        let step = qp.solve(&lin, p.slack_weight).unwrap();
        cpu.push(cpu_us() - c0);
        wall.push(t0.elapsed().as_micros() as u64);
        ipm.push(step.ipm_iterations as u64);
    }
    report("one QP (linearise + update + solve)", wall);
    report("one QP, CPU time", cpu);
    report_in("one QP: interior-point iterations", ipm, "it");
}

fn planner_times() {
    let p = MpcParams::default();
    let w = static_world();
    let mut t = Vec::new();
    let mut t_cpu = Vec::new();
    for c in cases(20) {
        let s = Instant::now();
        let c0 = cpu_us();
        let f = GoalField::build(&p, &w, c.goal, &c.obstacles);
        std::hint::black_box(f.lookahead([c.x0[0], c.x0[1]], p.lookahead_m));
        t_cpu.push(cpu_us() - c0);
        t.push(s.elapsed().as_micros() as u64);
    }
    report("planner field build (Dijkstra)", t);
    report("planner field build, CPU time", t_cpu);
}

fn ipc_round_trip() {
    set_log_level(LogLevel::Warn);
    let guard = RunFilesGuard::new(RunNamespace::unique("mpcbench"));
    let ns = guard.namespace().clone();
    let mut child = Command::new(env!("CARGO_BIN_EXE_mpc-expert"))
        .args(["--run", ns.prefix(), "--id", "0"])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .spawn()
        .expect("spawn mpc-expert");
    let mut overhead = Vec::new();
    let mut rtt = Vec::new();
    {
        let node = ns.node("bench-client").unwrap();
        let client = ExpertClient::open(&ns, &node, 0).unwrap();
        let p = MpcParams::default();
        let w = static_world();
        let c = &cases(1)[0];
        let obs: Vec<ExpertObstacle> = c
            .obstacles
            .iter()
            .map(|o| ExpertObstacle::disc(o.x as f32, o.y as f32, o.r as f32, 0.0, 0.0))
            .collect();
        let mut x = c.x0;
        let start = Instant::now();
        for k in 0..400u64 {
            let mut req =
                ExpertRequest::new(k, 0, w, x.map(|v| v as f32), c.goal.map(|v| v as f32));
            req.set_obstacles(&obs);
            req.reset_warm_start = u8::from(k % 40 == 0);
            let t0 = Instant::now();
            let Some(pending) = client.send(&req).unwrap() else {
                assert!(
                    start.elapsed() < Duration::from_secs(30),
                    "no expert appeared"
                );
                std::thread::sleep(Duration::from_millis(10));
                continue;
            };
            let r = loop {
                if let Some(r) = pending.receive().unwrap() {
                    break *r;
                }
                // Yield, not spin: the expert needs a core of this 2-core machine to answer.
                std::thread::yield_now();
            };
            let total = t0.elapsed().as_micros() as u64;
            if k % 40 != 0 && k > 40 {
                rtt.push(total);
                overhead.push(total.saturating_sub(r.solve_time_us as u64));
            }
            let a = [r.action[0] as f64, r.action[1] as f64];
            x = rk4(&x, &a, p.dt_s());
            if k % 40 == 39 {
                x = c.x0;
            }
        }
    }
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let _ = child.wait();
    report("IPC round trip (incl. solve)", rtt);
    report("IPC overhead (round trip - solve)", overhead);
    drop(guard);
}

fn main() {
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "load average at start: {}",
        load.split_whitespace()
            .take(3)
            .collect::<Vec<_>>()
            .join(" ")
    );
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    qp_times();
    solve_times();
    planner_times();
    ipc_round_trip();
}
