//! One replay ring: a preallocated ring of transitions stored as a struct of arrays.
//!
//! Struct of arrays because a batch gathers one column at a time into contiguous host memory
//! that becomes a tensor without reshuffling, and because the raw little-endian checkpoint of a
//! column is a single write. Every transition keeps its source (MPC or policy) and the policy
//! version that produced it, so the GPS baseline can select MPC data and policy lag is
//! measurable.

use std::io::{Read, Write};

use rand::Rng;
use shm_types::{ACT_DIM, ActionSource, OBS_DIM, Transition};

/// One sampled batch in host memory, row-major (`batch x dim`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Batch {
    /// Rows `B`: every column holds `size` rows once filled.
    pub size: usize,
    /// `B x OBS_DIM`: the state `s` the action was taken in.
    pub observation: Vec<f32>,
    /// `B x ACT_DIM`: the executed action, in [-1, 1].
    pub action: Vec<f32>,
    /// `B`: the step's reward.
    pub reward: Vec<f32>,
    /// `B x OBS_DIM`: the state `s'` after the step.
    pub next_observation: Vec<f32>,
    /// 1.0 where the transition was terminal (no bootstrap); truncations bootstrap, so 0.0.
    pub done: Vec<f32>,
    /// 1.0 where the MPC chose the action (the behaviour-cloning term's rows), else 0.0.
    pub mpc: Vec<f32>,
}

impl Batch {
    pub(crate) fn clear(&mut self, size: usize) {
        self.size = size;
        for v in [
            &mut self.observation,
            &mut self.action,
            &mut self.reward,
            &mut self.next_observation,
            &mut self.done,
            &mut self.mpc,
        ] {
            v.clear();
        }
    }
}

/// Ring buffer of transitions; the oldest is overwritten when full.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayBuffer {
    capacity: usize,
    len: usize,
    /// Slot the next push writes.
    head: usize,
    mpc_count: usize,
    observation: Vec<f32>,
    next_observation: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    terminal: Vec<u8>,
    truncated: Vec<u8>,
    source: Vec<u8>,
    actor_id: Vec<u32>,
    step: Vec<u32>,
    episode: Vec<u64>,
    policy_version: Vec<u64>,
}

const MAGIC: &[u8; 8] = b"MPCNAVRB";
const FORMAT_VERSION: u32 = 1;

impl ReplayBuffer {
    /// Allocates (and touches) every column for `capacity` transitions up front, so a long run
    /// never reallocates or page-faults its way through the buffer.
    pub fn new(capacity: usize) -> Self {
        assert!(capacity > 0, "replay capacity must be > 0");
        Self {
            capacity,
            len: 0,
            head: 0,
            mpc_count: 0,
            observation: vec![0.0; capacity * OBS_DIM],
            next_observation: vec![0.0; capacity * OBS_DIM],
            action: vec![0.0; capacity * ACT_DIM],
            reward: vec![0.0; capacity],
            terminal: vec![0; capacity],
            truncated: vec![0; capacity],
            source: vec![0; capacity],
            actor_id: vec![0; capacity],
            step: vec![0; capacity],
            episode: vec![0; capacity],
            policy_version: vec![0; capacity],
        }
    }

    /// Transitions the ring holds before it overwrites its oldest: `replay_capacity`, or
    /// `[demonstrations] capacity` for the expert ring.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Transitions held now, at most [`Self::capacity`].
    pub fn len(&self) -> usize {
        self.len
    }

    /// True until the first push; sampling an empty ring panics.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Transitions from the MPC currently held.
    pub fn mpc_len(&self) -> usize {
        self.mpc_count
    }

