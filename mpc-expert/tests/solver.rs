//! Behaviour of the SQP and its QP against independent checks: the linearised dynamics and the
//! bounds the QP promises, local optimality under random feasible perturbations, and a closed
//! loop on the exact unicycle.

use mpc_expert::config::{MpcParams, Preset, SoftObstacles, SolveMode};
use mpc_expert::dynamics::{rk4, rk4_with_sensitivities};
use mpc_expert::expert_world::{ExpertWorld, static_world};
use mpc_expert::obstacle::Obstacle;
use mpc_expert::ocp::{Ocp, Trajectory, heading_reference};
use mpc_expert::qp::{Linearisation, QpSolver};
use mpc_expert::sqp::{Expert, Problem, SolveStatus, WarmStart};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn rollout(x0: [f64; 3], controls: &[[f64; 2]], dt: f64) -> Trajectory {
    let mut states = vec![x0];
    for u in controls {
        let x = *states.last().unwrap();
        states.push(rk4(&x, u, dt));
    }
    Trajectory {
        states,
        controls: controls.to_vec(),
    }
}

#[test]
fn qp_step_satisfies_bounds_and_linearised_dynamics() {
    let p = MpcParams::default();
    let w = static_world();
    let n = p.horizon_steps;
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let obstacles = [
        Obstacle::fixed(0.5, 0.2, 0.3),
        Obstacle {
            x: -0.5,
            y: 1.0,
            r: 0.2,
            vx: 0.1,
            vy: -0.2,
            ..Obstacle::fixed(0.0, 0.0, 0.0)
        },
    ];
    let x0 = [-1.5, 0.0, 0.3];
    // A deliberately inconsistent guess: random states and controls (some out of bounds), so
    // the defects and bounds are far from satisfied before the step.
    let traj = Trajectory {
        states: (0..=n)
            .map(|_| {
                [
                    rng.random_range(-2.0..2.0),
                    rng.random_range(-2.0..2.0),
                    rng.random_range(-3.0..3.0),
                ]
            })
            .collect(),
        controls: (0..n)
            .map(|_| [rng.random_range(-0.8..0.8), rng.random_range(-1.0..1.0)])
            .collect(),
    };
    let reference = [2.0, 0.5, heading_reference(&x0, [2.0, 0.5])];
    let ocp = Ocp {
        params: &p,
        world: &w,
        x0,
        reference,
        obstacles: &obstacles,
        policy_action: None,
    };
    let mut lin = Linearisation::default();
    lin.build(&ocp, &traj);
    let mut qp = QpSolver::new(&p);
    // Twice: the first call builds the solver, the second goes through the in-place updates.
    for _ in 0..2 {
        let step = qp.solve(&lin, p.slack_weight).expect("QP solves");
        let l = *qp.layout();
        let dx = |k: usize| [step.dz[l.x(k)], step.dz[l.x(k) + 1], step.dz[l.x(k) + 2]];
        let du = |k: usize| [step.dz[l.u(k)], step.dz[l.u(k) + 1]];
        for (i, want) in x0.iter().enumerate() {
            assert!((traj.states[0][i] + dx(0)[i] - want).abs() < 1e-6);
        }
        for k in 0..n {
            let (f, a, b) = rk4_with_sensitivities(&traj.states[k], &traj.controls[k], p.dt_s());
            for i in 0..3 {
                let lhs = f[i]
                    + (0..3).map(|j| a[i][j] * dx(k)[j]).sum::<f64>()
                    + (0..2).map(|j| b[i][j] * du(k)[j]).sum::<f64>();
                let rhs = traj.states[k + 1][i] + dx(k + 1)[i];
                assert!(
                    (lhs - rhs).abs() < 1e-6,
                    "stage {k} row {i}: {lhs} vs {rhs}"
                );
            }
            let u = [
                traj.controls[k][0] + du(k)[0],
                traj.controls[k][1] + du(k)[1],
            ];
            assert!(
                u[0].abs() <= w.max_linear_mps + 1e-6 && u[1].abs() <= w.max_angular_radps + 1e-6,
                "{u:?}"
            );
        }
        for k in 1..=n {
            assert!(step.dz[l.s(k)] >= -1e-6, "slack must be non-negative");
        }
    }
}

fn converged(
    p: &MpcParams,
    x0: [f64; 3],
    goal: [f64; 2],
    obstacles: &[Obstacle],
) -> (Expert, mpc_expert::sqp::Solution) {
    let w = static_world();
    let mut e = Expert::new(p.clone()).unwrap();
    let pb = Problem {
        world: &w,
        x0,
        goal,
        obstacles,
        policy_action: None,
    };
    let s = e.solve_with_mode(&pb, None, SolveMode::Converged);
    (e, s)
}

