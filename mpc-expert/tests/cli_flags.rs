//! Every documented flag of `mpc-expert`'s subcommands changes the effective parameters
//! (they are printed: `solve` in its JSON, `eval` on its first line), in the documented
//! order: defaults, then `--params FILE`, then `--plain`, then an instance's own "params".

use std::io::Write;
use std::process::{Command, Stdio};

use serde_json::Value;

fn scratch(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("mpc-expert-flags-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs `mpc-expert solve --instance - ARGS` with `instance` on stdin; the printed params.
fn solve_params(instance: &str, args: &[&str]) -> Value {
    let mut child = Command::new(env!("CARGO_BIN_EXE_mpc-expert"))
        .args(["solve", "--instance", "-"])
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(instance.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "solve {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    v["params"].clone()
}

const INSTANCE: &str = r#"{"x0": [0, 0, 0], "goal": [1.0, 0.5]}"#;

#[test]
fn solve_honours_params_plain_and_the_instance_in_that_order() {
    let dir = scratch("solve");
    let file = dir.join("p.json");
    std::fs::write(&file, r#"{"gps_weight": 0.7, "obstacle_sigma_m": 0.2}"#).unwrap();
    let file = file.to_str().unwrap();

    let defaults = solve_params(INSTANCE, &[]);
    assert_eq!(defaults["planner"], true);
    assert_eq!(defaults["obstacle_sigma_m"], 0.1);

    let from_file = solve_params(INSTANCE, &["--params", file]);
    assert_eq!(from_file["gps_weight"], 0.7);
    assert_eq!(from_file["obstacle_sigma_m"], 0.2);

    let plain = solve_params(INSTANCE, &["--plain"]);
    assert_eq!(
        (
            &plain["planner"],
            &plain["clearance"],
            &plain["obstacle_sigma_m"]
        ),
        (
            &Value::Bool(false),
            &Value::Bool(false),
            &serde_json::json!(0.3)
        )
    );

    // --plain is --preset plain; --preset literal is the paper's cost as written.
    assert_eq!(solve_params(INSTANCE, &["--preset", "plain"]), plain);
    let literal = solve_params(INSTANCE, &["--preset", "literal"]);
    assert_eq!(
        (
            &literal["planner"],
            &literal["clearance"],
            &literal["obstacle_sigma_m"],
            &literal["soft_obstacles"]
        ),
        (
            &Value::Bool(false),
            &Value::Bool(false),
            &serde_json::json!(1.0),
            &serde_json::json!("nearest")
        )
    );
    assert_eq!(plain["soft_obstacles"], "every");

    // --plain comes after the file (sigma 0.3 wins), the file's other keys stay.
    let both = solve_params(INSTANCE, &["--params", file, "--plain"]);
    assert_eq!(
        (
            both["gps_weight"].as_f64(),
            both["obstacle_sigma_m"].as_f64()
        ),
        (Some(0.7), Some(0.3))
    );

    // The instance's own params come last.
    let own = r#"{"x0": [0, 0, 0], "goal": [1.0, 0.5], "params": {"gps_weight": 0.2}}"#;
    let last = solve_params(own, &["--params", file, "--plain"]);
    assert_eq!(last["gps_weight"], 0.2);
    assert_eq!(last["planner"], false);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn eval_honours_params_and_plain() {
    let dir = scratch("eval");
    // A two-goal protocol on the static world keeps the test short.
    let world = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../worlds/static.toml"
    ))
    .unwrap()
    // An arena and a robot of its own, to see them reach the expert.
    .replace(
        "[robot]\n",
        "[arena]\nhalf_size_m = 4.0\n\n[robot]\nradius_m = 0.22\nmax_linear_mps = 0.8\n",
    ) + "\n[eval]\ngoals = 2\nmax_steps_per_goal = 60\n";
    let world_file = dir.join("two-goals.toml");
    std::fs::write(&world_file, world).unwrap();
    let params = dir.join("p.json");
    std::fs::write(&params, r#"{"gps_weight": 0.7}"#).unwrap();
    let first_lines = |args: &[&str]| -> (Value, Value) {
        let out = Command::new(env!("CARGO_BIN_EXE_mpc-expert"))
            .args(["eval", "--world", world_file.to_str().unwrap()])
            .args(args)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        let mut lines = text.lines();
        let mut json = |prefix: &str| -> Value {
            let line = lines.next().unwrap();
            let v = line
                .strip_prefix(prefix)
                .unwrap_or_else(|| panic!("{prefix}line: {line}"));
            serde_json::from_str(v).unwrap()
        };
        (json("params "), json("world "))
    };
    let first_line = |args: &[&str]| first_lines(args).0;
    let defaults = first_line(&[]);
    assert_eq!(
        (
            defaults["planner"].as_bool(),
            defaults["gps_weight"].as_f64()
        ),
        (Some(true), Some(0.1))
    );
    let changed = first_line(&[
        "--params",
        params.to_str().unwrap(),
        "--plain",
        "--mode",
        "converged",
    ]);
    assert_eq!(
        (changed["planner"].as_bool(), changed["gps_weight"].as_f64()),
        (Some(false), Some(0.7))
    );
    assert_eq!(defaults["mode"], "rti");
    assert_eq!(changed["mode"], "converged");
    // The expert plans in the scenario's arena with its robot, whatever the flags say.
    let (_, world) = first_lines(&["--plain"]);
    assert_eq!(world["arena_x_m"], serde_json::json!([-4.0, 4.0]));
    assert_eq!(world["robot_radius_m"], 0.22);
    assert_eq!(world["max_linear_mps"], 0.8);
    assert_eq!(world["max_angular_radps"], 0.785);
    assert_eq!(world["control_period_s"], 0.2);
    std::fs::remove_dir_all(&dir).unwrap();
}