    /// Stores a (validated) transition, overwriting the oldest when full.
    pub fn push(&mut self, t: &Transition) {
        let i = self.head;
        if self.len == self.capacity && self.source[i] == ActionSource::Mpc as u8 {
            self.mpc_count -= 1;
        }
        if t.source == ActionSource::Mpc as u8 {
            self.mpc_count += 1;
        }
        self.observation[i * OBS_DIM..(i + 1) * OBS_DIM].copy_from_slice(&t.observation);
        self.next_observation[i * OBS_DIM..(i + 1) * OBS_DIM].copy_from_slice(&t.next_observation);
        self.action[i * ACT_DIM..(i + 1) * ACT_DIM].copy_from_slice(&t.action);
        self.reward[i] = t.reward;
        self.terminal[i] = t.terminal;
        self.truncated[i] = t.truncated;
        self.source[i] = t.source;
        self.actor_id[i] = t.actor_id;
        self.step[i] = t.step;
        self.episode[i] = t.episode;
        self.policy_version[i] = t.policy_version;
        self.head = (self.head + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// The transition in slot `i` (0 = oldest held), rebuilt as it arrived.
    pub fn get(&self, i: usize) -> Option<Transition> {
        if i >= self.len {
            return None;
        }
        let slot = (self.head + self.capacity - self.len + i) % self.capacity;
        Some(self.at_slot(slot))
    }

    fn at_slot(&self, s: usize) -> Transition {
        let mut t = Transition::new(
            self.actor_id[s],
            self.episode[s],
            self.step[s],
            self.observation[s * OBS_DIM..(s + 1) * OBS_DIM]
                .try_into()
                .unwrap(),
            self.action[s * ACT_DIM..(s + 1) * ACT_DIM]
                .try_into()
                .unwrap(),
            self.reward[s],
            self.next_observation[s * OBS_DIM..(s + 1) * OBS_DIM]
                .try_into()
                .unwrap(),
            self.terminal[s] != 0,
            self.truncated[s] != 0,
            ActionSource::Policy,
            self.policy_version[s],
        );
        t.source = self.source[s];
        t
    }

    /// Fills `batch` with `size` transitions drawn uniformly with replacement.
    /// Panics on an empty buffer (callers check `len()` first).
    pub fn sample_into<R: Rng>(&self, rng: &mut R, size: usize, batch: &mut Batch) {
        batch.clear(size);
        self.append_sample(rng, size, batch);
    }

    /// Appends `rows` transitions drawn uniformly with replacement to `batch` (whose `size`
    /// the caller sets). Panics on an empty buffer.
    pub(crate) fn append_sample<R: Rng>(&self, rng: &mut R, rows: usize, batch: &mut Batch) {
        assert!(self.len > 0, "sampling an empty replay buffer");
        for _ in 0..rows {
            let slot = rng.random_range(0..self.len);
            self.gather(slot, batch);
        }
    }

    /// Like [`Self::sample_into`] but only MPC transitions (for the GPS baseline). Rejection
    /// sampling keeps the draw uniform over the MPC subset without an index that the ring's
    /// overwrites would have to maintain; `None` when no MPC transition is held.
    pub fn sample_mpc_into<R: Rng>(
        &self,
        rng: &mut R,
        size: usize,
        batch: &mut Batch,
    ) -> Option<()> {
        if self.mpc_count == 0 {
            return None;
        }
        batch.clear(size);
        while batch.reward.len() < size {
            let slot = rng.random_range(0..self.len);
            if self.source[slot] == ActionSource::Mpc as u8 {
                self.gather(slot, batch);
            }
        }
        Some(())
    }

    fn gather(&self, s: usize, batch: &mut Batch) {
        batch
            .observation
            .extend_from_slice(&self.observation[s * OBS_DIM..(s + 1) * OBS_DIM]);
        batch
            .next_observation
            .extend_from_slice(&self.next_observation[s * OBS_DIM..(s + 1) * OBS_DIM]);
        batch
            .action
            .extend_from_slice(&self.action[s * ACT_DIM..(s + 1) * ACT_DIM]);
        batch.reward.push(self.reward[s]);
        batch.done.push(f32::from(self.terminal[s]));
        batch
            .mpc
            .push(f32::from(self.source[s] == ActionSource::Mpc as u8));
    }

    /// Writes the buffer as raw little-endian columns (only the `len` filled slots) after a
    /// header, followed by a CRC-32 of everything before it.
    pub fn write_to<W: Write>(&self, w: W) -> std::io::Result<()> {
        let mut w = CrcWriter::new(w);
        w.write_all(MAGIC)?;
        w.write_all(&FORMAT_VERSION.to_le_bytes())?;
        w.write_all(&(OBS_DIM as u32).to_le_bytes())?;
        w.write_all(&(ACT_DIM as u32).to_le_bytes())?;
        for v in [self.capacity, self.len, self.head] {
            w.write_all(&(v as u64).to_le_bytes())?;
        }
        let n = self.len;
        write_f32s(&mut w, &self.observation[..n * OBS_DIM])?;
        write_f32s(&mut w, &self.next_observation[..n * OBS_DIM])?;
        write_f32s(&mut w, &self.action[..n * ACT_DIM])?;
        write_f32s(&mut w, &self.reward[..n])?;
        w.write_all(&self.terminal[..n])?;
        w.write_all(&self.truncated[..n])?;
        w.write_all(&self.source[..n])?;
        write_le(&mut w, &self.actor_id[..n], u32::to_le_bytes)?;
        write_le(&mut w, &self.step[..n], u32::to_le_bytes)?;
        write_le(&mut w, &self.episode[..n], u64::to_le_bytes)?;
        write_le(&mut w, &self.policy_version[..n], u64::to_le_bytes)?;
        let crc = w.hasher.clone().finalize();
        w.inner.write_all(&crc.to_le_bytes())?;
        w.inner.flush()
    }

    /// Reads what [`Self::write_to`] wrote into a ring of `expected_capacity`; a wrong magic,
    /// version, shape, capacity or checksum is an error that names the problem. The capacity is
    /// checked before anything is allocated, so a corrupt header cannot ask for terabytes.
    pub fn read_from<R: Read>(r: R, expected_capacity: usize) -> Result<Self, ReplayError> {
        let mut r = CrcReader::new(r);
        let mut magic = [0u8; 8];
        r.read_exact(&mut magic)?;
        if &magic != MAGIC {
            return Err(ReplayError::BadMagic);
        }
        let version = read_u32(&mut r)?;
        if version != FORMAT_VERSION {
            return Err(ReplayError::Version { found: version });
        }
        let (obs, act) = (read_u32(&mut r)? as usize, read_u32(&mut r)? as usize);
        if obs != OBS_DIM || act != ACT_DIM {
            return Err(ReplayError::Shape { obs, act });
        }
        let capacity = read_u64(&mut r)? as usize;
        let len = read_u64(&mut r)? as usize;
        let head = read_u64(&mut r)? as usize;
        if capacity != expected_capacity {
            return Err(ReplayError::Capacity {
                found: capacity,
                expected: expected_capacity,
            });
        }
        if !(capacity > 0 && len <= capacity && head < capacity && (len == capacity || head == len))
        {
            return Err(ReplayError::Header {
                capacity,
                len,
                head,
            });
        }
        let mut b = Self::new(capacity);
        b.len = len;
        b.head = head;
        read_f32s(&mut r, &mut b.observation[..len * OBS_DIM])?;
        read_f32s(&mut r, &mut b.next_observation[..len * OBS_DIM])?;
        read_f32s(&mut r, &mut b.action[..len * ACT_DIM])?;
        read_f32s(&mut r, &mut b.reward[..len])?;
        r.read_exact(&mut b.terminal[..len])?;
        r.read_exact(&mut b.truncated[..len])?;
        r.read_exact(&mut b.source[..len])?;
        read_le(&mut r, &mut b.actor_id[..len], u32::from_le_bytes)?;
        read_le(&mut r, &mut b.step[..len], u32::from_le_bytes)?;
        read_le(&mut r, &mut b.episode[..len], u64::from_le_bytes)?;
        read_le(&mut r, &mut b.policy_version[..len], u64::from_le_bytes)?;
        let computed = r.hasher.clone().finalize();
        let mut stored = [0u8; 4];
        r.inner.read_exact(&mut stored)?;
        if u32::from_le_bytes(stored) != computed {
            return Err(ReplayError::Checksum);
        }
        b.mpc_count = b.source[..len]
            .iter()
            .filter(|&&s| s == ActionSource::Mpc as u8)
            .count();
        Ok(b)
    }
}

/// Why a replay buffer file could not be read back.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The file does not start with `MPCNAVRB`: not a replay buffer.
    #[error("not an mpcnav replay buffer file (bad magic)")]
    BadMagic,
    /// The file's format version is not the one this build reads (1).
    #[error("replay buffer format {found} is not supported (this build reads {FORMAT_VERSION})")]
    Version {
        /// The version the file states.
        found: u32,
    },
    /// The buffer was written for other observation or action dimensions than this build's
    /// `OBS_DIM` and `ACT_DIM`.
    #[error(
        "replay buffer holds {obs}-d observations and {act}-d actions, this build uses {OBS_DIM} and {ACT_DIM}"
    )]
    Shape {
        /// The observation dimension in the file.
        obs: usize,
        /// The action dimension in the file.
        act: usize,
    },
    /// The header contradicts itself (capacity 0, more transitions than capacity, the head outside
    /// the ring, or a partly filled ring whose head is not at its length): the file is corrupt.
    #[error("corrupt replay buffer header (capacity {capacity}, len {len}, head {head})")]
    Header {
        /// The capacity the header states, transitions.
        capacity: usize,
        /// The transitions the header says are held.
        len: usize,
        /// The slot the header says the next push writes.
        head: usize,
    },
    /// The file holds a ring of another capacity than the one it is read into (the config's).
    #[error("replay buffer has capacity {found}, {expected} expected")]
    Capacity {
        /// The capacity the header states, transitions.
        found: usize,
        /// The capacity of the ring being restored, transitions.
        expected: usize,
    },
    /// The CRC-32 after the columns does not match them: the file is corrupt or cut short.
    #[error("replay buffer checksum mismatch: the file is corrupt or truncated")]
    Checksum,
    /// A read failed or the file ended early.
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

