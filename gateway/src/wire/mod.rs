//! What crosses the link between hosts, byte for byte.
//!
//! Shared memory carries `#[repr(C)]` structs in place; a network carries bytes between
//! machines that may differ in endianness and padding, so every payload is written field by
//! field, little-endian, and read back with its length checked. Codes (action source, flags,
//! episode end) travel raw: the learner validates them on arrival exactly as it does for a
//! local actor, so a remote actor's bad transition is counted, not hidden.
//!
//! A change to any message here, or to a payload of `shm-types` that one carries, bumps
//! [`SCHEMA`]: the join handshake refuses a peer of another schema with one line.

use shm_types::{ACT_DIM, EpisodeSummary, LearnerStatus, OBS_DIM, REJECTION_REASONS, Transition};

/// Version of everything in this module. The handshake compares it first.
/// 2: episode summaries carry `expert_lost`; 3: the learner status carries `mpc_in_buffer`
/// and `mean_q`; 4: and `expert_buffer_len` and `bc_kept_share`.
pub const SCHEMA: u32 = 4;

mod codec;

pub use codec::{Reader, WireError, Writer};

/// Encoded size of one transition, in bytes: observation, next observation, action and reward
/// as `f32`, then `actor_id` (`u32`), `episode` (`u64`), `step` (`u32`), the three codes
/// `terminal`, `truncated`, `source` (`u8` each) and `policy_version` (`u64`).
pub const TRANSITION_BYTES: usize = (2 * OBS_DIM + ACT_DIM + 1) * 4 + 4 + 8 + 4 + 3 + 8;

/// Appends one transition, [`TRANSITION_BYTES`] long, in the order [`TRANSITION_BYTES`]
/// lists; the codes go as they are in shared memory, valid or not.
pub fn put_transition(w: &mut Writer, t: &Transition) {
    w.f32s(&t.observation);
    w.f32s(&t.next_observation);
    w.f32s(&t.action);
    w.f32(t.reward);
    w.u32(t.actor_id);
    w.u64(t.episode);
    w.u32(t.step);
    w.u8(t.terminal);
    w.u8(t.truncated);
    w.u8(t.source);
    w.u64(t.policy_version);
}

/// Reads one transition as [`put_transition`] wrote it. The codes are kept raw, not checked:
/// the learner validates them as it does a local actor's, so a bad one is counted there.
pub fn get_transition(r: &mut Reader) -> Result<Transition, WireError> {
    let observation = r.f32_array()?;
    let next_observation = r.f32_array()?;
    let action = r.f32_array()?;
    let reward = r.f32()?;
    let actor_id = r.u32()?;
    let episode = r.u64()?;
    let step = r.u32()?;
    let (terminal, truncated, source) = (r.u8()?, r.u8()?, r.u8()?);
    let policy_version = r.u64()?;
    let mut t = Transition::new(
        actor_id,
        episode,
        step,
        observation,
        action,
        reward,
        next_observation,
        false,
        false,
        shm_types::ActionSource::Policy,
        policy_version,
    );
    // Raw codes: the learner's validation decides about them.
    (t.terminal, t.truncated, t.source) = (terminal, truncated, source);
    Ok(t)
}

/// Appends one finished episode's summary, 56 bytes: `episode`, `actor_env_steps`,
/// `policy_version` (`u64`); `actor_id`, `steps`, `goals_reached`, `expert_fallbacks`
/// (`u32`); `episode_return`, `expert_latency_p50_us`, `mpc_rate` (`f32`); `source`, `end`,
/// `world`, `expert_lost` (`u8`). The summary's reserved bytes stay behind.
pub fn put_episode(w: &mut Writer, e: &EpisodeSummary) {
    w.u64(e.episode);
    w.u64(e.actor_env_steps);
    w.u64(e.policy_version);
    w.u32(e.actor_id);
    w.u32(e.steps);
    w.u32(e.goals_reached);
    w.u32(e.expert_fallbacks);
    w.f32(e.episode_return);
    w.f32(e.expert_latency_p50_us);
    w.f32(e.mpc_rate);
    w.u8(e.source);
    w.u8(e.end);
    w.u8(e.world);
    w.u8(e.expert_lost);
}

