//! Before any child starts: the run directory with its effective config, and the launcher's
//! own shared-memory ports.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

use iceoryx2::prelude::*;
use shm_types::RunNamespace;
use shm_types::cleanup::leftover_files;
use shm_types::endpoints::{
    ControlPublisher, EpisodeReceiver, PortError, StatusReceiver, WeightsReceiver,
};

use crate::config::RunConfig;
use crate::error::{Error, Result};
use crate::resume::{PriorRun, RunDirLock};

/// Where the run lives: its shared-memory namespace and its (locked) directory, with the
/// config files the children are started with already written.
pub(super) struct RunDir {
    pub namespace: RunNamespace,
    pub prefix: String,
    pub path: PathBuf,
    pub logs: PathBuf,
    pub learner_dir: PathBuf,
    pub files: ChildConfigs,
    /// Held for the whole run so that no second launcher resumes the same directory.
    _lock: RunDirLock,
}

impl RunDir {
    /// A fresh namespace, and a new run directory (or the resumed run's) with `logs/` and the
    /// effective config in it.
    pub fn prepare(config: &RunConfig, resume: Option<&PriorRun>) -> Result<Self> {
        let namespace = RunNamespace::unique("run");
        let path = match resume {
            Some(prior) => prior.run_dir.clone(),
            None => create_run_dir(
                &config.launcher.runs_root,
                &format!(
                    "{}-{}",
                    config.actor.world.label(),
                    config.algorithm().name()
                ),
            )?,
        };
        let lock = RunDirLock::acquire(&path)?;
        let logs = path.join("logs");
        std::fs::create_dir_all(&logs).map_err(Error::file("create", &logs))?;
        let files = write_child_configs(config, &path)?;
        let prefix = namespace.prefix().to_string();
        let learner_dir = path.join("learner");
        Ok(Self {
            namespace,
            prefix,
            path,
            logs,
            learner_dir,
            files,
            _lock: lock,
        })
    }

    /// The log file of a child, as the warnings about it name it.
    pub fn log_of(&self, name: &str) -> PathBuf {
        self.logs.join(format!("{name}.log"))
    }

    /// Removes the run's shared-memory files once every port is closed; what stays behind is
    /// only reported, since the next start sweeps it anyway.
    pub fn remove_shared_memory(&self) {
        if let Err(e) = self.namespace.remove_files() {
            tracing::warn!("could not remove the run's shared-memory files: {e}");
        }
        let leftover = leftover_files(&self.prefix, &self.namespace.root_dir());
        if !leftover.is_empty() {
            tracing::warn!("files of the run left behind: {leftover:?}");
        }
    }
}

/// `<runs_root>/<UTC time>-<label>-<pid>/`, readable by the owner only: a training run's
/// (label `<world>-<algo>`) or an actor host's (`joined`).
pub(crate) fn create_run_dir(runs_root: &Path, label: &str) -> Result<PathBuf> {
    let stamp = humantime::format_rfc3339_seconds(SystemTime::now())
        .to_string()
        .replace(':', "-");
    let dir = runs_root.join(format!("{stamp}-{label}-{}", std::process::id()));
    std::fs::create_dir_all(&dir)
        .and_then(|()| std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)))
        .map_err(Error::file("create run directory", &dir))?;
    Ok(dir)
}

/// The per-process configuration files the children are started with.
pub(super) struct ChildConfigs {
    pub actor: PathBuf,
    pub learner: Option<PathBuf>,
    pub expert: Option<PathBuf>,
}

/// Writes `run.toml` (the effective config, which a resume reads back) and the per-process
/// files the children take.
fn write_child_configs(config: &RunConfig, run_dir: &Path) -> Result<ChildConfigs> {
    let write = |name: &str, text: String| -> Result<PathBuf> {
        let path = run_dir.join(name);
        std::fs::write(&path, text).map_err(Error::file("write", &path))?;
        Ok(path)
    };
    write(
        "run.toml",
        toml::to_string_pretty(config).map_err(Error::serialise("run.toml"))?,
    )?;
    let actor = write(
        "actor.toml",
        toml::to_string_pretty(&config.actor).map_err(Error::serialise("actor.toml"))?,
    )?;
    let learner = if config.learner.is_empty() {
        None
    } else {
        Some(write("learner.toml", config.learner.to_string())?)
    };
    let expert = if config.expert.is_empty() {
        None
    } else {
        Some(write(
            "expert.json",
            serde_json::to_string_pretty(&config.expert)
                .map_err(Error::serialise("expert.json"))?,
        )?)
    };
    Ok(ChildConfigs {
        actor,
        learner,
        expert,
    })
}

fn port(e: PortError) -> Error {
    Error::Run(format!("launcher port: {e}"))
}

/// The launcher's own ports: it sends Stop, and it reads the episode summaries and the
/// learner's status for the progress and the metrics. Fields drop in this order, the node
/// last.
pub(super) struct Ports {
    pub control: ControlPublisher,
    pub episodes: EpisodeReceiver,
    pub status: StatusReceiver,
    node: Node<ipc::Service>,
}

impl Ports {
    pub fn open(namespace: &RunNamespace) -> Result<Self> {
        let node = namespace
            .node_with_signals(shm_types::LAUNCHER_NODE, SignalHandlingMode::Disabled)
            .map_err(|e| Error::Run(e.to_string()))?;
        Ok(Self {
            control: ControlPublisher::open(namespace, &node).map_err(port)?,
            episodes: EpisodeReceiver::open(namespace, &node).map_err(port)?,
            status: StatusReceiver::open(namespace, &node).map_err(port)?,
            node,
        })
    }

    /// The broadcast weights, for the evaluations during training only.
    pub fn weights(&self, namespace: &RunNamespace) -> Result<WeightsReceiver> {
        WeightsReceiver::open(namespace, &self.node).map_err(port)
    }
}
