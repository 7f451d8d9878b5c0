//! `launcher --join tcp/LEARNER:7447 --actors N --experts M`: an actor host of a run whose
//! learner runs on another machine.
//!
//! The host runs its own shared-memory run (a fresh prefix, a run directory of its own) with
//! its actors, its experts and one gateway, which joins the learner host and writes the
//! welcome: the actor ids this host's actors take, and the run's actor and expert configs,
//! verbatim, so the actor host decides nothing the learner host defines. The launcher starts
//! the gateway first, the experts and actors once the welcome is there, restarts what dies,
//! and stops everything and exits 0 when the gateway reports that the learner host ended the
//! run (130 on a signal).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use gateway::actor_host::{CONNECT_PATIENCE, JOIN_TIMEOUT, Joined, fresh_token};
use iceoryx2::prelude::*;
use shm_types::endpoints::{ControlPublisher, EpisodeReceiver, StatusReceiver};
use shm_types::{ControlCommand, RunNamespace};

use crate::actor_args::ActorArgs;
use crate::binaries::{self, bin_dir, check_built_together};
use crate::children::{ChildEvent, ChildSpec, Role, Supervisor};
use crate::config::{LauncherConfig, RunOverrides};
use crate::cpu_time::{CPU_FILE, CpuReport, CpuTime};
use crate::error::{Error, Result};
use crate::progress::RunStats;
use crate::run::{Signals, create_run_dir};
use shm_types::cli::set_if_given;

/// What an actor host is told on its command line; everything else comes from the learner
/// host.
#[derive(Debug, Clone)]
pub struct JoinPlan {
    /// The learner host's endpoint.
    pub endpoint: String,
    /// The host's own settings (`actors`, `experts`, `runs_root`, `secret_file`) and, as in a
    /// local run, the restart policy and shutdown grace; the rest is the default and unused.
    pub launcher: LauncherConfig,
}

impl JoinPlan {
    /// The plan of `launcher --join ENDPOINT` from its flags: only the host's own (`--actors`,
    /// `--experts`, `--runs-root`, `--secret-file`, `--live`) are allowed, since every other one is the
    /// learner host's to define and would parse and do nothing here. The destructuring names
    /// every field, so a new flag does not compile until it is sorted into one kind or the
    /// other.
    pub fn from_flags(endpoint: String, flags: RunOverrides) -> Result<Self> {
        let RunOverrides {
            actors,
            experts,
            runs_root,
            secret_file,
            world,
            eval_world,
            eval_every,
            algo,
            eps0,
            steps,
            seed,
            device,
            no_eval,
            record,
            listen,
            live,
        } = flags;
        let learner_hosts = [
            ("--world", world.is_some()),
            ("--eval-world", eval_world.is_some()),
            ("--eval-every", eval_every.is_some()),
            ("--algo", algo.is_some()),
            ("--eps0", eps0.is_some()),
            ("--steps", steps.is_some()),
            ("--seed", seed.is_some()),
            ("--device", device.is_some()),
            ("--no-eval", no_eval),
            ("--record", record.is_some()),
            ("--listen", listen.is_some()),
        ];
        let given: Vec<&str> = learner_hosts
            .iter()
            .filter(|(_, given)| *given)
            .map(|(flag, _)| *flag)
            .collect();
        if !given.is_empty() {
            return Err(Error::Config(format!(
                "{} {} the learner host's to set: with --join only --actors, --experts, --runs-root, --secret-file and --live apply",
                given.join(", "),
                if given.len() == 1 { "is" } else { "are" }
            )));
        }
        let mut launcher = LauncherConfig::default();
        set_if_given(&mut launcher.actors, actors);
        set_if_given(&mut launcher.experts, experts);
        set_if_given(&mut launcher.runs_root, runs_root);
        launcher.secret_file = secret_file;
        launcher.live = live;
        Ok(Self { endpoint, launcher })
    }
}

/// How the joined run ended.
#[derive(Debug)]
pub struct JoinOutcome {
    /// This host's own run directory (`<runs_root>/<UTC time>-joined-<pid>/`): its logs, the
    /// welcome and its `cpu.csv`; the learner host keeps the run's data.
    pub run_dir: PathBuf,
    /// The learner host's run, as its welcome names it; `None` when a signal came before the
    /// welcome did.
    pub run: Option<String>,
    /// Whether a signal ended this host's part (exit code 130) rather than the learner host
    /// ending the run (exit code 0).
    pub interrupted: bool,
    /// Where this host's CPU went (also in its `cpu.csv`), per env step of its actors'
    /// finished episodes.
    pub cpu: CpuReport,
}

