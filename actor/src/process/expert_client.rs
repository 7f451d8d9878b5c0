//! The actor's side of the experts: discovery, round-robin over live experts, and timeouts.
//!
//! Each expert serves its own request-response service (`mpcnav/expert/<id>`), because
//! iceoryx2 hands a request to every connected server. The pool rescans the run's services
//! periodically, so an expert started by hand while the run goes on is picked up, and skips
//! experts whose server has gone (the client then sees no server connection).

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use shm_types::endpoints::ExpertClient;
use shm_types::{ExpertRequest, ExpertResponse, ExpertStatus, RunNamespace};

/// Why no expert action came back.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ExpertError {
    #[error("no expert is serving this run")]
    NoExpert,
    #[error("expert {0} did not answer within the timeout")]
    Timeout(u32),
    #[error("expert {expert} answered with status {status:?}")]
    Unusable {
        expert: u32,
        status: Option<ExpertStatus>,
    },
    #[error("expert IPC failed: {0}")]
    Ipc(String),
}

/// Clients for every expert of the run.
pub struct ExpertPool {
    namespace: RunNamespace,
    experts: BTreeMap<u32, ExpertClient>,
    next: usize,
    last_scan: Option<Instant>,
    rescan_every: Duration,
    timeout: Duration,
    cold_timeout: Duration,
}

impl ExpertPool {
    /// `timeout` bounds a warm-started request, `cold_timeout` one that drops the warm start
    /// (the expert then iterates to convergence, which takes several times longer).
    pub fn new(
        namespace: RunNamespace,
        timeout: Duration,
        cold_timeout: Duration,
        rescan_every: Duration,
    ) -> Self {
        Self {
            namespace,
            experts: BTreeMap::new(),
            next: 0,
            last_scan: None,
            rescan_every,
            timeout,
            cold_timeout,
        }
    }

    /// Opens clients for experts that appeared since the last scan (at most every
    /// `rescan_every`).
    pub fn rescan(&mut self, node: &Node<ipc::Service>) {
        if self
            .last_scan
            .is_some_and(|t| t.elapsed() < self.rescan_every)
        {
            return;
        }
        self.last_scan = Some(Instant::now());
        for id in self.namespace.expert_ids() {
            if self.experts.contains_key(&id) {
                continue;
            }
            match ExpertClient::open(&self.namespace, node, id) {
                Ok(client) => {
                    tracing::info!(expert = id, "expert discovered");
                    self.experts.insert(id, client);
                }
                Err(e) => tracing::debug!(expert = id, "expert not usable yet: {e}"),
            }
        }
    }

    /// Experts with a client open (some may have no live server).
    pub fn known_experts(&self) -> usize {
        self.experts.len()
    }

    /// Sends `request` to the next live expert in round-robin order and waits for its answer
    /// until the timeout. An expert without a server is skipped at once.
    pub fn request(&mut self, request: &ExpertRequest) -> Result<ExpertResponse, ExpertError> {
        let ids: Vec<u32> = self.experts.keys().copied().collect();
        if ids.is_empty() {
            return Err(ExpertError::NoExpert);
        }
        for attempt in 0..ids.len() {
            let id = ids[(self.next + attempt) % ids.len()];
            let sent = self.experts[&id]
                .send(request)
                .map_err(|e| ExpertError::Ipc(e.to_string()))?;
            // No server: the expert is gone (or not up yet); try the next one at once.
            let Some(pending) = sent else {
                continue;
            };
            self.next = (self.next + attempt + 1) % ids.len();
            let timeout = if request.reset_warm_start != 0 {
                self.cold_timeout
            } else {
                self.timeout
            };
            let deadline = Instant::now() + timeout;
            let mut polls: u32 = 0;
            loop {
                match pending.receive() {
                    Ok(Some(response)) if response.request_id == request.request_id => {
                        let response = *response;
                        return match response.expert_status() {
                            Some(status) if status.is_usable() => Ok(response),
                            status => Err(ExpertError::Unusable { expert: id, status }),
                        };
                    }
                    Ok(Some(_stale)) => continue,
                    Ok(None) => {}
                    Err(e) => return Err(ExpertError::Ipc(format!("{e:?}"))),
                }
                if Instant::now() >= deadline || !pending.is_connected() {
                    return Err(ExpertError::Timeout(id));
                }
                // A solve takes about a millisecond: yield briefly at first for low latency,
                // then sleep so a slow expert does not cost the actor a core.
                polls += 1;
                if polls < 200 {
                    std::thread::yield_now();
                } else {
                    std::thread::sleep(Duration::from_micros(100));
                }
            }
        }
        Err(ExpertError::NoExpert)
    }
}
