//! The learner host's gateway: it answers join requests, publishes every actor host's
//! transitions and episodes into the local run as if those actors were local, and sends the
//! learner's status and weights, and the end of the run, to every actor host.
//!
//! Each remote actor gets its own transition port here (a mirror), so the learner's fair share
//! of its allowance (connected publishers + 1) counts remote actors exactly as local ones: the
//! rate limiter spans hosts without a line of it knowing about hosts. The learner is never
//! blocked by an actor host: nothing here waits for one.

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use shm_types::RunNamespace;
use shm_types::endpoints::{
    ControlReceiver, EpisodePublisher, StatusReceiver, TransitionSender, WeightsReceiver,
};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

use iceoryx2::prelude::{Node, ipc};

use crate::handshake::{Answer, JoinedHost, Roster};
use crate::link::{HEARTBEAT_EVERY, JOIN_KEY, Keys, LinkConfig};
use crate::wire::{Ack, Batch, encode_status, encode_weights};
use crate::{Error, zenoh_err};

/// What the learner host's gateway needs.
#[derive(Debug, Clone)]
pub struct ListenOptions {
    /// The local run's prefix.
    pub run: String,
    pub link: LinkConfig,
    /// The run's directory (the gateway keeps Zenoh's password dictionary there).
    pub run_dir: PathBuf,
    /// Actors of the learner host itself (ids `0..local_actors`).
    pub local_actors: u32,
    /// The learner's `max_actors`: remote actors get ids below it.
    pub max_actors: u32,
    /// The run's actor and expert configs, sent to every joining host verbatim.
    pub actor_config: String,
    pub expert_config: String,
}

/// The admitted hosts, in the run directory (see [`Roster`]).
pub const ROSTER_FILE: &str = "actor-hosts.toml";

/// How often the loop looks at shared memory when the link is quiet.
const TICK: Duration = Duration::from_millis(1);

/// Where one host's stream stands: the gateway epoch it comes from and the next batch wanted.
#[derive(Debug, Clone, Copy)]
struct Stream {
    epoch: u64,
    next_seq: u64,
}

/// Counts for the log line at the end.
#[derive(Debug, Default)]
pub struct ListenReport {
    pub batches: u64,
    pub transitions: u64,
    pub episodes: u64,
    /// Batches sent again by a host and taken once (after a dropped link).
    pub repeats: u64,
    /// Transitions a host sent for actor ids that are not its own.
    pub foreign: u64,
    /// Batches under a host id nobody was given.
    pub strangers: u64,
}

