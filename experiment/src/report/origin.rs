//! Where the numbers came from: the command, how many runs, the compute, the machines and the
//! commits. A plan that outlives one machine (or one build) is reported as it ran: each
//! machine and commit with its number of runs, and the runs of all but the most common one
//! named, so a reader knows which wall times were measured on another CPU and which rates
//! came from other code.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use crate::plan::Plan;
use crate::runner::{Job, RunResult};

/// Writes the report's opening list.
pub(super) fn write_origin(
    md: &mut String,
    plan: &Plan,
    out: &Path,
    all: &[Job<'_>],
    finished: &[&RunResult],
) {
    let done = all.iter().filter(|j| j.is_done()).count();
    let compute_s: f64 = finished.iter().map(|r| r.wall_s).sum();
    let machines = tally(finished.iter().map(|r| (r.machine.as_str(), *r)));
    let commits = tally(finished.iter().map(|r| (r.commit.as_str(), *r)));
    let _ = writeln!(
        md,
        "- command: `launcher experiment {} --out {}` (the same command continues an interrupted plan; `--report` only rewrites this file)",
        plan.path.display(),
        out.display()
    );
    let _ = writeln!(md, "- runs finished: {done} of {}", all.len());
    let _ = writeln!(
        md,
        "- compute: {:.1} h of wall time over the finished runs (each run uses the whole machine)",
        compute_s / 3600.0
    );
    let _ = writeln!(md, "- machine: {}", machines.line);
    if machines.several {
        let _ = writeln!(
            md,
            "  (a wall time in this report is of its run's own machine: read those of the runs named apart)"
        );
    }
    let _ = writeln!(md, "- commit: {}", commits.line);
    let _ = writeln!(
        md,
        "- rates: the 70-goal evaluation protocol with the final policy, in percent, mean ± standard error over seeds (n = seeds finished); the paper's Table II figures beside them where the paper has the cell\n"
    );
    if out.join("findings.md").is_file() {
        let _ = writeln!(
            md,
            "What these numbers say, cell by cell: [findings.md](findings.md).\n"
        );
    }
}

/// The distinct values of one field over the finished runs, as one line.
struct Tally {
    line: String,
    /// More than one value.
    several: bool,
}

/// One value: the value alone. Several: each with its number of runs, and the runs of every
/// value but the most common one named (`cell seed s`), in the order the values sort.
fn tally<'a>(values: impl IntoIterator<Item = (&'a str, &'a RunResult)>) -> Tally {
    let mut by_value: BTreeMap<&str, Vec<&RunResult>> = BTreeMap::new();
    for (value, run) in values {
        by_value.entry(value).or_default().push(run);
    }
    let most_common = by_value
        .iter()
        .max_by_key(|(_, runs)| runs.len())
        .map(|(value, _)| *value);
    let line = match by_value.len() {
        0 => "none yet".to_string(),
        1 => most_common.unwrap_or_default().to_string(),
        _ => by_value
            .iter()
            .map(|(value, runs)| {
                let n = runs.len();
                let noun = if n == 1 { "run" } else { "runs" };
                if Some(*value) == most_common {
                    format!("{value} ({n} {noun})")
                } else {
                    let named: Vec<String> = runs
                        .iter()
                        .map(|r| format!("{} seed {}", r.cell, r.seed))
                        .collect();
                    format!("{value} ({n} {noun}: {})", named.join(", "))
                }
            })
            .collect::<Vec<_>>()
            .join("; "),
    };
    Tally {
        line,
        several: by_value.len() > 1,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(cell: &str, seed: u64, machine: &str) -> RunResult {
        RunResult {
            cell: cell.into(),
            seed,
            label: "MPC_SAC".into(),
            commit: "abc".into(),
            machine: machine.into(),
            command: "test".into(),
            finished_utc: "now".into(),
            wall_s: 1.0,
            env_steps: 1,
            final_eval: Vec::new(),
        }
    }

    fn machines(runs: &[RunResult]) -> Tally {
        tally(runs.iter().map(|r| (r.machine.as_str(), r)))
    }

    #[test]
    fn one_machine_is_named_alone() {
        let runs = [run("a", 1, "fast"), run("a", 2, "fast")];
        let t = machines(&runs);
        assert_eq!(t.line, "fast");
        assert!(!t.several);
        let t = machines(&[]);
        assert_eq!(t.line, "none yet");
        assert!(!t.several);
    }

    #[test]
    fn several_machines_are_counted_and_the_fewer_runs_named() {
        let runs = [
            run("static", 1, "fast"),
            run("dynamic", 2, "slow"),
            run("static", 2, "fast"),
            run("static", 3, "fast"),
            run("unseen", 1, "slow"),
        ];
        let t = machines(&runs);
        assert!(t.several);
        assert_eq!(
            t.line,
            "fast (3 runs); slow (2 runs: dynamic seed 2, unseen seed 1)"
        );
    }
}
