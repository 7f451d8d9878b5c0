//! CDR (OMG XCDR1, "plain CDR") encoding of a [`Transition`], as ROS 2 puts it on the wire.
//!
//! A message is a 4-byte encapsulation header followed by the fields in schema order. Each
//! primitive is aligned to its own size, measured from the first byte *after* the header; the
//! padding bytes are zero. Fixed-size arrays have no length prefix. We write little-endian
//! (`00 01 00 00`) and read both byte orders, because other CDR writers may pick big-endian.

use shm_types::{ACT_DIM, ActionSource, OBS_DIM, Transition};

use crate::schema::ENCODED_LEN;

/// Encapsulation identifier of little-endian plain CDR.
const CDR_LE: [u8; 2] = [0x00, 0x01];
/// Encapsulation identifier of big-endian plain CDR.
const CDR_BE: [u8; 2] = [0x00, 0x00];
const HEADER_LEN: usize = 4;
/// Most trailing bytes a CDR writer may leave after the last field: alignment padding, which
/// ROS 2 writers add to round a message up to a multiple of 4 (we tolerate up to 7).
const MAX_TRAILING: usize = 7;

/// Why bytes are not a valid encoded transition.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// The message (its length in bytes given) is shorter than the 4-byte encapsulation
    /// header, so not even its byte order can be read: an empty or cut message record.
    #[error("message of {0} bytes is too short for a CDR encapsulation header")]
    NoHeader(usize),
    /// The first two header bytes (given) name neither little-endian (`00 01`) nor big-endian
    /// (`00 00`) plain CDR: the message is in another representation (XCDR2, PL_CDR, ...) or
    /// not CDR at all.
    #[error(
        "unsupported CDR encapsulation {0:02x} {1:02x} (expected plain CDR: 00 01 little-endian or 00 00 big-endian)"
    )]
    Encapsulation(u8, u8),
    /// The message ends before the named field is complete (alignment padding counted): it
    /// is shorter than the 244 bytes of schema version 1, e.g. written for another schema.
    #[error("message ends inside field {field} (needs {needed} bytes, has {len})")]
    Truncated {
        /// Schema name of the field that does not fit (`"observation"`, ...).
        field: &'static str,
        /// Message length, header included, that the field's end requires.
        needed: usize,
        /// Actual message length in bytes, header included.
        len: usize,
    },
    /// A `bool` field holds a byte other than 0 or 1, which CDR does not allow.
    #[error("field {field} holds {value}, which is not a valid bool (0 or 1)")]
    BadBool {
        /// Schema name of the field (`"terminal"` or `"truncated"`).
        field: &'static str,
        /// The byte found.
        value: u8,
    },
    /// The `source` byte (given) is none of the codes `SOURCE_MPC=0`, `SOURCE_POLICY=1`,
    /// `SOURCE_REPLAY=2` of the schema, so no [`ActionSource`] matches it.
    #[error("field source holds unknown action-source code {0}")]
    BadSource(u8),
    /// More bytes (count given) follow `policy_version` than the at most 7 of trailing
    /// padding a CDR writer may add: the message is longer than this schema version's.
    #[error("{0} unexpected bytes after the last field")]
    Trailing(usize),
}

/// Appends CDR primitives to a buffer, aligning each to its size relative to the body start.
struct CdrWriter<'a> {
    buf: &'a mut Vec<u8>,
    body_start: usize,
}

impl<'a> CdrWriter<'a> {
    fn little_endian(buf: &'a mut Vec<u8>) -> Self {
        buf.extend_from_slice(&CDR_LE);
        buf.extend_from_slice(&[0, 0]); // options: unused by plain CDR
        let body_start = buf.len();
        Self { buf, body_start }
    }

