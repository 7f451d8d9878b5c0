//! The `expert/<id>` services: one per expert, because iceoryx2 hands a request to every
//! connected server. Actors hold an [`ExpertClient`] per expert; each expert claims an id and
//! serves it with an [`ExpertServer`].

use iceoryx2::active_request::ActiveRequest;
use iceoryx2::pending_response::PendingResponse;
use iceoryx2::port::client::Client;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;

use super::{PortError, clear, create_err, io_err, listener, notifier, notify};
use crate::services::ExpertService;
use crate::{ExpertRequest, ExpertResponse, MAX_EXPERTS, RunNamespace};

/// A request on its way: poll it for the expert's answer.
pub type PendingExpertResponse =
    PendingResponse<ipc::Service, ExpertRequest, (), ExpertResponse, ()>;
/// A request an expert received, answered in place with `send_copy`.
pub type ActiveExpertRequest = ActiveRequest<ipc::Service, ExpertRequest, (), ExpertResponse, ()>;

/// The event that wakes expert `id` (named like its service).
fn wake_event_kind(id: u32) -> String {
    format!("expert/{id}")
}

/// An actor's client of one expert.
pub struct ExpertClient {
    // The client keeps the service alive; the factory is held so both go together.
    _service: ExpertService,
    client: Client<ipc::Service, ExpertRequest, (), ExpertResponse, ()>,
    wake: Notifier<ipc::Service>,
    id: u32,
}

impl ExpertClient {
    /// Opens (or creates) expert `id`'s service, a client on it and the notifier of the
    /// expert's wake event on `node`. Succeeds whether or not an expert serves `id` yet:
    /// [`send`](Self::send) tells.
    pub fn open(ns: &RunNamespace, node: &Node<ipc::Service>, id: u32) -> Result<Self, PortError> {
        let name = RunNamespace::expert_service_name(id);
        let service = ns.expert(node, id)?;
        let client = service
            .client_builder()
            .create()
            .map_err(create_err(&name, "expert client"))?;
        let wake = notifier(ns, node, &wake_event_kind(id))?;
        Ok(Self {
            _service: service,
            client,
            wake,
            id,
        })
    }

    /// The expert this client talks to.
    pub fn id(&self) -> u32 {
        self.id
    }

    /// Sends `request` and wakes the expert. `None` when no server is connected (the expert
    /// is gone or not started yet): nothing will answer, so nothing is woken.
    pub fn send(
        &self,
        request: &ExpertRequest,
    ) -> Result<Option<PendingExpertResponse>, PortError> {
        let pending = self.client.send_copy(*request).map_err(io_err(
            || RunNamespace::expert_service_name(self.id),
            "sending an expert request",
        ))?;
        if pending.number_of_server_connections() == 0 {
            return Ok(None);
        }
        notify(&self.wake, &wake_event_kind(self.id));
        Ok(Some(pending))
    }
}

/// Why an expert could not claim an id.
#[derive(Debug, thiserror::Error)]
pub enum ClaimError {
    /// The id asked for already has a server in the run (another expert holds it); without
    /// an id the expert would take the lowest free one.
    #[error("expert id {id} is already served in run {run}; omit --id to take a free one")]
    Taken {
        /// The id asked for.
        id: u32,
        /// The run's prefix.
        run: String,
    },
    /// Another expert created a server for the id asked for at the same moment; this one
    /// stepped aside. (Without an id asked for, a lost race moves on to the next id instead.)
    #[error("expert id {id} was claimed concurrently by another process")]
    Raced {
        /// The id both experts claimed.
        id: u32,
    },
    /// Every id below [`MAX_EXPERTS`] already has a server in the run.
    #[error("all {MAX_EXPERTS} expert ids of run {run} are taken")]
    Full {
        /// The run's prefix.
        run: String,
    },
    /// Opening an id's service, its server or its wake event failed.
    #[error(transparent)]
    Port(#[from] PortError),
}

/// An expert's server: the requests of every actor, and the event they wake it with.
pub struct ExpertServer {
    server: Server<ipc::Service, ExpertRequest, (), ExpertResponse, ()>,
    wake: Listener<ipc::Service>,
    id: u32,
}

impl ExpertServer {
    /// Claims an expert id: `id` (an error if another server has it) or, with `None`, the
    /// lowest id no server holds.
    pub fn claim(
        ns: &RunNamespace,
        node: &Node<ipc::Service>,
        id: Option<u32>,
    ) -> Result<Self, ClaimError> {
        let candidates: Vec<u32> = match id {
            Some(k) => vec![k],
            None => (0..MAX_EXPERTS as u32).collect(),
        };
        for k in candidates {
            let name = RunNamespace::expert_service_name(k);
            let service = ns.expert(node, k).map_err(PortError::from)?;
            if service.dynamic_config().number_of_servers() > 0 {
                if id.is_some() {
                    return Err(ClaimError::Taken {
                        id: k,
                        run: ns.prefix().to_string(),
                    });
                }
                continue;
            }
            let server = service
                .server_builder()
                .create()
                .map_err(create_err(&name, "expert server"))?;
            // Two experts starting at once may pick the same id: the later one steps aside.
            if service.dynamic_config().number_of_servers() > 1 {
                drop(server);
                if id.is_some() {
                    return Err(ClaimError::Raced { id: k });
                }
                continue;
            }
            let wake = listener(ns, node, &wake_event_kind(k))?;
            return Ok(Self {
                server,
                wake,
                id: k,
            });
        }
        Err(ClaimError::Full {
            run: ns.prefix().to_string(),
        })
    }

    /// The id this server claimed.
    pub fn id(&self) -> u32 {
        self.id
    }

    /// The next request, if one is waiting.
    pub fn receive(&self) -> Result<Option<ActiveExpertRequest>, PortError> {
        self.server.receive().map_err(io_err(
            || RunNamespace::expert_service_name(self.id),
            "receiving expert requests",
        ))
    }

    /// The wake event, to attach to a WaitSet.
    pub fn wake_event(&self) -> &Listener<ipc::Service> {
        &self.wake
    }

    /// Resets the wake event after a wake-up.
    pub fn clear_wake(&self) {
        clear(&self.wake);
    }
}
