//! How the training episodes of each cell ended, by who drove them: what the learner was fed
//! (a pure-RL agent that learned to stand still shows as `stuck` ends, a teacher that failed
//! as collisions of MPC episodes), and whether every MPC episode was the MPC's (fallback steps
//! and lost experts, which must be 0 when answers are waited for).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use shm_types::EpisodeEnd;

use launcher::csv::Csv;
use launcher::error::Result;

/// The ends of one source's episodes, summed over a cell's seeds.
#[derive(Debug, Default, Clone, Copy, PartialEq)]
pub(super) struct Ends {
    pub episodes: u64,
    pub collision: u64,
    pub stuck: u64,
    pub truncated: u64,
}

/// A cell's training episodes: ends per source (`mpc`, `policy`), and the expert's record.
#[derive(Debug, Default, Clone, PartialEq)]
pub(super) struct EpisodeEnds {
    pub by_source: BTreeMap<String, Ends>,
    /// Policy steps of episodes drawn for the MPC.
    pub fallback_steps: u64,
    /// MPC episodes the policy finished because the expert died.
    pub experts_lost: u64,
}

impl EpisodeEnds {
    /// Adds the finished episodes of one run's `episodes.csv` (interrupted ones are the end of
    /// the run, not of an episode, and are left out). Files from before `expert_lost` count 0.
    pub fn add_run(&mut self, path: &Path) -> Result<()> {
        let csv = Csv::read(path)?;
        let [source, end, fallbacks] =
            ["source", "end", "expert_fallbacks"].map(|c| csv.column(c, path));
        let (source, end, fallbacks) = (source?, end?, fallbacks?);
        let lost = csv.column("expert_lost", path).ok();
        for r in csv.whole_rows() {
            self.fallback_steps += r[fallbacks].parse::<u64>().unwrap_or(0);
            self.experts_lost += lost.map_or(0, |c| r[c].parse::<u64>().unwrap_or(0));
            let e = self.by_source.entry(r[source].clone()).or_default();
            match EpisodeEnd::from_name(&r[end]) {
                Some(EpisodeEnd::Collision) => e.collision += 1,
                Some(EpisodeEnd::Stuck) => e.stuck += 1,
                Some(EpisodeEnd::Truncated) => e.truncated += 1,
                Some(EpisodeEnd::Interrupted) | None => continue,
            }
            e.episodes += 1;
        }
        Ok(())
    }
}

/// The group's table of training-episode ends, one row per cell and source.
pub(super) fn write_episode_ends(md: &mut String, rows: &[(&str, usize, &EpisodeEnds)]) {
    if rows.iter().all(|(_, _, e)| e.by_source.is_empty()) {
        return;
    }
    md.push_str(
        "Training episodes, by who drove them (all seeds together): how they ended, in percent of that source's episodes; and every policy step of an episode drawn for the MPC (0 when the expert is waited for).\n\n",
    );
    md.push_str("| cell | seeds | source | episodes | collision % | stuck % | truncated % | MPC fallback steps | experts lost |\n|---|---|---|---|---|---|---|---|---|\n");
    for (cell, seeds, ends) in rows {
        for (source, e) in &ends.by_source {
            let pct = |k: u64| format!("{:.1}", 100.0 * k as f64 / e.episodes.max(1) as f64);
            let _ = writeln!(
                md,
                "| {cell} | {seeds} | {source} | {} | {} | {} | {} | {} | {} |",
                e.episodes,
                pct(e.collision),
                pct(e.stuck),
                pct(e.truncated),
                ends.fallback_steps,
                ends.experts_lost
            );
        }
    }
    md.push('\n');
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ends_are_counted_per_source_and_interrupted_episodes_left_out() {
        let dir = std::env::temp_dir().join(format!("mpcnav-ends-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let new = dir.join("new.csv");
        std::fs::write(
            &new,
            "source,end,expert_fallbacks,expert_lost\n\
             policy,stuck,0,0\npolicy,stuck,0,0\npolicy,collision,0,0\npolicy,truncated,0,0\n\
             mpc,truncated,0,0\nmpc,collision,7,1\npolicy,interrupted,0,0\n",
        )
        .unwrap();
        // A run from before `expert_lost` existed.
        let old = dir.join("old.csv");
        std::fs::write(&old, "source,end,expert_fallbacks\nmpc,stuck,2\n").unwrap();
        let mut ends = EpisodeEnds::default();
        ends.add_run(&new).unwrap();
        ends.add_run(&old).unwrap();
        let policy = ends.by_source["policy"];
        assert_eq!(
            policy,
            Ends {
                episodes: 4,
                collision: 1,
                stuck: 2,
                truncated: 1
            }
        );
        assert_eq!(ends.by_source["mpc"].episodes, 3);
        assert_eq!((ends.fallback_steps, ends.experts_lost), (9, 1));
        let mut md = String::new();
        write_episode_ends(&mut md, &[("sac", 2, &ends)]);
        assert!(
            md.contains("| sac | 2 | policy | 4 | 25.0 | 50.0 | 25.0 | 9 | 1 |"),
            "{md}"
        );
        assert!(
            md.contains("| sac | 2 | mpc | 3 | 33.3 | 33.3 | 33.3 | 9 | 1 |"),
            "{md}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