/// Largest improvement any of `trials` random feasible control perturbations (rolled out
/// exactly) finds over `controls`; positive means `controls` is beaten.
fn best_perturbation_gain(
    ocp: &Ocp<'_>,
    controls: &[[f64; 2]],
    scale: f64,
    trials: usize,
    seed: u64,
) -> f64 {
    let (p, w) = (ocp.params, ocp.world);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let base = rollout(ocp.x0, controls, p.dt_s());
    let j0 = ocp.cost(&base);
    let mut best = f64::NEG_INFINITY;
    let mut feasible = 0;
    for _ in 0..trials {
        let pert: Vec<[f64; 2]> = controls
            .iter()
            .map(|u| {
                [
                    (u[0] + scale * rng.random_range(-1.0..1.0))
                        .clamp(-w.max_linear_mps, w.max_linear_mps),
                    (u[1] + scale * rng.random_range(-1.0..1.0))
                        .clamp(-w.max_angular_radps, w.max_angular_radps),
                ]
            })
            .collect();
        let t = rollout(ocp.x0, &pert, p.dt_s());
        if ocp.total_violation(&t) > 0.0 {
            continue;
        }
        feasible += 1;
        best = best.max(j0 - ocp.cost(&t));
    }
    assert!(
        feasible > trials / 4,
        "too few feasible perturbations ({feasible})"
    );
    best
}

#[test]
fn converged_cost_is_not_beaten_by_feasible_perturbations() {
    let p = MpcParams::default();
    let w = static_world();
    let obstacles = [
        Obstacle::fixed(0.0, 0.1, 0.4),
        Obstacle::fixed(1.2, -1.0, 0.3),
    ];
    let (x0, goal) = ([-2.0, 0.0, 0.2], [2.0, 0.3]);
    let (_, sol) = converged(&p, x0, goal, &obstacles);
    assert_eq!(sol.status, SolveStatus::Solved, "{sol:?}");
    let ocp = Ocp {
        params: &p,
        world: &w,
        x0,
        reference: sol.reference,
        obstacles: &obstacles,
        policy_action: None,
    };
    for (scale, seed) in [(0.002, 1), (0.02, 2), (0.1, 3)] {
        let gain = best_perturbation_gain(&ocp, &sol.trajectory.controls, scale, 300, seed);
        assert!(
            gain <= 1e-6,
            "a perturbation of scale {scale} beats the solution by {gain}"
        );
    }
    // The check has teeth: the same perturbations do beat a non-optimal control sequence.
    let poor = vec![[0.1, 0.0]; p.horizon_steps];
    assert!(best_perturbation_gain(&ocp, &poor, 0.02, 300, 4) > 1e-3);
}

#[test]
fn rti_iterations_track_the_converged_solution() {
    let obstacles = [Obstacle::fixed(0.0, 0.0, 0.4)];
    let (x0, goal) = ([-2.0, 0.2, 0.0], [2.0, 0.0]);
    // Distance of the first RTI action from a cold converged solve, one step into the run.
    let gap = |iterations: usize| {
        let p = MpcParams {
            rti_iterations: iterations,
            ..MpcParams::default()
        };
        let w = static_world();
        let (mut e, sol) = converged(&p, x0, goal, &obstacles);
        let mut ws = WarmStart::default();
        ws.update(&sol, goal, &w);
        // Advance one step on the exact model, then compare RTI from the shifted plan with a
        // cold converged solve of the same problem.
        let x1 = rk4(&x0, &sol.action, p.dt_s());
        let pb = Problem {
            world: &w,
            x0: x1,
            goal,
            obstacles: &obstacles,
            policy_action: None,
        };
        let rti = e.solve_with_mode(&pb, ws.guess(x1, goal, &w, &p), SolveMode::Rti);
        assert_eq!(rti.iterations, iterations);
        let (_, conv) = converged(&p, x1, goal, &obstacles);
        (rti.action[0] - conv.action[0])
            .abs()
            .max((rti.action[1] - conv.action[1]).abs())
    };
    let (one, two, three) = (gap(1), gap(2), gap(3));
    // One iteration (the default, true RTI) is already close; each further iteration closer.
    assert!(one < 5e-2, "1 RTI iteration is {one} from converged");
    assert!(two < 2e-2, "2 RTI iterations are {two} from converged");
    assert!(
        three <= two && two < one,
        "no convergence: {one}, {two}, {three}"
    );
}