struct CrcWriter<W> {
    inner: W,
    hasher: crc32fast::Hasher,
}

impl<W: Write> CrcWriter<W> {
    fn new(inner: W) -> Self {
        Self {
            inner,
            hasher: crc32fast::Hasher::new(),
        }
    }
}

impl<W: Write> Write for CrcWriter<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.hasher.update(&buf[..n]);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

struct CrcReader<R> {
    inner: R,
    hasher: crc32fast::Hasher,
}

impl<R: Read> CrcReader<R> {
    fn new(inner: R) -> Self {
        Self {
            inner,
            hasher: crc32fast::Hasher::new(),
        }
    }
}

impl<R: Read> Read for CrcReader<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.hasher.update(&buf[..n]);
        Ok(n)
    }
}

/// Chunked conversion: bounded scratch memory whatever the column length.
fn write_le<W: Write, T: Copy, const N: usize>(
    w: &mut W,
    values: &[T],
    to_bytes: fn(T) -> [u8; N],
) -> std::io::Result<()> {
    let mut scratch = Vec::with_capacity(N * 8192);
    for chunk in values.chunks(8192) {
        scratch.clear();
        for &v in chunk {
            scratch.extend_from_slice(&to_bytes(v));
        }
        w.write_all(&scratch)?;
    }
    Ok(())
}

