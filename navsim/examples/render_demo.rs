//! Drives one episode with the reactive go-to-goal heuristic and renders it.
//!
//! `cargo run -p navsim --example render_demo -- [WORLD|FILE] [OUT.png] [SEED] [STEPS]`
//! (defaults: static, docs/static-example.png, 7, 400).

use navsim::{Env, EpisodeTrace, GoToGoal, Scenario, render_episode};

fn main() -> std::process::ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let world = args.first().map_or("static", String::as_str);
    let out = args
        .get(1)
        .map_or("docs/static-example.png", String::as_str);
    let seed = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(7);
    let steps = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(400);
    let scenario = match Scenario::by_name_or_path(world) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    let mut env = Env::new(&scenario, seed);
    let trace = EpisodeTrace::run(&mut env, &mut GoToGoal::default(), steps);
    let reached = trace.steps.iter().filter(|s| s.goal_reached).count();
    if let Err(e) = render_episode(&trace, &scenario, out) {
        eprintln!("error: {e}");
        return std::process::ExitCode::FAILURE;
    }
    println!(
        "{}: {} steps, {reached} goals reached, picture in {out}",
        scenario.name,
        trace.steps.len()
    );
    std::process::ExitCode::SUCCESS
}
