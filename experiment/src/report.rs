//! The plan's report: `report.md` with a table per group (final rates, mean +- standard error
//! over seeds, beside the paper's), learning-curve and training-return pictures per group,
//! the env steps and wall time each cell took to 80 % and 90 % success,
//! the plan's comparisons (differences with intervals and a verdict), what is still missing,
//! and where, from what code and at what cost it was measured.

mod comparisons;
mod episode_ends;
mod origin;
mod thresholds;

use std::collections::BTreeSet;
use std::fmt::Write as _;
use std::path::Path;

use super::plan::{Cell, Plan};
use super::plot::{Chart, Series, line_chart};
use super::runner::{Job, RunResult, jobs, read_result};
use super::stats::{self, MeanSe, mean_se};
use launcher::error::{Error, Result};

/// Bins of the training-return curve per plan budget.
const RETURN_BINS: u64 = 20;

/// One cell's finished runs and their files.
struct CellRuns<'a> {
    cell: &'a Cell,
    results: Vec<RunResult>,
    evals: Vec<Vec<stats::EvalPoint>>,
    episodes: Vec<Vec<stats::EpisodePoint>>,
    ends: episode_ends::EpisodeEnds,
}

fn collect<'a>(cell: &'a Cell, jobs: &[Job<'a>]) -> CellRuns<'a> {
    let mut runs = CellRuns {
        cell,
        results: Vec::new(),
        evals: Vec::new(),
        episodes: Vec::new(),
        ends: episode_ends::EpisodeEnds::default(),
    };
    for job in jobs
        .iter()
        .filter(|j| std::ptr::eq(j.cell, cell) && j.is_done())
    {
        let Some(result) = read_result(&job.dir) else {
            continue;
        };
        runs.evals
            .push(stats::read_evals(&job.dir.join("evals.csv")).unwrap_or_default());
        runs.episodes
            .push(stats::read_episodes(&job.dir.join("episodes.csv")).unwrap_or_default());
        // A run without a readable episodes.csv adds no ends (its curve says so too).
        let _ = runs.ends.add_run(&job.dir.join("episodes.csv"));
        runs.results.push(result);
    }
    runs
}

fn pct(m: Option<MeanSe>) -> String {
    match m {
        None => "-".into(),
        Some(MeanSe {
            mean, se: Some(se), ..
        }) => format!("{:.1} ± {:.1}", 100.0 * mean, 100.0 * se),
        Some(MeanSe { mean, se: None, .. }) => format!("{:.1}", 100.0 * mean),
    }
}

/// File-name-safe form of a group name.
fn slug(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Writes `report.md` and the pictures into `out`; returns the report's path.
pub fn write_report(plan: &Plan, out: &Path) -> Result<std::path::PathBuf> {
    std::fs::create_dir_all(out).map_err(Error::file("create", out))?;
    let all = jobs(plan, out)?;
    let cells: Vec<CellRuns<'_>> = plan.cells.iter().map(|c| collect(c, &all)).collect();
    let mut md = String::new();
    let _ = writeln!(md, "# Experiment report: {}\n", plan.name);
    if !plan.description.is_empty() {
        let _ = writeln!(md, "{}\n", plan.description);
    }
    let finished: Vec<&RunResult> = cells.iter().flat_map(|c| c.results.iter()).collect();
    origin::write_origin(&mut md, plan, out, &all, &finished);
    for group in plan.groups() {
        let members: Vec<&CellRuns<'_>> = cells
            .iter()
            .filter(|c| c.cell.groups.contains(&group))
            .collect();
        write_group_table(&mut md, &group, &members);
        write_success_curve(&mut md, out, &group, &members)?;
        thresholds::write_time_to_levels(&mut md, &members);
        write_return_curve(&mut md, out, &group, &members)?;
        let ends: Vec<_> = members
            .iter()
            .map(|c| (c.cell.name.as_str(), c.results.len(), &c.ends))
            .collect();
        episode_ends::write_episode_ends(&mut md, &ends);
    }
    comparisons::write_comparisons(&mut md, &plan.comparisons, &cells);
    write_not_finished(&mut md, &all);
    let path = out.join("report.md");
    std::fs::write(&path, md).map_err(Error::file("write", &path))?;
    Ok(path)
}

/// The group's table: one row per cell and evaluation world, the paper's figures beside.
fn write_group_table(md: &mut String, group: &str, members: &[&CellRuns<'_>]) {
    let _ = writeln!(md, "## {group}\n");
    let _ = writeln!(
        md,
        "| cell | policy | trained on | evaluated on | n | success % | collision % | timeout % | paper (s / c / t) | wall min / run |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|");
    for c in members {
        for world in c.cell.eval_world.names() {
            let name = scenario_name(world);
            let rates: Vec<&super::runner::FinalRates> = c
                .results
                .iter()
                .flat_map(|r| r.final_eval.iter().filter(|f| f.world == name))
                .collect();
            let of = |f: fn(&super::runner::FinalRates) -> f64| {
                mean_se(&rates.iter().map(|r| f(r)).collect::<Vec<_>>())
            };
            let paper = c.cell.paper.map_or("-".into(), |p| {
                format!("{:.1} / {:.1} / {:.1}", p.success, p.collision, p.timeout)
            });
            let wall = mean_se(
                &c.results
                    .iter()
                    .map(|r| r.wall_s / 60.0)
                    .collect::<Vec<_>>(),
            )
            .map_or("-".into(), |m| format!("{:.1}", m.mean));
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {} of {} | {} | {} | {} | {} | {} |",
                c.cell.name,
                c.cell.label,
                c.cell.world,
                name,
                rates.len(),
                c.cell.seeds.len(),
                pct(of(|r| r.success)),
                pct(of(|r| r.collision)),
                pct(of(|r| r.timeout)),
                paper,
                wall
            );
        }
    }
    md.push('\n');
}

/// The group's evaluation success against env steps, as a picture, if any run evaluated.
fn write_success_curve(
    md: &mut String,
    out: &Path,
    group: &str,
    members: &[&CellRuns<'_>],
) -> Result<()> {
    let (curve_series, curve_means): (Vec<Series>, Vec<Option<MeanSe>>) = members
        .iter()
        .flat_map(|c| {
            let several = c.cell.eval_world.names().len() > 1;
            let every = c.cell.eval_every_env_steps.max(1);
            c.cell.eval_world.names().iter().map(move |w| {
                let world = scenario_name(w);
                let series = Series {
                    label: if several {
                        format!("{} on {world}", c.cell.name)
                    } else {
                        c.cell.name.clone()
                    },
                    points: stats::success_curve(&c.evals, &world, every),
                };
                (series, stats::curve_mean(&c.evals, &world, every))
            })
        })
        .filter(|(s, _)| !s.points.is_empty())
        .unzip();
    if !curve_series.is_empty() {
        let file = format!("curve-{}.png", slug(group));
        line_chart(
            &out.join(&file),
            &Chart {
                title: &format!("{group}: evaluation success"),
                x_label: "env steps",
                y_label: "success %",
                y_range: Some((0.0, 100.0)),
                y_scale: 100.0,
            },
            &curve_series,
        )?;
        let _ = writeln!(
            md,
            "![{group}: evaluation success vs env steps]({file})\n\nEvaluation success (70 goals, mean policy) against env steps; line: mean over seeds, band: ± one standard error.\n"
        );
        write_curve_table(md, &curve_series, &curve_means);
    }
    Ok(())
}

/// The picture's numbers: success % per cell at each evaluation mark, mean ± standard error
/// over the seeds that reached it, so curves can be compared point by point, not by eye; and
/// the whole curve as one number with its spread over seeds (`means`, one per series: each
/// seed's mean over its marks, [`stats::curve_mean`]).
fn write_curve_table(md: &mut String, series: &[Series], means: &[Option<MeanSe>]) {
    let marks: BTreeSet<u64> = series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.env_steps))
        .collect();
    // Only finished runs are reported, so the last mark is where each run's budget ended:
    // its evaluation there is the final policy's.
    let last = marks.last().copied();
    let header: Vec<String> = marks
        .iter()
        .map(|&m| {
            let mark = if m % 1000 == 0 {
                format!("{}k", m / 1000)
            } else {
                m.to_string()
            };
            if Some(m) == last {
                format!("{mark} (final)")
            } else {
                mark
            }
        })
        .collect();
    let _ = writeln!(
        md,
        "| success % at env steps | {} | mean over marks |",
        header.join(" | ")
    );
    let _ = writeln!(md, "|---|{}---|", "---|".repeat(marks.len()));
    for (s, mean) in series.iter().zip(means) {
        let cells: Vec<String> = marks
            .iter()
            .map(|m| pct(s.points.iter().find(|p| p.env_steps == *m).map(|p| p.value)))
            .collect();
        let _ = writeln!(
            md,
            "| {} | {} | {} |",
            s.label,
            cells.join(" | "),
            pct(*mean)
        );
    }
    md.push('\n');
}

/// The group's training return against env steps, or why there is none.
fn write_return_curve(
    md: &mut String,
    out: &Path,
    group: &str,
    members: &[&CellRuns<'_>],
) -> Result<()> {
    let return_series: Vec<Series> = members
        .iter()
        .map(|c| Series {
            label: c.cell.name.clone(),
            points: stats::return_curve(&c.episodes, (c.cell.env_steps / RETURN_BINS).max(1)),
        })
        .filter(|s| !s.points.is_empty())
        .collect();
    if !return_series.is_empty() {
        let file = format!("returns-{}.png", slug(group));
        line_chart(
            &out.join(&file),
            &Chart {
                title: &format!("{group}: training return"),
                x_label: "env steps",
                y_label: "mean episode return",
                y_range: None,
                y_scale: 1.0,
            },
            &return_series,
        )?;
        let _ = writeln!(
            md,
            "![{group}: training return vs env steps]({file})\n\nMean return of the episodes that ended in each bin of {} env steps (MPC and policy episodes together, as they enter the buffer), mean ± standard error over seeds.\n",
            members
                .first()
                .map_or(0, |c| c.cell.env_steps / RETURN_BINS)
        );
    } else {
        let _ = writeln!(
            md,
            "No training return curve: no episode of this group ended within its budget (every one was still running when the run stopped).\n"
        );
    }
    Ok(())
}

/// The cell x seed runs still to do.
fn write_not_finished(md: &mut String, all: &[Job<'_>]) {
    let missing: Vec<String> = all
        .iter()
        .filter(|j| !j.is_done())
        .map(|j| format!("{} seed {}", j.cell.name, j.seed))
        .collect();
    let _ = writeln!(md, "## Not finished yet\n");
    if missing.is_empty() {
        let _ = writeln!(md, "Every cell x seed of the plan has finished.");
    } else {
        let runs = if missing.len() == 1 { "run" } else { "runs" };
        let _ = writeln!(md, "{} {runs}: {}.", missing.len(), missing.join(", "));
    }
}

/// The scenario name a world's evaluation reports (a path's scenario has its own name).
fn scenario_name(world: &str) -> String {
    navsim::Scenario::by_name_or_path(world)
        .map(|s| s.name)
        .unwrap_or_else(|_| world.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runner::FinalRates;

    const PLAN: &str = r#"
        [defaults]
        seeds = [1, 2, 3]
        env_steps = 2000
        eval_every_env_steps = 1000
        [[cell]]
        name = "mpc"
        group = "g"
        algo = "sac"
        eps0 = 0.25
        world = "static"
        paper = { success = 97.2, collision = 0.0, timeout = 2.8 }
        [[cell]]
        name = "rl"
        group = "g"
        algo = "sac"
        eps0 = 0.0
        world = "static"
    "#;

    /// Writes a finished run as the runner would, with final success `s` (collision 0).
    fn fake_run(job: &Job<'_>, s: f64) {
        std::fs::create_dir_all(&job.dir).unwrap();
        std::fs::write(job.dir.join("config.toml"), &job.config_text).unwrap();
        let result = RunResult {
            cell: job.cell.name.clone(),
            seed: job.seed,
            label: job.cell.label.clone(),
            commit: "abc".into(),
            machine: "test machine".into(),
            command: "test".into(),
            finished_utc: "now".into(),
            wall_s: 600.0,
            env_steps: 2000,
            final_eval: vec![FinalRates {
                world: "static".into(),
                goals: 70,
                success: s,
                collision: 0.0,
                timeout: 1.0 - s,
            }],
        };
        std::fs::write(
            job.dir.join("result.json"),
            serde_json::to_string(&result).unwrap(),
        )
        .unwrap();
        std::fs::write(
            job.dir.join("evals.csv"),
            format!("env_steps,wall_s,policy_version,world,goals,success,collision,timeout\n1003,1,1,static,70,{},0,0\n2000,2,2,static,70,{s},0,{}\n", s / 2.0, 1.0 - s),
        )
        .unwrap();
        std::fs::write(
            job.dir.join("episodes.csv"),
            "actor_id,return,actor_env_steps,source,end,expert_fallbacks,expert_lost\n0,100,500,mpc,truncated,0,0\n1,-100,1500,policy,stuck,0,0\n",
        )
        .unwrap();
    }

    #[test]
    fn the_report_gives_mean_and_standard_error_and_lists_what_is_missing() {
        let out = std::env::temp_dir().join(format!("mpcnav-report-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let plan = Plan::from_toml_str(PLAN, Path::new("t.toml")).unwrap();
        let all = jobs(&plan, &out).unwrap();
        // mpc: seeds 1..3 at 0.5, 0.7, 0.9 -> 70.0 +- 11.5; rl: seed 1 only at 0.1 -> 10.0.
        for (job, s) in all.iter().zip([0.5, 0.7, 0.9, 0.1]) {
            fake_run(job, s);
        }
        // A run whose configuration no longer matches the plan does not count.
        std::fs::create_dir_all(&all[4].dir).unwrap();
        std::fs::write(all[4].dir.join("config.toml"), "stale").unwrap();
        std::fs::write(all[4].dir.join("result.json"), "{}").unwrap();
        let path = write_report(&plan, &out).unwrap();
        let md = std::fs::read_to_string(path).unwrap();
        assert!(
            md.contains("| mpc | MPC_SAC | static | static | 3 of 3 | 70.0 ± 11.5 | 0.0 ± 0.0 | 30.0 ± 11.5 | 97.2 / 0.0 / 2.8 | 10.0 |"),
            "{md}"
        );
        assert!(
            md.contains("| rl | SAC | static | static | 1 of 3 | 10.0 | 0.0 | 90.0 | - | 10.0 |"),
            "{md}"
        );
        // The curve's numbers: mpc at 1k (0.25, 0.35, 0.45) and 2k; rl one seed.
        // Mean over marks per seed: 0.75 s (0.375, 0.525, 0.675): 52.5 ± 8.7.
        assert!(
            md.contains("| success % at env steps | 1k | 2k (final) | mean over marks |"),
            "{md}"
        );
        assert!(
            md.contains("| mpc | 35.0 ± 5.8 | 70.0 ± 11.5 | 52.5 ± 8.7 |"),
            "{md}"
        );
        // The training episodes' ends, summed over the 3 seeds of the cell.
        assert!(
            md.contains("| mpc | 3 | policy | 3 | 0.0 | 100.0 | 0.0 | 0 | 0 |"),
            "{md}"
        );
        assert!(md.contains("| rl | 5.0 | 10.0 | 7.5 |"), "{md}");
        // Time to a level: of mpc's seeds (final 0.5, 0.7, 0.9 at 2000 env steps, 2 s) only the
        // third reaches 80 % and 90 %; rl's one seed neither.
        assert!(
            md.contains("| mpc | static | 1 of 3 | 2k | 0.0 | 1 of 3 | 2k | 0.0 |"),
            "{md}"
        );
        assert!(
            md.contains(
                "| rl | static | not reached (0 of 1) | - | - | not reached (0 of 1) | - | - |"
            ),
            "{md}"
        );
        assert!(md.contains("runs finished: 4 of 6"), "{md}");
        assert!(md.contains("2 runs: rl seed 2, rl seed 3."), "{md}");
        assert!(md.contains("compute: 0.7 h"), "{md}");
        for png in ["curve-g.png", "returns-g.png"] {
            let bytes = std::fs::read(out.join(png)).unwrap();
            assert_eq!(&bytes[1..4], b"PNG", "{png}");
        }
        std::fs::remove_dir_all(&out).unwrap();
    }

    #[test]
    fn one_run_left_is_one_run() {
        let out = std::env::temp_dir().join(format!("mpcnav-one-left-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let plan = Plan::from_toml_str(PLAN, Path::new("t.toml")).unwrap();
        let all = jobs(&plan, &out).unwrap();
        for job in &all[..5] {
            fake_run(job, 0.5);
        }
        let mut md = String::new();
        write_not_finished(&mut md, &all);
        assert!(md.ends_with("\n1 run: rl seed 3.\n"), "{md}");
        fake_run(&all[5], 0.5);
        let mut md = String::new();
        write_not_finished(&mut md, &all);
        assert!(
            md.contains("Every cell x seed of the plan has finished."),
            "{md}"
        );
        std::fs::remove_dir_all(&out).unwrap();
    }

    #[test]
    fn a_comparison_pairs_the_seeds_and_gives_interval_p_and_verdict() {
        let out = std::env::temp_dir().join(format!("mpcnav-compare-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let text = format!(
            "{PLAN}\n[[comparison]]\nreference = \"mpc\"\ncells = [\"rl\"]\nmargin_points = 5.0"
        );
        let plan = Plan::from_toml_str(&text, Path::new("t.toml")).unwrap();
        let all = jobs(&plan, &out).unwrap();
        // Differences per seed of 2, 1 and 3 points: mean 2, s.e. 1/sqrt(3), df 2.
        for (job, s) in all.iter().zip([0.5, 0.7, 0.9, 0.52, 0.71, 0.93]) {
            fake_run(job, s);
        }
        let md = std::fs::read_to_string(write_report(&plan, &out).unwrap()).unwrap();
        // t = 2 sqrt(3) = 3.46; df 2 has a closed form: p = 1 - t / sqrt(2 + t^2) = 0.074.
        // 95 %: 2 +- 4.303 * 0.577; 90 %: 2 +- 2.920 * 0.577, inside +-5.
        assert!(
            md.contains("| rl | mpc | static | final success | 3 paired | +2.0 ± 0.6 | -0.5 to +4.5 | 0.074 | +0.3 to +3.7 | same within ±5.0 |"),
            "{md}"
        );
        // The curves' means over marks are 0.75 of the final success here (marks at s/2, s).
        assert!(
            md.contains("| rl | mpc | static | mean over marks | 3 paired | +1.5 ± 0.4 | -0.4 to +3.4 | 0.074 | +0.2 to +2.8 | same within ±5.0 |"),
            "{md}"
        );
        // Without the margin the same numbers ask "different?": p 0.074 says not shown.
        let plan = Plan::from_toml_str(
            &text.replace("margin_points = 5.0", ""),
            Path::new("t.toml"),
        )
        .unwrap();
        let md = std::fs::read_to_string(write_report(&plan, &out).unwrap()).unwrap();
        assert!(
            md.contains("| rl | mpc | static | final success | 3 paired | +2.0 ± 0.6 | -0.5 to +4.5 | 0.074 | - | no difference shown |"),
            "{md}"
        );
        std::fs::remove_dir_all(&out).unwrap();
    }

    /// A cell none of whose runs has finished has no time to a level, and says so rather
    /// than "not reached (0 of 0)".
    #[test]
    fn a_cell_without_finished_runs_is_not_timed() {
        let out = std::env::temp_dir().join(format!("mpcnav-untimed-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let plan = Plan::from_toml_str(PLAN, Path::new("t.toml")).unwrap();
        for job in jobs(&plan, &out)
            .unwrap()
            .iter()
            .filter(|j| j.cell.name == "mpc")
        {
            fake_run(job, 0.9);
        }
        let md = std::fs::read_to_string(write_report(&plan, &out).unwrap()).unwrap();
        assert!(
            md.contains("| rl | static | no run finished | - | - | no run finished | - | - |"),
            "{md}"
        );
        assert!(md.contains("| mpc | static | 3 of 3 |"), "{md}");
        std::fs::remove_dir_all(&out).unwrap();
    }
}
