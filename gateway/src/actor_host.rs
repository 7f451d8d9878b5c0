//! An actor host's gateway: to its local actors it is the learner (it takes their transitions
//! and episodes, publishes the status that throttles them and the weights they act with), and
//! to the learner host it is one Zenoh client sending batches.
//!
//! Reliability, in three rules:
//! - every batch is kept until the learner host acknowledges it, and the unacknowledged ones
//!   are sent again after a silence ([`RESEND_AFTER`]): a dropped link loses nothing accepted;
//! - the learner host takes each batch once ([`crate::wire::Batch`]): nothing is accepted twice;
//! - while the learner host's gateway is silent for [`LINK_TIMEOUT`] (it beats every 100 ms,
//!   whatever its learner does), the local actors see a status whose allowance is spent (fresh
//!   heartbeat, `allowed = accepted`), so they pause instead of running unthrottled, and what
//!   waits here stays within the allowance they had. A learner that is alive but busy (a
//!   checkpoint) is not a dropped link: its silence reaches the actors as it would locally.

use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use iceoryx2::prelude::{Node, ipc};
use shm_types::endpoints::{
    EpisodeReceiver, StatusPublisher, TransitionReceiver, WeightsPublisher,
};
use shm_types::{LearnerStatus, RunNamespace};
use zenoh::Wait;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;

use crate::handshake::{Answer, Hello, Welcome};
use crate::link::{JOIN_KEY, Keys, LinkConfig};
pub use crate::outbox::RESEND_AFTER;
use crate::outbox::{BATCH_TRANSITIONS, Outbox};
use crate::wire::{Ack, decode_status, decode_weights};
use crate::{Error, zenoh_err};

/// No heartbeat from the learner host for this long: the link is down, the actors pause.
pub const LINK_TIMEOUT: Duration = Duration::from_secs(1);
/// How long a gateway tries to reach the learner host before it gives up.
pub const CONNECT_PATIENCE: Duration = Duration::from_secs(15);
/// How long a join waits for an answer once connected.
pub const JOIN_TIMEOUT: Duration = Duration::from_secs(20);
const BATCH_WINDOW: Duration = Duration::from_millis(1);
/// Unacknowledged transitions beyond which the actors pause even with a live link.
const MAX_UNACKED_TRANSITIONS: usize = 4 * shm_types::TRANSITION_BUFFER;
/// How long the loop sleeps when nothing arrived from the actors (acknowledgements, status and
/// weights wait at most this long; ~2,000 idle wake-ups a second cost well under 1 % of a core).
const IDLE_TICK: Duration = Duration::from_micros(500);
/// How often a frozen status is repeated while the link is down (the actors' heartbeat).
const FROZEN_EVERY: Duration = Duration::from_millis(100);

/// What an actor host's gateway needs.
#[derive(Debug, Clone)]
pub struct JoinOptions {
    /// The local run's prefix.
    pub run: String,
    /// How to reach the learner host: its endpoint and the shared secret.
    pub link: LinkConfig,
    /// Where the welcome is written for the launcher (`joined.toml`, `actor.toml`,
    /// `expert.json`).
    pub run_dir: PathBuf,
    /// How many actors this host runs: the number of actor ids it asks the learner host for.
    pub actors: u32,
    /// Stable across this host's gateway restarts.
    pub host_token: u64,
    /// This host's name, for the learner host's log.
    pub host_name: String,
    /// The learner host's run this host joined before (a restarted gateway), if any.
    pub expect_run: Option<String>,
}

/// The file the launcher waits for: the welcome, as TOML.
pub const JOINED_FILE: &str = "joined.toml";

/// How the gateway ended.
#[derive(Debug)]
pub struct JoinReport {
    /// What the learner host answered: this host's place in the run.
    pub welcome: Welcome,
    /// Sealed batches sent for the first time (one whose put failed counts too: it goes again
    /// with the resends, which are not counted here).
    pub batches_sent: u64,
    /// Transitions in those batches, each counted once.
    pub transitions_sent: u64,
    /// Batches sent again, counted per batch, after [`RESEND_AFTER`] without an
    /// acknowledgement that released any.
    pub resends: u64,
    /// Times the link went silent and the actors were paused.
    pub link_losses: u64,
    /// True when the learner host ended the run (false: a signal).
    pub run_over: bool,
}

