//! `mpc-expert solve`: the JSON contract, checked on the real binary.

use std::io::Write;
use std::process::{Command, Stdio};

fn run(instance: &str) -> (i32, String, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_mpc-expert"))
        .args(["solve", "--instance", "-"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn mpc-expert");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(instance.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn solves_an_instance_and_reports_every_parameter() {
    let (code, out, err) = run(
        r#"{"x0":[-2,0,0],"goal":[2,0.5],"obstacles":[{"x":0,"y":0,"r":0.4,"vx":0,"vy":0}],"params":{"horizon_steps":20}}"#,
    );
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["status"], "solved");
    assert_eq!(v["controls"].as_array().unwrap().len(), 20);
    assert_eq!(v["states"].as_array().unwrap().len(), 21);
    assert_eq!(v["params"]["horizon_steps"], 20);
    assert_eq!(v["params"]["obstacle_weight"], 20.0);
    assert!(v["cost"].as_f64().unwrap().is_finite());
    for (i, want) in [-2.0, 0.0, 0.0].iter().enumerate() {
        assert!(
            (v["states"][0][i].as_f64().unwrap() - want).abs() < 1e-9,
            "x_0 = {}",
            v["states"][0]
        );
    }
    for u in v["controls"].as_array().unwrap() {
        assert!(u[0].as_f64().unwrap().abs() <= 0.5 + 1e-9);
        assert!(u[1].as_f64().unwrap().abs() <= 0.785 + 1e-9);
    }
}

#[test]
fn bad_instances_fail_with_one_line_naming_the_field() {
    let cases = [
        (r#"{"goal":[1,1]}"#, "x0"),
        (r#"{"x0":[0,0,0]}"#, "goal"),
        (r#"{"x0":[0,0,"a"],"goal":[1,1]}"#, "x0[2]"),
        (
            r#"{"x0":[0,0,0],"goal":[1,1],"params":{"horizon_steps":0}}"#,
            "horizon_steps",
        ),
        (
            r#"{"x0":[0,0,0],"goal":[1,1],"params":{"obstacle_weight":-1}}"#,
            "obstacle_weight",
        ),
        (
            r#"{"x0":[0,0,0],"goal":[1,1],"world":{"robot_radius_m":-0.1}}"#,
            "world.robot_radius_m",
        ),
        (
            r#"{"x0":[0,0,0],"goal":[1,1],"params":{"robot_radius_m":0.2}}"#,
            "params.robot_radius_m is a property of the world",
        ),
        (
            r#"{"x0":[0,0,0],"goal":[3.5,0],"world":{"arena_x_m":[-3,3]}}"#,
            "outside the arena",
        ),
        (
            r#"{"x0":[0,0,0],"goal":[1,1],"params":{"no_such_key":1}}"#,
            "no_such_key",
        ),
        (
            r#"{"x0":[0,0,0],"goal":[1,1],"params":{"q_state":[1,2]}}"#,
            "q_state",
        ),
        (
            r#"{"x0":[0,0,0],"goal":[1,1],"obstacles":[{"x":0,"y":0,"r":-1}]}"#,
            "obstacles[0].r",
        ),
        (
            r#"{"x0":[0,0,0],"goal":[1,1],"obstacles":[{"x":0,"y":0}]}"#,
            "obstacles[0].r",
        ),
        (r#"{"x0":[0,0,0],"goal":[1,1],"extra":1}"#, "extra"),
        (r#"{"x0":[0,0,0],"goal":[1e999,1]}"#, "JSON"),
        (r#"{"x0":[0,0,0],"goal":[7,1]}"#, "goal"),
    ];
    for (instance, field) in cases {
        let (code, out, err) = run(instance);
        assert_eq!(code, 2, "{instance}: exit code {code}, stderr {err}");
        assert!(out.is_empty(), "{instance}: printed a solution");
        assert_eq!(
            err.trim_end().lines().count(),
            1,
            "{instance}: not one line: {err}"
        );
        assert!(
            err.contains(field),
            "{instance}: error does not name {field}: {err}"
        );
        assert!(!err.contains("panicked"), "{err}");
    }
}
