//! The run namespace: one iceoryx2 prefix per run, the services inside it, and the QoS that
//! every process must agree on.
//!
//! iceoryx2 refuses an opener that asks for more than the creator configured, so the QoS lives
//! here, once; processes open the services only through the typed endpoints
//! ([`crate::endpoints`]), which call these crate-private openers. The defaults of
//! iceoryx2 (two publishers, a buffer of two, twenty nodes) are far too small for a run with
//! many actors; the limits below are sized for [`MAX_ACTORS`].

use std::time::{SystemTime, UNIX_EPOCH};

use iceoryx2::config::Config;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};
use iceoryx2::waitset::WaitSetRunResult;

use crate::{
    ControlMessage, EpisodeSummary, ExpertRequest, ExpertResponse, LearnerStatus, Transition,
    WeightsHeader,
};

/// Most actors one run supports (publishers on the transition service).
pub const MAX_ACTORS: usize = 32;
/// Most experts one run supports (ids 0..MAX_EXPERTS).
pub const MAX_EXPERTS: usize = 16;
/// Transitions the learner's subscriber buffers before the oldest is overwritten. The rate
/// limiter's lead keeps the backlog far below this in a healthy run.
pub const TRANSITION_BUFFER: usize = 4096;
/// Extra publishers beyond the actors: replay feeders and tools.
const EXTRA_PUBLISHERS: usize = 8;
/// Nodes per service: every process of a run, with room for restarted ones awaiting cleanup.
const MAX_NODES: usize = 2 * (MAX_ACTORS + MAX_EXPERTS) + 16;
/// The iceoryx2 node name of a run's launcher: processes that are not its children (an expert
/// attached by hand) watch this node to learn that the run is over.
pub const LAUNCHER_NODE: &str = "launcher";
/// Service-name root inside a prefix.
const ROOT: &str = "mpcnav";
/// The kinds of the run's services (`mpcnav/<kind>`); each data service's wake event has the
/// same kind. Private: processes open them through [`crate::endpoints`].
pub(crate) const TRANSITIONS: &str = "transitions";
pub(crate) const WEIGHTS: &str = "weights";
pub(crate) const LEARNER_STATUS: &str = "learner-status";
pub(crate) const EPISODES: &str = "episodes";
pub(crate) const CONTROL: &str = "control";

/// Publish-subscribe service of payload `T` (and user header `H`) inside a run.
pub(crate) type PubSubService<T, H = ()> = publish_subscribe::PortFactory<ipc::Service, T, H>;
/// Event service inside a run.
pub(crate) type EventService = event::PortFactory<ipc::Service>;
/// One expert's request-response service.
pub(crate) type ExpertService =
    request_response::PortFactory<ipc::Service, ExpertRequest, (), ExpertResponse, ()>;
/// The policy-weights service: an `f32` slice with a [`WeightsHeader`].
pub(crate) type WeightsService = PubSubService<[f32], WeightsHeader>;

/// Why a namespace or one of its services could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum NamespaceError {
    /// The run prefix (`--run`) is empty, longer than 40 bytes, has a character outside
    /// `[A-Za-z0-9_-]`, or is no valid iceoryx2 file name.
    #[error(
        "invalid run prefix {prefix:?}: use 1-40 characters from [A-Za-z0-9_-], ending in '_' is conventional"
    )]
    InvalidPrefix {
        /// The prefix as given.
        prefix: String,
    },
    /// iceoryx2 could not create a node of the run (an invalid node name, or its files could
    /// not be created under the run's prefix).
    #[error("cannot create iceoryx2 node {name:?}: {reason}")]
    Node {
        /// The node name asked for (`"actor-3"`, [`LAUNCHER_NODE`], ...).
        name: String,
        /// iceoryx2's error, `Debug`-formatted.
        reason: String,
    },
    /// A service of the run could not be opened or created, for example because it exists
    /// with another payload type (the `mpcnav.v<N>` type name changed) or other limits: a
    /// process of another mpcnav version runs on the same prefix.
    #[error(
        "cannot open service {service:?}: {reason} (a process of another mpcnav version on the same run prefix?)"
    )]
    Service {
        /// The service's name in the run, e.g. `mpcnav/transitions`.
        service: String,
        /// iceoryx2's error, `Debug`-formatted.
        reason: String,
    },
}

/// The shared-memory namespace of one run: every process of the run is handed the same prefix.
#[derive(Debug, Clone)]
pub struct RunNamespace {
    prefix: String,
    config: Config,
}

impl RunNamespace {
    /// A namespace for an explicit prefix (as passed on a command line with `--run`).
    pub fn new(prefix: &str) -> Result<Self, NamespaceError> {
        let valid = !prefix.is_empty()
            && prefix.len() <= 40
            && prefix
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        let invalid = || NamespaceError::InvalidPrefix {
            prefix: prefix.to_string(),
        };
        if !valid {
            return Err(invalid());
        }
        let mut config = Config::default();
        config.global.prefix = FileName::new(prefix.as_bytes()).map_err(|_| invalid())?;
        Ok(Self {
            prefix: prefix.to_string(),
            config,
        })
    }