/// Reads one episode summary as [`put_episode`] wrote it, into a default summary (its reserved
/// bytes are private to `shm-types`); the codes come as they were sent.
pub fn get_episode(r: &mut Reader) -> Result<EpisodeSummary, WireError> {
    // Field by field into a default: the reserved bytes are private to shm-types.
    let mut e = EpisodeSummary::default();
    e.episode = r.u64()?;
    e.actor_env_steps = r.u64()?;
    e.policy_version = r.u64()?;
    e.actor_id = r.u32()?;
    e.steps = r.u32()?;
    e.goals_reached = r.u32()?;
    e.expert_fallbacks = r.u32()?;
    e.episode_return = r.f32()?;
    e.expert_latency_p50_us = r.f32()?;
    e.mpc_rate = r.f32()?;
    e.source = r.u8()?;
    e.end = r.u8()?;
    e.world = r.u8()?;
    e.expert_lost = r.u8()?;
    Ok(e)
}

/// The learner's status, as the learner host saw it: nine `u64` (`published_unix_ns`,
/// `updates`, `transitions_accepted`, `transitions_rejected`, `transitions_allowed`,
/// `buffer_len`, `mpc_in_buffer`, `expert_buffer_len`, `policy_version`), six `f32`
/// (`updates_per_s`, `alpha`, `critic_loss`, `actor_loss`, `mean_q`, `bc_kept_share`),
/// `finished` (`u8`), then one `u64` per rejection
/// reason. `published_unix_ns` is the learner host's clock; the actor host restamps it.
pub fn encode_status(s: &LearnerStatus) -> Vec<u8> {
    let mut w = Writer::with_capacity(128);
    for v in [
        s.published_unix_ns,
        s.updates,
        s.transitions_accepted,
        s.transitions_rejected,
        s.transitions_allowed,
        s.buffer_len,
        s.mpc_in_buffer,
        s.expert_buffer_len,
        s.policy_version,
    ] {
        w.u64(v);
    }
    for v in [
        s.updates_per_s,
        s.alpha,
        s.critic_loss,
        s.actor_loss,
        s.mean_q,
        s.bc_kept_share,
    ] {
        w.f32(v);
    }
    w.u8(s.finished);
    for v in s.rejected_by_reason {
        w.u64(v);
    }
    w.into_bytes()
}

/// Reads a status as [`encode_status`] wrote it, every byte accounted for (a short or long
/// message is an error, and the actor host drops it).
pub fn decode_status(bytes: &[u8]) -> Result<LearnerStatus, WireError> {
    let mut r = Reader::new(bytes, "learner status");
    let mut s = LearnerStatus::default();
    s.published_unix_ns = r.u64()?;
    s.updates = r.u64()?;
    s.transitions_accepted = r.u64()?;
    s.transitions_rejected = r.u64()?;
    s.transitions_allowed = r.u64()?;
    s.buffer_len = r.u64()?;
    s.mpc_in_buffer = r.u64()?;
    s.expert_buffer_len = r.u64()?;
    s.policy_version = r.u64()?;
    s.updates_per_s = r.f32()?;
    s.alpha = r.f32()?;
    s.critic_loss = r.f32()?;
    s.actor_loss = r.f32()?;
    s.mean_q = r.f32()?;
    s.bc_kept_share = r.f32()?;
    s.finished = r.u8()?;
    let mut by_reason = [0; REJECTION_REASONS];
    for v in &mut by_reason {
        *v = r.u64()?;
    }
    s.rejected_by_reason = by_reason;
    r.finish()?;
    Ok(s)
}

/// One version of the policy weights: version (`u64`), update count (`u64`), the number of
/// parameters (`u32`), then the flat parameters (`f32` each), 20 + 4 x count bytes.
pub fn encode_weights(version: u64, updates: u64, params: &[f32]) -> Vec<u8> {
    let mut w = Writer::with_capacity(20 + 4 * params.len());
    w.u64(version);
    w.u64(updates);
    w.u32(params.len() as u32);
    w.f32s(params);
    w.into_bytes()
}

/// Decoded weights: version, updates, parameters.
pub struct Weights {
    /// The policy version: monotonic, and what the actors stamp on the transitions it
    /// produces (an actor host publishes only versions newer than the last it published).
    pub version: u64,
    /// The learner's update count when the weights were taken.
    pub updates: u64,
    /// The flat parameters, in the actor layout the learner published (the local weights
    /// port refuses a count its layout does not have).
    pub params: Vec<f32>,
}

