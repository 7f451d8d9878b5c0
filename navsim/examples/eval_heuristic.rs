//! Runs the evaluation protocol with the reactive `GoToGoal` heuristic on every built-in
//! world (or the worlds named on the command line) and prints the rates: a reference point
//! below which a learned policy is not worth much.
//!
//! `cargo run -p navsim --example eval_heuristic -- [SEED] [WORLD|FILE]...`

use navsim::{GoToGoal, Scenario, evaluate_with};

fn main() -> std::process::ExitCode {
    let mut args = std::env::args().skip(1).peekable();
    let seed = match args.peek().and_then(|s| s.parse::<u64>().ok()) {
        Some(s) => {
            args.next();
            s
        }
        None => 2023,
    };
    let mut worlds: Vec<String> = args.collect();
    if worlds.is_empty() {
        worlds = Scenario::builtin_names().map(String::from).collect();
    }
    for w in worlds {
        match Scenario::by_name_or_path(&w) {
            Ok(s) => println!("{}", evaluate_with(&s, seed, &mut GoToGoal::default())),
            Err(e) => {
                eprintln!("error: {e}");
                return std::process::ExitCode::FAILURE;
            }
        }
    }
    std::process::ExitCode::SUCCESS
}
