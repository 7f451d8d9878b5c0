//! The field codec under every message: little-endian writes, length-checked reads.

/// Why bytes from the link could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    #[error("{what}: message ends after {got} bytes, {need} needed")]
    Short {
        what: &'static str,
        got: usize,
        need: usize,
    },
    #[error("{what}: {extra} bytes after the end of the message")]
    Trailing { what: &'static str, extra: usize },
    #[error("{what}: text is not UTF-8")]
    Text { what: &'static str },
    #[error("{what}: unknown tag {tag}")]
    Tag { what: &'static str, tag: u8 },
}

/// Appends little-endian fields to a buffer.
#[derive(Default)]
pub struct Writer(Vec<u8>);

impl Writer {
    pub fn with_capacity(bytes: usize) -> Self {
        Self(Vec::with_capacity(bytes))
    }
    pub fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
    pub fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    pub fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f32(&mut self, v: f32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f32s(&mut self, v: &[f32]) {
        for &x in v {
            self.f32(x);
        }
    }
    pub fn text(&mut self, s: &str) {
        self.u32(s.len() as u32);
        self.0.extend_from_slice(s.as_bytes());
    }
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
    pub fn u8(&mut self) -> Result<u8, WireError> {
        Ok(self.take::<1>()?[0])
    }
    pub fn u32(&mut self) -> Result<u32, WireError> {
        Ok(u32::from_le_bytes(self.take()?))
    }
    pub fn u64(&mut self) -> Result<u64, WireError> {
        Ok(u64::from_le_bytes(self.take()?))
    }
    pub fn f32(&mut self) -> Result<f32, WireError> {
        Ok(f32::from_le_bytes(self.take()?))
    }
    pub fn f32_array<const N: usize>(&mut self) -> Result<[f32; N], WireError> {
        let mut out = [0.0; N];
        for x in &mut out {
            *x = self.f32()?;
        }
        Ok(out)
    }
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
