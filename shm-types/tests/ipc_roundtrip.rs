//! Every payload through real iceoryx2 services: inside one process, and from a second real
//! process (this test binary re-executed as the peer) under a unique run prefix. The run's
//! files are removed afterwards by a guard, also when an assertion fails.

use std::process::Command;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use shm_types::cleanup::{RunFilesGuard, leftover_files};
use shm_types::endpoints::*;
use shm_types::policy::ActorLayout;
use shm_types::*;

const PEER_ENV: &str = "MPCNAV_TEST_PEER_PREFIX";
const DEADLINE: Duration = Duration::from_secs(20);

/// One value of every pub-sub payload, deterministic so the peer and the test agree.
struct Samples {
    transition: Transition,
    status: LearnerStatus,
    episode: EpisodeSummary,
    weights_header: WeightsHeader,
    weights: Vec<f32>,
    request: ExpertRequest,
}

fn samples() -> Samples {
    let observation = std::array::from_fn(|i| i as f32 * 0.01);
    let next_observation = std::array::from_fn(|i| 1.0 - i as f32 * 0.01);
    let transition = Transition::new(
        3,
        17,
        42,
        observation,
        [0.5, -0.25],
        100.0,
        next_observation,
        false,
        true,
        ActionSource::Mpc,
        9,
    );
    let mut status = LearnerStatus::default();
    status.published_unix_ns = 1_700_000_000_000_000_000;
    status.updates = 1234;
    status.transitions_accepted = 1300;
    status.transitions_rejected = 2;
    status.transitions_allowed = 1500;
    status.buffer_len = 1300;
    status.policy_version = 5;
    status.updates_per_s = 250.5;
    status.alpha = 0.2;
    status.critic_loss = 1.5;
    status.actor_loss = -3.0;
    let mut episode = EpisodeSummary::new(
        1,
        8,
        ActionSource::Policy,
        EpisodeEnd::Collision,
        321,
        2,
        100.0,
        5000,
        4,
    );
    episode.expert_latency_p50_us = 612.0;
    let layout = ActorLayout::v1();
    let weights: Vec<f32> = (0..layout.param_count())
        .map(|i| (i % 1000) as f32 * 1e-3)
        .collect();
    let mut request = ExpertRequest::new(
        77,
        1,
        ExpertWorld {
            arena_x_m: [-4.0, 4.5],
            arena_y_m: [-3.0, 3.0],
            robot_radius_m: 0.22,
            max_linear_mps: 0.8,
            max_angular_radps: 1.2,
            control_period_s: 0.1,
        },
        [0.1, -0.2, 0.3],
        [2.0, 2.5],
    );
    request.set_obstacles(&[
        ExpertObstacle::disc(1.0, 0.0, 0.3, 0.1, -0.1),
        ExpertObstacle {
            half_x_m: 1.3,
            half_y_m: 0.08,
            angle_rad: 0.5,
            omega_radps: -0.2,
            ..ExpertObstacle::disc(-1.0, 2.0, 0.0, 0.0, 0.3)
        },
    ]);
    request.set_policy_action([0.2, 0.1]);
    Samples {
        transition,
        status,
        episode,
        weights_header: WeightsHeader::new(5, 5000, &layout),
        weights,
        request,
    }
}

/// What a server answers to `request`: a pure function of it, so the client can check it.
fn answer(request: &ExpertRequest) -> ExpertResponse {
    ExpertResponse::new(
        request.request_id,
        0,
        ExpertStatus::Solved,
        [request.goal_m[0] * 0.1, request.goal_m[1] * 0.1],
        request.obstacles().len() as f32,
        500,
        3,
    )
}

/// A receiver for every pub-sub payload (the typed endpoints), created before anything is sent.
struct Receivers {
    transitions: TransitionReceiver,
    status: StatusReceiver,
    episodes: EpisodeReceiver,
    control: ControlReceiver,
    weights: WeightsReceiver,
}

fn receivers(ns: &RunNamespace, node: &Node<ipc::Service>) -> Receivers {
    Receivers {
        transitions: TransitionReceiver::open(ns, node).unwrap(),
        status: StatusReceiver::open(ns, node).unwrap(),
        episodes: EpisodeReceiver::open(ns, node).unwrap(),
        control: ControlReceiver::open(ns, node).unwrap(),
        weights: WeightsReceiver::open(ns, node).unwrap(),
    }
}

/// The senders of every pub-sub payload. A subscriber reads samples out of the publisher's data
/// segment, so senders must outlive the reception of what they sent.
type Senders = (
    TransitionSender,
    StatusPublisher,
    EpisodePublisher,
    ControlPublisher,
    WeightsPublisher,
);

/// Sends one sample of every pub-sub payload.
fn publish_all(ns: &RunNamespace, node: &Node<ipc::Service>, s: &Samples) -> Senders {
    let transitions = TransitionSender::open(ns, node).unwrap();
    let reached = transitions.send(s.transition).unwrap();
    assert!(reached >= 1, "no subscriber received the transition");
    transitions.wake();
    let status = StatusPublisher::open(ns, node).unwrap();
    status.publish(&s.status).unwrap();
    let episodes = EpisodePublisher::open(ns, node).unwrap();
    episodes.send(s.episode).unwrap();
    let mut control = ControlPublisher::open(ns, node).unwrap();
    control.send(ControlCommand::Stop).unwrap();
    let weights = WeightsPublisher::open(ns, node).unwrap();
    let h = s.weights_header;
    weights.publish(h.version, h.updates, &s.weights).unwrap();
    (transitions, status, episodes, control, weights)
}

