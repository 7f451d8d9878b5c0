//! The actor's side of the experts: discovery, round-robin over live experts, and waiting for
//! an answer (how long is the caller's: `ExpertWait`).
//!
//! Each expert serves its own request-response service (`mpcnav/expert/<id>`), because
//! iceoryx2 hands a request to every connected server. The pool rescans the run's services
//! periodically, so an expert started by hand while the run goes on is picked up, and skips
//! experts whose server has gone (the client then sees no server connection).

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use shm_types::endpoints::{ExpertClient, PendingExpertResponse};
use shm_types::{ExpertRequest, ExpertResponse, ExpertStatus, RunNamespace};

/// Why no expert action came back.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ExpertError {
    /// No expert to ask: none is known to the pool yet, or none of the known ones has a
    /// server connected (all gone, or not up yet). One of the two errors for which
    /// [`expert_is_gone`](Self::expert_is_gone) holds.
    #[error("no expert is serving this run")]
    NoExpert,
    /// The expert asked did not answer within the limit for the request (warm or cold, from
    /// `ExpertWait::limits`). Whether that means dead or late is the caller's `ExpertWait`.
    #[error("expert {expert} did not answer within {limit:?}")]
    Timeout {
        /// The expert asked.
        expert: u32,
        /// The wait that ran out.
        limit: Duration,
    },
    /// The expert (its id inside) dropped the request without answering: its server, usually
    /// its process, is gone. The other error for which
    /// [`expert_is_gone`](Self::expert_is_gone) holds.
    #[error("expert {0} dropped the request unanswered (its process ended?)")]
    Disconnected(u32),
    /// The expert answered, but its status forbids using the action (`failed`, `rejected`,
    /// or a code this build does not know).
    #[error("expert {expert} answered with status {status:?}")]
    Unusable {
        /// The expert that answered.
        expert: u32,
        /// Its decoded status; `None` for an unknown code.
        status: Option<ExpertStatus>,
    },
    /// Sending the request or receiving the answer failed in iceoryx2 (the error, formatted).
    #[error("expert IPC failed: {0}")]
    Ipc(String),
    /// The actor was told to stop (the reason) while it waited.
    #[error("stopped while waiting for the expert ({0})")]
    Interrupted(&'static str),
}

impl ExpertError {
    /// Whether no expert is there to answer: none serves, or the one asked dropped the
    /// request. A timeout is not among them: whether a late answer means a dead expert is the
    /// caller's policy (`ExpertWait`).
    pub fn expert_is_gone(&self) -> bool {
        matches!(self, ExpertError::NoExpert | ExpertError::Disconnected(_))
    }
}

/// What waiting needs of a request in flight; a trait so that the order of the two checks,
/// which decides whether an answer can be missed, is tested without a second process.
trait InFlight {
    fn receive(&self) -> Result<Option<ExpertResponse>, ExpertError>;
    fn is_connected(&self) -> bool;
}

impl InFlight for PendingExpertResponse {
    fn receive(&self) -> Result<Option<ExpertResponse>, ExpertError> {
        match PendingExpertResponse::receive(self) {
            Ok(Some(response)) => Ok(Some(*response)),
            Ok(None) => Ok(None),
            Err(e) => Err(ExpertError::Ipc(format!("{e:?}"))),
        }
    }
    fn is_connected(&self) -> bool {
        PendingExpertResponse::is_connected(self)
    }
}

/// How often a long wait looks at the actor's stop conditions.
const STOP_CHECK_EVERY: Duration = Duration::from_millis(10);