/// Runs this host's part of a remote run until the learner host ends it or a signal comes.
pub fn run_joined(plan: &JoinPlan, signals: &Signals) -> Result<JoinOutcome> {
    if plan.launcher.actors == 0 {
        return Err(Error::Config("--join needs --actors of at least 1".into()));
    }
    let bins = bin_dir();
    let children: &[&str] = if plan.launcher.experts > 0 {
        &[binaries::GATEWAY, binaries::ACTOR, binaries::MPC_EXPERT]
    } else {
        &[binaries::GATEWAY, binaries::ACTOR]
    };
    check_built_together(&bins, children)?;
    // The run directory and shared memory are the owner's only, as in a local run.
    // SAFETY: umask(2) only changes this process's file-mode creation mask.
    unsafe {
        libc::umask(0o077);
    }
    let namespace = RunNamespace::unique("join");
    let dir = create_run_dir(&plan.launcher.runs_root, "joined")?;
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs).map_err(Error::file("create", &logs))?;
    let ports = HostPorts::open(&namespace)?;

    let l = &plan.launcher;
    let mut supervisor = Supervisor::new(
        Duration::from_secs_f64(l.restart_backoff_s),
        Duration::from_secs_f64(l.restart_backoff_max_s),
        l.max_restarts,
    );
    let prefix = namespace.prefix().to_string();
    let mut gateway_args = vec![
        "join".to_string(),
        "--run".into(),
        prefix.clone(),
        "--endpoint".into(),
        plan.endpoint.clone(),
        "--run-dir".into(),
        dir.display().to_string(),
        "--actors".into(),
        plan.launcher.actors.to_string(),
        "--host-token".into(),
        // Identifies this host to the learner host for the launcher's lifetime, so that a
        // restarted gateway gets its actor ids back.
        fresh_token().to_string(),
    ];
    if let Some(path) = &plan.launcher.secret_file {
        gateway_args.extend(["--secret-file".into(), path.display().to_string()]);
    }
    let gateway_log = logs.join("gateway.log");
    supervisor
        .start(ChildSpec {
            role: Role::Gateway,
            program: bins.join(binaries::GATEWAY),
            args: gateway_args,
            restart_args: None,
            log: gateway_log.clone(),
            restartable: true,
        })
        .map_err(|e| Error::Child(format!("cannot start the gateway: {e}")))?;
    println!("joining {} (log: {})", plan.endpoint, gateway_log.display());

    let mut host = Host {
        supervisor,
        ports,
        namespace,
        dir,
        started: Instant::now(),
        stats: RunStats::default(),
    };
    let joined = match wait_for_welcome(&mut host.supervisor, &host.dir, &gateway_log, signals) {
        Ok(Some(joined)) => joined,
        Ok(None) => return host.finish(l, signals, None, true, None),
        Err(e) => {
            host.finish(l, signals, None, false, None)?;
            return Err(e);
        }
    };
    println!(
        "joined run {} as host {}: actors {}..{}, run directory {}",
        joined.run,
        joined.host_id,
        joined.first_actor_id,
        joined.first_actor_id + plan.launcher.actors,
        host.dir.display()
    );
    let actor_args = ActorArgs::new(
        &prefix,
        host.dir.join("actor.toml"),
        joined.run_actors,
        plan.launcher
            .live
            .clone()
            .map(|addr| (joined.first_actor_id, addr)),
    );
    if let Err(e) = start_experts_and_actors(
        &mut host.supervisor,
        plan,
        &joined,
        &actor_args,
        &prefix,
        &host.dir,
        &bins,
    ) {
        host.finish(l, signals, Some(joined), false, None)?;
        return Err(e);
    }

    let mut interrupted = false;
    let mut failed = None;
    let mut last_line = Instant::now();
    loop {
        // A restarted actor goes on with the run's episode count, as on the learner host.
        while let Ok(Some(e)) = host.ports.episodes.receive() {
            host.stats.on_episode(&e);
            let id = e.actor_id;
            host.supervisor.set_args(
                Role::Actor(id),
                actor_args.of(id, host.stats.episodes_of(id)),
            );
        }
        for event in host.supervisor.poll() {
            match event {
                ChildEvent::Finished(Role::Gateway) => {
                    println!("the learner host ended run {}", joined.run);
                    return host.finish(l, signals, Some(joined), false, None);
                }
                ChildEvent::Finished(_) => {}
                ChildEvent::Died {
                    role,
                    status,
                    after,
                } => tracing::warn!(
                    "{} died ({status}); restarting in {:.1} s",
                    role.name(),
                    after.as_secs_f64()
                ),
                ChildEvent::Restarted { role, pid } => {
                    tracing::info!("{} restarted (pid {pid})", role.name())
                }
                ChildEvent::GaveUp(role) => {
                    failed = Some(format!(
                        "{} keeps dying; see {}",
                        role.name(),
                        host.dir
                            .join("logs")
                            .join(format!("{}.log", role.name()))
                            .display()
                    ));
                }
            }
        }
        if failed.is_some() {
            break;
        }
        if signals.count() > 0 {
            interrupted = true;
            break;
        }
        let mut latest = None;
        while let Ok(Some(s)) = host.ports.status.receive() {
            latest = Some(s);
        }
        if let Some(s) = latest
            && last_line.elapsed() >= Duration::from_secs_f64(l.progress_interval_s)
        {
            last_line = Instant::now();
            println!(
                "run {}: learner {} updates, {} transitions accepted (all hosts), policy v{}",
                joined.run, s.updates, s.transitions_accepted, s.policy_version
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    host.finish(l, signals, Some(joined), interrupted, failed)
}

/// The launcher's own ports on the host's run: Stop to the children, the learner's status (as
/// the gateway republishes it) for progress, the actors' episodes for their restarts. The node
/// drops last.
struct HostPorts {
    control: ControlPublisher,
    status: StatusReceiver,
    episodes: EpisodeReceiver,
    _node: Node<ipc::Service>,
}

impl HostPorts {
    fn open(namespace: &RunNamespace) -> Result<Self> {
        // The launcher's node name: an expert attached by hand watches it to learn the run ended.
        let node = namespace
            .node_with_signals(shm_types::LAUNCHER_NODE, SignalHandlingMode::Disabled)
            .map_err(|e| Error::Run(e.to_string()))?;
        let port = |e: shm_types::endpoints::PortError| Error::Run(e.to_string());
        Ok(Self {
            control: ControlPublisher::open(namespace, &node).map_err(port)?,
            status: StatusReceiver::open(namespace, &node).map_err(port)?,
            episodes: EpisodeReceiver::open(namespace, &node).map_err(port)?,
            _node: node,
        })
    }
}

/// Everything this host's run holds.
struct Host {
    supervisor: Supervisor,
    ports: HostPorts,
    namespace: RunNamespace,
    dir: PathBuf,
    started: Instant,
    /// This host's actors' episodes (the learner's status plays no part here).
    stats: RunStats,
}

impl Host {
    /// Stop to every child, then SIGTERM, then kill after the grace period; the launcher's ports
    /// close before the run's shared memory goes.
    fn finish(
        mut self,
        l: &LauncherConfig,
        signals: &Signals,
        joined: Option<Joined>,
        interrupted: bool,
        failed: Option<String>,
    ) -> Result<JoinOutcome> {
        self.supervisor.stop_restarting();
        let _ = self.ports.control.send(ControlCommand::Stop);
        let grace = Duration::from_secs_f64(l.shutdown_grace_s);
        let at_stop = signals.count();
        let left = self
            .supervisor
            .wait_all(grace, || signals.count() > at_stop.max(1));
        if !left.is_empty() {
            self.supervisor.signal_all(libc::SIGTERM);
            self.supervisor.wait_all(Duration::from_secs(1), || false);
        }
        self.supervisor.kill_all();
        drop(self.ports);
        if let Err(e) = self.namespace.remove_files() {
            tracing::warn!("could not remove the run's shared-memory files: {e}");
        }
        if let Some(reason) = failed {
            return Err(Error::Child(reason));
        }
        let cpu = CpuReport::new(
            self.supervisor.cpu_by_role(),
            CpuTime::of_this_process(),
            self.started.elapsed().as_secs_f64(),
            self.stats.env_steps(),
        );
        let path = self.dir.join(CPU_FILE);
        cpu.write_csv(&path).map_err(Error::file("write", &path))?;
        Ok(JoinOutcome {
            run_dir: self.dir,
            run: joined.map(|j| j.run),
            interrupted,
            cpu,
        })
    }
}

/// Waits for the gateway's welcome; a gateway that dies before it is the join's answer (its
/// last log line says why: refused, unreachable). `None`: a signal came first.
fn wait_for_welcome(
    supervisor: &mut Supervisor,
    dir: &Path,
    log: &Path,
    signals: &Signals,
) -> Result<Option<Joined>> {
    let patience = CONNECT_PATIENCE + JOIN_TIMEOUT + Duration::from_secs(10);
    let deadline = Instant::now() + patience;
    while Instant::now() < deadline {
        if signals.count() > 0 {
            return Ok(None);
        }
        if let Some(joined) = Joined::read(dir).map_err(|e| Error::Run(e.to_string()))? {
            return Ok(Some(joined));
        }
        for event in supervisor.poll() {
            if let ChildEvent::Died { .. } | ChildEvent::Finished(_) = event {
                supervisor.kill_all();
                return Err(Error::Child(last_error_line(log)));
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    supervisor.kill_all();
    Err(Error::Child(format!(
        "the gateway did not join within {patience:?}; see {}",
        log.display()
    )))
}

fn start_experts_and_actors(
    supervisor: &mut Supervisor,
    plan: &JoinPlan,
    joined: &Joined,
    actor_args: &ActorArgs,
    prefix: &str,
    dir: &Path,
    bins: &Path,
) -> Result<()> {
    let logs = dir.join("logs");
    let logs = logs.as_path();
    let expert_params = dir.join("expert.json");
    let has_params = std::fs::metadata(&expert_params).is_ok_and(|m| m.len() > 0);
    for id in 0..plan.launcher.experts {
        let mut args = vec![
            "--run".to_string(),
            prefix.to_string(),
            "--id".into(),
            id.to_string(),
        ];
        if has_params {
            args.extend(["--params".into(), expert_params.display().to_string()]);
        }
        start(
            supervisor,
            Role::Expert(id),
            bins.join(binaries::MPC_EXPERT),
            args,
            logs,
        )?;
    }
    for i in 0..plan.launcher.actors {
        let id = joined.first_actor_id + i;
        let args = actor_args.of(id, 0);
        start(
            supervisor,
            Role::Actor(id),
            bins.join(binaries::ACTOR),
            args,
            logs,
        )?;
    }
    Ok(())
}

fn start(
    supervisor: &mut Supervisor,
    role: Role,
    program: PathBuf,
    args: Vec<String>,
    logs: &Path,
) -> Result<()> {
    supervisor
        .start(ChildSpec {
            role,
            program,
            args,
            restart_args: None,
            log: logs.join(format!("{}.log", role.name())),
            restartable: true,
        })
        .map(|_| ())
        .map_err(|e| Error::Child(format!("cannot start {}: {e}", role.name())))
}

/// The gateway's own one-line error (`gateway: error: ...`), else where its log is.
fn last_error_line(log: &Path) -> String {
    std::fs::read_to_string(log)
        .ok()
        .and_then(|text| {
            text.lines()
                .rev()
                .find(|l| l.starts_with("gateway: error: "))
                .map(|l| l.trim_start_matches("gateway: error: ").to_string())
        })
        .unwrap_or_else(|| format!("the gateway stopped before joining; see {}", log.display()))
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;
    use crate::config::TRAINING_FLAG_SAMPLES;

    #[derive(Parser)]
    struct Join {
        #[command(flatten)]
        flags: RunOverrides,
    }

    fn plan(args: &[&str]) -> Result<JoinPlan> {
        let flags = Join::try_parse_from(std::iter::once("launcher").chain(args.iter().copied()))
            .unwrap_or_else(|e| panic!("{args:?}: {e}"))
            .flags;
        JoinPlan::from_flags("tcp/127.0.0.1:7447".into(), flags)
    }

    const HOST_FLAGS: [&str; 5] = [
        "--actors",
        "--experts",
        "--runs-root",
        "--secret-file",
        "--live",
    ];

    #[test]
    fn the_hosts_own_flags_apply() {
        let p = plan(&[
            "--actors",
            "3",
            "--experts",
            "2",
            "--runs-root",
            "/elsewhere",
            "--secret-file",
            "secret.txt",
            "--live",
            "127.0.0.1:9",
        ])
        .unwrap();
        assert_eq!((p.launcher.actors, p.launcher.experts), (3, 2));
        assert_eq!(p.launcher.runs_root, PathBuf::from("/elsewhere"));
        assert_eq!(p.launcher.secret_file, Some(PathBuf::from("secret.txt")));
        assert_eq!(p.launcher.live.as_deref(), Some("127.0.0.1:9"));
        let d = LauncherConfig::default();
        let p = plan(&[]).unwrap();
        assert_eq!(
            (p.launcher.actors, p.launcher.experts, p.launcher.runs_root),
            (d.actors, d.experts, d.runs_root)
        );
    }

    #[test]
    fn every_other_training_flag_is_refused_by_name() {
        let mut refused = 0;
        for args in TRAINING_FLAG_SAMPLES {
            if HOST_FLAGS.contains(&args[0]) {
                continue;
            }
            let error = plan(args)
                .expect_err(&format!("{args:?} was accepted"))
                .to_string();
            assert!(
                error.starts_with(&format!("{} is the learner host's", args[0])),
                "{args:?}: {error}"
            );
            refused += 1;
        }
        assert_eq!(refused + HOST_FLAGS.len(), TRAINING_FLAG_SAMPLES.len());
        // Several at once are all named; a value equal to the default is still refused,
        // since it would still do nothing here.
        let steps = LauncherConfig::default().env_steps.to_string();
        let error = plan(&["--actors", "2", "--steps", &steps, "--no-eval"])
            .unwrap_err()
            .to_string();
        assert!(
            error.starts_with("--steps, --no-eval are the learner host's"),
            "{error}"
        );
    }
}