    fn align(&mut self, size: usize) {
        let pos = self.buf.len() - self.body_start;
        let pad = (size - pos % size) % size;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    fn u64(&mut self, v: u64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    fn f32s(&mut self, v: &[f32]) {
        self.align(4);
        for x in v {
            self.buf.extend_from_slice(&x.to_le_bytes());
        }
    }
}

/// Appends the CDR encoding of `t` (header included, [`ENCODED_LEN`] bytes) to `out`.
pub fn encode_into(t: &Transition, out: &mut Vec<u8>) {
    out.reserve(ENCODED_LEN);
    let mut w = CdrWriter::little_endian(out);
    w.u32(t.actor_id);
    w.u64(t.episode);
    w.u32(t.step);
    w.f32s(&t.observation);
    w.f32s(&t.action);
    w.f32s(&[t.reward]);
    w.f32s(&t.next_observation);
    w.u8(t.is_terminal() as u8);
    w.u8(t.is_truncated() as u8);
    w.u8(t.source);
    w.u64(t.policy_version);
}

/// The CDR encoding of `t`.
pub fn encode(t: &Transition) -> Vec<u8> {
    let mut out = Vec::with_capacity(ENCODED_LEN);
    encode_into(t, &mut out);
    out
}

/// Reads CDR primitives in either byte order, bounds-checked.
struct CdrReader<'a> {
    body: &'a [u8],
    pos: usize,
    big_endian: bool,
}

impl<'a> CdrReader<'a> {
    fn new(bytes: &'a [u8]) -> Result<Self, CdrError> {
        if bytes.len() < HEADER_LEN {
            return Err(CdrError::NoHeader(bytes.len()));
        }
        let big_endian = match [bytes[0], bytes[1]] {
            CDR_LE => false,
            CDR_BE => true,
            _ => return Err(CdrError::Encapsulation(bytes[0], bytes[1])),
        };
        Ok(Self {
            body: &bytes[HEADER_LEN..],
            pos: 0,
            big_endian,
        })
    }

    fn take<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], CdrError> {
        self.pos += (N - self.pos % N) % N;
        let end = self.pos + N;
        let bytes = self
            .body
            .get(self.pos..end)
            .ok_or(CdrError::Truncated {
                field,
                needed: HEADER_LEN + end,
                len: HEADER_LEN + self.body.len(),
            })?
            .try_into()
            .expect("slice of length N");
        self.pos = end;
        Ok(bytes)
    }

    fn u8(&mut self, field: &'static str) -> Result<u8, CdrError> {
        Ok(self.take::<1>(field)?[0])
    }

    fn bool(&mut self, field: &'static str) -> Result<bool, CdrError> {
        match self.u8(field)? {
            0 => Ok(false),
            1 => Ok(true),
            value => Err(CdrError::BadBool { field, value }),
        }
    }

    fn u32(&mut self, field: &'static str) -> Result<u32, CdrError> {
        let b = self.take::<4>(field)?;
        Ok(if self.big_endian {
            u32::from_be_bytes(b)
        } else {
            u32::from_le_bytes(b)
        })
    }

    fn u64(&mut self, field: &'static str) -> Result<u64, CdrError> {
        let b = self.take::<8>(field)?;
        Ok(if self.big_endian {
            u64::from_be_bytes(b)
        } else {
            u64::from_le_bytes(b)
        })
    }

    fn f32(&mut self, field: &'static str) -> Result<f32, CdrError> {
        Ok(f32::from_bits(self.u32(field)?))
    }

    fn f32s<const N: usize>(&mut self, field: &'static str) -> Result<[f32; N], CdrError> {
        let mut out = [0.0; N];
        for x in &mut out {
            *x = self.f32(field)?;
        }
        Ok(out)
    }

    fn finish(self) -> Result<(), CdrError> {
        match self.body.len() - self.pos {
            n if n <= MAX_TRAILING => Ok(()),
            n => Err(CdrError::Trailing(n)),
        }
    }
}

