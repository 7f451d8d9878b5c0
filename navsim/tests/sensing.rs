//! Lidar, observation, expert view and noise against analytic values.

mod common;

use common::*;
use navsim::{Env, LIDAR_RAYS, OBS_DIM, Pose, RoundedBox, Scenario};
use std::f64::consts::PI;

#[test]
fn lidar_matches_analytic_distance_to_the_walls() {
    let s = scenario("name = \"empty\"");
    let mut env = Env::new(&s, 1);
    for pose in [
        Pose {
            x_m: 0.0,
            y_m: 0.0,
            theta_rad: 0.0,
        },
        Pose {
            x_m: 0.5,
            y_m: -1.0,
            theta_rad: 0.3,
        },
        Pose {
            x_m: -2.5,
            y_m: 2.6,
            theta_rad: -2.0,
        },
    ] {
        env.set_pose(pose);
        let ranges = env.lidar_ranges_m();
        for (i, r) in ranges.iter().enumerate() {
            let want =
                ray_to_arena((pose.x_m, pose.y_m), beam_dir(pose.theta_rad, i), 3.0).min(3.5);
            assert!(
                (r - want).abs() < 1e-4,
                "pose {pose:?} beam {i}: {r} vs {want}"
            );
        }
    }
}

#[test]
fn lidar_matches_analytic_distance_to_a_cylinder_and_a_box() {
    let s = scenario(
        "name = \"c\"\n[robot]\nstart = { x_m = -2.0, y_m = -2.0, theta_rad = 0.0 }\n\
         [[obstacles]]\ncircle = { center_m = [1.5, 0.0], radius_m = 0.3 }\n\
         [[obstacles]]\nbox = { center_m = [-1.0, 1.2], half_extents_m = [0.6, 0.15], angle_rad = 0.4 }\n",
    );
    let mut env = Env::new(&s, 1);
    env.set_pose(Pose {
        x_m: 0.0,
        y_m: 0.0,
        theta_rad: 0.0,
    });
    assert!(
        (env.lidar_ranges_m()[0] - 1.2).abs() < 1e-4,
        "beam straight at the cylinder"
    );
    for pose in [
        Pose {
            x_m: 0.0,
            y_m: 0.0,
            theta_rad: 0.0,
        },
        Pose {
            x_m: 0.2,
            y_m: 0.5,
            theta_rad: 1.1,
        },
        Pose {
            x_m: -1.2,
            y_m: 0.3,
            theta_rad: -0.7,
        },
        Pose {
            x_m: 2.3,
            y_m: -0.4,
            theta_rad: 2.9,
        },
    ] {
        env.set_pose(pose);
        let o = (pose.x_m, pose.y_m);
        for (i, r) in env.lidar_ranges_m().iter().enumerate() {
            let d = beam_dir(pose.theta_rad, i);
            let want = [
                Some(ray_to_arena(o, d, 3.0)),
                ray_to_circle(o, d, (1.5, 0.0), 0.3),
                ray_to_box(o, d, (-1.0, 1.2), (0.6, 0.15), 0.4),
            ]
            .into_iter()
            .flatten()
            .fold(3.5, f64::min);
            assert!(
                (r - want).abs() < 1e-4,
                "pose {pose:?} beam {i}: {r} vs {want}"
            );
        }
    }
}

#[test]
fn observation_layout_and_nearest_return() {
    let s = scenario(
        "name = \"c\"\n[robot]\nstart = { x_m = -2.0, y_m = -2.0, theta_rad = 0.0 }\n\
         [[obstacles]]\ncircle = { center_m = [1.5, 0.0], radius_m = 0.3 }\n",
    );
    let mut env = Env::new(&s, 1);
    env.set_pose(Pose {
        x_m: 0.0,
        y_m: 0.0,
        theta_rad: PI / 2.0,
    });
    let obs = env.set_goal(1.0, 1.0);
    assert_eq!(obs.0.len(), OBS_DIM);
    for i in 0..LIDAR_RAYS {
        assert!((obs[i] as f64 - env.lidar_ranges_m()[i] / 3.5).abs() < 1e-6);
    }
    assert!((obs.goal_distance() as f64 - 2f64.sqrt() / 8.5).abs() < 1e-6);
    assert!(
        (obs.goal_bearing() as f64 + 0.25).abs() < 1e-6,
        "goal 45 deg right of the heading"
    );
    // Nearest return: the cylinder at 1.2 m straight along +x, i.e. -90 deg from the heading.
    assert!((obs.nearest_distance() as f64 - 1.2 / 3.5).abs() < 1e-5);
    assert!((obs.nearest_bearing() as f64 + 0.5).abs() < 1e-6);
    let (x, y) = env.nearest_return_world().unwrap();
    assert!((x - 1.2).abs() < 1e-4 && y.abs() < 1e-4, "({x}, {y})");
}

