//! The report's comparisons: each `[[comparison]]` of the plan as rows of differences, one per
//! cell, evaluation world and measure, with the verdict of [`crate::compare`].

use std::fmt::Write as _;

use super::{CellRuns, scenario_name};
use crate::compare::{self, Difference, Verdict};
use crate::plan::Comparison;
use crate::stats;

/// Per-seed values of one measure: `(seed, success as a fraction)`.
type PerSeed = Vec<(u64, f64)>;

/// The two measures a comparison tests, per seed: the final policy's success and the curve's
/// mean success over the evaluation marks.
fn measures(c: &CellRuns<'_>, world: &str) -> [(&'static str, PerSeed); 2] {
    let final_success = c
        .results
        .iter()
        .filter_map(|r| {
            let f = r.final_eval.iter().find(|f| f.world == world)?;
            Some((r.seed, f.success))
        })
        .collect();
    let every = c.cell.eval_every_env_steps.max(1);
    let over_marks = c
        .results
        .iter()
        .zip(&c.evals)
        .filter_map(|(r, evals)| Some((r.seed, stats::mean_over_marks(evals, world, every)?)))
        .collect();
    [
        ("final success", final_success),
        ("mean over marks", over_marks),
    ]
}

/// Writes the section, or nothing when the plan has no comparison.
pub(super) fn write_comparisons(
    md: &mut String,
    comparisons: &[Comparison],
    cells: &[CellRuns<'_>],
) {
    if comparisons.is_empty() {
        return;
    }
    let _ = writeln!(md, "## Comparisons\n");
    let _ = writeln!(
        md,
        "Each difference is the cell's success minus the reference's, in percentage points, over seeds: paired over the seeds both finished (a seed gives both the same initial networks and training goals, so much of the spread between seeds cancels), else Welch's unequal-variance t-test. \"higher\" or \"lower\": the 95 % interval excludes 0. With a margin m, \"same within ±m\": the 90 % interval lies inside ±m (two one-sided tests at 5 %); a difference that is not significant is not evidence of sameness. Each row is its own test at 5 %: of twenty rows with no real difference, one is expected to come out \"higher\" or \"lower\" by chance.\n"
    );
    let _ = writeln!(
        md,
        "| cell | against | evaluated on | measure | seeds | difference, points | 95 % interval | p | 90 % interval | verdict |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|");
    let by_name = |name: &str| cells.iter().find(|c| c.cell.name == name);
    for comparison in comparisons {
        let Some(reference) = by_name(&comparison.reference) else {
            continue;
        };
        let margin = comparison.margin_points.map(|m| m / 100.0);
        for cell in comparison.cells.iter().filter_map(|n| by_name(n)) {
            for world in cell.cell.eval_world.names() {
                if !reference.cell.eval_world.names().contains(world) {
                    continue;
                }
                let world = scenario_name(world);
                let against = measures(reference, &world);
                for ((measure, values), (_, ref_values)) in
                    measures(cell, &world).iter().zip(&against)
                {
                    let row = compare::difference(ref_values, values)
                        .map_or_else(too_few_seeds, |d| difference_cells(&d, margin));
                    let _ = writeln!(
                        md,
                        "| {} | {} | {world} | {measure} | {row} |",
                        cell.cell.name, reference.cell.name
                    );
                }
            }
        }
    }
    md.push('\n');
}

fn too_few_seeds() -> String {
    "- | - | - | - | - | too few seeds (two a side, or two in common)".into()
}

/// The row's cells from `seeds` to `verdict`, in percentage points.
fn difference_cells(d: &Difference, margin: Option<f64>) -> String {
    let points = |x: f64| 100.0 * x;
    let seeds = if d.paired {
        format!("{} paired", d.n.0)
    } else {
        format!("{} / {}", d.n.0, d.n.1)
    };
    let interval = |confidence: f64| {
        let (lo, hi) = d.interval(confidence);
        format!("{:+.1} to {:+.1}", points(lo), points(hi))
    };
    let p = d.p_value();
    let p = if p < 0.001 {
        "< 0.001".to_string()
    } else {
        format!("{p:.3}")
    };
    let verdict = match compare::verdict(d, margin) {
        Verdict::Higher => "higher".to_string(),
        Verdict::Lower => "lower".to_string(),
        Verdict::Equivalent { margin } => format!("same within ±{:.1}", points(margin)),
        Verdict::Undecided if margin.is_some() => "neither different nor shown the same".into(),
        Verdict::Undecided => "no difference shown".into(),
    };
    format!(
        "{seeds} | {:+.1} ± {:.1} | {} | {p} | {} | {verdict}",
        points(d.mean),
        points(d.se),
        interval(0.95),
        margin.map_or("-".into(), |_| interval(0.90)),
    )
}
