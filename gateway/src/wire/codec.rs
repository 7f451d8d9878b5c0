//! The field codec under every message: little-endian writes, length-checked reads.

/// Why bytes from the link could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// The message ended before a field did (truncated, or a count larger than what follows).
    #[error("{what}: message ends after {got} bytes, {need} needed")]
    Short {
        /// The kind of message ("transition batch", "weights", ...).
        what: &'static str,
        /// The message's length in bytes.
        got: usize,
        /// How many bytes the message would need to hold the field being read (all the
        /// parameters, for weights).
        need: usize,
    },
    /// Bytes were left over after the last field: the peer wrote a layout this side does not
    /// know, so the whole message is refused rather than half read.
    #[error("{what}: {extra} bytes after the end of the message")]
    Trailing {
        /// The kind of message.
        what: &'static str,
        /// How many bytes were left.
        extra: usize,
    },
    /// A text field's bytes are not UTF-8.
    #[error("{what}: text is not UTF-8")]
    Text {
        /// The kind of message.
        what: &'static str,
    },
    /// A tag byte selecting a message's variant has no meaning here.
    #[error("{what}: unknown tag {tag}")]
    Tag {
        /// The kind of message.
        what: &'static str,
        /// The tag read.
        tag: u8,
    },
}

/// Appends little-endian fields to a buffer.
#[derive(Default)]
pub struct Writer(Vec<u8>);

impl Writer {
    /// An empty writer with room for `bytes` bytes, so a message of known size is written
    /// without reallocating.
    pub fn with_capacity(bytes: usize) -> Self {
        Self(Vec::with_capacity(bytes))
    }
    /// Appends one byte.
    pub fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
    /// Appends 4 bytes, little-endian.
    pub fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    /// Appends 8 bytes, little-endian.
    pub fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    /// Appends the 4 bytes of an IEEE 754 single, little-endian (NaN payloads kept bit for
    /// bit).
    pub fn f32(&mut self, v: f32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    /// Appends each value as [`Writer::f32`] does, with no count: the reader must know the
    /// length (a fixed-size array, or a count written before).
    pub fn f32s(&mut self, v: &[f32]) {
        for &x in v {
            self.f32(x);
        }
    }
    /// Appends a text: its length in bytes as a `u32`, then its UTF-8 bytes.
    pub fn text(&mut self, s: &str) {
        self.u32(s.len() as u32);
        self.0.extend_from_slice(s.as_bytes());
    }
    /// The bytes written: the message, ready to put on the link.
    pub fn into_bytes(self) -> Vec<u8> {
        self.0
    }
}

/// Reads little-endian fields, failing on a short message.
pub struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
    what: &'static str,
}

impl<'a> Reader<'a> {
    /// A reader at the start of `bytes`; `what` names the kind of message in every
    /// [`WireError`] it returns.
    pub fn new(bytes: &'a [u8], what: &'static str) -> Self {
        Self { bytes, at: 0, what }
    }
    /// The next `len` bytes, or how many the message was short of.
    fn bytes(&mut self, len: usize) -> Result<&'a [u8], WireError> {
        let end = self.at + len;
        let chunk = self.bytes.get(self.at..end).ok_or(WireError::Short {
            what: self.what,
            got: self.bytes.len(),
            need: end,
        })?;
        self.at = end;
        Ok(chunk)
    }
    fn take<const N: usize>(&mut self) -> Result<[u8; N], WireError> {
        Ok(self.bytes(N)?.try_into().expect("chunk has N bytes"))
    }
    /// Reads one byte.
    pub fn u8(&mut self) -> Result<u8, WireError> {
        Ok(self.take::<1>()?[0])
    }
    /// Reads a little-endian `u32` (4 bytes).
    pub fn u32(&mut self) -> Result<u32, WireError> {
        Ok(u32::from_le_bytes(self.take()?))
    }
    /// Reads a little-endian `u64` (8 bytes).
    pub fn u64(&mut self) -> Result<u64, WireError> {
        Ok(u64::from_le_bytes(self.take()?))
    }
    /// Reads a little-endian `f32` (4 bytes), bit for bit.
    pub fn f32(&mut self) -> Result<f32, WireError> {
        Ok(f32::from_le_bytes(self.take()?))
    }
    /// Reads `N` consecutive `f32`s, as [`Writer::f32s`] wrote them for an array of `N`.
    pub fn f32_array<const N: usize>(&mut self) -> Result<[f32; N], WireError> {
        let mut out = [0.0; N];
        for x in &mut out {
            *x = self.f32()?;
        }
        Ok(out)
    }
    /// Reads a text as [`Writer::text`] wrote it: a `u32` byte length, then that many UTF-8
    /// bytes.
    pub fn text(&mut self) -> Result<String, WireError> {
        let len = self.u32()? as usize;
        let chunk = self.bytes(len)?;
        String::from_utf8(chunk.to_vec()).map_err(|_| WireError::Text { what: self.what })
    }
    /// Bytes not read yet.
    pub fn remaining(&self) -> usize {
        self.bytes.len() - self.at
    }
    /// Fails unless every byte was read.
    pub fn finish(self) -> Result<(), WireError> {
        match self.remaining() {
            0 => Ok(()),
            extra => Err(WireError::Trailing {
                what: self.what,
                extra,
            }),
        }
    }
}