#[test]
fn expert_obstacles_report_discs_with_velocities() {
    let s = Scenario::builtin("dynamic").unwrap();
    let mut env = Env::new(&s, 3);
    for _ in 0..37 {
        env.step([0.0, 1.0]);
    }
    let t = env.time_s();
    assert!((t - 37.0 * 0.2).abs() < 1e-12);
    let discs = env.expert_obstacles();
    assert_eq!(discs.len(), 4);
    for (k, d) in discs.iter().enumerate() {
        let a = 0.25 * t + k as f64 * PI / 2.0;
        assert!((d.x_m - 1.2 * a.cos()).abs() < 1e-9 && (d.y_m - 1.2 * a.sin()).abs() < 1e-9);
        assert!((d.vx_mps + 0.3 * a.sin()).abs() < 1e-9 && (d.vy_mps - 0.3 * a.cos()).abs() < 1e-9);
        assert_eq!(d.radius_m, 0.3);
    }
}

/// Signed distance to a rounded box written from its definition (nearest point of the core
/// rectangle, then the rounding), independent of the simulator's own geometry.
fn rounded_box_distance(o: &RoundedBox, x: f64, y: f64) -> f64 {
    let (s, c) = o.angle_rad.sin_cos();
    let (ex, ey) = (x - o.x_m, y - o.y_m);
    let (lx, ly) = (c * ex + s * ey, -s * ex + c * ey);
    let (qx, qy) = (lx.abs() - o.half_x_m, ly.abs() - o.half_y_m);
    let outside = qx.max(0.0).hypot(qy.max(0.0));
    outside + qx.max(qy).min(0.0) - o.radius_m
}

#[test]
fn box_obstacles_reach_the_expert_as_they_are() {
    for name in ["train2", "train5", "unseen"] {
        let s = Scenario::builtin(name).unwrap();
        let mut env = Env::new(&s, 5);
        for _ in 0..23 {
            env.step([0.0, 1.0]);
        }
        let view = env.expert_obstacles();
        let states = env.obstacle_states();
        // One entry per obstacle, with the same signed distance everywhere around it.
        assert_eq!(view.len(), states.len(), "{name}");
        for (o, st) in view.iter().zip(states) {
            let rb = st.shape.bounding_radius_m() + 0.5;
            let n = 30;
            for i in 0..=n {
                for j in 0..=n {
                    let x = st.x_m - rb + 2.0 * rb * i as f64 / n as f64;
                    let y = st.y_m - rb + 2.0 * rb * j as f64 / n as f64;
                    let (want, got) = (st.signed_distance_m(x, y), rounded_box_distance(o, x, y));
                    assert!(
                        (want - got).abs() < 1e-9,
                        "{name}: ({x}, {y}) {got} vs {want}"
                    );
                }
            }
        }
        // Velocities and turn rates are the rigid body's (finite difference over one step).
        let before = env.expert_obstacles();
        env.step([0.0, 1.0]);
        let after = env.expert_obstacles();
        for (b, a) in before.iter().zip(&after) {
            let (fx, fy) = ((a.x_m - b.x_m) / 0.2, (a.y_m - b.y_m) / 0.2);
            let speed = b.vx_mps.hypot(b.vy_mps);
            // A rotating centre's velocity turns by w * dt <= 0.08 rad within the step.
            let agrees = (fx - b.vx_mps).hypot(fy - b.vy_mps) <= 0.1 * speed + 1e-9;
            // A shuttle that reverses within the step covers less than speed * dt.
            let reversed = fx.hypot(fy) < speed - 1e-9;
            assert!(
                agrees || reversed,
                "{name}: velocity ({}, {}) vs finite difference ({fx}, {fy})",
                b.vx_mps,
                b.vy_mps
            );
            let turn = (a.angle_rad - b.angle_rad) / 0.2;
            assert!(
                (turn - b.omega_radps).abs() < 1e-9,
                "{name}: turn {turn} vs {b:?}"
            );
        }
    }
}

