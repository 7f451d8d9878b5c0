//! The expert process: answers [`ExpertRequest`]s on its own iceoryx2 request-response service.
//!
//! iceoryx2 delivers a request to every connected server, so each expert claims its own id
//! (`<prefix>/mpcnav/expert/<id>`, the lowest free one unless told). [`ExpertCore`] turns a
//! request into a response (validation, per-actor warm start, solve) without any IPC, so it is
//! tested in-process; [`serve`] wires it to the service and waits on a WaitSet: a wake-up event
//! of the same name (clients that notify get answered at once), a polling interval (clients
//! that do not notify still get answered), and SIGINT/SIGTERM, which end the loop cleanly, as
//! does the end of the run ([`crate::run_watch`]).

use std::collections::HashMap;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use shm_types::endpoints::{ClaimError, ExpertServer, PortError};
use shm_types::{ExpertRequest, ExpertResponse, ExpertStatus, NamespaceError, RunNamespace};

use crate::config::{MpcParams, Sensing};
use crate::obstacle::Obstacle;
use crate::run_watch::RunWatch;
use crate::sqp::{Expert, Problem, SolveStatus, WarmStart};

/// Request handling without IPC: one expert, one warm start per actor.
pub struct ExpertCore {
    id: u32,
    expert: Expert,
    warm: HashMap<u32, WarmStart>,
    obstacles: Vec<Obstacle>,
}

impl ExpertCore {
    /// An expert answering as `id` (the id written into every response) with `params`;
    /// fails with the offending field when a parameter is invalid.
    pub fn new(id: u32, params: MpcParams) -> Result<Self, String> {
        Ok(Self {
            id,
            expert: Expert::new(params)?,
            warm: HashMap::new(),
            obstacles: Vec::new(),
        })
    }

    /// The parameters every request is solved with.
    pub fn params(&self) -> &MpcParams {
        self.expert.params()
    }

    fn reject(&self, req: &ExpertRequest, why: &str) -> ExpertResponse {
        tracing::warn!(
            request = req.request_id,
            actor = req.actor_id,
            "rejected request: {why}"
        );
        ExpertResponse::new(
            req.request_id,
            self.id,
            ExpertStatus::Rejected,
            [0.0, 0.0],
            0.0,
            0,
            0,
        )
    }

    /// Answers one request. Malformed requests get `Rejected` and a zero action, never a panic.
    pub fn handle(&mut self, req: &ExpertRequest) -> ExpertResponse {
        let p = self.expert.params().clone();
        let x0 = req.state.map(f64::from);
        let goal = req.goal_m.map(f64::from);
        let world = req.world;
        if let Err(why) = crate::expert_world::check(&world, &p) {
            return self.reject(req, &why);
        }
        if !x0.iter().all(|v| v.is_finite()) {
            return self.reject(req, "non-finite state");
        }
        if !world.contains(goal) {
            return self.reject(req, "goal outside the arena");
        }
        self.obstacles.clear();
        match p.sensing {
            Sensing::Obstacles => {
                for o in req.obstacles() {
                    let o = Obstacle::from(o);
                    if !o.is_valid() {
                        return self.reject(req, "non-finite obstacle or negative obstacle size");
                    }
                    self.obstacles.push(o);
                }
            }
            Sensing::NearestReturn => {
                if req.has_nearest_return != 0 {
                    let [x, y] = req.nearest_return_m.map(f64::from);
                    if !(x.is_finite() && y.is_finite()) {
                        return self.reject(req, "non-finite lidar return");
                    }
                    self.obstacles
                        .push(Obstacle::fixed(x, y, p.lidar_point_radius_m));
                }
            }
        }
        let policy_action = if req.has_policy_action != 0 {
            let a = req.policy_action.map(f64::from);
            if !a.iter().all(|v| v.is_finite()) {
                return self.reject(req, "non-finite policy action");
            }
            Some(a)
        } else {
            None
        };
        let warm = self.warm.entry(req.actor_id).or_default();
        if req.reset_warm_start != 0 {
            warm.reset();
        }
        let guess = warm.guess(x0, goal, &world, &p);
        let pb = Problem {
            world: &world,
            x0,
            goal,
            obstacles: &self.obstacles,
            policy_action,
        };
        let sol = self.expert.solve(&pb, guess);
        self.warm
            .entry(req.actor_id)
            .or_default()
            .update(&sol, goal, &world);
        let status = match sol.status {
            SolveStatus::Solved => ExpertStatus::Solved,
            SolveStatus::IterationLimit => ExpertStatus::IterationLimit,
            SolveStatus::Failed => ExpertStatus::Failed,
        };
        let cost = if sol.cost.is_finite() {
            sol.cost as f32
        } else {
            f32::MAX
        };
        ExpertResponse::new(
            req.request_id,
            self.id,
            status,
            [sol.action[0] as f32, sol.action[1] as f32],
            cost,
            sol.solve_us.min(u32::MAX as u64) as u32,
            sol.iterations as u32,
        )
    }
}

