//! The link over loopback: transitions/s from an actor host's shared memory into a learner
//! host's, and how long a weights version of the 256x256 policy takes the other way.
//!
//! Both gateways run in this process, each on its own run prefix, joined over
//! tcp/127.0.0.1 exactly as `launcher --listen` / `--join` join them; a producer publishes
//! transitions into the actor host's run, a consumer counts them out of the learner host's.
//! `BENCH_TRANSITIONS` (default 200000) and `BENCH_WEIGHTS` (default 200) set the sizes.
//!
//! `cargo bench -p gateway --bench loopback`

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use gateway::LinkConfig;
use gateway::actor_host::{JoinOptions, join};
use gateway::learner_host::{ListenOptions, serve};
use shm_types::endpoints::{
    ControlPublisher, TransitionReceiver, TransitionSender, WeightsPublisher, WeightsReceiver,
};
use shm_types::policy::ActorLayout;
use shm_types::{ActionSource, ControlCommand, OBS_DIM, RunNamespace, Transition};

fn env(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() {
    let transitions = env("BENCH_TRANSITIONS", 200_000);
    let weight_versions = env("BENCH_WEIGHTS", 200);
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let scratch = std::env::temp_dir().join(format!("mpcnav-bench-link-{}", std::process::id()));
    std::fs::create_dir_all(&scratch).expect("scratch dir");
    let learner_ns = RunNamespace::unique("benchL");
    let actor_ns = RunNamespace::unique("benchA");

    let listen = ListenOptions {
        run: learner_ns.prefix().to_string(),
        link: LinkConfig::new(&endpoint, None).expect("endpoint"),
        run_dir: scratch.clone(),
        local_actors: 0,
        max_actors: 1,
        actor_config: String::new(),
        expert_config: String::new(),
    };
    let listener = std::thread::spawn(move || serve(listen).expect("learner-host gateway"));
    let joiner_opts = JoinOptions {
        run: actor_ns.prefix().to_string(),
        link: LinkConfig::new(&endpoint, None).expect("endpoint"),
        run_dir: scratch.clone(),
        actors: 1,
        host_token: 1,
        host_name: "bench".into(),
        expect_run: None,
    };
    let joiner = std::thread::spawn(move || join(joiner_opts).expect("actor-host gateway"));
    // The welcome file says the join went through.
    let deadline = Instant::now() + Duration::from_secs(30);
    while !scratch.join(gateway::actor_host::JOINED_FILE).exists() {
        assert!(Instant::now() < deadline, "the gateways did not join");
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(200));

    // Consumer: the learner host's side of the transitions.
    let learner_node = learner_ns.node("bench-learner").expect("node");
    let receiver = TransitionReceiver::open(&learner_ns, &learner_node).expect("receiver");
    let done = Arc::new(AtomicBool::new(false));
    // The producer keeps at most this many transitions in flight, as the learner's allowance
    // keeps real actors: the bench measures what the link sustains without losing any.
    const IN_FLIGHT: usize = 2048;
    let received_count = Arc::new(AtomicUsize::new(0));
    let producer = {
        let ns = actor_ns.clone();
        let done = done.clone();
        let received_count = received_count.clone();
        std::thread::spawn(move || {
            let node = ns.node("bench-actor").expect("node");
            let sender = TransitionSender::open(&ns, &node).expect("sender");
            let obs = [0.5; OBS_DIM];
            for i in 0..transitions {
                let t = Transition::new(
                    0,
                    (i / 500) as u64,
                    (i % 500) as u32,
                    obs,
                    [0.1, -0.1],
                    0.0,
                    obs,
                    false,
                    false,
                    ActionSource::Policy,
                    0,
                );
                while i >= received_count.load(Ordering::Relaxed) + IN_FLIGHT {
                    if done.load(Ordering::Relaxed) {
                        return;
                    }
                    std::thread::sleep(Duration::from_micros(50));
                }
                sender.send(t).expect("send");
                if i % 64 == 63 {
                    sender.wake();
                }
            }
        })
    };
    let start = Instant::now();
    let mut received = 0usize;
    let mut first_at = None;
    let deadline = Instant::now() + Duration::from_secs(120);
    while received < transitions && Instant::now() < deadline {
        match receiver.receive() {
            Ok(Some(_)) => {
                first_at.get_or_insert_with(Instant::now);
                received += 1;
                received_count.store(received, Ordering::Relaxed);
            }
            _ => std::thread::sleep(Duration::from_micros(100)),
        }
    }
    let elapsed = first_at.map_or(start.elapsed(), |t| t.elapsed());
    done.store(true, Ordering::Relaxed);
    producer.join().expect("producer");
    println!(
        "transitions: {received} of {transitions} over the link in {:.2} s: {:.0}/s (first to last)",
        elapsed.as_secs_f64(),
        received as f64 / elapsed.as_secs_f64()
    );

    // Weights: learner host -> actor host, one version at a time, timed end to end.
    let layout = ActorLayout::v1();
    let params: Vec<f32> = (0..layout.param_count()).map(|i| i as f32 * 1e-6).collect();
    let weights_tx = WeightsPublisher::open(&learner_ns, &learner_node).expect("weights publisher");
    let actor_node = actor_ns.node("bench-policy").expect("node");
    let weights_rx = WeightsReceiver::open(&actor_ns, &actor_node).expect("weights receiver");
    let mut latencies = Vec::with_capacity(weight_versions);
    for version in 1..=weight_versions as u64 {
        let sent = Instant::now();
        weights_tx
            .publish(version, version, &params)
            .expect("publish weights");
        let deadline = sent + Duration::from_secs(5);
        loop {
            if let Ok(Some(sample)) = weights_rx.receive()
                && sample.user_header().version == version
            {
                latencies.push(sent.elapsed());
                break;
            }
            assert!(
                Instant::now() < deadline,
                "weights version {version} never arrived"
            );
            std::thread::sleep(Duration::from_micros(50));
        }
    }
    latencies.sort();
    let pct = |p: f64| latencies[((latencies.len() - 1) as f64 * p) as usize].as_secs_f64() * 1e3;
    println!(
        "weights ({} f32, {} KiB): {} versions, latency p50 {:.2} ms, p90 {:.2} ms, max {:.2} ms",
        layout.param_count(),
        layout.param_count() * 4 / 1024,
        latencies.len(),
        pct(0.5),
        pct(0.9),
        pct(1.0)
    );

    let mut control = ControlPublisher::open(&learner_ns, &learner_node).expect("control");
    control.send(ControlCommand::Stop).expect("stop");
    let listened = listener.join().expect("listener");
    let joined = joiner.join().expect("joiner");
    println!(
        "gateways: {} batches taken, {} repeats; {} sent, {} resends",
        listened.batches, listened.repeats, joined.batches_sent, joined.resends
    );
    drop((receiver, weights_tx, weights_rx, control));
    let _ = learner_ns.remove_files();
    let _ = actor_ns.remove_files();
    let _ = std::fs::remove_dir_all(&scratch);
}