fn read_le<R: Read, T, const N: usize>(
    r: &mut R,
    out: &mut [T],
    from_bytes: fn([u8; N]) -> T,
) -> std::io::Result<()> {
    let mut scratch = vec![0u8; N * 8192];
    for chunk in out.chunks_mut(8192) {
        let bytes = &mut scratch[..chunk.len() * N];
        r.read_exact(bytes)?;
        for (v, b) in chunk.iter_mut().zip(bytes.chunks_exact(N)) {
            *v = from_bytes(b.try_into().unwrap());
        }
    }
    Ok(())
}

fn write_f32s<W: Write>(w: &mut W, values: &[f32]) -> std::io::Result<()> {
    write_le(w, values, f32::to_le_bytes)
}

fn read_f32s<R: Read>(r: &mut R, out: &mut [f32]) -> std::io::Result<()> {
    read_le(r, out, f32::from_le_bytes)
}

fn read_u32<R: Read>(r: &mut R) -> std::io::Result<u32> {
    let mut b = [0u8; 4];
    r.read_exact(&mut b)?;
    Ok(u32::from_le_bytes(b))
}

fn read_u64<R: Read>(r: &mut R) -> std::io::Result<u64> {
    let mut b = [0u8; 8];
    r.read_exact(&mut b)?;
    Ok(u64::from_le_bytes(b))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// A transition whose every field encodes `k`, so a slot's content identifies its origin.
    pub(crate) fn numbered(k: u32, source: ActionSource) -> Transition {
        let mut obs = [0.0; OBS_DIM];
        obs[0] = k as f32;
        let mut next = [0.0; OBS_DIM];
        next[1] = k as f32 + 0.5;
        Transition::new(
            k % 4,
            u64::from(k) / 10,
            k % 10,
            obs,
            [0.25, -0.5],
            k as f32,
            next,
            k.is_multiple_of(3),
            k.is_multiple_of(5),
            source,
            u64::from(k) * 7,
        )
    }

    #[test]
    fn wraps_around_keeping_the_newest() {
        let mut b = ReplayBuffer::new(5);
        for k in 0..12 {
            let src = if k % 2 == 0 {
                ActionSource::Mpc
            } else {
                ActionSource::Policy
            };
            b.push(&numbered(k, src));
        }
        assert_eq!(b.len(), 5);
        let held: Vec<u32> = (0..5).map(|i| b.get(i).unwrap().reward as u32).collect();
        assert_eq!(held, vec![7, 8, 9, 10, 11]);
        assert_eq!(b.get(2).unwrap(), numbered(9, ActionSource::Policy));
        // 8 and 10 are the MPC ones left.
        assert_eq!(b.mpc_len(), 2);
        assert!(b.get(5).is_none());
    }

    #[test]
    fn sampling_is_uniform_over_held_slots_and_rows_stay_aligned() {
        let mut b = ReplayBuffer::new(10);
        for k in 0..25 {
            b.push(&numbered(k, ActionSource::Policy));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut batch = Batch::default();
        let mut counts = [0usize; 25];
        for _ in 0..200 {
            b.sample_into(&mut rng, 50, &mut batch);
            assert_eq!(batch.observation.len(), 50 * OBS_DIM);
            for row in 0..50 {
                let k = batch.reward[row] as usize;
                counts[k] += 1;
                // Every column of a row comes from the same transition.
                assert_eq!(batch.observation[row * OBS_DIM], k as f32);
                assert_eq!(batch.next_observation[row * OBS_DIM + 1], k as f32 + 0.5);
                assert_eq!(batch.done[row], if k.is_multiple_of(3) { 1.0 } else { 0.0 });
            }
        }
        assert!(
            counts[..15].iter().all(|&c| c == 0),
            "overwritten slots sampled"
        );
        // 10_000 draws over 10 slots: each expects 1000, binomial sd ~30.
        assert!(
            counts[15..].iter().all(|&c| (850..1150).contains(&c)),
            "{counts:?}"
        );
    }

    #[test]
    fn mpc_sampling_sees_only_mpc_rows() {
        let mut b = ReplayBuffer::new(64);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut batch = Batch::default();
        assert!(b.sample_mpc_into(&mut rng, 8, &mut batch).is_none());
        for k in 0..64 {
            let src = if k % 8 == 0 {
                ActionSource::Mpc
            } else {
                ActionSource::Policy
            };
            b.push(&numbered(k, src));
        }
        b.sample_mpc_into(&mut rng, 100, &mut batch).unwrap();
        assert!(batch.reward.iter().all(|&r| (r as u32).is_multiple_of(8)));
    }

    #[test]
    fn round_trip_is_bit_identical_and_corruption_is_caught() {
        let mut b = ReplayBuffer::new(7);
        for k in 0..10 {
            b.push(&numbered(k, ActionSource::Mpc));
        }
        let mut bytes = Vec::new();
        b.write_to(&mut bytes).unwrap();
        let back = ReplayBuffer::read_from(&bytes[..], 7).unwrap();
        assert_eq!(back, b);
        let mut bad = bytes.clone();
        bad[60] ^= 1;
        let err = ReplayBuffer::read_from(&bad[..], 7)
            .unwrap_err()
            .to_string();
        assert!(err.contains("checksum"), "{err}");
        assert!(ReplayBuffer::read_from(&bytes[..bytes.len() - 3], 7).is_err());
        // A header claiming an absurd capacity is refused before any allocation (the capacity
        // is the u64 after magic, version and the two dims: bytes 20..28).
        let mut huge = bytes.clone();
        huge[20..28].copy_from_slice(&(1u64 << 60).to_le_bytes());
        let err = ReplayBuffer::read_from(&huge[..], 7).unwrap_err();
        assert!(
            matches!(err, ReplayError::Capacity { found, expected: 7 } if found == 1 << 60),
            "{err}"
        );
    }
}
