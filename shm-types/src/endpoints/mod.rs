//! Typed endpoints: one type per service and role, through which every process of a run talks.
//!
//! Each type owns its iceoryx2 port and, where the service has one, its wake event: a sender
//! publishes, then notifies; a receiver hands its listener to a WaitSet or sleeps on it. The
//! event names and the QoS are private to this crate ([`RunNamespace`] opens the services), so
//! two processes cannot disagree on them, and every failure is one [`PortError`] that names
//! the service.
//!
//! | service | payload | publishers | subscribers | wake event |
//! |---|---|---|---|---|
//! | `transitions` | [`Transition`](crate::Transition) | actors, replay feeder, test actors ([`TransitionSender`]) | learner ([`TransitionReceiver`]) | `transitions`, after each send or batch |
//! | `learner-status` | [`LearnerStatus`](crate::LearnerStatus) | learner ([`StatusPublisher`]) | every producer ([`AllowanceGate`](crate::AllowanceGate)), launcher ([`StatusReceiver`]) | `learner-status`, after each status |
//! | `weights` | `[f32]` + [`WeightsHeader`](crate::WeightsHeader) | learner ([`WeightsPublisher`]) | actors, launcher's evaluator ([`WeightsReceiver`]) | `weights`, after each version (no one sleeps on it: receivers poll between steps) |
//! | `control` | [`ControlMessage`](crate::ControlMessage) | launcher, tests ([`ControlPublisher`]) | learner, actors, experts ([`ControlReceiver`]) | `control`, after each command |
//! | `episodes` | [`EpisodeSummary`](crate::EpisodeSummary) | actors ([`EpisodePublisher`]) | launcher ([`EpisodeReceiver`]) | none: the launcher reads them on its supervision tick |
//! | `expert/<id>` | [`ExpertRequest`](crate::ExpertRequest) → [`ExpertResponse`](crate::ExpertResponse) | actors ([`ExpertClient`]) | expert `<id>` ([`ExpertServer`]) | `expert/<id>`, after each request |
//!
//! Lifetimes: an endpoint borrows nothing; it lives as long as the process keeps it, and the
//! node it was opened on must outlive it (iceoryx2 ties ports to their node's process).

mod control;
mod expert;
mod learner;
mod transitions;

pub use control::{
    ControlCommands, ControlPublisher, ControlReceiver, EpisodePublisher, EpisodeReceiver,
};
pub use expert::{
    ActiveExpertRequest, ClaimError, ExpertClient, ExpertServer, PendingExpertResponse,
};
pub use learner::{
    StatusPublisher, StatusReceiver, WeightsPublisher, WeightsReceiver, WeightsSample,
};
pub use transitions::{TransitionReceiver, TransitionSample, TransitionSender};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;

use crate::{NamespaceError, RunNamespace};

/// Why an endpoint could not be opened or used.
#[derive(Debug, thiserror::Error)]
pub enum PortError {
    /// The service (or its wake event) could not be opened or created in the run's namespace;
    /// the inner error names it and why (for example a binary of another mpcnav version on the
    /// same prefix, whose payload type or QoS differs).
    #[error(transparent)]
    Namespace(#[from] NamespaceError),
    /// The service is open, but iceoryx2 refused this process a port on it (for example the
    /// service's limit of publishers, subscribers or clients is reached).
    #[error("service {service:?}: cannot create the {port}: {reason}")]
    Create {
        /// The service's name in the run, e.g. `mpcnav/transitions` or `mpcnav/expert/3`.
        service: String,
        /// The port that could not be made, in words (`"transition publisher"`,
        /// `"wake-event listener"`, ...).
        port: &'static str,
        /// iceoryx2's error, `Debug`-formatted.
        reason: String,
    },
    /// A send, receive or loan on an open port failed, or a payload did not fit the service
    /// (weights of the wrong length).
    #[error("service {service:?}: {action} failed: {reason}")]
    Io {
        /// The service's name in the run, e.g. `mpcnav/weights`.
        service: String,
        /// What was being done, in words (`"sending a command"`, `"receiving transitions"`,
        /// ...).
        action: &'static str,
        /// iceoryx2's error, `Debug`-formatted, or what was wrong with the payload.
        reason: String,
    },
}

/// Maps an iceoryx2 port-creation error of `service` to a [`PortError`].
fn create_err<E: std::fmt::Debug>(
    service: &str,
    port: &'static str,
) -> impl FnOnce(E) -> PortError {
    let service = service.to_string();
    move |e| PortError::Create {
        service,
        port,
        reason: format!("{e:?}"),
    }
}

/// Maps an iceoryx2 send/receive error of a service to a [`PortError`]. The name is made only
/// when there is an error: sends and receives are the hot path (one per transition).
fn io_err<E: std::fmt::Debug>(
    service: impl FnOnce() -> String,
    action: &'static str,
) -> impl FnOnce(E) -> PortError {
    move |e| PortError::Io {
        service: service(),
        action,
        reason: format!("{e:?}"),
    }
}

/// The notifier of the wake event of kind `kind` (`"transitions"`, `"expert/3"`, ...).
fn notifier(
    ns: &RunNamespace,
    node: &Node<ipc::Service>,
    kind: &str,
) -> Result<Notifier<ipc::Service>, PortError> {
    ns.event(node, kind)?
        .notifier_builder()
        .create()
        .map_err(create_err(
            &RunNamespace::service_name(kind),
            "wake-event notifier",
        ))
}

/// The listener of the wake event of kind `kind`.
fn listener(
    ns: &RunNamespace,
    node: &Node<ipc::Service>,
    kind: &str,
) -> Result<Listener<ipc::Service>, PortError> {
    ns.event(node, kind)?
        .listener_builder()
        .create()
        .map_err(create_err(
            &RunNamespace::service_name(kind),
            "wake-event listener",
        ))
}

/// A failed wake-up is never fatal: every receiver also wakes on its own timeout.
fn notify(notifier: &Notifier<ipc::Service>, event: &str) {
    if let Err(e) = notifier.notify() {
        tracing::debug!(event, "notify failed: {e:?}");
    }
}

/// Resets a wake event after a wake-up (its content is irrelevant: the data is in the port).
fn clear(listener: &Listener<ipc::Service>) {
    let _ = listener.try_wait(|_| {});
}