/// Joins the learner host, writes the welcome, and bridges until the run ends.
pub fn join(options: JoinOptions) -> Result<JoinReport, Error> {
    let session = options.link.connect(CONNECT_PATIENCE)?;
    let welcome = ask_to_join(&session, &options)?;
    write_welcome(&options.run_dir, &welcome)?;
    tracing::info!(
        run = %welcome.run, host = welcome.host_id,
        actors = %format!("{}..{}", welcome.first_actor_id, welcome.first_actor_id + options.actors),
        "joined"
    );
    let mut bridge = Bridge::open(session, &options, welcome)?;
    loop {
        if bridge.signalled() {
            break;
        }
        let busy = bridge.take_from_actors();
        bridge.send_sealed();
        bridge.take_acks();
        bridge.resend_unacknowledged();
        bridge.take_heartbeats();
        bridge.relay_status();
        bridge.check_link();
        bridge.hold_actors_while_down();
        bridge.relay_weights();
        bridge.idle(busy);
        if bridge.run_over() {
            break;
        }
    }
    Ok(bridge.finish())
}

/// A Zenoh subscriber as `join` declares them: samples queue in a FIFO channel until the loop
/// takes them.
type Inbox = Subscriber<FifoChannelHandler<Sample>>;

/// The joined gateway between its local actors and the learner host: its ports on both sides
/// and the state of the loop in [`join`], one method per phase of a pass.
///
/// Field order is drop order: the Zenoh declarations go before the shared-memory ports, the
/// ports before their node, and the session after them all (it is closed in
/// [`Bridge::finish`]).
struct Bridge {
    stop: Inbox,
    heartbeats: Inbox,
    weights: Inbox,
    statuses: Inbox,
    acks: Inbox,
    batches_tx: Publisher<'static>,
    weights_tx: WeightsPublisher,
    status_tx: StatusPublisher,
    episodes_rx: EpisodeReceiver,
    transitions_rx: TransitionReceiver,
    node: Node<ipc::Service>,
    _ns: RunNamespace,
    session: zenoh::Session,
    outbox: Outbox,
    report: JoinReport,
    /// The learner's newest status, the base of every status the actors get.
    latest: Option<LearnerStatus>,
    /// When the learner host was last heard (a heartbeat or a status).
    heard_at: Instant,
    /// Until the learner's first status arrives the actors get a spent allowance, not silence
    /// (silence would let them run unthrottled after their learner timeout).
    link_up: bool,
    /// When the actors last got a frozen status.
    frozen_at: Instant,
    /// The newest weights version published to the actors.
    weights_version: Option<u64>,
}

impl Bridge {
    /// Opens the local run's ports, where the gateway stands in for the learner, and declares
    /// the link's keys of this host; the loop's state starts with the link not up yet.
    fn open(
        session: zenoh::Session,
        options: &JoinOptions,
        welcome: Welcome,
    ) -> Result<Self, Error> {
        let keys = Keys::new(&welcome.run);
        let ns = RunNamespace::new(&options.run)?;
        let node = ns.node("gateway")?;
        let transitions_rx = TransitionReceiver::open(&ns, &node)?;
        let episodes_rx = EpisodeReceiver::open(&ns, &node)?;
        let status_tx = StatusPublisher::open(&ns, &node)?;
        let weights_tx = WeightsPublisher::open(&ns, &node)?;

        let batches_tx = session
            .declare_publisher(keys.batches(welcome.host_id))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(zenoh_err("declare the batch publisher"))?;
        let acks = session
            .declare_subscriber(keys.acks(welcome.host_id))
            .wait()
            .map_err(zenoh_err("subscribe to acknowledgements"))?;
        let statuses = session
            .declare_subscriber(keys.status())
            .wait()
            .map_err(zenoh_err("subscribe to the learner status"))?;
        let weights = session
            .declare_subscriber(keys.weights())
            .wait()
            .map_err(zenoh_err("subscribe to the weights"))?;
        let heartbeats = session
            .declare_subscriber(keys.heartbeat())
            .wait()
            .map_err(zenoh_err("subscribe to the learner host's heartbeat"))?;
        let stop = session
            .declare_subscriber(keys.stop())
            .wait()
            .map_err(zenoh_err("subscribe to the end of the run"))?;

        let epoch = fresh_token();
        Ok(Self {
            stop,
            heartbeats,
            weights,
            statuses,
            acks,
            batches_tx,
            weights_tx,
            status_tx,
            episodes_rx,
            transitions_rx,
            node,
            _ns: ns,
            session,
            outbox: Outbox::new(epoch),
            report: JoinReport {
                welcome,
                batches_sent: 0,
                transitions_sent: 0,
                resends: 0,
                link_losses: 0,
                run_over: false,
            },
            latest: None,
            heard_at: Instant::now(),
            link_up: false,
            frozen_at: Instant::now() - FROZEN_EVERY,
            weights_version: None,
        })
    }

