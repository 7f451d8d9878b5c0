//! Two "hosts" on one machine: a learner host (`launcher --listen`) and an actor host
//! (`launcher --join`), each with its own run prefix and run directory, joined over Zenoh on
//! 127.0.0.1. Traffic goes to loopback only; every wait has a deadline.

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::time::Duration;

use tests::{
    Launcher, Scratch, cpu_table, kill9, pids_with_args, read_csv, serial, wait_until,
    write_decaying_run_file, write_run_file,
};

/// A loopback port nothing listens on now.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

fn write_secret(dir: &Path, name: &str, secret: &str) -> String {
    let path = dir.join(name);
    std::fs::write(&path, format!("{secret}\n")).expect("write secret");
    path.display().to_string()
}

/// (actor, episode, step) of every transition the learner recorded.
fn recorded_keys(file: &Path) -> Vec<(u32, u64, u32)> {
    let reader = transition_log::TranscriptReader::open(file).expect("open the recording");
    reader
        .map(|t| {
            let t = t.expect("a readable transition");
            (t.actor_id, t.episode, t.step)
        })
        .collect()
}

/// A learner host with `local_actors` actors of its own (and an expert if it has any),
/// recording what it accepts, and an actor host with two actors and one expert joined to it;
/// the secret file goes to both when given.
struct TwoHosts {
    learner_host: Launcher,
    learner_dir: PathBuf,
    actor_host: Launcher,
    /// The actor host's runs root (its run directory is the one entry below it).
    joined_root: PathBuf,
}

impl TwoHosts {
    fn start(scratch: &Scratch, steps: u64, local_actors: u32, secret: Option<&str>) -> Self {
        let experts = local_actors.min(1);
        let run_file = write_run_file(&scratch.0, steps, local_actors, experts, 0.5);
        Self::start_from(scratch, &run_file, local_actors, secret)
    }

    /// [`Self::start`] with a run file of the test's own.
    fn start_from(
        scratch: &Scratch,
        run_file: &Path,
        local_actors: u32,
        secret: Option<&str>,
    ) -> Self {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let secret_args: Vec<&str> = secret.map_or(vec![], |s| vec!["--secret-file", s]);
        let mut args = vec!["--listen", &endpoint, "--no-eval", "--record", "rec.mcap"];
        args.extend(&secret_args);
        let mut learner_host = Launcher::start(run_file, &args);
        learner_host.wait_line("actor hosts join with", Duration::from_secs(30));
        let learner_dir = learner_host.run_dir();
        let joined_root = scratch.0.join("joined");
        let root = joined_root.display().to_string();
        let mut args = vec!["--join", &endpoint, "--actors", "2", "--experts", "1"];
        args.extend(["--runs-root", &root]);
        args.extend(&secret_args);
        let mut actor_host = Launcher::start_with(&args);
        let line = actor_host.wait_line("joined run", Duration::from_secs(60));
        let ids = format!("actors {local_actors}..{}", local_actors + 2);
        assert!(line.contains(&ids), "{line}");
        Self {
            learner_host,
            learner_dir,
            actor_host,
            joined_root,
        }
    }

