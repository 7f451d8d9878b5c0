//! The numbers of a report: means and standard errors over seeds, learning curves from each
//! run's `evals.csv` and training-return curves from its `episodes.csv`.

use launcher::actor_steps::ActorSteps;
use launcher::csv::Csv;
use launcher::error::Result;
use std::collections::BTreeMap;
use std::path::Path;

use shm_types::EpisodeEnd;

/// Mean and standard error of the mean (sample standard deviation / sqrt(n)); the standard
/// error is None for fewer than two values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeanSe {
    /// Arithmetic mean of the values, in their units (rates as fractions).
    pub mean: f64,
    /// Standard error of the mean; `None` when `n < 2`.
    pub se: Option<f64>,
    /// How many values (seeds) entered; at least 1.
    pub n: usize,
}

/// The mean and standard error of `values`; `None` for no values at all.
pub fn mean_se(values: &[f64]) -> Option<MeanSe> {
    let n = values.len();
    if n == 0 {
        return None;
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    let se = (n >= 2).then(|| {
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        (var / n as f64).sqrt()
    });
    Some(MeanSe { mean, se, n })
}

/// One row of `evals.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalPoint {
    /// The run's env steps when the evaluation started (`env_steps` column): at or just past
    /// a mark, or the run's total for the final policy's rows.
    pub env_steps: u64,
    /// The run's wall time at this evaluation, seconds (`None` where the file has no column).
    pub wall_s: Option<f64>,
    /// The evaluation world's name, as the `world` column writes it.
    pub world: String,
    /// Share of the 70 goals reached, a fraction in [0, 1].
    pub success: f64,
    /// Share of the goals that ended in a collision, a fraction in [0, 1].
    pub collision: f64,
    /// Share of the goals not reached within the step limit, a fraction in [0, 1].
    pub timeout: f64,
}

/// Reads a run's `evals.csv`: rows in file order (the final evaluation's rows last). Rows
/// cut short or with an unparsable number are skipped; a missing column other than `wall_s`
/// is an error naming the file.
pub fn read_evals(path: &Path) -> Result<Vec<EvalPoint>> {
    let csv = Csv::read(path)?;
    let [steps, world, success, collision, timeout] =
        ["env_steps", "world", "success", "collision", "timeout"].map(|c| csv.column(c, path));
    let (steps, world, success, collision, timeout) =
        (steps?, world?, success?, collision?, timeout?);
    let wall = csv.column("wall_s", path).ok();
    let num = |s: &str| s.parse::<f64>().ok();
    Ok(csv
        .whole_rows()
        .filter_map(|r| {
            Some(EvalPoint {
                env_steps: r[steps].parse().ok()?,
                wall_s: wall.and_then(|w| num(&r[w])),
                world: r[world].clone(),
                success: num(&r[success])?,
                collision: num(&r[collision])?,
                timeout: num(&r[timeout])?,
            })
        })
        .collect())
}

/// A point of a curve aggregated over seeds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurvePoint {
    /// Where on the env-step axis: an evaluation mark (a multiple of the plan's
    /// `eval_every_env_steps`) or the end of a return bin.
    pub env_steps: u64,
    /// The seeds' values there: mean, standard error and how many seeds had one.
    pub value: MeanSe,
}

/// Success over env steps on `world`, mean and standard error over seeds. Each seed
/// contributes its last evaluation at each mark (the final evaluation replaces a periodic one
/// at the same mark).
pub fn success_curve(runs: &[Vec<EvalPoint>], world: &str, every: u64) -> Vec<CurvePoint> {
    let mut by_mark: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for run in runs {
        for (m, v) in success_by_mark(run, world, every) {
            by_mark.entry(m).or_default().push(v);
        }
    }
    over_seeds(by_mark)
}

/// The whole curve as one number per seed, its mean success over the evaluation marks (the
/// area under its curve over its length), then mean and standard error over seeds. Two cells'
/// curves compare by it with the spread of seeds, where a comparison at every mark is one
/// noisy test per mark (each point is one 70-goal evaluation of one seed).
pub fn curve_mean(runs: &[Vec<EvalPoint>], world: &str, every: u64) -> Option<MeanSe> {
    let per_seed: Vec<f64> = runs
        .iter()
        .filter_map(|run| mean_over_marks(run, world, every))
        .collect();
    mean_se(&per_seed)
}