#[test]
fn closed_loop_reaches_a_goal_behind_an_obstacle_without_touching_it() {
    let p = MpcParams::default();
    let w = static_world();
    let o = Obstacle::fixed(0.0, 0.0, 0.5);
    let goal = [2.0, 0.0];
    let mut x = [-2.0, 0.0, 0.0];
    let mut e = Expert::new(p.clone()).unwrap();
    let mut ws = WarmStart::default();
    let mut min_gap = f64::INFINITY;
    let mut reached = None;
    for step in 0..200 {
        let pb = Problem {
            world: &w,
            x0: x,
            goal,
            obstacles: std::slice::from_ref(&o),
            policy_action: None,
        };
        let sol = e.solve(&pb, ws.guess(x, goal, &w, &p));
        assert_ne!(sol.status, SolveStatus::Failed);
        ws.update(&sol, goal, &w);
        x = rk4(&x, &sol.action, p.dt_s());
        min_gap = min_gap.min((x[0] - o.x).hypot(x[1] - o.y) - o.r - w.robot_radius_m);
        if (x[0] - goal[0]).hypot(x[1] - goal[1]) < 0.2 {
            reached = Some(step);
            break;
        }
    }
    assert!(min_gap > 0.0, "robot touched the obstacle (gap {min_gap})");
    assert!(reached.is_some(), "goal not reached, final state {x:?}");
}

#[test]
fn plain_ocp_is_available_for_ablation() {
    let p = MpcParams::paper_plain();
    let (_, sol) = converged(
        &p,
        [-2.0, 0.0, 0.0],
        [2.0, 0.0],
        &[Obstacle::fixed(0.0, 0.0, 0.5)],
    );
    // Without the planner the reference is the bare goal.
    assert_eq!(&sol.reference[..2], &[2.0, 0.0]);
    assert_ne!(sol.status, SolveStatus::Failed);
}

#[test]
fn closed_loop_keeps_the_robot_inside_the_arena() {
    // Heading straight at the +x wall at full speed, goal up the wall: the wall half-space
    // must turn the robot before its disc touches the wall.
    let p = MpcParams::default();
    let w = static_world();
    let goal = [2.6, 2.4];
    let mut x = [2.2, -2.0, 0.0];
    let mut e = Expert::new(p.clone()).unwrap();
    let mut ws = WarmStart::default();
    let limit = w.arena_x_m[1] - w.robot_radius_m;
    for _ in 0..150 {
        let pb = Problem {
            world: &w,
            x0: x,
            goal,
            obstacles: &[],
            policy_action: None,
        };
        let sol = e.solve(&pb, ws.guess(x, goal, &w, &p));
        ws.update(&sol, goal, &w);
        x = rk4(&x, &sol.action, p.dt_s());
        assert!(
            x[0] <= limit && x[1] <= w.arena_y_m[1] - w.robot_radius_m,
            "left the arena: {x:?}"
        );
        if (x[0] - goal[0]).hypot(x[1] - goal[1]) < 0.2 {
            return;
        }
    }
    panic!("goal by the wall not reached, final state {x:?}");
}

/// Drives the exact unicycle with the expert in `world` (stepping by its control period) from
/// `x` towards `goal` among `obstacles`; returns (steps to the goal, smallest `gap` of the
/// robot's disc along the way, fastest speed).
fn drive_in(
    world: &ExpertWorld,
    mut x: [f64; 3],
    goal: [f64; 2],
    obstacles: &[Obstacle],
    gap: impl Fn([f64; 2]) -> f64,
) -> (usize, f64, f64) {
    let (p, w) = (MpcParams::default(), world);
    let mut e = Expert::new(p.clone()).unwrap();
    let mut ws = WarmStart::default();
    let (mut min_gap, mut top_speed) = (f64::INFINITY, 0.0f64);
    let steps = (60.0 / w.control_period_s) as usize;
    for step in 0..steps {
        let pb = Problem {
            world: w,
            x0: x,
            goal,
            obstacles,
            policy_action: None,
        };
        let sol = e.solve(&pb, ws.guess(x, goal, w, &p));
        assert_ne!(sol.status, SolveStatus::Failed);
        let u = sol.action;
        assert!(u[0].abs() <= w.max_linear_mps + 1e-9 && u[1].abs() <= w.max_angular_radps + 1e-9);
        ws.update(&sol, goal, w);
        x = rk4(&x, &u, w.control_period_s);
        top_speed = top_speed.max(u[0].abs());
        min_gap = min_gap.min(gap([x[0], x[1]]) - w.robot_radius_m);
        let wall = w.arena_x_m[1] - w.robot_radius_m;
        assert!(
            x[0].abs() <= wall && x[1].abs() <= wall,
            "left the arena: {x:?}"
        );
        if (x[0] - goal[0]).hypot(x[1] - goal[1]) < 0.2 {
            return (step, min_gap, top_speed);
        }
    }
    panic!("goal {goal:?} not reached in {steps} steps, final state {x:?}");
}

/// Distance from `p` to the axis-aligned rectangle `[lo, hi]` (0 inside), written out here so
/// the doorway test does not lean on the expert's own geometry.
fn rectangle_distance(p: [f64; 2], lo: [f64; 2], hi: [f64; 2]) -> f64 {
    let dx = (lo[0] - p[0]).max(p[0] - hi[0]).max(0.0);
    let dy = (lo[1] - p[1]).max(p[1] - hi[1]).max(0.0);
    dx.hypot(dy)
}