/// Reads weights as [`encode_weights`] wrote them; the parameter count must match the bytes
/// that follow exactly.
pub fn decode_weights(bytes: &[u8]) -> Result<Weights, WireError> {
    let mut r = Reader::new(bytes, "weights");
    let version = r.u64()?;
    let updates = r.u64()?;
    let count = r.u32()? as usize;
    match r.remaining().cmp(&(4 * count)) {
        std::cmp::Ordering::Less => {
            return Err(WireError::Short {
                what: "weights",
                got: bytes.len(),
                need: 20 + 4 * count,
            });
        }
        std::cmp::Ordering::Greater => {
            return Err(WireError::Trailing {
                what: "weights",
                extra: r.remaining() - 4 * count,
            });
        }
        std::cmp::Ordering::Equal => {}
    }
    let params = bytes[20..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
        .collect();
    Ok(Weights {
        version,
        updates,
        params,
    })
}

/// What an actor host sends, in order, over its one reliable stream: the transitions and the
/// finished episodes its actors published since the previous batch.
///
/// `(epoch, seq)` make delivery exactly-once across a dropped link: a gateway draws a fresh
/// `epoch` when it starts and numbers its batches 0, 1, 2, ...; it keeps every batch until
/// the learner host acknowledges it and sends the unacknowledged ones again after a silence.
/// The learner host takes batch `seq` only when it is the next one it expects for that
/// (host, epoch), so a batch sent twice is published once and a gap is never skipped.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    /// The sending gateway's epoch, drawn at its start: a new epoch is a restarted gateway,
    /// whose numbering starts at 0 again.
    pub epoch: u64,
    /// The batch's number within its epoch, from 0 without gaps.
    pub seq: u64,
    /// The host's actors' transitions, in the order the gateway received them.
    pub transitions: Vec<Transition>,
    /// Summaries of the episodes the host's actors finished, published into the learner
    /// host's run as a local actor's are.
    pub episodes: Vec<EpisodeSummary>,
}

impl Batch {
    /// The batch's bytes: `epoch`, `seq` (`u64`), the transition count (`u32`) and the
    /// transitions ([`put_transition`]), the episode count (`u32`) and the episodes
    /// ([`put_episode`]). What [`BatchWriter::seal`] produces for the same content.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::with_capacity(24 + self.transitions.len() * TRANSITION_BYTES + 64 * 4);
        w.u64(self.epoch);
        w.u64(self.seq);
        w.u32(self.transitions.len() as u32);
        for t in &self.transitions {
            put_transition(&mut w, t);
        }
        w.u32(self.episodes.len() as u32);
        for e in &self.episodes {
            put_episode(&mut w, e);
        }
        w.into_bytes()
    }

    /// Reads a batch as [`Batch::encode`] wrote it; a truncated message, a count beyond the
    /// bytes that follow, or trailing bytes is an error, and the learner host drops the batch
    /// unacknowledged.
    pub fn decode(bytes: &[u8]) -> Result<Self, WireError> {
        let mut r = Reader::new(bytes, "transition batch");
        let epoch = r.u64()?;
        let seq = r.u64()?;
        let n = r.u32()? as usize;
        // A corrupt count must not allocate gigabytes before the length check fails.
        let mut transitions = Vec::with_capacity(n.min(r.remaining() / TRANSITION_BYTES));
        for _ in 0..n {
            transitions.push(get_transition(&mut r)?);
        }
        let m = r.u32()? as usize;
        let mut episodes = Vec::with_capacity(m.min(r.remaining() / 8));
        for _ in 0..m {
            episodes.push(get_episode(&mut r)?);
        }
        r.finish()?;
        Ok(Self {
            epoch,
            seq,
            transitions,
            episodes,
        })
    }

    /// Whether the batch carries neither transitions nor episodes.
    pub fn is_empty(&self) -> bool {
        self.transitions.is_empty() && self.episodes.is_empty()
    }
}

/// A [`Batch`] encoded as it fills: each transition is written from the actor's shared-memory
/// sample straight into the bytes that go on the link (the one copy the link costs), and the
/// counts are filled in when it is sealed. `Batch::decode` reads what [`BatchWriter::seal`]
/// returns.
pub struct BatchWriter {
    /// Header and transitions so far (the transition count is patched at the seal).
    bytes: Writer,
    transitions: u32,
    episodes: Vec<EpisodeSummary>,
}

impl BatchWriter {
    /// Offset of the transition count in the header (after epoch and seq).
    const COUNT_AT: usize = 16;

