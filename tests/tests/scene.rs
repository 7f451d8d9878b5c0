//! Foxglove scenes, read back with the official Python `mcap` reader and the protobuf schemas
//! the file carries: the channels and schemas Foxglove needs, one message per channel per
//! step, and poses, obstacles and outcomes equal to the simulator's own record of the same
//! evaluation (navsim's trace and obstacle models).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use foxglove_scene::{SceneRecorder, topics};
use navsim::{GoToGoal, Outcome, Scenario};
use serde_json::Value;
use tests::{bin_dir, read_scene};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mpcnav-scene-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or(0.0)
}

/// `(x, y, yaw)` of a decoded pose or transform (`position`/`translation`, `orientation`/
/// `rotation`); protobuf's JSON leaves zeros out.
fn planar(translation: &Value, rotation: &Value) -> (f64, f64, f64) {
    let (z, w) = (num(&rotation["z"]), num(&rotation["w"]));
    (
        num(&translation["x"]),
        num(&translation["y"]),
        (2.0 * w * z).atan2(1.0 - 2.0 * z * z),
    )
}

fn messages<'a>(scene: &'a Value, topic: &str) -> &'a Vec<Value> {
    scene["messages"][topic]
        .as_array()
        .unwrap_or_else(|| panic!("no {topic} messages"))
}

