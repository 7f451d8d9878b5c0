//! Every payload through real iceoryx2 services: inside one process, and from a second real
//! process (this test binary re-executed as the peer) under a unique run prefix. The run's
//! files are removed afterwards by a guard, also when an assertion fails.

use std::process::Command;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use shm_types::cleanup::{RunFilesGuard, leftover_files};
use shm_types::policy::ActorLayout;
use shm_types::*;

const PEER_ENV: &str = "MPCNAV_TEST_PEER_PREFIX";
const DEADLINE: Duration = Duration::from_secs(20);

/// One value of every pub-sub payload, deterministic so the peer and the test agree.
struct Samples {
    transition: Transition,
    status: LearnerStatus,
    episode: EpisodeSummary,
    control: ControlMessage,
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
        control: ControlMessage::new(1, ControlCommand::Stop),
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

/// Subscribers for every pub-sub payload, created before anything is sent.
struct Receivers {
    transitions: iceoryx2::port::subscriber::Subscriber<ipc::Service, Transition, ()>,
    status: iceoryx2::port::subscriber::Subscriber<ipc::Service, LearnerStatus, ()>,
    episodes: iceoryx2::port::subscriber::Subscriber<ipc::Service, EpisodeSummary, ()>,
    control: iceoryx2::port::subscriber::Subscriber<ipc::Service, ControlMessage, ()>,
    weights: iceoryx2::port::subscriber::Subscriber<ipc::Service, [f32], WeightsHeader>,
}

fn receivers(ns: &RunNamespace, node: &Node<ipc::Service>) -> Receivers {
    Receivers {
        transitions: ns
            .transitions(node)
            .unwrap()
            .subscriber_builder()
            .create()
            .unwrap(),
        status: ns
            .learner_status(node)
            .unwrap()
            .subscriber_builder()
            .create()
            .unwrap(),
        episodes: ns
            .episodes(node)
            .unwrap()
            .subscriber_builder()
            .create()
            .unwrap(),
        control: ns
            .control(node)
            .unwrap()
            .subscriber_builder()
            .create()
            .unwrap(),
        weights: ns
            .weights(node)
            .unwrap()
            .subscriber_builder()
            .create()
            .unwrap(),
    }
}

/// Publishers of every pub-sub payload. A subscriber reads samples out of the publisher's data
/// segment, so publishers must outlive the reception of what they sent.
type Publishers = (
    iceoryx2::port::publisher::Publisher<ipc::Service, Transition, ()>,
    iceoryx2::port::publisher::Publisher<ipc::Service, LearnerStatus, ()>,
    iceoryx2::port::publisher::Publisher<ipc::Service, EpisodeSummary, ()>,
    iceoryx2::port::publisher::Publisher<ipc::Service, ControlMessage, ()>,
    iceoryx2::port::publisher::Publisher<ipc::Service, [f32], WeightsHeader>,
);

/// Publishes one sample of every pub-sub payload.
fn publish_all(ns: &RunNamespace, node: &Node<ipc::Service>, s: &Samples) -> Publishers {
    let send = |n: usize| assert!(n >= 1, "no subscriber received the sample");
    let p1 = ns
        .transitions(node)
        .unwrap()
        .publisher_builder()
        .create()
        .unwrap();
    send(p1.send_copy(s.transition).unwrap());
    let p2 = ns
        .learner_status(node)
        .unwrap()
        .publisher_builder()
        .create()
        .unwrap();
    send(p2.send_copy(s.status).unwrap());
    let p3 = ns
        .episodes(node)
        .unwrap()
        .publisher_builder()
        .create()
        .unwrap();
    send(p3.send_copy(s.episode).unwrap());
    let p4 = ns
        .control(node)
        .unwrap()
        .publisher_builder()
        .create()
        .unwrap();
    send(p4.send_copy(s.control).unwrap());
    let p5 = ns
        .weights(node)
        .unwrap()
        .publisher_builder()
        .initial_max_slice_len(weights_slice_len())
        .create()
        .unwrap();
    let mut sample = p5.loan_slice_uninit(s.weights.len()).unwrap();
    *sample.user_header_mut() = s.weights_header;
    send(sample.write_from_slice(&s.weights).send().unwrap());
    (p1, p2, p3, p4, p5)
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

fn check_received(r: &Receivers, s: &Samples) {
    let t = receive_within(
        || r.transitions.receive().unwrap().map(|x| *x),
        "transition",
    );
    assert_eq!(t, s.transition);
    assert_eq!(t.action_source(), Some(ActionSource::Mpc));
    assert!(t.is_truncated() && !t.is_terminal());
    let st = receive_within(|| r.status.receive().unwrap().map(|x| *x), "status");
    assert_eq!(st, s.status);
    let e = receive_within(|| r.episodes.receive().unwrap().map(|x| *x), "episode");
    assert_eq!(e, s.episode);
    assert_eq!(e.episode_end(), Some(EpisodeEnd::Collision));
    let c = receive_within(|| r.control.receive().unwrap().map(|x| *x), "control");
    assert_eq!(c.control_command(), Some(ControlCommand::Stop));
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
    let server = ns
        .expert(node, 0)
        .unwrap()
        .server_builder()
        .create()
        .unwrap();
    let request = receive_within(|| server.receive().unwrap(), "expert request");
    request.send_copy(answer(request.payload())).unwrap();
    // Keep the server alive until the client has read the response.
    std::thread::sleep(Duration::from_millis(300));
}

fn ask_one(ns: &RunNamespace, node: &Node<ipc::Service>, s: &Samples) {
    let client = ns
        .expert(node, 0)
        .unwrap()
        .client_builder()
        .create()
        .unwrap();
    let start = Instant::now();
    // The server may not be up yet: resend until one is connected.
    let pending = loop {
        let pending = client.send_copy(s.request).unwrap();
        if pending.number_of_server_connections() > 0 {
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
        let r = receivers(ns, &node);
        let _publishers = publish_all(ns, &node, &s);
        check_received(&r, &s);
        let server = ns
            .expert(&node, 0)
            .unwrap()
            .server_builder()
            .create()
            .unwrap();
        let client = ns
            .expert(&node, 0)
            .unwrap()
            .client_builder()
            .create()
            .unwrap();
        let pending = client.send_copy(s.request).unwrap();
        assert_eq!(pending.number_of_server_connections(), 1);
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
        let r = receivers(&ns, &node);
        let mut peer = Command::new(std::env::current_exe().unwrap())
            .args(["--exact", "peer_process", "--ignored", "--nocapture"])
            .env(PEER_ENV, ns.prefix())
            .spawn()
            .expect("spawn the peer process");
        check_received(&r, &s);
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
    let _publishers = publish_all(&ns, &node, &samples());
    serve_one(&ns, &node);
}