    /// Whether a signal (SIGINT or SIGTERM) asked this process to stop: then the loop ends
    /// without a last status for the actors.
    fn signalled(&self) -> bool {
        if self.node.wait(Duration::ZERO).is_err() {
            tracing::info!("signal: stopping");
            return true;
        }
        false
    }

    /// Drains the actors' transitions and episodes into the batch being filled, sealing it
    /// at [`BATCH_TRANSITIONS`] or once it is [`BATCH_WINDOW`] old. Local producers come first
    /// in a pass: the transitions' buffer is the one that must not overflow. Returns whether
    /// any transition arrived.
    fn take_from_actors(&mut self) -> bool {
        self.transitions_rx.clear_wake();
        let mut busy = false;
        while let Ok(Some(t)) = self.transitions_rx.receive() {
            busy = true;
            self.outbox.pending.push_transition(&t);
            if self.outbox.pending.transitions() >= BATCH_TRANSITIONS {
                self.outbox.seal();
            }
        }
        while let Ok(Some(e)) = self.episodes_rx.receive() {
            self.outbox.pending.push_episode(e);
        }
        if !self.outbox.pending.is_empty() && self.outbox.opened.elapsed() >= BATCH_WINDOW {
            self.outbox.seal();
        }
        busy
    }

    /// Puts every sealed batch not sent yet on the link, once; one that fails now stays in the
    /// outbox and goes again with the resends.
    fn send_sealed(&mut self) {
        for (bytes, transitions) in self.outbox.unsent() {
            if let Err(e) = self.batches_tx.put(bytes).wait() {
                tracing::debug!("batch not sent now (it will be sent again): {e}");
            }
            self.report.batches_sent += 1;
            self.report.transitions_sent += transitions as u64;
        }
    }

    /// Forgets the batches the learner host has taken; an unreadable acknowledgement is
    /// ignored (the next one covers it).
    fn take_acks(&mut self) {
        while let Ok(Some(sample)) = self.acks.try_recv() {
            if let Ok(ack) = Ack::decode(&sample.payload().to_bytes()) {
                self.outbox.acknowledge(ack);
            }
        }
    }

    /// After [`RESEND_AFTER`] without an acknowledgement that released a batch, sends every
    /// unacknowledged batch again, oldest first: a dropped link loses nothing, and the
    /// learner host takes each batch once.
    fn resend_unacknowledged(&mut self) {
        if self.outbox.due_for_resend() {
            let again = self.outbox.resend();
            self.report.resends += again.len() as u64;
            tracing::debug!(
                batches = again.len(),
                "sending unacknowledged batches again"
            );
            for bytes in again {
                let _ = self.batches_tx.put(bytes).wait();
            }
        }
    }

    /// Notes that the learner host's gateway is alive: it beats whatever its learner does, so
    /// a learner busy with a checkpoint does not look like a dropped link.
    fn take_heartbeats(&mut self) {
        while let Ok(Some(_)) = self.heartbeats.try_recv() {
            self.heard_at = Instant::now();
        }
    }

