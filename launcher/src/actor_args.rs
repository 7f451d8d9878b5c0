//! An actor's command line, which changes as the run goes on: an actor continues the run's
//! episode count (n = N k + i) instead of starting the MPC-rate schedule over at eps_0, after
//! its own restart, when the run resumes, and on an actor host as on the learner host.

use std::path::PathBuf;

/// What every actor of one host's run is started with.
pub struct ActorArgs {
    prefix: String,
    config_file: PathBuf,
    /// N of the schedule: the actors the run counts episodes over.
    run_actors: u32,
    /// The actor that serves its episodes to Foxglove (`launcher --live`: this host's first)
    /// and where.
    live: Option<(u32, String)>,
}

impl ActorArgs {
    /// The arguments for a host's actors: `prefix` is the run's iceoryx2 prefix, `config_file`
    /// the `actor.toml` they read, `run_actors` the N of the schedule (the whole run's actors,
    /// more than this host's on a multi-host run), and `live` the id of the actor that serves
    /// Foxglove with the address it serves on (`None` without `--live`).
    pub fn new(
        prefix: &str,
        config_file: PathBuf,
        run_actors: u32,
        live: Option<(u32, String)>,
    ) -> Self {
        Self {
            prefix: prefix.to_string(),
            config_file,
            run_actors,
            live,
        }
    }

    /// The command line of actor `id` once it has finished `episodes_done` episodes.
    pub fn of(&self, id: u32, episodes_done: u64) -> Vec<String> {
        let mut args: Vec<String> = [
            "--run",
            &self.prefix,
            "--id",
            &id.to_string(),
            "--config",
            &self.config_file.display().to_string(),
            "--actors",
            &self.run_actors.to_string(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        if episodes_done > 0 {
            let done = episodes_done * u64::from(self.run_actors);
            args.extend(["--start-run-episode".to_string(), done.to_string()]);
        }
        if let Some((live_id, addr)) = &self.live
            && *live_id == id
        {
            args.extend(["--live".to_string(), addr.clone()]);
        }
        args
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_restarted_actor_goes_on_from_the_run_episodes_its_predecessors_finished() {
        let args = ActorArgs::new("run_a_", PathBuf::from("/r/actor.toml"), 3, None);
        let fresh = args.of(4, 0);
        assert_eq!(
            fresh,
            [
                "--run",
                "run_a_",
                "--id",
                "4",
                "--config",
                "/r/actor.toml",
                "--actors",
                "3"
            ]
        );
        // Actor 4 finished 5 episodes: with 3 actors the run has had about 15.
        let later = args.of(4, 5);
        assert_eq!(later[..8], fresh[..]);
        assert_eq!(later[8..], ["--start-run-episode", "15"]);
    }

    #[test]
    fn only_the_live_actor_serves_foxglove() {
        let args = ActorArgs::new(
            "p_",
            PathBuf::from("a.toml"),
            3,
            Some((2, "0.0.0.0:1".into())),
        );
        assert!(!args.of(0, 0).contains(&"--live".to_string()));
        assert_eq!(args.of(2, 1)[10..], ["--live", "0.0.0.0:1"]);
    }
}