    /// An empty batch `seq` of gateway epoch `epoch`, with room for `capacity` transitions
    /// before it reallocates.
    pub fn new(epoch: u64, seq: u64, capacity: usize) -> Self {
        let mut bytes = Writer::with_capacity(24 + capacity * TRANSITION_BYTES);
        bytes.u64(epoch);
        bytes.u64(seq);
        bytes.u32(0);
        Self {
            bytes,
            transitions: 0,
            episodes: Vec::new(),
        }
    }

    /// Encodes `t` into the batch at once (nothing of it is kept as a struct).
    pub fn push_transition(&mut self, t: &Transition) {
        put_transition(&mut self.bytes, t);
        self.transitions += 1;
    }

    /// Adds a finished episode; episodes follow all the transitions in the encoding, so they
    /// are kept until the seal.
    pub fn push_episode(&mut self, e: EpisodeSummary) {
        self.episodes.push(e);
    }

    /// Transitions pushed so far (what the actor host's gateway seals a batch at).
    pub fn transitions(&self) -> usize {
        self.transitions as usize
    }

    /// Whether nothing has been pushed yet (the actor host's gateway seals no empty batch).
    pub fn is_empty(&self) -> bool {
        self.transitions == 0 && self.episodes.is_empty()
    }

    /// The encoded batch.
    pub fn seal(self) -> Vec<u8> {
        let mut w = self.bytes;
        w.u32(self.episodes.len() as u32);
        for e in &self.episodes {
            put_episode(&mut w, e);
        }
        let mut bytes = w.into_bytes();
        bytes[Self::COUNT_AT..Self::COUNT_AT + 4].copy_from_slice(&self.transitions.to_le_bytes());
        bytes
    }
}

/// The learner host's acknowledgement: every batch of `epoch` below `next_seq` is taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ack {
    /// The epoch of the stream the learner host follows for that host; an actor host ignores
    /// an acknowledgement of another epoch (one meant for its predecessor).
    pub epoch: u64,
    /// The next batch the learner host wants: everything below it is taken, and the actor
    /// host may forget it.
    pub next_seq: u64,
}

