//! The learner host's gateway: it answers join requests, publishes every actor host's
//! transitions and episodes into the local run as if those actors were local, and sends the
//! learner's status and weights, and the end of the run, to every actor host.
//!
//! Each remote actor gets its own transition port here (a mirror), so the learner's fair share
//! of its allowance (connected publishers + 1) counts remote actors exactly as local ones: the
//! rate limiter spans hosts without a line of it knowing about hosts. A host whose batches stop
//! for [`SILENT_HOST`] has its ports closed, so a dead host does not keep a share of the
//! allowance; its next batch opens them again. The learner is never blocked by an actor host:
//! nothing here waits for one.

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use shm_types::RunNamespace;
use shm_types::endpoints::{
    ControlReceiver, EpisodePublisher, StatusReceiver, TransitionSender, WeightsReceiver,
};
use zenoh::Wait;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::query::{Query, Queryable};
use zenoh::sample::Sample;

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
    /// Where to listen, and the shared secret actor hosts must prove they hold.
    pub link: LinkConfig,
    /// The run's directory (the gateway keeps Zenoh's password dictionary there).
    pub run_dir: PathBuf,
    /// Actors of the learner host itself (ids `0..local_actors`).
    pub local_actors: u32,
    /// The learner's `max_actors`: remote actors get ids below it.
    pub max_actors: u32,
    /// The run's actor and expert configs, sent to every joining host verbatim.
    pub actor_config: String,
    /// The run's expert parameters: the `expert.json` the launcher wrote from the run's
    /// `[expert]` table, which an actor host writes into its run directory as `expert.json`;
    /// empty: the experts' defaults.
    pub expert_config: String,
}

/// The admitted hosts, in the run directory (see [`Roster`]).
pub const ROSTER_FILE: &str = "actor-hosts.toml";

/// How often the loop looks at shared memory when the link is quiet.
const TICK: Duration = Duration::from_millis(1);

/// No batch from a host for this long: its actors' transition ports close. A live host sends
/// within milliseconds of each new allowance (the learner grants one at least every 100 ms
/// while it updates), so only a dead host, a dead link or a learner stalled this long (a
/// checkpoint of a huge buffer) goes quiet; in the last two cases the ports open again with the
/// host's next batch.
pub const SILENT_HOST: Duration = Duration::from_secs(10);

/// Where one host's stream stands: the gateway epoch it comes from and the next batch wanted.
#[derive(Debug, Clone, Copy)]
struct Stream {
    epoch: u64,
    next_seq: u64,
}

/// Counts for the log line at the end.
#[derive(Debug, Default)]
pub struct ListenReport {
    /// Batches taken and published into the run (each once, whatever the resends).
    pub batches: u64,
    /// Remote transitions of the senders' own actors passed to their mirror ports (see
    /// `foreign` for the others).
    pub transitions: u64,
    /// Episode summaries of the senders' own actors published into the run.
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
    let mut hub = Hub::open(&options, &ns, &node)?;
    loop {
        if hub.signalled() {
            break;
        }
        hub.heartbeat();
        hub.answer_joins();
        hub.take_batches();
        hub.forward_status();
        hub.forward_weights();
        if hub.run_over() {
            break;
        }
        hub.log_progress();
    }
    Ok(hub.finish())
}

/// The learner host's gateway between the actor hosts and its local run: its ports on both
/// sides, the roster, and the state of the loop in [`serve`], one method per phase of a pass.
///
/// Field order is drop order: the Zenoh declarations go before the session, the session
/// before the shared-memory ports.
struct Hub<'a> {
    heartbeat_tx: Publisher<'static>,
    roster_file: PathBuf,
    roster: Roster,
    weights_tx: Publisher<'static>,
    status_tx: Publisher<'static>,
    batches: Subscriber<FifoChannelHandler<Sample>>,
    joins: Queryable<FifoChannelHandler<Query>>,
    keys: Keys,
    session: zenoh::Session,
    intake: Intake<'a>,
    control_rx: ControlReceiver,
    weights_rx: WeightsReceiver,
    status_rx: StatusReceiver,
    node: &'a Node<ipc::Service>,
    /// When the last heartbeat went out.
    beat_at: Instant,
    /// The newest weights version, encoded, for a host that joins between versions.
    latest_weights: Option<Vec<u8>>,
    /// When the last progress line was logged.
    last_log: Instant,
}