/// One seed's mean success over its evaluation marks on `world`; `None` if it has none.
pub fn mean_over_marks(run: &[EvalPoint], world: &str, every: u64) -> Option<f64> {
    let marks = success_by_mark(run, world, every);
    (!marks.is_empty()).then(|| marks.values().sum::<f64>() / marks.len() as f64)
}

/// A run's first evaluation on `world` (fewest env steps) with success at least `threshold`.
pub fn first_reaching<'a>(
    run: &'a [EvalPoint],
    world: &str,
    threshold: f64,
) -> Option<&'a EvalPoint> {
    run.iter()
        .filter(|p| p.world == world && p.success >= threshold)
        .min_by_key(|p| p.env_steps)
}

/// One seed's success at each mark on `world`: its last evaluation there.
fn success_by_mark(run: &[EvalPoint], world: &str, every: u64) -> BTreeMap<u64, f64> {
    run.iter()
        .filter(|p| p.world == world)
        .map(|p| (nearest_mark(p.env_steps, every), p.success))
        .collect()
}

/// The multiple of `every` nearest to `env_steps`.
pub fn nearest_mark(env_steps: u64, every: u64) -> u64 {
    let every = every.max(1);
    (env_steps + every / 2) / every * every
}

/// One finished episode of `episodes.csv`, placed on the run's env-step axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodePoint {
    /// The run's env steps (all actors together) when the episode ended.
    pub run_env_steps: u64,
    /// The episode's `return` column: its summed reward.
    pub episode_return: f64,
}

/// Episodes with the run's env steps when each ended: the sum over actors of their latest
/// step counts (an actor whose count drops was restarted and counts on from its last value).
/// Episodes the end of the run cut short (`end = interrupted`) place the steps but are not
/// returned: their returns are of a fraction of an episode.
pub fn read_episodes(path: &Path) -> Result<Vec<EpisodePoint>> {
    let csv = Csv::read(path)?;
    let actor = csv.column("actor_id", path)?;
    let steps = csv.column("actor_env_steps", path)?;
    let ret = csv.column("return", path)?;
    let end = csv.column("end", path).ok();
    let mut run_steps = ActorSteps::default();
    let mut out = Vec::new();
    for r in csv.whole_rows() {
        let (Ok(a), Ok(s), Ok(g)) = (
            r[actor].parse::<u32>(),
            r[steps].parse::<u64>(),
            r[ret].parse::<f64>(),
        ) else {
            continue;
        };
        run_steps.record(a, s);
        if end.is_some_and(|c| r[c] == EpisodeEnd::Interrupted.name()) {
            continue;
        }
        out.push(EpisodePoint {
            run_env_steps: run_steps.total(),
            episode_return: g,
        });
    }
    Ok(out)
}

/// Mean episode return per bin of `bin` env steps (bin k covers (k*bin, (k+1)*bin], plotted at
/// its end), per seed, then mean and standard error over seeds.
pub fn return_curve(runs: &[Vec<EpisodePoint>], bin: u64) -> Vec<CurvePoint> {
    let bin = bin.max(1);
    let mut by_bin: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for run in runs {
        let mut sums: BTreeMap<u64, (f64, usize)> = BTreeMap::new();
        for e in run {
            let k = e.run_env_steps.saturating_sub(1) / bin;
            let s = sums.entry(k).or_insert((0.0, 0));
            s.0 += e.episode_return;
            s.1 += 1;
        }
        for (k, (sum, n)) in sums {
            by_bin
                .entry((k + 1) * bin)
                .or_default()
                .push(sum / n as f64);
        }
    }
    over_seeds(by_bin)
}