    /// Republishes each learner status to the actors, stamped with this host's clock; the link
    /// is up from the first one. With more than [`MAX_UNACKED_TRANSITIONS`] waiting for an
    /// acknowledgement, the allowance they see is spent, so they pause even with a live link.
    fn relay_status(&mut self) {
        while let Ok(Some(sample)) = self.statuses.try_recv() {
            match decode_status(&sample.payload().to_bytes()) {
                Ok(status) => {
                    self.latest = Some(status);
                    self.heard_at = Instant::now();
                    if !self.link_up {
                        if self.report.link_losses > 0 {
                            tracing::info!("the learner host is back: actors resume");
                        }
                        self.link_up = true;
                    }
                    let mut local = restamped(status);
                    if self.outbox.unacked_transitions() > MAX_UNACKED_TRANSITIONS {
                        local.transitions_allowed = local.transitions_accepted;
                    }
                    let _ = self.status_tx.publish(&local);
                }
                Err(e) => tracing::warn!("unreadable status dropped: {e}"),
            }
        }
    }

    /// Declares the link down after [`LINK_TIMEOUT`] without a word from the learner host, and
    /// counts the loss.
    fn check_link(&mut self) {
        if self.link_up && self.heard_at.elapsed() > LINK_TIMEOUT {
            tracing::warn!(
                unacked = self.outbox.unacked_transitions(),
                "no word from the learner host for {LINK_TIMEOUT:?}: actors paused until it is back"
            );
            self.link_up = false;
            self.report.link_losses += 1;
        }
    }

    /// While the link is down, gives the actors every [`FROZEN_EVERY`] a fresh status whose
    /// allowance is spent (`allowed = accepted`, not finished), so they pause instead of
    /// running unthrottled.
    fn hold_actors_while_down(&mut self) {
        if !self.link_up && self.frozen_at.elapsed() >= FROZEN_EVERY {
            self.frozen_at = Instant::now();
            let mut frozen = restamped(self.latest.unwrap_or_default());
            frozen.transitions_allowed = frozen.transitions_accepted;
            frozen.finished = 0;
            let _ = self.status_tx.publish(&frozen);
        }
    }

    /// Publishes each weights version newer than the last one published to the actors; older
    /// or repeated versions (a resend for a newcomer) are skipped.
    fn relay_weights(&mut self) {
        while let Ok(Some(sample)) = self.weights.try_recv() {
            match decode_weights(&sample.payload().to_bytes()) {
                Ok(w) if self.weights_version.is_none_or(|v| w.version > v) => {
                    match self.weights_tx.publish(w.version, w.updates, &w.params) {
                        Ok(()) => self.weights_version = Some(w.version),
                        Err(e) => tracing::warn!("weights refused: {e}"),
                    }
                }
                Ok(_) => {}
                Err(e) => tracing::warn!("unreadable weights dropped: {e}"),
            }
        }
    }

    /// Sleeps [`IDLE_TICK`] when the pass found no transition and nothing waits to be sealed.
    fn idle(&self, busy: bool) {
        if !busy && self.outbox.pending.is_empty() {
            // Idle: a short sleep, so the gateway takes no core from the actors and Zenoh's
            // own threads. Not a timed wait on the transitions' wake event: iceoryx2 0.10's
            // listener waits on a Unix datagram socket with SO_RCVTIMEO, which the kernel
            // rounds up to whole jiffies (4 ms at HZ=250, plus one), so a 0.5 ms wait took
            // ~8 ms and made every weights version 8 ms late (benches/loopback.rs: p50 8.0 ms,
            // 1.5 ms with a sleep). A wake-up by a notification is not delayed.
            std::thread::sleep(IDLE_TICK);
        }
    }

    /// Whether the learner host ended the run (a finished status, or its stop message): then
    /// the actors get a last status marked finished, so they stop too.
    fn run_over(&mut self) -> bool {
        let finished = self.latest.is_some_and(|s| s.finished != 0);
        if finished || self.stop.try_recv().ok().flatten().is_some() {
            tracing::info!("the learner host ended the run");
            let mut last = restamped(self.latest.unwrap_or_default());
            last.set_finished(true);
            let _ = self.status_tx.publish(&last);
            self.report.run_over = true;
            return true;
        }
        false
    }

