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

use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use shm_types::endpoints::{
    EpisodeReceiver, StatusPublisher, TransitionReceiver, WeightsPublisher,
};
use shm_types::{LearnerStatus, RunNamespace};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

use crate::handshake::{Answer, Hello, Welcome};
use crate::link::{JOIN_KEY, Keys, LinkConfig};
use crate::wire::{Ack, BatchWriter, decode_status, decode_weights};
use crate::{Error, zenoh_err};

/// No heartbeat from the learner host for this long: the link is down, the actors pause.
pub const LINK_TIMEOUT: Duration = Duration::from_secs(1);
/// No acknowledgement for this long: send every unacknowledged batch again.
pub const RESEND_AFTER: Duration = Duration::from_millis(500);
/// How long a gateway tries to reach the learner host before it gives up.
pub const CONNECT_PATIENCE: Duration = Duration::from_secs(15);
/// How long a join waits for an answer once connected.
pub const JOIN_TIMEOUT: Duration = Duration::from_secs(20);
/// A batch is sealed at this many transitions or after [`BATCH_WINDOW`], whichever is first.
const BATCH_TRANSITIONS: usize = 512;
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
    pub link: LinkConfig,
    /// Where the welcome is written for the launcher (`joined.toml`, `actor.toml`,
    /// `expert.json`).
    pub run_dir: PathBuf,
    pub actors: u32,
    /// Stable across this host's gateway restarts.
    pub host_token: u64,
    pub host_name: String,
    /// The learner host's run this host joined before (a restarted gateway), if any.
    pub expect_run: Option<String>,
}

/// The file the launcher waits for: the welcome, as TOML.
pub const JOINED_FILE: &str = "joined.toml";

/// How the gateway ended.
#[derive(Debug)]
pub struct JoinReport {
    pub welcome: Welcome,
    pub batches_sent: u64,
    pub transitions_sent: u64,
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
    let mut outbox = Outbox::new(epoch);
    let mut report = JoinReport {
        welcome: welcome.clone(),
        batches_sent: 0,
        transitions_sent: 0,
        resends: 0,
        link_losses: 0,
        run_over: false,
    };
    let mut latest: Option<LearnerStatus> = None;
    let mut heard_at = Instant::now();
    // Until the learner's first status arrives the actors get a spent allowance, not silence
    // (silence would let them run unthrottled after their learner timeout).
    let mut link_up = false;
    let mut frozen_at = Instant::now() - FROZEN_EVERY;
    let mut weights_version = None;
    loop {
        if node.wait(Duration::ZERO).is_err() {
            tracing::info!("signal: stopping");
            break;
        }
        // Local producers first: the transitions' buffer is the one that must not overflow.
        transitions_rx.clear_wake();
        let mut busy = false;
        while let Ok(Some(t)) = transitions_rx.receive() {
            busy = true;
            outbox.pending.push_transition(&t);
            if outbox.pending.transitions() >= BATCH_TRANSITIONS {
                outbox.seal();
            }
        }
        while let Ok(Some(e)) = episodes_rx.receive() {
            outbox.pending.push_episode(e);
        }
        if !outbox.pending.is_empty() && outbox.opened.elapsed() >= BATCH_WINDOW {
            outbox.seal();
        }
        for (bytes, transitions) in outbox.unsent() {
            if let Err(e) = batches_tx.put(bytes).wait() {
                tracing::debug!("batch not sent now (it will be sent again): {e}");
            }
            report.batches_sent += 1;
            report.transitions_sent += transitions as u64;
        }
        while let Ok(Some(sample)) = acks.try_recv() {
            if let Ok(ack) = Ack::decode(&sample.payload().to_bytes()) {
                outbox.acknowledge(ack);
            }
        }
        if outbox.due_for_resend() {
            let again = outbox.resend();
            report.resends += again.len() as u64;
            tracing::debug!(
                batches = again.len(),
                "sending unacknowledged batches again"
            );
            for bytes in again {
                let _ = batches_tx.put(bytes).wait();
            }
        }
        while let Ok(Some(_)) = heartbeats.try_recv() {
            heard_at = Instant::now();
        }
        while let Ok(Some(sample)) = statuses.try_recv() {
            match decode_status(&sample.payload().to_bytes()) {
                Ok(status) => {
                    latest = Some(status);
                    heard_at = Instant::now();
                    if !link_up {
                        if report.link_losses > 0 {
                            tracing::info!("the learner host is back: actors resume");
                        }
                        link_up = true;
                    }
                    let mut local = restamped(status);
                    if outbox.unacked_transitions() > MAX_UNACKED_TRANSITIONS {
                        local.transitions_allowed = local.transitions_accepted;
                    }
                    let _ = status_tx.publish(&local);
                }
                Err(e) => tracing::warn!("unreadable status dropped: {e}"),
            }
        }
        if link_up && heard_at.elapsed() > LINK_TIMEOUT {
            tracing::warn!(
                unacked = outbox.unacked_transitions(),
                "no word from the learner host for {LINK_TIMEOUT:?}: actors paused until it is back"
            );
            link_up = false;
            report.link_losses += 1;
        }
        if !link_up && frozen_at.elapsed() >= FROZEN_EVERY {
            frozen_at = Instant::now();
            let mut frozen = restamped(latest.unwrap_or_default());
            frozen.transitions_allowed = frozen.transitions_accepted;
            frozen.finished = 0;
            let _ = status_tx.publish(&frozen);
        }
        while let Ok(Some(sample)) = weights.try_recv() {
            match decode_weights(&sample.payload().to_bytes()) {
                Ok(w) if weights_version.is_none_or(|v| w.version > v) => {
                    match weights_tx.publish(w.version, w.updates, &w.params) {
                        Ok(()) => weights_version = Some(w.version),
                        Err(e) => tracing::warn!("weights refused: {e}"),
                    }
                }
                Ok(_) => {}
                Err(e) => tracing::warn!("unreadable weights dropped: {e}"),
            }
        }
        if !busy && outbox.pending.is_empty() {
            // Idle: a short sleep, so the gateway takes no core from the actors and Zenoh's
            // own threads. Not a timed wait on the transitions' wake event: iceoryx2 0.10's
            // listener waits on a Unix datagram socket with SO_RCVTIMEO, which the kernel
            // rounds up to whole jiffies (4 ms at HZ=250, plus one), so a 0.5 ms wait took
            // ~8 ms and made every weights version 8 ms late (benches/loopback.rs: p50 8.0 ms,
            // 1.5 ms with a sleep). A wake-up by a notification is not delayed.
            std::thread::sleep(IDLE_TICK);
        }
        let finished = latest.is_some_and(|s| s.finished != 0);
        if finished || stop.try_recv().ok().flatten().is_some() {
            tracing::info!("the learner host ended the run");
            let mut last = restamped(latest.unwrap_or_default());
            last.set_finished(true);
            let _ = status_tx.publish(&last);
            report.run_over = true;
            break;
        }
    }
    let _ = session.close().wait();
    Ok(report)
}