/// One curve point per env-step position: the mean and standard error of the seeds' values.
fn over_seeds(values: BTreeMap<u64, Vec<f64>>) -> Vec<CurvePoint> {
    values
        .into_iter()
        .filter_map(|(env_steps, v)| {
            Some(CurvePoint {
                env_steps,
                value: mean_se(&v)?,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_standard_error_match_hand_computed_values() {
        // 0.5, 0.7, 0.9: mean 0.7, sample sd 0.2, s.e. 0.2 / sqrt(3) = 0.11547.
        let m = mean_se(&[0.5, 0.7, 0.9]).unwrap();
        assert!((m.mean - 0.7).abs() < 1e-12);
        assert!((m.se.unwrap() - 0.115_470_053_8).abs() < 1e-9);
        assert_eq!(m.n, 3);
        let one = mean_se(&[0.4]).unwrap();
        assert_eq!((one.mean, one.se), (0.4, None));
        assert!(mean_se(&[]).is_none());
    }

    fn point(env_steps: u64, world: &str, success: f64) -> EvalPoint {
        EvalPoint {
            env_steps,
            wall_s: Some(env_steps as f64 / 100.0),
            world: world.into(),
            success,
            collision: 0.0,
            timeout: 1.0 - success,
        }
    }

    #[test]
    fn the_first_evaluation_at_a_threshold_is_the_earliest_on_that_world() {
        let run = vec![
            point(1000, "static", 0.5),
            point(3000, "static", 0.85),
            point(2000, "static", 0.8), // listed later, reached earlier
            point(500, "unseen", 0.95),
        ];
        assert_eq!(first_reaching(&run, "static", 0.8).unwrap().env_steps, 2000);
        assert_eq!(
            first_reaching(&run, "static", 0.85).unwrap().env_steps,
            3000
        );
        assert!(first_reaching(&run, "static", 0.9).is_none());
        assert_eq!(first_reaching(&run, "unseen", 0.9).unwrap().env_steps, 500);
    }

    #[test]
    fn curves_align_late_evaluations_to_their_mark_and_the_final_one_wins() {
        let seed1 = vec![
            point(1004, "static", 0.1),
            point(2010, "static", 0.3),
            point(2000, "static", 0.5), // the final evaluation at the same mark
            point(2000, "unseen", 0.9),
        ];
        let seed2 = vec![point(998, "static", 0.3), point(2001, "static", 0.7)];
        let c = success_curve(&[seed1.clone(), seed2.clone()], "static", 1000);
        assert_eq!(c.len(), 2);
        assert_eq!(c[0].env_steps, 1000);
        assert!((c[0].value.mean - 0.2).abs() < 1e-12);
        // (0.5, 0.7): mean 0.6, sd 0.1414, s.e. 0.1.
        assert_eq!(c[1].env_steps, 2000);
        assert!((c[1].value.mean - 0.6).abs() < 1e-12);
        assert!((c[1].value.se.unwrap() - 0.1).abs() < 1e-12);
        // Per seed over its marks: (0.1 + 0.5) / 2 = 0.3 and (0.3 + 0.7) / 2 = 0.5; mean 0.4,
        // s.e. 0.1. Another world's evaluations are not in it.
        let m = curve_mean(&[seed1, seed2], "static", 1000).unwrap();
        assert!((m.mean - 0.4).abs() < 1e-12 && (m.se.unwrap() - 0.1).abs() < 1e-12);
        assert_eq!(m.n, 2);
        assert!(curve_mean(&[vec![point(1000, "unseen", 0.5)]], "static", 1000).is_none());
    }

    #[test]
    fn returns_bin_by_run_steps_across_actors_and_restarts() {
        let dir = std::env::temp_dir().join(format!("mpcnav-stats-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("episodes.csv");
        std::fs::write(
            &path,
            "actor_id,return,actor_env_steps,end\n0,10,400,collision\n1,-100,500,stuck\n0,100,900,truncated\n1,7,1000,interrupted\n1,0,300,truncated\n0,5",
        )
        .unwrap();
        let e = read_episodes(&path).unwrap();
        // Run steps: 400, 900, 1400, (actor 1 interrupted at 1000: counted, not returned:
        // 1900), then actor 1 restarted (1000 + 300) -> 2200; the last row is cut short and
        // dropped.
        let steps: Vec<u64> = e.iter().map(|p| p.run_env_steps).collect();
        assert_eq!(steps, [400, 900, 1400, 2200]);
        let c = return_curve(&[e], 1000);
        // Bin (0, 1000]: (10 - 100) / 2 = -45; (1000, 2000]: 100; (2000, 3000]: 0.
        let bins: Vec<(u64, f64)> = c.iter().map(|p| (p.env_steps, p.value.mean)).collect();
        assert_eq!(bins, [(1000, -45.0), (2000, 100.0), (3000, 0.0)]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