#[test]
fn every_builtin_world_fits_an_expert_request() {
    for name in Scenario::builtin_names() {
        let env = Env::new(&Scenario::builtin(name).unwrap(), 0);
        let n = env.expert_obstacles().len();
        assert!(
            n <= shm_types::MAX_EXPERT_OBSTACLES,
            "{name}: {n} obstacles"
        );
    }
}

#[test]
fn sensor_noise_has_the_configured_spread_and_is_seeded() {
    let text = "name = \"n\"\n[arena]\nhalf_size_m = 2.0\n[noise]\nenabled = true\n";
    let s = scenario(text);
    let mut env = Env::new(&s, 11);
    let clean = Env::new(&scenario("name = \"n\"\n[arena]\nhalf_size_m = 2.0\n"), 11);
    assert_eq!(
        env.goal(),
        clean.goal(),
        "noise must not change the goal sequence"
    );
    let pose = Pose {
        x_m: 0.0,
        y_m: 0.0,
        theta_rad: 0.1,
    };
    let mut truth = Env::new(&scenario("name = \"n\"\n[arena]\nhalf_size_m = 2.0\n"), 11);
    truth.set_pose(pose);
    truth.set_goal(1.0, 0.5);
    env.set_goal(1.0, 0.5);
    let (mut sum2, mut n, mut g2) = (0.0, 0, 0.0);
    let rounds = 1000;
    for _ in 0..rounds {
        let obs = env.set_pose(pose);
        for (a, b) in env.lidar_ranges_m().iter().zip(truth.lidar_ranges_m()) {
            sum2 += (a - b).powi(2);
            n += 1;
        }
        g2 += (obs.goal_distance() as f64 * 8.5 - 1.25f64.sqrt()).powi(2);
    }
    let lidar_sigma = (sum2 / n as f64).sqrt();
    let goal_sigma = (g2 / rounds as f64).sqrt();
    assert!(
        (lidar_sigma - 0.15).abs() < 0.006,
        "lidar sigma {lidar_sigma}"
    );
    assert!((goal_sigma - 0.05).abs() < 0.004, "goal sigma {goal_sigma}");
    // Seeded: a second env with the same seed reproduces the noisy observations.
    let (mut a, mut b) = (Env::new(&s, 4), Env::new(&s, 4));
    for k in 0..50 {
        let act = [((k % 7) as f32 - 3.0) / 3.0, ((k % 5) as f32 - 2.0) / 2.0];
        assert_eq!(
            a.step(act).obs.0.map(f32::to_bits),
            b.step(act).obs.0.map(f32::to_bits)
        );
    }
}

#[test]
fn lidar_sees_moving_obstacles_where_their_paths_put_them() {
    let s = Scenario::builtin("dynamic").unwrap();
    let mut env = Env::new(&s, 2);
    for _ in 0..50 {
        env.step([0.0, 0.5]);
    }
    let pose = Pose {
        x_m: -2.0,
        y_m: 0.3,
        theta_rad: 0.2,
    };
    env.set_pose(pose);
    let t = env.time_s();
    let o = (pose.x_m, pose.y_m);
    for (i, r) in env.lidar_ranges_m().iter().enumerate() {
        let d = beam_dir(pose.theta_rad, i);
        let mut want = ray_to_arena(o, d, 3.0).min(3.5);
        for k in 0..4 {
            let a = 0.25 * t + k as f64 * PI / 2.0;
            if let Some(h) = ray_to_circle(o, d, (1.2 * a.cos(), 1.2 * a.sin()), 0.3) {
                want = want.min(h);
            }
        }
        assert!((r - want).abs() < 1e-4, "beam {i}: {r} vs {want}");
    }
}