/// Decodes one CDR-encoded transition (either byte order).
pub fn decode(bytes: &[u8]) -> Result<Transition, CdrError> {
    let mut r = CdrReader::new(bytes)?;
    let actor_id = r.u32("actor_id")?;
    let episode = r.u64("episode")?;
    let step = r.u32("step")?;
    let observation: [f32; OBS_DIM] = r.f32s("observation")?;
    let action: [f32; ACT_DIM] = r.f32s("action")?;
    let reward = r.f32("reward")?;
    let next_observation: [f32; OBS_DIM] = r.f32s("next_observation")?;
    let terminal = r.bool("terminal")?;
    let truncated = r.bool("truncated")?;
    let code = r.u8("source")?;
    let source = ActionSource::from_code(code).ok_or(CdrError::BadSource(code))?;
    let policy_version = r.u64("policy_version")?;
    r.finish()?;
    Ok(Transition::new(
        actor_id,
        episode,
        step,
        observation,
        action,
        reward,
        next_observation,
        terminal,
        truncated,
        source,
        policy_version,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Transition {
        let mut obs = [0.0f32; OBS_DIM];
        let mut next = [0.0f32; OBS_DIM];
        obs[0] = 1.0;
        obs[23] = -2.0;
        next[0] = 0.5;
        Transition::new(
            0x0102_0304,
            0x1112_1314_1516_1718,
            0x2122_2324,
            obs,
            [0.25, -1.0],
            100.0,
            next,
            true,
            false,
            ActionSource::Policy,
            0x3132_3334_3536_3738,
        )
    }

    /// The expected bytes, written out by hand from the layout rules (offsets after the header):
    /// actor_id @0, pad 4..8, episode @8, step @16, observation @20..116, action @116..124,
    /// reward @124, next_observation @128..224, terminal @224, truncated @225, source @226,
    /// pad 227..232, policy_version @232..240.
    fn hand_encoded() -> Vec<u8> {
        let mut b = vec![0x00, 0x01, 0x00, 0x00];
        b.extend([0x04, 0x03, 0x02, 0x01]); // actor_id
        b.extend([0, 0, 0, 0]); // pad to 8
        b.extend([0x18, 0x17, 0x16, 0x15, 0x14, 0x13, 0x12, 0x11]); // episode
        b.extend([0x24, 0x23, 0x22, 0x21]); // step
        b.extend([0x00, 0x00, 0x80, 0x3f]); // observation[0] = 1.0
        b.extend([0u8; 22 * 4]); // observation[1..23] = 0
        b.extend([0x00, 0x00, 0x00, 0xc0]); // observation[23] = -2.0
        b.extend([0x00, 0x00, 0x80, 0x3e]); // action[0] = 0.25
        b.extend([0x00, 0x00, 0x80, 0xbf]); // action[1] = -1.0
        b.extend([0x00, 0x00, 0xc8, 0x42]); // reward = 100.0
        b.extend([0x00, 0x00, 0x00, 0x3f]); // next_observation[0] = 0.5
        b.extend([0u8; 23 * 4]);
        b.extend([1, 0, 1]); // terminal, truncated, source = policy
        b.extend([0; 5]); // pad 227 -> 232
        b.extend([0x38, 0x37, 0x36, 0x35, 0x34, 0x33, 0x32, 0x31]); // policy_version
        b
    }

    #[test]
    fn encoding_matches_hand_computed_bytes() {
        let bytes = encode(&sample());
        assert_eq!(bytes.len(), ENCODED_LEN);
        assert_eq!(bytes, hand_encoded());
    }

    #[test]
    fn decoding_hand_computed_bytes_gives_the_transition() {
        assert_eq!(decode(&hand_encoded()), Ok(sample()));
    }

    #[test]
    fn big_endian_messages_decode() {
        let le = hand_encoded();
        let mut be = vec![0x00, 0x00, 0x00, 0x00];
        // Same layout, every multi-byte primitive byte-swapped: 4-byte words up to 224, then
        // the three single bytes, the padding and the 8-byte words.
        let body = &le[4..];
        let mut i = 0;
        while i < 224 {
            let n = if i == 8 { 8 } else { 4 };
            be.extend(body[i..i + n].iter().rev());
            i += n;
        }
        be.extend(&body[224..232]);
        be.extend(body[232..240].iter().rev());
        assert_eq!(decode(&be), Ok(sample()));
    }

    #[test]
    fn round_trip_keeps_non_finite_and_negative_zero_bits() {
        let mut t = sample();
        t.observation[3] = f32::NAN;
        t.next_observation[5] = -0.0;
        t.reward = f32::INFINITY;
        let back = decode(&encode(&t)).unwrap();
        assert!(back.observation[3].is_nan());
        assert_eq!(back.next_observation[5].to_bits(), (-0.0f32).to_bits());
        assert_eq!(back.reward, f32::INFINITY);
    }

    #[test]
    fn bad_inputs_are_errors_not_panics() {
        let good = hand_encoded();
        assert_eq!(decode(&good[..2]), Err(CdrError::NoHeader(2)));
        assert_eq!(
            decode(&[0x00, 0x07, 0, 0]),
            Err(CdrError::Encapsulation(0, 7))
        );
        for cut in 4..good.len() {
            assert!(
                matches!(decode(&good[..cut]), Err(CdrError::Truncated { .. })),
                "cut at {cut}"
            );
        }
        let mut bad_bool = good.clone();
        bad_bool[4 + 224] = 2;
        assert_eq!(
            decode(&bad_bool),
            Err(CdrError::BadBool {
                field: "terminal",
                value: 2
            })
        );
        let mut bad_source = good.clone();
        bad_source[4 + 226] = 9;
        assert_eq!(decode(&bad_source), Err(CdrError::BadSource(9)));
        let mut padded = good.clone();
        padded.extend([0; 4]);
        assert!(decode(&padded).is_ok());
        padded.extend([0; 8]);
        assert_eq!(decode(&padded), Err(CdrError::Trailing(12)));
    }
}