#[test]
fn closed_loop_passes_the_doorway_of_a_thin_wall() {
    // A 0.16 m wall across the arena at x = 0 with a 0.9 m doorway between y = -1.45 and
    // -0.55; start and goal are level with the wall's solid upper part, so the straight line
    // is blocked and the robot must detour through the door. As two boxes the wall is two
    // obstacles (it was 34 covering discs).
    let w = static_world();
    let walls = [
        ([-0.08, -3.0], [0.08, -1.45]),
        ([-0.08, -0.55], [0.08, 3.0]),
    ];
    let obstacles: Vec<Obstacle> = walls
        .iter()
        .map(|&(lo, hi)| {
            let c = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])];
            Obstacle::fixed_box(
                c[0],
                c[1],
                0.5 * (hi[0] - lo[0]),
                0.5 * (hi[1] - lo[1]),
                0.0,
            )
        })
        .collect();
    let gap = |q: [f64; 2]| {
        walls
            .iter()
            .map(|&(lo, hi)| rectangle_distance(q, lo, hi))
            .fold(f64::INFINITY, f64::min)
    };
    let (steps, min_gap, _) = drive_in(&w, [-2.0, 1.5, 0.0], [2.0, 1.5], &obstacles, gap);
    assert!(min_gap > 0.0, "robot touched a wall (gap {min_gap})");
    // Through the door is about 7.5 m; at 0.5 m/s that is 15 s (75 steps).
    assert!(steps < 150, "took {steps} steps");
}

#[test]
fn closed_loop_plans_in_the_world_of_the_request() {
    // An 8 m arena and a larger, faster robot: the goal lies beyond the static world's walls,
    // and the robot may use its own speed limit.
    let big = ExpertWorld {
        arena_x_m: [-4.0, 4.0],
        arena_y_m: [-4.0, 4.0],
        robot_radius_m: 0.22,
        max_linear_mps: 0.8,
        max_angular_radps: 1.2,
        control_period_s: 0.2,
    };
    let o = Obstacle::fixed(0.0, 0.0, 0.5);
    let disc_gap = |q: [f64; 2]| (q[0] - o.x).hypot(q[1] - o.y) - o.r;
    let (steps, gap, speed) = drive_in(&big, [-3.5, 0.0, 0.0], [3.5, 0.3], &[o], disc_gap);
    assert!(gap > 0.0, "touched the obstacle (gap {gap})");
    assert!(
        speed > 0.7,
        "never used the world's speed limit (top {speed})"
    );
    // A control period shorter than the shooting interval: the warm start advances by the
    // period, and the closed loop still gets there in about as much time.
    let fine = ExpertWorld {
        control_period_s: 0.1,
        ..big
    };
    let (fine_steps, gap, _) = drive_in(&fine, [-3.5, 0.0, 0.0], [3.5, 0.3], &[o], disc_gap);
    assert!(gap > 0.0, "touched the obstacle at 0.1 s (gap {gap})");
    let (t_coarse, t_fine) = (steps as f64 * 0.2, fine_steps as f64 * 0.1);
    assert!(
        (t_fine - t_coarse).abs() < 0.25 * t_coarse,
        "{t_fine} s at 0.1 s vs {t_coarse} s at 0.2 s"
    );
}

#[test]
fn the_literal_soft_cost_counts_the_nearest_obstacle_only() {
    let w = static_world();
    let obstacles = [
        Obstacle::fixed(1.0, 0.0, 0.2),
        Obstacle::fixed(-0.5, 0.0, 0.1),
    ];
    let x = [0.0, 0.0, 0.3];
    let literal = MpcParams::with_preset(Preset::Literal);
    let every = MpcParams {
        soft_obstacles: SoftObstacles::Every,
        ..literal.clone()
    };
    // The paper's D exp(-2 d^2), d the distance to the disc's surface (sigma 1 m).
    let bump = |d: f64| literal.obstacle_weight * (-2.0 * d * d).exp();
    let cost = |p: &MpcParams| {
        Ocp {
            params: p,
            world: &w,
            x0: x,
            reference: x,
            obstacles: &obstacles,
            policy_action: None,
        }
        .obstacle_cost(&x, 0)
    };
    assert!((cost(&every) - (bump(0.8) + bump(0.4))).abs() < 1e-12);
    assert!((cost(&literal) - bump(0.4)).abs() < 1e-12);
    // The preset leaves the planner and the hard clearance out, as the paper's OCP has none.
    assert!(!literal.planner && !literal.clearance);
    let (_, sol) = converged(&literal, [-2.0, 0.0, 0.0], [2.0, 1.0], &obstacles);
    assert_ne!(sol.status, SolveStatus::Failed);
}