#[test]
fn a_recorded_evaluation_holds_the_simulators_poses_obstacles_and_outcomes() {
    let dir = scratch("recorded");
    let mut scenario = Scenario::by_name_or_path("dynamic").unwrap();
    scenario.eval.goals = 3;
    scenario.eval.max_steps_per_goal = 150;
    let (report, trace) = navsim::evaluate_recorded(&scenario, 7, &mut GoToGoal::default());
    let path = dir.join("dynamic.mcap");
    let mut recorder = SceneRecorder::create(&path, &scenario).unwrap();
    let again = navsim::evaluate_observed(&scenario, 7, &mut GoToGoal::default(), &mut recorder);
    assert_eq!(
        again, report,
        "recording changes nothing the controller sees"
    );
    assert_eq!(recorder.finish().unwrap(), path);
    assert!(!dir.join("dynamic.mcap.partial").exists());

    // Every channel is checked message by message (a short trace: seconds to decode).
    let scene = read_scene(&path, &[]);
    let steps = trace.steps.len();
    let expected: BTreeMap<&str, (&str, usize)> = [
        (topics::SCENE, ("foxglove.SceneUpdate", steps)),
        (topics::TF, ("foxglove.FrameTransforms", steps)),
        (topics::LIDAR, ("foxglove.LaserScan", steps)),
        (topics::GOAL, ("foxglove.SceneUpdate", steps)),
        (topics::OUTCOMES, ("foxglove.Log", 3)),
    ]
    .into();
    let channels = scene["channels"].as_object().unwrap();
    assert_eq!(
        channels.keys().map(String::as_str).collect::<Vec<_>>(),
        expected.keys().copied().collect::<Vec<_>>(),
        "no MPC drove: no plan channel"
    );
    for (topic, (schema, count)) in &expected {
        let c = &channels[*topic];
        assert_eq!(c["schema"], *schema, "{topic}");
        assert_eq!(c["schema_encoding"], "protobuf", "{topic}");
        assert_eq!(c["message_encoding"], "protobuf", "{topic}");
        assert_eq!(c["count"], *count as u64, "{topic}: one message per step");
    }

    // The robot's pose, step by step, at the simulator's clock.
    for (step, m) in trace.steps.iter().zip(messages(&scene, topics::TF)) {
        assert_eq!(m[0], (step.time_s * 1e9).round() as u64);
        let t = &m[1]["transforms"][0];
        assert_eq!(
            (t["parent_frame_id"].as_str(), t["child_frame_id"].as_str()),
            (Some(topics::WORLD_FRAME), Some(topics::ROBOT_FRAME))
        );
        let (x, y, theta) = planar(&t["translation"], &t["rotation"]);
        let d = navsim::wrap_angle_rad(theta - step.pose.theta_rad);
        assert!(
            (x - step.pose.x_m).abs() < 1e-9 && (y - step.pose.y_m).abs() < 1e-9 && d.abs() < 1e-9,
            "({x}, {y}, {theta}) vs {:?}",
            step.pose
        );
    }
    // The lidar: 20 beams a full turn round, within the sensor's range.
    for m in messages(&scene, topics::LIDAR) {
        let ranges = m[1]["ranges"].as_array().unwrap();
        assert_eq!(ranges.len(), navsim::LIDAR_RAYS);
        assert!(
            ranges
                .iter()
                .all(|r| num(r) > 0.0 && num(r) <= scenario.lidar.max_range_m + 1e-9)
        );
        let end = num(&m[1]["end_angle"]);
        assert!((end - std::f64::consts::TAU * 19.0 / 20.0).abs() < 1e-9);
    }
    // Every obstacle where its motion model puts it at that time; the moving ones move.
    let models = scenario.obstacle_models();
    assert!(
        models.iter().any(|m| m.is_moving()),
        "dynamic has moving obstacles"
    );
    let mut moved = vec![false; models.len()];
    let first = &messages(&scene, topics::SCENE)[0][1]["entities"];
    for (step, m) in trace.steps.iter().zip(messages(&scene, topics::SCENE)) {
        let entities = m[1]["entities"].as_array().unwrap();
        assert_eq!(entities.len(), models.len() + 2, "arena, obstacles, robot");
        for (i, model) in models.iter().enumerate() {
            let e = entities
                .iter()
                .find(|e| e["id"] == format!("obstacle-{i}"))
                .unwrap();
            let prim = e["cylinders"]
                .get(0)
                .or_else(|| e["cubes"].get(0))
                .expect("a cylinder or a cube");
            let (x, y, _) = planar(&prim["pose"]["position"], &prim["pose"]["orientation"]);
            let st = model.state_at(step.time_s);
            assert!(
                (x - st.x_m).abs() < 1e-6 && (y - st.y_m).abs() < 1e-6,
                "obstacle {i} at t = {}: ({x}, {y}) vs ({}, {})",
                step.time_s,
                st.x_m,
                st.y_m
            );
            moved[i] |= e != &first[i + 1];
        }
    }
    for (i, model) in models.iter().enumerate() {
        assert_eq!(
            moved[i],
            model.is_moving(),
            "obstacle {i} moves in the scene iff it moves"
        );
    }
    // The goal in force at each step, and every goal's outcome in the report's order.
    for (step, m) in trace.steps.iter().zip(messages(&scene, topics::GOAL)) {
        let c = &m[1]["entities"][0]["cylinders"][0]["pose"]["position"];
        assert!(
            (num(&c["x"]) - step.goal.0).abs() < 1e-9 && (num(&c["y"]) - step.goal.1).abs() < 1e-9
        );
    }
    let words: Vec<String> = messages(&scene, topics::OUTCOMES)
        .iter()
        .map(|m| m[1]["message"].as_str().unwrap().to_string())
        .collect();
    for (line, goal) in words.iter().zip(&report.goals) {
        let word = match goal.outcome {
            Outcome::Success => "success",
            Outcome::Collision => "collision",
            Outcome::Timeout => "timeout",
        };
        assert!(
            line.contains(&format!(": {word} in {} steps", goal.steps)),
            "{line}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_recording_that_is_not_finished_leaves_no_file() {
    let dir = scratch("unfinished");
    let scenario = Scenario::by_name_or_path("static").unwrap();
    let path = dir.join("cut.mcap");
    drop(SceneRecorder::create(&path, &scenario).unwrap());
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0);
    let err = SceneRecorder::create(&dir.join("no/such/dir/x.mcap"), &scenario)
        .err()
        .expect("a missing directory is an error");
    assert!(err.to_string().contains("x.mcap"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The dynamic world with two goals, so the MPC's evaluation is quick.
fn small_world(dir: &Path) -> PathBuf {
    let world = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../worlds/dynamic.toml"
    ))
    .unwrap()
        + "\n[eval]\ngoals = 2\nmax_steps_per_goal = 120\n";
    let path = dir.join("small.toml");
    std::fs::write(&path, world).unwrap();
    path
}

#[test]
fn the_expert_records_its_evaluation_with_its_predicted_trajectory() {
    let dir = scratch("expert");
    let world = small_world(&dir);
    let path = dir.join("mpc.mcap");
    let out = Command::new(bin_dir().join("mpc-expert"))
        .args(["eval", "--world"])
        .arg(&world)
        .arg("--scene")
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains(&path.display().to_string()),
        "says where the scene is: {stdout}"
    );
    let scene = read_scene(&path, &[topics::TF, topics::MPC_PLAN]);
    let channels = &scene["channels"];
    let steps = channels[topics::TF]["count"].as_u64().unwrap();
    assert!(steps > 0);
    assert_eq!(channels[topics::MPC_PLAN]["schema"], "foxglove.SceneUpdate");
    assert_eq!(
        channels[topics::MPC_PLAN]["count"],
        steps,
        "a plan every step"
    );
    assert_eq!(channels[topics::OUTCOMES]["count"], 2);
    // The plan starts where the robot was when it was made and spans the horizon.
    let tf = messages(&scene, topics::TF);
    for (i, m) in messages(&scene, topics::MPC_PLAN).iter().enumerate() {
        let points = m[1]["entities"][0]["lines"][0]["points"]
            .as_array()
            .unwrap();
        assert!(points.len() > 5, "{} points", points.len());
        if i > 0 {
            // The robot's pose before this step is the previous step's pose (or the start
            // after a respawn): the plan's first state is it.
            let prev = &tf[i - 1][1]["transforms"][0]["translation"];
            let (px, py) = (num(&prev["x"]), num(&prev["y"]));
            let (x0, y0) = (num(&points[0]["x"]), num(&points[0]["y"]));
            let start = Scenario::by_name_or_path(world.to_str().unwrap())
                .unwrap()
                .robot
                .start;
            let near =
                |a: f64, b: f64, c: f64, d: f64| (a - c).abs() < 1e-4 && (b - d).abs() < 1e-4;
            assert!(
                near(x0, y0, px, py) || near(x0, y0, start.x_m, start.y_m),
                "step {i}: plan starts at ({x0}, {y0}), robot was at ({px}, {py})"
            );
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
