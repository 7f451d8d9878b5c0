//! Outgrowing one machine: the gateway that joins an actor host's run to a learner host's run
//! over [Zenoh](https://zenoh.io).
//!
//! Within a host every process speaks iceoryx2 shared memory (`shm-types`); between hosts only
//! the gateways talk, one per host, over one Zenoh session. The learner host's gateway
//! ([`learner_host`]) looks like a set of local actors to its learner; an actor host's gateway
//! ([`actor_host`]) looks like the learner to its actors. Neither the learner nor the actors
//! know that a network exists, so everything they guarantee locally (validation of every
//! transition, the rate limiter's fair share, weights versions, clean stops) holds across
//! hosts unchanged. Experts stay on the actor hosts: their requests need microseconds, which
//! shared memory gives and a network does not.
//!
//! ```text
//!  actor host                                   learner host
//!  actors ──shm──► gateway ══ batches ═══════► gateway ──shm──► learner
//!  actors ◄─shm── (join)  ◄══ status, weights ═ (listen) ◄─shm──
//!  experts ◄─shm─► actors       stop, acks
//! ```
//!
//! What crosses the link, byte for byte, is in [`wire`]; who may join, in [`handshake`]; the
//! Zenoh session and its security, in [`link`].

#![warn(missing_docs)]

pub mod actor_host;
pub mod handshake;
pub mod learner_host;
pub mod link;
mod outbox;
pub mod wire;

pub use link::{LinkConfig, LinkError};

/// Why a gateway stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The Zenoh session could not be set up: a malformed endpoint, a non-loopback listen
    /// address without a secret, an unreadable or too short secret file, or (on an actor host)
    /// no learner host reached within [`actor_host::CONNECT_PATIENCE`]. The message says
    /// which, and what to check.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// The local run's shared-memory namespace or the gateway's iceoryx2 node could not be
    /// created (an invalid run prefix, or a process of another mpcnav version on the same
    /// prefix).
    #[error(transparent)]
    Namespace(#[from] shm_types::NamespaceError),
    /// A local shared-memory port (transitions, episodes, status, weights or control) could
    /// not be opened: the gateway cannot stand in for the learner or the actors of this run.
    #[error(transparent)]
    Port(#[from] shm_types::endpoints::PortError),
    /// The learner host said no, or never answered: the line says which and why.
    #[error("{0}")]
    Refused(String),
    /// A Zenoh call on an open session failed (declaring a publisher, a subscriber or the join
    /// queryable, or sending the join request): the gateway cannot bridge and stops.
    #[error("cannot {action}: {reason}")]
    Zenoh {
        /// What the gateway was doing, as a verb phrase ("subscribe to the weights").
        action: &'static str,
        /// Zenoh's own message.
        reason: String,
    },
    /// A file of the run directory could not be read or written (the welcome's `joined.toml`,
    /// `actor.toml` and `expert.json`, or a config file named on the command line); the line
    /// names the file and the system's reason.
    #[error("{0}")]
    Io(String),
}

/// Maps a Zenoh error to an [`Error`] naming what was being done.
fn zenoh_err<E: std::fmt::Display>(action: &'static str) -> impl FnOnce(E) -> Error {
    move |e| Error::Zenoh {
        action,
        reason: e.to_string(),
    }
}