    /// A fresh prefix no other run on this machine uses: `mpcnav_<tag>_<pid>_<time>_`.
    pub fn unique(tag: &str) -> Self {
        let nanos = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let tag: String = tag
            .chars()
            .filter(|c| c.is_ascii_alphanumeric())
            .take(8)
            .collect();
        let prefix = format!(
            "mpcnav_{tag}_{}_{:x}_",
            std::process::id(),
            nanos & 0xffff_ffff_ffff
        );
        Self::new(&prefix).expect("generated prefixes are valid")
    }

    /// The prefix, as passed to other processes with `--run`.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The iceoryx2 configuration of this run (its `global.prefix` set).
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// Creates a node of this run. Signal handling stays with iceoryx2 (its default): callers
    /// loop on `node.wait(..)` or their WaitSet and exit when it reports a termination request.
    pub fn node(&self, name: &str) -> Result<Node<ipc::Service>, NamespaceError> {
        self.node_with_signals(name, SignalHandlingMode::HandleTerminationRequests)
    }

    /// Creates a node that leaves SIGINT/SIGTERM alone, for a process with its own handler
    /// (the launcher counts signals: the second one ends everything at once).
    pub fn node_with_signals(
        &self,
        name: &str,
        mode: SignalHandlingMode,
    ) -> Result<Node<ipc::Service>, NamespaceError> {
        let node_err = |reason: String| NamespaceError::Node {
            name: name.to_string(),
            reason,
        };
        let node_name = NodeName::new(name).map_err(|e| node_err(format!("{e:?}")))?;
        NodeBuilder::new()
            .name(&node_name)
            .signal_handling_mode(mode)
            .config(&self.config)
            .create::<ipc::Service>()
            .map_err(|e| node_err(format!("{e:?}")))
    }

    /// Name of a service of this run, e.g. `mpcnav/transitions`.
    pub fn service_name(kind: &str) -> String {
        format!("{ROOT}/{kind}")
    }

