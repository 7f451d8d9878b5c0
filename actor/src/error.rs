//! Why an actor could not run: the one error type of the process.

use shm_types::NamespaceError;
use shm_types::endpoints::PortError;

/// Why an actor could not run.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    /// The actor's iceoryx2 node (`actor-<id>`) could not be created in the run's namespace.
    #[error("{0}")]
    Namespace(#[from] NamespaceError),
    /// The configuration failed [`ActorConfig::validate`](crate::ActorConfig::validate) (the
    /// message names the field), or a world of `world` could not be loaded (the message is the
    /// scenario loader's).
    #[error("invalid actor configuration: {0}")]
    Config(String),
    /// One of the actor's ports could not be opened: transitions, episodes, control, learner
    /// status or weights. (An expert's client is opened later; failing there only skips that
    /// expert until the next rescan.)
    #[error("{0}")]
    Port(#[from] PortError),
}