impl Ack {
    /// 16 bytes: `epoch`, then `next_seq`, both `u64` little-endian.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::with_capacity(16);
        w.u64(self.epoch);
        w.u64(self.next_seq);
        w.into_bytes()
    }
    /// Reads what [`Ack::encode`] wrote (exactly 16 bytes); the actor host ignores one it
    /// cannot read, and the batches it would have released stay until the next.
    pub fn decode(bytes: &[u8]) -> Result<Self, WireError> {
        let mut r = Reader::new(bytes, "acknowledgement");
        let ack = Self {
            epoch: r.u64()?,
            next_seq: r.u64()?,
        };
        r.finish()?;
        Ok(ack)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_types::{ActionSource, EpisodeEnd};

    fn transition(i: u32) -> Transition {
        let mut obs = [0.0; OBS_DIM];
        obs.iter_mut()
            .enumerate()
            .for_each(|(k, x)| *x = k as f32 * 0.5 - i as f32);
        let mut t = Transition::new(
            i,
            7 + u64::from(i),
            i * 3,
            obs,
            [0.25, -1.0],
            -100.0,
            obs.map(|x| x + 1.0),
            i.is_multiple_of(2),
            i.is_multiple_of(3),
            ActionSource::Mpc,
            u64::MAX - u64::from(i),
        );
        t.source = 9; // an unknown code travels as it is
        t
    }

    fn episode(i: u32) -> EpisodeSummary {
        let mut e = EpisodeSummary::new(
            i,
            40 + u64::from(i),
            ActionSource::Policy,
            EpisodeEnd::Stuck,
            321,
            2,
            f32::NAN,
            9_000,
            12,
        );
        e.expert_fallbacks = 5;
        e.mpc_rate = 0.3;
        e.world = 4;
        e.expert_lost = 1;
        e
    }

    #[test]
    fn a_batch_reads_back_as_written() {
        let batch = Batch {
            epoch: 0xdead_beef,
            seq: 41,
            transitions: (0..5).map(transition).collect(),
            episodes: (0..2).map(episode).collect(),
        };
        let bytes = batch.encode();
        assert_eq!(bytes.len(), 24 + 5 * TRANSITION_BYTES + 2 * 56);
        let back = Batch::decode(&bytes).unwrap();
        assert_eq!(back.transitions, batch.transitions);
        assert_eq!(back.epoch, batch.epoch);
        assert_eq!(back.seq, batch.seq);
        // NaN != NaN: compare the episodes bit for bit.
        for (a, b) in back.episodes.iter().zip(&batch.episodes) {
            assert_eq!(a.episode_return.to_bits(), b.episode_return.to_bits());
            assert_eq!(
                (a.actor_id, a.steps, a.world, a.end),
                (b.actor_id, b.steps, b.world, b.end)
            );
            assert_eq!(
                (a.expert_fallbacks, a.mpc_rate, a.expert_lost),
                (b.expert_fallbacks, b.mpc_rate, b.expert_lost)
            );
        }
    }

    #[test]
    fn a_batch_written_as_it_fills_equals_the_batch_encoded_at_once() {
        let batch = Batch {
            epoch: 3,
            seq: 9,
            transitions: (0..4).map(transition).collect(),
            episodes: vec![episode(1)],
        };
        let mut w = BatchWriter::new(3, 9, 8);
        assert!(w.is_empty());
        for t in &batch.transitions {
            w.push_transition(t);
        }
        w.push_episode(batch.episodes[0]);
        assert_eq!(w.transitions(), 4);
        assert_eq!(w.seal(), batch.encode());
    }

    #[test]
    fn every_truncation_and_every_extra_byte_is_refused() {
        let bytes = Batch {
            epoch: 1,
            seq: 2,
            transitions: vec![transition(1)],
            episodes: vec![episode(1)],
        }
        .encode();
        for len in 0..bytes.len() {
            assert!(Batch::decode(&bytes[..len]).is_err(), "length {len}");
        }
        let mut longer = bytes.clone();
        longer.push(0);
        assert_eq!(
            Batch::decode(&longer),
            Err(WireError::Trailing {
                what: "transition batch",
                extra: 1
            })
        );
    }

    #[test]
    fn a_huge_count_fails_without_allocating_it() {
        let mut w = Writer::default();
        w.u64(1);
        w.u64(0);
        w.u32(u32::MAX);
        assert!(matches!(
            Batch::decode(&w.into_bytes()),
            Err(WireError::Short { .. })
        ));
    }

    #[test]
    fn status_and_weights_read_back() {
        let mut s = LearnerStatus::default();
        (s.published_unix_ns, s.updates, s.transitions_accepted) = (123, 4, 5);
        (s.transitions_rejected, s.transitions_allowed, s.buffer_len) = (6, 7, 8);
        (s.policy_version, s.updates_per_s, s.alpha) = (9, 1.5, 0.2);
        (s.critic_loss, s.actor_loss, s.rejected_by_reason) = (3.0, -1.0, [1, 2, 3, 4, 5]);
        (s.mpc_in_buffer, s.mean_q) = (2, 41.5);
        (s.expert_buffer_len, s.bc_kept_share) = (11, 0.75);
        s.set_finished(true);
        assert_eq!(decode_status(&encode_status(&s)).unwrap(), s);

        let params: Vec<f32> = (0..1000).map(|i| i as f32 / 7.0).collect();
        let w = decode_weights(&encode_weights(3, 99, &params)).unwrap();
        assert_eq!((w.version, w.updates), (3, 99));
        assert_eq!(w.params, params);
        let bytes = encode_weights(3, 99, &params);
        let short = decode_weights(&bytes[..bytes.len() - 1]).err().unwrap();
        assert!(matches!(short, WireError::Short { .. }), "{short}");
        let long = [&bytes[..], &[0u8; 4]].concat();
        let long = decode_weights(&long).err().unwrap();
        assert!(
            matches!(long, WireError::Trailing { extra: 4, .. }),
            "{long}"
        );
    }

    #[test]
    fn the_encoding_covers_every_byte_of_the_shared_memory_layout() {
        // Transition has no padding: every byte of its layout is a field, and the wire form
        // holds them all (the u8 reserve is the one byte left out). A field added to the
        // struct fails this test until the codec (and SCHEMA) follow. The status leaves out its
        // 7 reserved bytes.
        assert_eq!(TRANSITION_BYTES + 1, std::mem::size_of::<Transition>());
        assert_eq!(
            encode_status(&LearnerStatus::default()).len() + 7,
            std::mem::size_of::<LearnerStatus>()
        );
        let mut w = Writer::default();
        put_episode(&mut w, &EpisodeSummary::default());
        // 4 reserved bytes and 4 of trailing alignment.
        assert_eq!(
            w.into_bytes().len() + 4 + 4,
            std::mem::size_of::<EpisodeSummary>()
        );
    }
}