/// Runs until the launcher stops the run (Stop on `control`) or a signal arrives.
pub fn serve(options: ListenOptions) -> Result<ListenReport, Error> {
    let ns = RunNamespace::new(&options.run)?;
    let node = ns.node("gateway")?;
    let status_rx = StatusReceiver::open(&ns, &node)?;
    let weights_rx = WeightsReceiver::open(&ns, &node)?;
    let control_rx = ControlReceiver::open(&ns, &node)?;
    let mut intake = Intake {
        ns: &ns,
        node: &node,
        episodes_tx: EpisodePublisher::open(&ns, &node)?,
        mirrors: HashMap::new(),
        streams: HashMap::new(),
        report: ListenReport::default(),
    };

    let session = options.link.listen(&options.run_dir)?;
    let keys = Keys::new(&options.run);
    let joins = session
        .declare_queryable(JOIN_KEY)
        .wait()
        .map_err(zenoh_err("declare the join queryable"))?;
    let batches = session
        .declare_subscriber(keys.all_batches())
        .wait()
        .map_err(zenoh_err("subscribe to the actor hosts' batches"))?;
    let status_tx = session
        .declare_publisher(keys.status())
        .wait()
        .map_err(zenoh_err("declare the status publisher"))?;
    // Weights block rather than drop: an actor host must get every version it is sent.
    let weights_tx = session
        .declare_publisher(keys.weights())
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(zenoh_err("declare the weights publisher"))?;
    tracing::info!(endpoint = %options.link.endpoint, run = %options.run, "listening for actor hosts");

    let mut roster = Roster::new(
        &options.run,
        options.local_actors,
        options.max_actors,
        options.actor_config.clone(),
        options.expert_config.clone(),
    );
    let roster_file = options.run_dir.join(ROSTER_FILE);
    match roster.restore(&roster_file) {
        Ok(0) => {}
        Ok(n) => tracing::info!("{n} actor host(s) joined before this gateway started: taken over"),
        Err(e) => tracing::warn!("{e}; starting with no actor hosts"),
    }
    let heartbeat = session
        .declare_publisher(keys.heartbeat())
        .wait()
        .map_err(zenoh_err("declare the heartbeat publisher"))?;
    let mut beat_at = Instant::now() - HEARTBEAT_EVERY;
    let mut latest_weights: Option<Vec<u8>> = None;
    let mut last_log = Instant::now();
    loop {
        if node.wait(Duration::ZERO).is_err() {
            tracing::info!("signal: stopping");
            break;
        }
        if beat_at.elapsed() >= HEARTBEAT_EVERY {
            beat_at = Instant::now();
            let _ = heartbeat.put(Vec::<u8>::new()).wait();
        }
        while let Ok(Some(query)) = joins.try_recv() {
            let request = query.payload().map(|p| p.to_bytes().into_owned());
            let answer = roster.answer(request.as_deref().unwrap_or(&[]));
            match &answer {
                Answer::Welcome(w) => {
                    tracing::info!(
                        host = w.host_id,
                        first_actor_id = w.first_actor_id,
                        run_actors = w.run_actors,
                        "an actor host joined"
                    );
                    if let Err(e) = roster.save(&roster_file) {
                        tracing::warn!("cannot write {}: {e}", roster_file.display());
                    }
                }
                Answer::Refused(why) => tracing::warn!("refused an actor host: {why}"),
            }
            if let Err(e) = query.reply(JOIN_KEY, answer.encode()).wait() {
                tracing::warn!("cannot answer a join request: {e}");
            }
            // The newcomer needs the current policy now, not at the next broadcast.
            if let (Answer::Welcome(_), Some(bytes)) = (&answer, &latest_weights)
                && let Err(e) = weights_tx.put(bytes.clone()).wait()
            {
                tracing::warn!("cannot resend the weights: {e}");
            }
        }
        let mut next = batches.recv_timeout(TICK);
        while let Ok(Some(sample)) = next {
            if let Some((host, ack)) = intake.take(&sample, &roster)
                && let Err(e) = session.put(keys.acks(host), ack.encode()).wait()
            {
                tracing::debug!("cannot acknowledge: {e}");
            }
            next = batches.try_recv();
        }
        while let Ok(Some(status)) = status_rx.receive() {
            if let Err(e) = status_tx.put(encode_status(&status)).wait() {
                tracing::debug!("cannot forward the status: {e}");
            }
        }
        // Only the newest version matters; the sample is dropped before the next receive.
        let mut newest = None;
        while let Ok(Some(sample)) = weights_rx.receive() {
            let h = *sample.user_header();
            newest = Some(encode_weights(h.version, h.updates, sample.payload()));
        }
        if let Some(bytes) = newest {
            if let Err(e) = weights_tx.put(bytes.clone()).wait() {
                tracing::warn!("cannot forward the weights: {e}");
            }
            latest_weights = Some(bytes);
        }
        if control_rx.stop_requested() {
            tracing::info!("the run is over: telling the actor hosts");
            if let Err(e) = session.put(keys.stop(), Vec::<u8>::new()).wait() {
                tracing::warn!("cannot tell the actor hosts to stop: {e}");
            }
            break;
        }
        if last_log.elapsed() > Duration::from_secs(10) && !roster.hosts().is_empty() {
            last_log = Instant::now();
            tracing::info!(
                hosts = roster.hosts().len(),
                transitions = intake.report.transitions,
                repeats = intake.report.repeats,
                "remote actors"
            );
        }
    }
    // Let the stop message leave before the session closes.
    let _ = session.close().wait();
    Ok(intake.report)
}