impl<'a> Hub<'a> {
    /// Opens the local run's ports, where the gateway stands in for the remote actors, listens
    /// on the endpoint, declares the run's keys, and takes over the hosts a previous gateway
    /// of this run admitted.
    fn open(
        options: &ListenOptions,
        ns: &'a RunNamespace,
        node: &'a Node<ipc::Service>,
    ) -> Result<Self, Error> {
        let status_rx = StatusReceiver::open(ns, node)?;
        let weights_rx = WeightsReceiver::open(ns, node)?;
        let control_rx = ControlReceiver::open(ns, node)?;
        let intake = Intake::new(ns, node)?;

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
            Ok(n) => {
                tracing::info!("{n} actor host(s) joined before this gateway started: taken over")
            }
            Err(e) => tracing::warn!("{e}; starting with no actor hosts"),
        }
        let heartbeat_tx = session
            .declare_publisher(keys.heartbeat())
            .wait()
            .map_err(zenoh_err("declare the heartbeat publisher"))?;
        Ok(Self {
            heartbeat_tx,
            roster_file,
            roster,
            weights_tx,
            status_tx,
            batches,
            joins,
            keys,
            session,
            intake,
            control_rx,
            weights_rx,
            status_rx,
            node,
            beat_at: Instant::now() - HEARTBEAT_EVERY,
            latest_weights: None,
            last_log: Instant::now(),
        })
    }

    /// Whether a signal (SIGINT or SIGTERM) asked this process to stop: then the loop ends
    /// without telling the actor hosts, whose gateways notice the silence and pause their
    /// actors.
    fn signalled(&self) -> bool {
        if self.node.wait(Duration::ZERO).is_err() {
            tracing::info!("signal: stopping");
            return true;
        }
        false
    }

    /// Every [`HEARTBEAT_EVERY`], tells the actor hosts this gateway is alive (whatever the
    /// learner does) and closes the ports of hosts silent for [`SILENT_HOST`].
    fn heartbeat(&mut self) {
        if self.beat_at.elapsed() >= HEARTBEAT_EVERY {
            self.beat_at = Instant::now();
            let _ = self.heartbeat_tx.put(Vec::<u8>::new()).wait();
            self.intake.close_silent(&self.roster, self.beat_at);
        }
    }

    /// Answers every pending join request from the roster, saves the roster after a welcome
    /// (a restarted gateway must know the host), and sends a newcomer the current weights.
    fn answer_joins(&mut self) {
        while let Ok(Some(query)) = self.joins.try_recv() {
            let request = query.payload().map(|p| p.to_bytes().into_owned());
            let answer = self.roster.answer(request.as_deref().unwrap_or(&[]));
            match &answer {
                Answer::Welcome(w) => {
                    tracing::info!(
                        host = w.host_id,
                        first_actor_id = w.first_actor_id,
                        run_actors = w.run_actors,
                        "an actor host joined"
                    );
                    if let Err(e) = self.roster.save(&self.roster_file) {
                        tracing::warn!("cannot write {}: {e}", self.roster_file.display());
                    }
                }
                Answer::Refused(why) => tracing::warn!("refused an actor host: {why}"),
            }
            if let Err(e) = query.reply(JOIN_KEY, answer.encode()).wait() {
                tracing::warn!("cannot answer a join request: {e}");
            }
            // The newcomer needs the current policy now, not at the next broadcast.
            if let (Answer::Welcome(_), Some(bytes)) = (&answer, &self.latest_weights)
                && let Err(e) = self.weights_tx.put(bytes.clone()).wait()
            {
                tracing::warn!("cannot resend the weights: {e}");
            }
        }
    }

    /// Waits up to [`TICK`] for a batch, then takes every batch that came into the run and
    /// acknowledges where the sender's stream stands. This wait is the loop's pace when the
    /// link is quiet.
    fn take_batches(&mut self) {
        let mut next = self.batches.recv_timeout(TICK);
        while let Ok(Some(sample)) = next {
            let key = sample.key_expr().as_str();
            let payload = sample.payload().to_bytes();
            if let Some((host, ack)) = self.intake.take(key, &payload, &self.roster)
                && let Err(e) = self.session.put(self.keys.acks(host), ack.encode()).wait()
            {
                tracing::debug!("cannot acknowledge: {e}");
            }
            next = self.batches.try_recv();
        }
    }

    /// Sends every status the learner published to the actor hosts, whose actors it throttles.
    fn forward_status(&self) {
        while let Ok(Some(status)) = self.status_rx.receive() {
            if let Err(e) = self.status_tx.put(encode_status(&status)).wait() {
                tracing::debug!("cannot forward the status: {e}");
            }
        }
    }

    /// Sends the newest weights version the learner published to the actor hosts, and keeps
    /// it for hosts that join later.
    fn forward_weights(&mut self) {
        // Only the newest version matters; the sample is dropped before the next receive.
        let mut newest = None;
        while let Ok(Some(sample)) = self.weights_rx.receive() {
            let h = *sample.user_header();
            newest = Some(encode_weights(h.version, h.updates, sample.payload()));
        }
        if let Some(bytes) = newest {
            if let Err(e) = self.weights_tx.put(bytes.clone()).wait() {
                tracing::warn!("cannot forward the weights: {e}");
            }
            self.latest_weights = Some(bytes);
        }
    }

    /// Whether the launcher stopped the run: then every actor host is told, so they stop too.
    fn run_over(&self) -> bool {
        if self.control_rx.stop_requested() {
            tracing::info!("the run is over: telling the actor hosts");
            if let Err(e) = self.session.put(self.keys.stop(), Vec::<u8>::new()).wait() {
                tracing::warn!("cannot tell the actor hosts to stop: {e}");
            }
            return true;
        }
        false
    }

    /// Every 10 s while any host has joined, logs the hosts and the remote traffic so far.
    fn log_progress(&mut self) {
        if self.last_log.elapsed() > Duration::from_secs(10) && !self.roster.hosts().is_empty() {
            self.last_log = Instant::now();
            tracing::info!(
                hosts = self.roster.hosts().len(),
                transitions = self.intake.report.transitions,
                repeats = self.intake.report.repeats,
                "remote actors"
            );
        }
    }

    /// Closes the Zenoh session and hands back the counts.
    fn finish(self) -> ListenReport {
        // Let the stop message leave before the session closes.
        let _ = self.session.close().wait();
        self.intake.report
    }
}