    /// Both launchers exit 0: the learner host at its budget, the actor host after it.
    /// Each host's `cpu.csv` adds up to what the kernel counted for it and names its roles.
    fn wait_finished(&mut self) {
        let (code, learner_host_cpu_s) = self
            .learner_host
            .wait_exit_with_cpu(Duration::from_secs(300));
        assert_eq!(
            code,
            Some(0),
            "learner host; stderr in {}",
            self.learner_host.stderr_log.display()
        );
        let (code, actor_host_cpu_s) = self.actor_host.wait_exit_with_cpu(Duration::from_secs(30));
        assert_eq!(
            code,
            Some(0),
            "the actor host exits 0 when the learner host ends the run; stderr in {}",
            self.actor_host.stderr_log.display()
        );
        let roles = |rows: Vec<std::collections::HashMap<String, String>>| {
            rows.into_iter()
                .map(|r| r["role"].clone())
                .collect::<Vec<_>>()
        };
        let learner_roles = roles(cpu_table(&self.learner_dir, learner_host_cpu_s));
        assert!(
            learner_roles.starts_with(&["learner".to_string()])
                && learner_roles.ends_with(&["gateway".to_string(), "launcher".to_string()]),
            "{learner_roles:?}"
        );
        assert_eq!(
            roles(cpu_table(&self.joined_dir(), actor_host_cpu_s)),
            ["actors", "experts", "gateway", "launcher"]
        );
        assert!(
            self.actor_host
                .stdout
                .iter()
                .any(|l| l.contains("the learner host ended run")),
            "{:#?}",
            self.actor_host.stdout
        );
    }

    /// The pids of the gateway whose command line names `dir` (`listen` or `join`).
    fn gateways(role: &str, dir: &Path) -> Vec<u32> {
        pids_with_args(&["gateway", role, &dir.display().to_string()])
    }

    /// The actor host's run directory.
    fn joined_dir(&self) -> PathBuf {
        std::fs::read_dir(&self.joined_root)
            .expect("the actor host's runs root")
            .flatten()
            .next()
            .expect("its run directory")
            .path()
    }

    /// The actor host's gateway log.
    fn joined_gateway_log(&self) -> String {
        std::fs::read_to_string(self.joined_dir().join("logs/gateway.log")).unwrap_or_default()
    }

    /// Transitions the learner has accepted, from its CSV.
    fn accepted(&self) -> u64 {
        read_csv(&self.learner_dir.join("learner.csv"))
            .last()
            .and_then(|r| r.get("transitions_accepted")?.parse().ok())
            .unwrap_or(0)
    }

    /// (actor, episode, step) of every transition the learner recorded.
    fn recorded(&self) -> Vec<(u32, u64, u32)> {
        recorded_keys(&self.learner_dir.join("rec.mcap"))
    }
}

#[test]
fn all_transitions_come_from_a_joined_host_whose_gateway_survives_a_kill() {
    let _serial = serial();
    let scratch = Scratch::new("join");
    let secret = write_secret(&scratch.0, "secret", "loopback-test-secret");
    let mut hosts = TwoHosts::start(&scratch, 2500, 0, Some(&secret));

    // Kill the actor host's gateway once the learner has taken some remote transitions; the
    // actor host's launcher restarts it and the run goes on.
    wait_until(Duration::from_secs(120), "remote transitions", || {
        hosts.accepted() > 500
    });
    let gateways = TwoHosts::gateways("join", &hosts.joined_root);
    assert_eq!(gateways.len(), 1, "one joined gateway: {gateways:?}");
    kill9(gateways[0]);
    wait_until(Duration::from_secs(30), "a new gateway", || {
        TwoHosts::gateways("join", &hosts.joined_root)
            .iter()
            .any(|p| *p != gateways[0])
    });
    hosts.wait_finished();

    // Every transition the learner accepted came from the joined host's two actors, and none
    // was accepted twice (a resent batch is taken once).
    let keys = hosts.recorded();
    assert!(
        keys.len() >= 2500,
        "the budget counts the remote steps: {}",
        keys.len()
    );
    let actors: HashSet<u32> = keys.iter().map(|k| k.0).collect();
    assert_eq!(actors, HashSet::from([0, 1]));
    let unique: HashSet<_> = keys.iter().collect();
    assert_eq!(unique.len(), keys.len(), "a transition was accepted twice");
    // The learner host's progress and CSVs saw the remote episodes.
    let rows = read_csv(&hosts.learner_dir.join("episodes.csv"));
    assert!(
        !rows.is_empty()
            && rows
                .iter()
                .all(|r| r["actor_id"] == "0" || r["actor_id"] == "1"),
        "{rows:?}"
    );
    let log =
        std::fs::read_to_string(hosts.learner_dir.join("logs/gateway.log")).unwrap_or_default();
    assert!(log.contains("an actor host joined"), "{log}");
}