/// Where the actor hosts' batches enter the local run.
struct Intake<'a> {
    ns: &'a RunNamespace,
    node: &'a Node<ipc::Service>,
    episodes_tx: EpisodePublisher,
    /// One transition port per remote actor id (see the module doc).
    mirrors: HashMap<u32, TransitionSender>,
    streams: HashMap<u32, Stream>,
    report: ListenReport,
}

impl Intake<'_> {
    /// Publishes one host's batch into the run if it is the next one of its stream; returns
    /// the host and where its stream stands now (to acknowledge), `None` for a batch to drop.
    fn take(&mut self, sample: &zenoh::sample::Sample, roster: &Roster) -> Option<(u32, Ack)> {
        let Some(host) = sample
            .key_expr()
            .as_str()
            .rsplit('/')
            .next()
            .and_then(|id| id.parse::<u32>().ok())
            .and_then(|id| roster.host(id))
        else {
            self.report.strangers += 1;
            if self.report.strangers.is_power_of_two() {
                tracing::warn!(key = %sample.key_expr(), dropped = self.report.strangers, "batches from a host that has not joined: dropped");
            }
            return None;
        };
        let batch = match Batch::decode(&sample.payload().to_bytes()) {
            Ok(batch) => batch,
            Err(e) => {
                tracing::warn!(host = host.host_id, "unreadable batch dropped: {e}");
                return None;
            }
        };
        // A stream not seen before (a host's first batch, or this gateway restarted) starts
        // where the batch is; a new epoch (the host's gateway restarted) starts at 0.
        let stream = self.streams.entry(host.host_id).or_insert(Stream {
            epoch: batch.epoch,
            next_seq: batch.seq,
        });
        if stream.epoch != batch.epoch && batch.seq == 0 {
            *stream = Stream {
                epoch: batch.epoch,
                next_seq: 0,
            };
        }
        if stream.epoch != batch.epoch {
            return None; // a straggler of an old epoch
        }
        if batch.seq < stream.next_seq {
            self.report.repeats += 1;
        } else if batch.seq == stream.next_seq {
            stream.next_seq += 1;
            self.report.batches += 1;
            self.publish(host, &batch);
        }
        // A gap (seq beyond the next one) is not taken: the host sends from the gap again.
        let stream = self.streams[&host.host_id];
        Some((
            host.host_id,
            Ack {
                epoch: stream.epoch,
                next_seq: stream.next_seq,
            },
        ))
    }

    fn publish(&mut self, host: &JoinedHost, batch: &Batch) {
        let mut last_port = None;
        for t in &batch.transitions {
            if !host.owns_actor(t.actor_id) {
                self.report.foreign += 1;
                continue;
            }
            let Some(port) = self.mirror(t.actor_id) else {
                continue;
            };
            if let Err(e) = port.send(*t) {
                tracing::warn!("cannot publish a remote transition: {e}");
            }
            last_port = Some(t.actor_id);
            self.report.transitions += 1;
        }
        // One wake-up per batch: the learner drains every port when it wakes.
        if let Some(port) = last_port.and_then(|id| self.mirrors.get(&id)) {
            port.wake();
        }
        for e in &batch.episodes {
            if host.owns_actor(e.actor_id) && self.episodes_tx.send(*e).is_ok() {
                self.report.episodes += 1;
            }
        }
    }

    fn mirror(&mut self, actor_id: u32) -> Option<&TransitionSender> {
        if !self.mirrors.contains_key(&actor_id) {
            match TransitionSender::open(self.ns, self.node) {
                Ok(port) => {
                    self.mirrors.insert(actor_id, port);
                }
                Err(e) => {
                    tracing::error!(
                        "cannot open a transition port for remote actor {actor_id}: {e}"
                    );
                    return None;
                }
            }
        }
        self.mirrors.get(&actor_id)
    }
}
