//! Steps the simulator with actions read from stdin and prints what it observed, bit-exactly:
//! the reference the Python package's tests (`python/tests/test_env.rs`) compare with.
//!
//! Usage: `rollout WORLD SEED < actions`, one action per line as two decimal numbers. Output:
//! the observation after `Env::new` (a reset) as one line `reset OBS`, then per action one
//! line `step OBS REWARD TERMINAL TRUNCATED GOAL COLLIDED STUCK X Y THETA`, with every f32 as
//! its 8 hex digits of IEEE bits, booleans as 0/1 and the pose as f64 bits (16 hex digits). A
//! terminal or truncated step is followed by a reset line (as a training loop resets).

use std::io::BufRead;

use navsim::{Env, Observation, Pose, Scenario};

fn obs_hex(obs: &Observation) -> String {
    obs.0
        .iter()
        .map(|v| format!("{:08x}", v.to_bits()))
        .collect::<Vec<_>>()
        .join(" ")
}

fn pose_hex(p: Pose) -> String {
    [p.x_m, p.y_m, p.theta_rad]
        .iter()
        .map(|v| format!("{:016x}", v.to_bits()))
        .collect::<Vec<_>>()
        .join(" ")
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [world, seed] = args.as_slice() else {
        eprintln!("usage: rollout WORLD SEED < actions (one `a0 a1` per line)");
        std::process::exit(2);
    };
    let scenario = Scenario::by_name_or_path(world).unwrap_or_else(|e| {
        eprintln!("error: {e}");
        std::process::exit(2)
    });
    let seed: u64 = seed.parse().unwrap_or_else(|e| {
        eprintln!("error: seed `{seed}`: {e}");
        std::process::exit(2)
    });
    let mut env = Env::new(&scenario, seed);
    println!(
        "reset {} {}",
        obs_hex(&env.observation()),
        pose_hex(env.pose())
    );
    for line in std::io::stdin().lock().lines() {
        let line = line.expect("stdin");
        let a: Vec<f32> = line
            .split_whitespace()
            .map(|v| v.parse().expect("an action is two numbers"))
            .collect();
        let out = env.step([a[0], a[1]]);
        let b = |x: bool| u8::from(x);
        println!(
            "step {} {:08x} {} {} {} {} {} {}",
            obs_hex(&out.obs),
            out.reward.to_bits(),
            b(out.terminal),
            b(out.truncated),
            b(out.goal_reached),
            b(out.collided),
            b(out.stuck),
            pose_hex(env.pose())
        );
        if out.terminal || out.truncated {
            let obs = env.reset();
            println!("reset {} {}", obs_hex(&obs), pose_hex(env.pose()));
        }
    }
}
