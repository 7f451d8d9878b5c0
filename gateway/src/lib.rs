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

pub mod actor_host;
pub mod handshake;
pub mod learner_host;
pub mod link;
pub mod wire;

pub use link::{LinkConfig, LinkError};

/// Why a gateway stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error(transparent)]
    Namespace(#[from] shm_types::NamespaceError),
    #[error(transparent)]
    Port(#[from] shm_types::endpoints::PortError),
    /// The learner host said no, or never answered: the line says which and why.
    #[error("{0}")]
    Refused(String),
    #[error("cannot {action}: {reason}")]
    Zenoh {
        action: &'static str,
        reason: String,
    },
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