fn receive_within<T>(mut poll: impl FnMut() -> Option<T>, what: &str) -> T {
    let start = Instant::now();
    loop {
        if let Some(v) = poll() {
            return v;
        }
        assert!(start.elapsed() < DEADLINE, "no {what} within {DEADLINE:?}");
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn check_received(r: &mut Receivers, s: &Samples) {
    let t = receive_within(
        || r.transitions.receive().unwrap().map(|x| *x),
        "transition",
    );
    assert_eq!(t, s.transition);
    assert_eq!(t.action_source(), Some(ActionSource::Mpc));
    assert!(t.is_truncated() && !t.is_terminal());
    let st = receive_within(|| r.status.receive().unwrap(), "status");
    assert_eq!(st, s.status);
    let e = receive_within(|| r.episodes.receive().unwrap(), "episode");
    assert_eq!(e, s.episode);
    assert_eq!(e.episode_end(), Some(EpisodeEnd::Collision));
    let c = receive_within(
        || Some(r.control.receive().unwrap()).filter(|c| c.stop),
        "control",
    );
    assert_eq!((c.checkpoint, c.unknown.len()), (false, 0));
    // The same message again (history to a late subscriber) is not a second command.
    assert_eq!(r.control.receive().unwrap(), ControlCommands::default());
    let (header, weights) = receive_within(
        || {
            r.weights
                .receive()
                .unwrap()
                .map(|x| (*x.user_header(), x.payload().to_vec()))
        },
        "weights",
    );
    assert_eq!(header, s.weights_header);
    assert_eq!(weights, s.weights);
}

/// Serves one expert request with [`answer`]; returns once it has answered.
fn serve_one(ns: &RunNamespace, node: &Node<ipc::Service>) {
    let server = ExpertServer::claim(ns, node, Some(0)).unwrap();
    let request = receive_within(|| server.receive().unwrap(), "expert request");
    request.send_copy(answer(request.payload())).unwrap();
    // Keep the server alive until the client has read the response.
    std::thread::sleep(Duration::from_millis(300));
}

fn ask_one(ns: &RunNamespace, node: &Node<ipc::Service>, s: &Samples) {
    let client = ExpertClient::open(ns, node, 0).unwrap();
    let start = Instant::now();
    // The server may not be up yet: resend until one is connected.
    let pending = loop {
        if let Some(pending) = client.send(&s.request).unwrap() {
            break pending;
        }
        assert!(start.elapsed() < DEADLINE, "no expert server appeared");
        std::thread::sleep(Duration::from_millis(5));
    };
    let response = receive_within(|| pending.receive().unwrap().map(|r| *r), "expert response");
    assert_eq!(response, answer(&s.request));
    assert_eq!(response.expert_status(), Some(ExpertStatus::Solved));
}

#[test]
fn every_payload_round_trips_inside_one_process() {
    let guard = RunFilesGuard::new(RunNamespace::unique("rt1"));
    let ns = &guard.namespace().clone();
    let s = samples();
    {
        let node = ns.node("roundtrip").unwrap();
        let mut r = receivers(ns, &node);
        let _senders = publish_all(ns, &node, &s);
        check_received(&mut r, &s);
        let server = ExpertServer::claim(ns, &node, None).unwrap();
        assert_eq!(server.id(), 0);
        // A second expert asking for the same id is refused; one asking for any gets the next.
        assert!(matches!(
            ExpertServer::claim(ns, &node, Some(0)),
            Err(ClaimError::Taken { id: 0, .. })
        ));
        let client = ExpertClient::open(ns, &node, 0).unwrap();
        let pending = client
            .send(&s.request)
            .unwrap()
            .expect("a server is connected");
        let request = receive_within(|| server.receive().unwrap(), "request");
        assert_eq!(*request.payload(), s.request);
        request.send_copy(answer(request.payload())).unwrap();
        let response = receive_within(|| pending.receive().unwrap().map(|r| *r), "response");
        assert_eq!(response, answer(&s.request));
        assert_eq!(ns.expert_ids(), vec![0]);
    }
    drop(guard);
    let left = leftover_files(ns.prefix(), &ns.root_dir());
    assert!(left.is_empty(), "files left behind: {left:?}");
}

#[test]
fn every_payload_round_trips_between_two_processes() {
    let guard = RunFilesGuard::new(RunNamespace::unique("rt2"));
    let ns = guard.namespace().clone();
    let s = samples();
    {
        let node = ns.node("roundtrip-parent").unwrap();
        let mut r = receivers(&ns, &node);
        let mut peer = Command::new(std::env::current_exe().unwrap())
            .args(["--exact", "peer_process", "--ignored", "--nocapture"])
            .env(PEER_ENV, ns.prefix())
            .spawn()
            .expect("spawn the peer process");
        check_received(&mut r, &s);
        ask_one(&ns, &node, &s);
        let status = peer.wait().unwrap();
        assert!(status.success(), "peer failed: {status}");
    }
    drop(guard);
    let left = leftover_files(ns.prefix(), &ns.root_dir());
    assert!(left.is_empty(), "files left behind: {left:?}");
}

/// The second process of the test above; does nothing unless started by it.
#[test]
#[ignore = "run by every_payload_round_trips_between_two_processes as its peer"]
fn peer_process() {
    let Ok(prefix) = std::env::var(PEER_ENV) else {
        return;
    };
    let ns = RunNamespace::new(&prefix).unwrap();
    let node = ns.node("roundtrip-peer").unwrap();
    let _senders = publish_all(&ns, &node, &samples());
    serve_one(&ns, &node);
}