/// Where the actor hosts' batches enter the local run.
struct Intake<'a> {
    ns: &'a RunNamespace,
    node: &'a Node<ipc::Service>,
    episodes_tx: EpisodePublisher,
    /// One transition port per remote actor id (see the module doc).
    mirrors: HashMap<u32, TransitionSender>,
    streams: HashMap<u32, Stream>,
    /// When each host's latest batch came.
    heard: HashMap<u32, Instant>,
    report: ListenReport,
}

impl<'a> Intake<'a> {
    fn new(ns: &'a RunNamespace, node: &'a Node<ipc::Service>) -> Result<Self, Error> {
        Ok(Self {
            ns,
            node,
            episodes_tx: EpisodePublisher::open(ns, node)?,
            mirrors: HashMap::new(),
            streams: HashMap::new(),
            heard: HashMap::new(),
            report: ListenReport::default(),
        })
    }

    /// Publishes one host's batch (`payload`, sent under `key`) into the run if it is the next
    /// one of its stream; returns the host and where its stream stands now (to acknowledge),
    /// `None` for a batch to drop.
    fn take(&mut self, key: &str, payload: &[u8], roster: &Roster) -> Option<(u32, Ack)> {
        let Some(host) = key
            .rsplit('/')
            .next()
            .and_then(|id| id.parse::<u32>().ok())
            .and_then(|id| roster.host(id))
        else {
            self.report.strangers += 1;
            if self.report.strangers.is_power_of_two() {
                tracing::warn!(
                    key,
                    dropped = self.report.strangers,
                    "batches from a host that has not joined: dropped"
                );
            }
            return None;
        };
        self.heard.insert(host.host_id, Instant::now());
        let batch = match Batch::decode(payload) {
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

    /// Closes the transition ports of the hosts silent for [`SILENT_HOST`] at `now`.
    fn close_silent(&mut self, roster: &Roster, now: Instant) {
        for (&host_id, &at) in &self.heard {
            if now.saturating_duration_since(at) < SILENT_HOST {
                continue;
            }
            let Some(host) = roster.host(host_id) else {
                continue;
            };
            let before = self.mirrors.len();
            self.mirrors
                .retain(|&actor_id, _| !host.owns_actor(actor_id));
            if self.mirrors.len() < before {
                tracing::warn!(
                    host = host_id,
                    silent_s = now.saturating_duration_since(at).as_secs_f64(),
                    "an actor host went silent: its actors no longer share the allowance"
                );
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::handshake::Hello;
    use crate::wire::BatchWriter;
    use shm_types::endpoints::TransitionReceiver;
    use shm_types::{ActionSource, OBS_DIM, Transition};

    fn batch(seq: u64, actors: &[u32]) -> Vec<u8> {
        let mut w = BatchWriter::new(1, seq, actors.len());
        for &actor_id in actors {
            let obs = [0.5; OBS_DIM];
            w.push_transition(&Transition::new(
                actor_id,
                0,
                seq as u32,
                obs,
                [0.0, 0.0],
                0.0,
                obs,
                false,
                false,
                ActionSource::Policy,
                0,
            ));
        }
        w.seal()
    }

    #[test]
    fn a_silent_host_leaves_the_fair_share_until_it_sends_again() {
        let ns = RunNamespace::unique("gw-silent");
        let node = ns.node("test").unwrap();
        // The learner's own view: it shares its allowance among the publishers it counts here.
        let learner = TransitionReceiver::open(&ns, &node).unwrap();
        let mut roster = Roster::new(ns.prefix(), 1, 8, String::new(), String::new());
        let welcome = match roster.answer(&Hello::new("", 7, "a", 2).encode()) {
            Answer::Welcome(w) => w,
            Answer::Refused(why) => panic!("refused: {why}"),
        };
        let key = Keys::new(ns.prefix()).batches(welcome.host_id);
        let first = welcome.first_actor_id;
        let mut intake = Intake::new(&ns, &node).unwrap();
        assert_eq!(learner.producers(), 0);

        let ack = intake.take(&key, &batch(0, &[first, first + 1]), &roster);
        assert_eq!(ack.map(|(_, a)| a.next_seq), Some(1));
        assert_eq!(learner.producers(), 2, "one port per remote actor");
        let heard = Instant::now();
        intake.close_silent(&roster, heard + SILENT_HOST / 2);
        assert_eq!(learner.producers(), 2, "not silent for long enough");
        intake.close_silent(&roster, heard + SILENT_HOST + Duration::from_secs(1));
        assert_eq!(learner.producers(), 0, "a silent host's ports are closed");

        let ack = intake.take(&key, &batch(1, &[first]), &roster);
        assert_eq!(ack.map(|(_, a)| a.next_seq), Some(2));
        assert_eq!(learner.producers(), 1, "its next batch opens them again");
        assert_eq!(intake.report.transitions, 3);
        drop(intake);
        drop((learner, node));
        ns.remove_files().unwrap();
    }
}