/// Batches on their way: the one being filled, and the sealed ones not yet acknowledged.
struct Outbox {
    epoch: u64,
    next_seq: u64,
    pending: BatchWriter,
    opened: Instant,
    /// (seq, encoded, transitions, sent yet)
    unacked: VecDeque<(u64, Vec<u8>, usize, bool)>,
    last_progress: Instant,
}

impl Outbox {
    fn new(epoch: u64) -> Self {
        Self {
            epoch,
            next_seq: 0,
            pending: BatchWriter::new(epoch, 0, BATCH_TRANSITIONS),
            opened: Instant::now(),
            unacked: VecDeque::new(),
            last_progress: Instant::now(),
        }
    }

    fn seal(&mut self) {
        let next = BatchWriter::new(self.epoch, self.next_seq + 1, BATCH_TRANSITIONS);
        let batch = std::mem::replace(&mut self.pending, next);
        if self.unacked.is_empty() {
            self.last_progress = Instant::now();
        }
        let transitions = batch.transitions();
        self.unacked
            .push_back((self.next_seq, batch.seal(), transitions, false));
        self.next_seq += 1;
        self.opened = Instant::now();
    }

    /// Sealed batches not sent yet, marked sent.
    fn unsent(&mut self) -> Vec<(Vec<u8>, usize)> {
        self.unacked
            .iter_mut()
            .filter(|b| !b.3)
            .map(|b| {
                b.3 = true;
                (b.1.clone(), b.2)
            })
            .collect()
    }

    fn acknowledge(&mut self, ack: Ack) {
        if ack.epoch != self.epoch {
            return;
        }
        let before = self.unacked.len();
        while self.unacked.front().is_some_and(|b| b.0 < ack.next_seq) {
            self.unacked.pop_front();
        }
        if self.unacked.len() < before {
            self.last_progress = Instant::now();
        }
    }

    fn due_for_resend(&self) -> bool {
        !self.unacked.is_empty() && self.last_progress.elapsed() > RESEND_AFTER
    }

    /// Every unacknowledged batch, oldest first; the silence timer starts over.
    fn resend(&mut self) -> Vec<Vec<u8>> {
        self.last_progress = Instant::now();
        self.unacked.iter().map(|b| b.1.clone()).collect()
    }

    fn unacked_transitions(&self) -> usize {
        self.unacked.iter().map(|b| b.2).sum()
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

#[cfg(test)]
mod tests {
    use super::*;

    fn filled(outbox: &mut Outbox, n: usize) {
        for _ in 0..n {
            outbox.pending.push_episode(Default::default());
            outbox.seal();
        }
    }

    #[test]
    fn batches_stay_until_acknowledged_and_are_sent_once_unless_resent() {
        let mut o = Outbox::new(7);
        filled(&mut o, 3);
        assert_eq!(o.unsent().len(), 3);
        assert!(o.unsent().is_empty(), "each batch goes out once by itself");
        o.acknowledge(Ack {
            epoch: 7,
            next_seq: 2,
        });
        assert_eq!(o.unacked.iter().map(|b| b.0).collect::<Vec<_>>(), vec![2]);
        // Another epoch's acknowledgement (an old gateway's) changes nothing.
        o.acknowledge(Ack {
            epoch: 8,
            next_seq: 3,
        });
        assert_eq!(o.unacked.len(), 1);
        assert_eq!(o.resend().len(), 1);
        o.acknowledge(Ack {
            epoch: 7,
            next_seq: 3,
        });
        assert!(o.unacked.is_empty() && !o.due_for_resend());
    }

    #[test]
    fn sealed_batches_are_numbered_in_order() {
        let mut o = Outbox::new(1);
        filled(&mut o, 4);
        let seqs: Vec<u64> = o.unacked.iter().map(|b| b.0).collect();
        assert_eq!(seqs, vec![0, 1, 2, 3]);
        let decoded: Vec<u64> = o
            .unsent()
            .iter()
            .map(|(bytes, _)| crate::wire::Batch::decode(bytes).unwrap().seq)
            .collect();
        assert_eq!(decoded, seqs);
    }
}