/// How the process waits for requests.
#[derive(Clone, Debug)]
pub struct ServeOptions {
    /// Expert id; `None` claims the lowest free one.
    pub id: Option<u32>,
    /// Polling period for clients that send without notifying.
    pub poll: Duration,
    /// After a request, keep polling this long before sleeping again: an actor's next request
    /// usually follows within one environment step, and spinning avoids a wake-up latency.
    pub spin: Duration,
}

impl Default for ServeOptions {
    fn default() -> Self {
        Self {
            id: None,
            poll: Duration::from_millis(1),
            spin: Duration::from_micros(500),
        }
    }
}

/// Why an expert could not serve (or stopped serving).
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The MPC parameters do not validate (the message names the parameter).
    #[error("{0}")]
    Params(String),
    /// The expert's iceoryx2 node could not be created in the run's namespace.
    #[error(transparent)]
    Namespace(#[from] NamespaceError),
    /// No expert id could be claimed: the id asked for (`--id`) is served already or was
    /// claimed by another expert at the same moment, every id of the run is taken, or an
    /// id's service, server or wake-up event could not be opened.
    #[error(transparent)]
    Claim(#[from] ClaimError),
    /// The control-service subscriber that watches for the run's end could not be created,
    /// or receiving a request failed (a failed response send is only logged).
    #[error(transparent)]
    Port(#[from] PortError),
    /// The iceoryx2 WaitSet the expert sleeps on could not be created, attached to its
    /// wake-up event or poll interval, or failed while waiting.
    #[error("expert WaitSet: {what}: {reason}")]
    WaitSet {
        /// The step that failed (`"creating it"`, `"waiting for requests"`, ...).
        what: &'static str,
        /// iceoryx2's error, as text.
        reason: String,
    },
}

fn waitset_err<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> ServeError {
    move |e| ServeError::WaitSet {
        what,
        reason: format!("{e:?}"),
    }
}

/// Serves requests until SIGINT/SIGTERM or the end of the run. Returns the number of requests
/// answered.
pub fn serve(ns: &RunNamespace, params: MpcParams, opts: &ServeOptions) -> Result<u64, ServeError> {
    params.validate().map_err(ServeError::Params)?;
    let node = ns.node("mpc-expert")?;
    let server = ExpertServer::claim(ns, &node, opts.id)?;
    let id = server.id();
    let mut core = ExpertCore::new(id, params).map_err(ServeError::Params)?;
    let mut run = RunWatch::new(ns, &node)?;
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(waitset_err("creating it"))?;
    let _wake = waitset
        .attach_notification(server.wake_event())
        .map_err(waitset_err("attaching the wake-up event"))?;
    let _tick = waitset
        .attach_interval(opts.poll)
        .map_err(waitset_err("attaching the poll interval"))?;
    tracing::info!(
        id,
        run = ns.prefix(),
        service = RunNamespace::expert_service_name(id),
        "expert serving"
    );
    let mut answered = 0u64;
    let mut failure: Option<PortError> = None;
    loop {
        let result = waitset.wait_and_process_once(|_| {
            server.clear_wake();
            // Spin only after an answer: an idle expert woken by the poll interval that spun
            // each time took half a core doing nothing (0.47 cores measured on 2 cores).
            let mut last_answer: Option<Instant> = None;
            loop {
                match server.receive() {
                    Ok(Some(request)) => {
                        let response = core.handle(request.payload());
                        if let Err(e) = request.send_copy(response) {
                            tracing::warn!(error = ?e, "could not send a response (client gone?)");
                        }
                        answered += 1;
                        last_answer = Some(Instant::now());
                    }
                    // Yield rather than spin: on a machine with fewer cores than busy
                    // processes a pure spin holds the core the client needs to send.
                    Ok(None) if last_answer.is_some_and(|t| t.elapsed() < opts.spin) => {
                        std::thread::yield_now()
                    }
                    Ok(None) => break,
                    Err(e) => {
                        failure = Some(e);
                        return CallbackProgression::Stop;
                    }
                }
            }
            CallbackProgression::Continue
        });
        if let Some(e) = failure.take() {
            return Err(e.into());
        }
        match result {
            Ok(woke) if shm_types::wake_asks_to_stop(woke) => break,
            Ok(WaitSetRunResult::StopRequest) => break,
            // Events handled, or another signal cut the wait short (SIGCONT after a SIGSTOP):
            // serve on. (An expert that stopped on one left its run without an expert.)
            Ok(_) => {}
            Err(e) => return Err(waitset_err("waiting for requests")(e)),
        }
        if let Some(why) = run.ended() {
            tracing::info!(id, "run {} is over ({why}): stopping", ns.prefix());
            break;
        }
    }
    tracing::info!(id, answered, "expert stopped");
    Ok(answered)
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_types::{ExpertObstacle, ExpertWorld};

    use crate::expert_world::static_world;

    fn request(id: u64, actor: u32, state: [f32; 3], goal: [f32; 2]) -> ExpertRequest {
        ExpertRequest::new(id, actor, static_world(), state, goal)
    }

    #[test]
    fn malformed_requests_are_rejected_not_fatal() {
        let mut core = ExpertCore::new(3, MpcParams::default()).unwrap();
        let bad_state = request(1, 0, [f32::NAN, 0.0, 0.0], [1.0, 1.0]);
        let r = core.handle(&bad_state);
        assert_eq!(r.expert_status(), Some(ExpertStatus::Rejected));
        assert_eq!((r.request_id, r.expert_id, r.action), (1, 3, [0.0, 0.0]));
        let outside = request(2, 0, [0.0, 0.0, 0.0], [9.0, 0.0]);
        assert_eq!(
            core.handle(&outside).expert_status(),
            Some(ExpertStatus::Rejected)
        );
        let mut neg = request(3, 0, [0.0, 0.0, 0.0], [1.0, 0.0]);
        neg.set_obstacles(&[ExpertObstacle::disc(0.5, 0.0, -1.0, 0.0, 0.0)]);
        assert_eq!(
            core.handle(&neg).expert_status(),
            Some(ExpertStatus::Rejected)
        );
    }

    #[test]
    fn warm_start_is_kept_per_actor_and_reset_on_request() {
        let mut core = ExpertCore::new(0, MpcParams::default()).unwrap();
        let req = |id: u64, actor: u32, reset: u8| {
            let mut r = request(id, actor, [-1.0, 0.0, 0.0], [1.5, 0.5]);
            r.reset_warm_start = reset;
            r
        };
        // Cold starts converge (many iterations); a warm start runs the fixed RTI count.
        let cold = core.handle(&req(1, 7, 1));
        assert_eq!(cold.expert_status(), Some(ExpertStatus::Solved));
        let warm = core.handle(&req(2, 7, 0));
        assert_eq!(warm.iterations as usize, core.params().rti_iterations);
        let other_actor = core.handle(&req(3, 8, 0));
        assert!(
            other_actor.iterations as usize > core.params().rti_iterations
                || other_actor.iterations == cold.iterations
        );
        let reset = core.handle(&req(4, 7, 1));
        assert_eq!(reset.iterations, cold.iterations);
        assert!(reset.action.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn each_request_is_planned_in_its_own_world() {
        let mut core = ExpertCore::new(0, MpcParams::default()).unwrap();
        // Far goal straight ahead: a cold start drives at the world's speed limit.
        let ahead = |id: u64, actor: u32, world: ExpertWorld| {
            let mut r = ExpertRequest::new(id, actor, world, [-3.0, 0.0, 0.0], [3.5, 0.0]);
            r.reset_warm_start = 1;
            r
        };
        let fast = ExpertWorld {
            arena_x_m: [-5.0, 5.0],
            arena_y_m: [-4.5, 4.5],
            robot_radius_m: 0.25,
            max_linear_mps: 0.9,
            ..static_world()
        };
        // The static world's arena ends at 3 m: the same goal is outside it.
        let r = core.handle(&ahead(1, 0, static_world()));
        assert_eq!(r.expert_status(), Some(ExpertStatus::Rejected));
        let r = core.handle(&ahead(2, 0, fast));
        assert_eq!(r.expert_status(), Some(ExpertStatus::Solved));
        assert!(
            r.action[0] > 0.55 && r.action[0] <= 0.9 + 1e-6,
            "{:?}",
            r.action
        );
        let slow = ExpertWorld {
            max_linear_mps: 0.3,
            ..fast
        };
        let r = core.handle(&ahead(3, 1, slow));
        assert!(
            r.action[0] > 0.2 && r.action[0] <= 0.3 + 1e-6,
            "{:?}",
            r.action
        );
        // A warm start from another world is not used: same actor, next request, new world.
        let mut next = ahead(4, 1, fast);
        next.reset_warm_start = 0;
        assert!(core.handle(&next).iterations as usize > core.params().rti_iterations);
        let broken = ExpertWorld {
            control_period_s: f64::NAN,
            ..fast
        };
        assert_eq!(
            core.handle(&ahead(5, 1, broken)).expert_status(),
            Some(ExpertStatus::Rejected)
        );
    }
}