    /// Closes the Zenoh session and hands back the counts.
    fn finish(self) -> JoinReport {
        let _ = self.session.close().wait();
        self.report
    }
}

fn ask_to_join(session: &zenoh::Session, options: &JoinOptions) -> Result<Welcome, Error> {
    let hello = Hello::new(
        options.expect_run.as_deref().unwrap_or(""),
        options.host_token,
        &options.host_name,
        options.actors,
    );
    let deadline = Instant::now() + JOIN_TIMEOUT;
    // The learner host's queryable may not be declared yet when this client connects.
    while Instant::now() < deadline {
        let replies = session
            .get(JOIN_KEY)
            .payload(hello.encode())
            .timeout(Duration::from_secs(2))
            .wait()
            .map_err(zenoh_err("send the join request"))?;
        while let Ok(reply) = replies.recv() {
            let Ok(sample) = reply.result() else { continue };
            return match Answer::decode(&sample.payload().to_bytes()) {
                Ok(Answer::Welcome(w)) => Ok(w),
                Ok(Answer::Refused(why)) => Err(Error::Refused(why)),
                Err(e) => Err(Error::Refused(format!("unreadable answer: {e}"))),
            };
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    Err(Error::Refused(format!(
        "no learner host answered at {} within {JOIN_TIMEOUT:?} (is `launcher --listen` running there?)",
        options.link.endpoint
    )))
}

fn write_welcome(dir: &std::path::Path, w: &Welcome) -> Result<(), Error> {
    let write = |name: &str, text: &str| {
        let path = dir.join(name);
        let tmp = dir.join(format!(".{name}.tmp"));
        std::fs::write(&tmp, text)
            .and_then(|_| std::fs::rename(&tmp, &path))
            .map_err(|e| Error::Io(format!("cannot write {}: {e}", path.display())))
    };
    write("actor.toml", &w.actor_config)?;
    write("expert.json", &w.expert_config)?;
    let joined = Joined {
        run: w.run.clone(),
        host_id: w.host_id,
        first_actor_id: w.first_actor_id,
        run_actors: w.run_actors,
    };
    let text = toml::to_string(&joined).expect("a flat struct serialises");
    // Last, so that the launcher, which waits for this file, finds the configs beside it.
    write(JOINED_FILE, &text)
}

/// `joined.toml`: what the launcher of an actor host starts its actors with, and what a
/// restarted gateway tells the learner host it belonged to.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Joined {
    /// The learner host's run.
    pub run: String,
    /// The host's number in the learner host's key expressions ([`Welcome::host_id`]).
    pub host_id: u32,
    /// This host's actors are ids `first_actor_id..first_actor_id + actors`.
    pub first_actor_id: u32,
    /// Actors the MPC-rate schedule counts (`actor --actors`).
    pub run_actors: u32,
}

impl Joined {
    /// The welcome a gateway wrote in `dir`, if it wrote one.
    pub fn read(dir: &std::path::Path) -> Result<Option<Self>, Error> {
        let path = dir.join(JOINED_FILE);
        match std::fs::read_to_string(&path) {
            Ok(text) => toml::from_str(&text)
                .map(Some)
                .map_err(|e| Error::Io(format!("{}: {e}", path.display()))),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(Error::Io(format!("cannot read {}: {e}", path.display()))),
        }
    }
}

/// The status as the local actors must see it: stamped with this host's clock, since their
/// staleness check compares it with their own (the hosts' clocks need not agree).
fn restamped(mut status: LearnerStatus) -> LearnerStatus {
    status.published_unix_ns = unix_now_ns();
    status
}

fn unix_now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// A number different at every process start (time and process id, never 0): a gateway's
/// epoch, and the host token an actor host's launcher keeps for its lifetime.
pub fn fresh_token() -> u64 {
    unix_now_ns() ^ (u64::from(std::process::id()) << 40) | 1
}
