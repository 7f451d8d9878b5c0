//! How soon each cell gets there: per cell and evaluation world, the env steps and the wall
//! time of each seed's first evaluation at 80 % and at 90 % success. A budget question (how
//! much data buys a level) that the final rates and the curve's mean do not answer.

use std::fmt::Write as _;

use super::{CellRuns, scenario_name};
use crate::stats::{self, MeanSe, mean_se};

/// The success levels the table times, as fractions.
pub(super) const LEVELS: [f64; 2] = [0.8, 0.9];

/// Writes the group's table.
pub(super) fn write_time_to_levels(md: &mut String, members: &[&CellRuns<'_>]) {
    let heads: Vec<String> = LEVELS
        .iter()
        .map(|l| {
            let p = 100.0 * l;
            format!("{p:.0} %: seeds | {p:.0} %: env steps | {p:.0} %: wall min")
        })
        .collect();
    let _ = writeln!(
        md,
        "| time to a level | evaluated on | {} |",
        heads.join(" | ")
    );
    let _ = writeln!(md, "|---|---|{}", "---|".repeat(3 * LEVELS.len()));
    for c in members {
        for world in c.cell.eval_world.names() {
            let world = scenario_name(world);
            let cells: Vec<String> = LEVELS
                .iter()
                .map(|&level| level_cells(c, &world, level))
                .collect();
            let _ = writeln!(md, "| {} | {world} | {} |", c.cell.name, cells.join(" | "));
        }
    }
    let _ = writeln!(
        md,
        "\nEach seed's first evaluation (of the 70 goals, every `eval_every_env_steps` and at the end) at or above the level: how many seeds got there, and the env steps and wall minutes at which they did, mean ± standard error over those seeds only (\"not reached\" when none did, \"no run finished\" before any has).\n"
    );
}

/// The seeds column, env steps and wall minutes for one level.
fn level_cells(c: &CellRuns<'_>, world: &str, level: f64) -> String {
    let firsts: Vec<&stats::EvalPoint> = c
        .evals
        .iter()
        .filter_map(|run| stats::first_reaching(run, world, level))
        .collect();
    if c.evals.is_empty() {
        // Nothing to time yet: "not reached (0 of 0)" read as a result.
        return "no run finished | - | -".into();
    }
    if firsts.is_empty() {
        return format!("not reached (0 of {}) | - | -", c.evals.len());
    }
    let steps = mean_se(
        &firsts
            .iter()
            .map(|p| p.env_steps as f64)
            .collect::<Vec<_>>(),
    );
    let walls: Vec<f64> = firsts
        .iter()
        .filter_map(|p| p.wall_s)
        .map(|s| s / 60.0)
        .collect();
    format!(
        "{} of {} | {} | {}",
        firsts.len(),
        c.evals.len(),
        thousands(steps),
        plain(mean_se(&walls))
    )
}

fn thousands(m: Option<MeanSe>) -> String {
    match m {
        None => "-".into(),
        Some(MeanSe {
            mean, se: Some(se), ..
        }) => format!("{:.0}k ± {:.0}k", mean / 1e3, se / 1e3),
        Some(MeanSe { mean, se: None, .. }) => format!("{:.0}k", mean / 1e3),
    }
}

fn plain(m: Option<MeanSe>) -> String {
    match m {
        None => "-".into(),
        Some(MeanSe {
            mean, se: Some(se), ..
        }) => format!("{mean:.1} ± {se:.1}"),
        Some(MeanSe { mean, se: None, .. }) => format!("{mean:.1}"),
    }
}