/// The learner host's gateway killed mid-run is a dropped link for the actor host: its actors
/// pause, its gateway's Zenoh client reconnects to the restarted one, which knows the host
/// from the roster file, and the run finishes.
#[test]
fn a_restarted_learner_host_gateway_takes_the_actor_host_back() {
    let _serial = serial();
    let scratch = Scratch::new("join-relisten");
    let mut hosts = TwoHosts::start(&scratch, 2500, 0, None);
    wait_until(Duration::from_secs(120), "remote transitions", || {
        hosts.accepted() > 500
    });
    let listening = TwoHosts::gateways("listen", &hosts.learner_dir);
    assert_eq!(listening.len(), 1, "{listening:?}");
    kill9(listening[0]);
    let before = hosts.accepted();
    wait_until(
        Duration::from_secs(60),
        "remote transitions after the restart",
        || hosts.accepted() > before + 200,
    );
    hosts.wait_finished();
    let log = hosts.joined_gateway_log();
    assert!(
        log.contains("actors paused") && log.contains("actors resume"),
        "{log}"
    );
    // Batches in flight at the kill may be taken twice (the old gateway took them, its
    // acknowledgement died with it): at most what one batch holds.
    let keys = hosts.recorded();
    let unique: HashSet<_> = keys.iter().collect();
    let twice = keys.len() - unique.len();
    assert!(twice <= 512, "{twice} taken twice");
}

/// An actor host that dies whole (its launcher killed: its children follow) costs the learner
/// host its steps, never its run: the local actor finishes the budget.
#[test]
fn a_dead_actor_host_never_blocks_the_learner_host() {
    let _serial = serial();
    let scratch = Scratch::new("join-dead");
    let mut hosts = TwoHosts::start(&scratch, 2500, 1, None);
    wait_until(Duration::from_secs(120), "remote transitions", || {
        hosts.accepted() > 500
    });
    kill9(hosts.actor_host.child.id());
    wait_until(
        Duration::from_secs(30),
        "the actor host's processes gone",
        || TwoHosts::gateways("join", &hosts.joined_root).is_empty(),
    );
    assert_eq!(
        hosts.learner_host.wait_exit(Duration::from_secs(300)),
        Some(0),
        "stderr in {}",
        hosts.learner_host.stderr_log.display()
    );
    let keys = hosts.recorded();
    let actors: HashSet<u32> = keys.iter().map(|k| k.0).collect();
    assert_eq!(
        actors,
        HashSet::from([0, 1, 2]),
        "the local actor 0 and the remote 1, 2"
    );
}

#[test]
fn an_actor_restarted_on_an_actor_host_goes_on_with_the_schedule() {
    let _serial = serial();
    let scratch = Scratch::new("join-restart");
    let run_file = write_decaying_run_file(&scratch.0, 6000, 0, 0, 0.5);
    let mut hosts = TwoHosts::start_from(&scratch, &run_file, 0, None);
    let episodes_of_0 = |dir: &Path| {
        read_csv(&dir.join("episodes.csv"))
            .into_iter()
            .filter(|e| e["actor_id"] == "0")
            .collect::<Vec<_>>()
    };
    wait_until(
        Duration::from_secs(180),
        "remote actor 0 to finish 2 episodes",
        || episodes_of_0(&hosts.learner_dir).len() >= 2,
    );
    let before = episodes_of_0(&hosts.learner_dir).len();
    let root = hosts.joined_root.display().to_string();
    let actor = pids_with_args(&["actor", &root, "--id 0"]);
    assert_eq!(actor.len(), 1, "actor 0 of the actor host: {actor:?}");
    kill9(actor[0]);
    wait_until(Duration::from_secs(60), "actor 0 restarted", || {
        pids_with_args(&["actor", &root, "--id 0"])
            .iter()
            .any(|p| *p != actor[0])
    });
    hosts.wait_finished();
    let rates: Vec<f64> = episodes_of_0(&hosts.learner_dir)
        .iter()
        .map(|e| e["mpc_rate"].parse().unwrap())
        .collect();
    assert!(
        rates.len() > before,
        "the restarted actor finished no episode: {rates:?}"
    );
    assert_eq!(rates[0], 0.5, "the first episode runs at eps_0: {rates:?}");
    // It would jump back to eps_0 = 0.5 had the schedule started over.
    assert!(
        rates.windows(2).all(|w| w[1] <= w[0]),
        "actor 0's MPC rate rose again after its restart: {rates:?}"
    );
}