    /// Transitions from actors to the learner.
    pub(crate) fn transitions(
        &self,
        node: &Node<ipc::Service>,
    ) -> Result<PubSubService<Transition>, NamespaceError> {
        let name = Self::service_name(TRANSITIONS);
        node.service_builder(&service_name(&name)?)
            .publish_subscribe::<Transition>()
            .max_publishers(MAX_ACTORS + EXTRA_PUBLISHERS)
            .max_subscribers(4)
            .max_nodes(MAX_NODES)
            .subscriber_max_buffer_size(TRANSITION_BUFFER)
            .subscriber_max_borrowed_samples(4)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| service_err(&name, e))
    }

    /// Policy weights from the learner to the actors. History 1: an actor that starts late
    /// receives the latest weights at once.
    pub(crate) fn weights(
        &self,
        node: &Node<ipc::Service>,
    ) -> Result<WeightsService, NamespaceError> {
        let name = Self::service_name(WEIGHTS);
        node.service_builder(&service_name(&name)?)
            .publish_subscribe::<[f32]>()
            .user_header::<WeightsHeader>()
            .max_publishers(2)
            .max_subscribers(MAX_ACTORS + EXTRA_PUBLISHERS)
            .max_nodes(MAX_NODES)
            .subscriber_max_buffer_size(2)
            .subscriber_max_borrowed_samples(1)
            .history_size(1)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| service_err(&name, e))
    }

    /// Learner progress and rate-limiter allowance. History 1 for late joiners.
    pub(crate) fn learner_status(
        &self,
        node: &Node<ipc::Service>,
    ) -> Result<PubSubService<LearnerStatus>, NamespaceError> {
        self.small_pubsub(LEARNER_STATUS, 2, MAX_ACTORS + EXTRA_PUBLISHERS, 4)
            .open(node)
    }

    /// Finished episodes from actors, for progress and metrics.
    pub(crate) fn episodes(
        &self,
        node: &Node<ipc::Service>,
    ) -> Result<PubSubService<EpisodeSummary>, NamespaceError> {
        self.small_pubsub(EPISODES, MAX_ACTORS + EXTRA_PUBLISHERS, 4, 512)
            .open(node)
    }

    /// Commands from the launcher to every process.
    pub(crate) fn control(
        &self,
        node: &Node<ipc::Service>,
    ) -> Result<PubSubService<ControlMessage>, NamespaceError> {
        self.small_pubsub(CONTROL, 4, 2 * (MAX_ACTORS + MAX_EXPERTS), 4)
            .open(node)
    }

    /// The wake-up event that goes with a data service of the same kind (`"transitions"`,
    /// `"weights"`, `"learner-status"`, `"control"`, `"expert/<id>"`): publish, then notify.
    pub(crate) fn event(
        &self,
        node: &Node<ipc::Service>,
        kind: &str,
    ) -> Result<EventService, NamespaceError> {
        let name = Self::service_name(kind);
        let peers = 2 * (MAX_ACTORS + MAX_EXPERTS) + EXTRA_PUBLISHERS;
        node.service_builder(&service_name(&name)?)
            .event()
            .max_notifiers(peers)
            .max_listeners(peers)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| service_err(&name, e))
    }

    /// Name of expert `id`'s service: each expert has its own, because iceoryx2 delivers a
    /// request to every connected server.
    pub fn expert_service_name(id: u32) -> String {
        Self::service_name(&format!("expert/{id}"))
    }

    /// Expert `id`'s request-response service.
    pub(crate) fn expert(
        &self,
        node: &Node<ipc::Service>,
        id: u32,
    ) -> Result<ExpertService, NamespaceError> {
        let name = Self::expert_service_name(id);
        node.service_builder(&service_name(&name)?)
            .request_response::<ExpertRequest, ExpertResponse>()
            .max_servers(2)
            .max_clients(MAX_ACTORS + EXTRA_PUBLISHERS)
            .max_nodes(MAX_NODES)
            .max_active_requests_per_client(2)
            .max_response_buffer_size(2)
            .enable_safe_overflow_for_requests(true)
            .enable_safe_overflow_for_responses(true)
            .open_or_create()
            .map_err(|e| service_err(&name, e))
    }

    /// Ids of the expert services that exist in this run (an expert that started late appears
    /// here; one that died may linger until dead-node cleanup: check its server count).
    pub fn expert_ids(&self) -> Vec<u32> {
        let prefix = Self::service_name("expert/");
        let mut ids = Vec::new();
        let _ = ipc::Service::list(&self.config, |details| {
            let name = details.static_details.name().to_string();
            if let Some(id) = name.strip_prefix(&prefix).and_then(|s| s.parse().ok()) {
                ids.push(id);
            }
            CallbackProgression::Continue
        });
        ids.sort_unstable();
        ids.dedup();
        ids
    }

    /// Removes every file of this run from /dev/shm and the iceoryx2 root. Call when no process
    /// of the run is alive any more (at the end of a run or a test).
    pub fn remove_files(&self) -> std::io::Result<usize> {
        crate::cleanup::remove_prefix_files(&self.prefix, &self.root_dir())
    }

    /// The iceoryx2 root directory of every run with the default configuration (the one the
    /// launcher's runs use), where dead runs leave their files.
    pub fn default_root_dir() -> std::path::PathBuf {
        std::path::PathBuf::from(Config::default().global.root_path().to_string())
    }

    /// The iceoryx2 root directory this run's node and service files live under.
    pub fn root_dir(&self) -> std::path::PathBuf {
        std::path::PathBuf::from(self.config.global.root_path().to_string())
    }

    fn small_pubsub(
        &self,
        kind: &str,
        publishers: usize,
        subscribers: usize,
        buffer: usize,
    ) -> SmallPubSub {
        SmallPubSub {
            name: Self::service_name(kind),
            publishers,
            subscribers,
            buffer,
        }
    }
}

/// The common shape of the run's small fixed-size services.
struct SmallPubSub {
    name: String,
    publishers: usize,
    subscribers: usize,
    buffer: usize,
}

impl SmallPubSub {
    fn open<T: std::fmt::Debug + ZeroCopySend>(
        self,
        node: &Node<ipc::Service>,
    ) -> Result<PubSubService<T>, NamespaceError> {
        node.service_builder(&service_name(&self.name)?)
            .publish_subscribe::<T>()
            .max_publishers(self.publishers)
            .max_subscribers(self.subscribers)
            .max_nodes(MAX_NODES)
            .subscriber_max_buffer_size(self.buffer)
            .subscriber_max_borrowed_samples(2)
            .history_size(1)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| service_err(&self.name, e))
    }
}

fn service_name(name: &str) -> Result<ServiceName, NamespaceError> {
    ServiceName::new(name).map_err(|e| service_err(name, e))
}

fn service_err(name: &str, e: impl std::fmt::Debug) -> NamespaceError {
    NamespaceError::Service {
        service: name.to_string(),
        reason: format!("{e:?}"),
    }
}

/// Whether a WaitSet's wake-up asks the process to stop: only a termination request (SIGINT or
/// SIGTERM). iceoryx2's `Interrupt` means that some signal cut the wait short, and SIGCONT is
/// one: Linux fails `epoll_wait` with EINTR when a stopped process continues, handler or not
/// (signal(7)). A process that was stopped and continued (Ctrl-Z and `fg`, a debugger, a frozen
/// cgroup, `kill -STOP`) must go on; a real SIGINT that cut a wait short is still seen, as a
/// termination request, by the next wait, which looks for one before it blocks.
pub fn wake_asks_to_stop(woke: WaitSetRunResult) -> bool {
    woke == WaitSetRunResult::TerminationRequest
}