/// Waits for the answer to `request_id` from `expert` until `limit`, asking `stop` every
/// [`STOP_CHECK_EVERY`] whether the actor must stop.
///
/// The connection is read *before* the buffer: the server sends its answer and then drops the
/// request, so a request seen disconnected has its answer, if any, already in the buffer, and
/// the receive that follows finds it. Read the other way round (receive, then the connection),
/// an answer sent between the two looked like a request dropped unanswered: on a busy machine
/// that handed MPC steps to the policy while the expert had answered them.
fn await_answer(
    pending: &impl InFlight,
    request_id: u64,
    expert: u32,
    limit: Duration,
    stop: &mut dyn FnMut() -> Option<&'static str>,
) -> Result<ExpertResponse, ExpertError> {
    let started = Instant::now();
    let mut last_stop_check = started;
    let mut polls: u32 = 0;
    loop {
        let connected = pending.is_connected();
        match pending.receive()? {
            Some(response) if response.request_id == request_id => {
                return match response.expert_status() {
                    Some(status) if status.is_usable() => Ok(response),
                    status => Err(ExpertError::Unusable { expert, status }),
                };
            }
            Some(_stale) => continue,
            None => {}
        }
        if !connected {
            return Err(ExpertError::Disconnected(expert));
        }
        if started.elapsed() >= limit {
            return Err(ExpertError::Timeout { expert, limit });
        }
        if last_stop_check.elapsed() >= STOP_CHECK_EVERY {
            last_stop_check = Instant::now();
            if let Some(reason) = stop() {
                return Err(ExpertError::Interrupted(reason));
            }
        }
        // A solve takes about a millisecond: yield briefly at first for low latency, then
        // sleep so a slow expert does not cost the actor a core.
        polls += 1;
        if polls < 200 {
            std::thread::yield_now();
        } else {
            std::thread::sleep(Duration::from_micros(100));
        }
    }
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
    /// `timeout` bounds the wait for a warm-started request, `cold_timeout` for one that drops
    /// the warm start (the expert then iterates to convergence, which takes several times
    /// longer).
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

    /// Waits until an expert is known, looking every 50 ms (not only every `rescan_every`),
    /// for at most `limit`; `stop` is asked each time whether the actor must stop. Whether one
    /// is known at the end. At the start of a run the actors can be up before any expert has
    /// opened its service; on a busy machine that took long enough to hand the first MPC
    /// episodes to the untrained policy.
    pub fn wait_for_an_expert(
        &mut self,
        node: &Node<ipc::Service>,
        limit: Duration,
        stop: &mut dyn FnMut() -> Option<&'static str>,
    ) -> bool {
        let started = Instant::now();
        loop {
            self.last_scan = None;
            self.rescan(node);
            if self.known_experts() > 0 {
                return true;
            }
            if started.elapsed() >= limit || stop().is_some() {
                return false;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Experts with a client open (some may have no live server).
    pub fn known_experts(&self) -> usize {
        self.experts.len()
    }

    /// Sends `request` to the next live expert in round-robin order and waits for its answer
    /// until the timeout, asking `stop` now and then whether the actor must stop. An expert
    /// without a server is skipped at once.
    pub fn request(
        &mut self,
        request: &ExpertRequest,
        stop: &mut dyn FnMut() -> Option<&'static str>,
    ) -> Result<ExpertResponse, ExpertError> {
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
            let limit = if request.reset_warm_start != 0 {
                self.cold_timeout
            } else {
                self.timeout
            };
            return await_answer(&pending, request.request_id, id, limit, stop);
        }
        Err(ExpertError::NoExpert)
    }
}

#[cfg(test)]
mod tests {
    use std::cell::{Cell, RefCell};
    use std::collections::VecDeque;

    use super::*;

    /// A request in flight whose answer and disconnect follow a script: the answer lands in
    /// the buffer on the `answer_at`-th look at the connection, and the server drops the
    /// request at that same moment, as a server that answers and drops in one go does
    /// between two of the client's checks.
    struct Scripted {
        looks: Cell<u32>,
        answer_at: Option<u32>,
        buffer: RefCell<VecDeque<ExpertResponse>>,
        answer: ExpertResponse,
    }

    impl Scripted {
        fn new(answer_at: Option<u32>, status: ExpertStatus) -> Self {
            Self {
                looks: Cell::new(0),
                answer_at,
                buffer: RefCell::new(VecDeque::new()),
                answer: ExpertResponse::new(7, 0, status, [0.1, 0.2], 1.0, 10, 1),
            }
        }
        fn answered(&self) -> bool {
            self.answer_at.is_some_and(|k| self.looks.get() >= k)
        }
    }

    impl InFlight for Scripted {
        fn receive(&self) -> Result<Option<ExpertResponse>, ExpertError> {
            Ok(self.buffer.borrow_mut().pop_front())
        }
        fn is_connected(&self) -> bool {
            // The server's answer and drop happen right after this look.
            self.looks.set(self.looks.get() + 1);
            let was_connected = !self.answered();
            if self.answered() && self.looks.get() == self.answer_at.unwrap() {
                self.buffer.borrow_mut().push_back(self.answer);
            }
            was_connected
        }
    }

    fn never_stop() -> Option<&'static str> {
        None
    }

    #[test]
    fn an_answer_sent_just_before_the_drop_is_read_not_lost() {
        for answer_at in 1..5 {
            let pending = Scripted::new(Some(answer_at), ExpertStatus::Solved);
            let got = await_answer(&pending, 7, 0, Duration::from_secs(5), &mut never_stop);
            assert_eq!(
                got.map(|r| r.action),
                Ok([0.1, 0.2]),
                "answer at look {answer_at}"
            );
        }
    }

    #[test]
    fn a_request_dropped_unanswered_is_a_disconnect_and_silence_a_timeout() {
        struct Dropped;
        impl InFlight for Dropped {
            fn receive(&self) -> Result<Option<ExpertResponse>, ExpertError> {
                Ok(None)
            }
            fn is_connected(&self) -> bool {
                false
            }
        }
        let e = await_answer(&Dropped, 7, 3, Duration::from_secs(5), &mut never_stop);
        assert_eq!(e, Err(ExpertError::Disconnected(3)));
        assert!(e.unwrap_err().expert_is_gone());
        let silent = Scripted::new(None, ExpertStatus::Solved);
        let limit = Duration::from_millis(30);
        let started = Instant::now();
        let e = await_answer(&silent, 7, 1, limit, &mut never_stop).unwrap_err();
        assert_eq!(e, ExpertError::Timeout { expert: 1, limit });
        assert!(!e.expert_is_gone());
        assert!(started.elapsed() >= limit);
    }

    #[test]
    fn an_unusable_answer_and_a_stop_while_waiting_say_so() {
        let pending = Scripted::new(Some(1), ExpertStatus::Failed);
        let e = await_answer(&pending, 7, 2, Duration::from_secs(5), &mut never_stop);
        assert!(
            matches!(e, Err(ExpertError::Unusable { expert: 2, .. })),
            "{e:?}"
        );
        let silent = Scripted::new(None, ExpertStatus::Solved);
        let mut asked = 0;
        let mut stop = || {
            asked += 1;
            (asked >= 3).then_some("signal")
        };
        let e = await_answer(&silent, 7, 0, Duration::from_secs(60), &mut stop);
        assert_eq!(e, Err(ExpertError::Interrupted("signal")));
    }
}