#[test]
fn a_peer_with_the_wrong_secret_is_refused_in_one_line() {
    let _serial = serial();
    let scratch = Scratch::new("join-secret");
    let run_file = write_run_file(&scratch.0, 100_000, 0, 0, 0.5);
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let right = write_secret(&scratch.0, "right", "the-right-secret");
    let wrong = write_secret(&scratch.0, "wrong", "not-the-secret");
    let mut learner_host = Launcher::start(
        &run_file,
        &["--listen", &endpoint, "--secret-file", &right, "--no-eval"],
    );
    learner_host.wait_line("actor hosts join with", Duration::from_secs(30));
    let joined_root = scratch.0.join("joined").display().to_string();
    let mut intruder = Launcher::start_with(&[
        "--join",
        &endpoint,
        "--actors",
        "1",
        "--experts",
        "0",
        "--secret-file",
        &wrong,
        "--runs-root",
        &joined_root,
    ]);
    let code = intruder.wait_exit(Duration::from_secs(60));
    assert_eq!(code, Some(2));
    let stderr = std::fs::read_to_string(&intruder.stderr_log).unwrap();
    let error: Vec<&str> = stderr
        .lines()
        .filter(|l| l.starts_with("launcher: error:"))
        .collect();
    assert_eq!(error.len(), 1, "{stderr}");
    assert!(error[0].contains("--secret-file"), "{}", error[0]);
    // No actor ever started on the intruder's side, and the learner host runs on.
    assert!(pids_with_args(&["actor", "--run", "mpcnav_join"]).is_empty());
    assert!(learner_host.child.try_wait().unwrap().is_none());
    learner_host.signal(libc::SIGINT);
    assert_eq!(learner_host.wait_exit(Duration::from_secs(60)), Some(130));
}

#[test]
fn an_open_listen_address_without_a_secret_and_training_flags_on_an_actor_host_are_refused() {
    let scratch = Scratch::new("join-flags");
    let root = scratch.0.join("runs").display().to_string();
    for (args, needle) in [
        (
            vec![
                "--listen",
                "tcp/0.0.0.0:7447",
                "--actors",
                "0",
                "--runs-root",
                &root,
            ],
            "--secret-file",
        ),
        (
            vec![
                "--join",
                "tcp/127.0.0.1:7447",
                "--world",
                "dynamic",
                "--runs-root",
                &root,
            ],
            "learner host",
        ),
    ] {
        let mut launcher = Launcher::start_with(&args);
        assert_eq!(
            launcher.wait_exit(Duration::from_secs(30)),
            Some(2),
            "{args:?}"
        );
        let stderr = std::fs::read_to_string(&launcher.stderr_log).unwrap();
        let errors: Vec<&str> = stderr
            .lines()
            .filter(|l| l.starts_with("launcher: error:"))
            .collect();
        assert_eq!(errors.len(), 1, "{args:?}: {stderr}");
        assert!(errors[0].contains(needle), "{args:?}: {}", errors[0]);
    }
    // Nothing was started: no run directory either.
    assert!(!scratch.0.join("runs").exists());
}
