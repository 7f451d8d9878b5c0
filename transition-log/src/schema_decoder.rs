//! A schema-driven CDR decoder: parses a ros2msg text and walks any message of it field by
//! field, producing named values.
//!
//! This is the second, independent reading of our wire format. [`crate::cdr`] is hand-written
//! for one struct; this module knows nothing of [`shm_types::Transition`] and derives every
//! offset from the schema text stored in the file. Tests decode our recordings both ways, so a
//! schema text that disagrees with the encoder (a reordered field, a wrong array length) fails.
//! The `mcap_info` example uses it to print messages of any flat ros2msg schema.

use std::fmt;

/// A primitive ros2msg type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Primitive {
    /// `bool`: one byte, 0 or 1 (anything else is a decoding error).
    Bool,
    /// `byte`: one opaque byte, decoded as an unsigned integer.
    Byte,
    /// `char`: one byte (an unsigned 8-bit integer in ROS 2), decoded as an unsigned integer.
    Char,
    /// `int8`: one byte, two's complement.
    Int8,
    /// `uint8`: one byte.
    UInt8,
    /// `int16`: 2 bytes, 2-aligned.
    Int16,
    /// `uint16`: 2 bytes, 2-aligned.
    UInt16,
    /// `int32`: 4 bytes, 4-aligned.
    Int32,
    /// `uint32`: 4 bytes, 4-aligned.
    UInt32,
    /// `int64`: 8 bytes, 8-aligned (XCDR1 aligns 8-byte primitives to 8, unlike XCDR2).
    Int64,
    /// `uint64`: 8 bytes, 8-aligned.
    UInt64,
    /// `float32`: IEEE 754 single precision, 4 bytes, 4-aligned.
    Float32,
    /// `float64`: IEEE 754 double precision, 8 bytes, 8-aligned.
    Float64,
    /// CDR string: u32 length including the NUL terminator, then the bytes.
    String,
}

impl Primitive {
    fn parse(name: &str) -> Option<Self> {
        // Bounded strings (`string<=10`) are plain strings on the wire.
        let name = name.split("<=").next().unwrap_or(name);
        Some(match name {
            "bool" => Self::Bool,
            "byte" => Self::Byte,
            "char" => Self::Char,
            "int8" => Self::Int8,
            "uint8" => Self::UInt8,
            "int16" => Self::Int16,
            "uint16" => Self::UInt16,
            "int32" => Self::Int32,
            "uint32" => Self::UInt32,
            "int64" => Self::Int64,
            "uint64" => Self::UInt64,
            "float32" => Self::Float32,
            "float64" => Self::Float64,
            "string" => Self::String,
            _ => return None,
        })
    }

    /// Wire size, which is also the CDR alignment (strings align as their u32 length).
    fn size(self) -> usize {
        match self {
            Self::Bool | Self::Byte | Self::Char | Self::Int8 | Self::UInt8 => 1,
            Self::Int16 | Self::UInt16 => 2,
            Self::Int32 | Self::UInt32 | Self::Float32 | Self::String => 4,
            Self::Int64 | Self::UInt64 | Self::Float64 => 8,
        }
    }
}

/// How many values a field holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arity {
    /// `T`: one value.
    Single,
    /// `T[N]`: exactly N values, no length on the wire.
    Fixed(usize),
    /// `T[]` or `T[<=N]`: a u32 count, then the values.
    Sequence,
}

/// One field of a message definition.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Field {
    /// The field's name as the schema text spells it (the key of its decoded value).
    pub name: String,
    /// The element type (of each value, for arrays and sequences).
    pub ty: Primitive,
    /// One value, a fixed-length array or a length-prefixed sequence.
    pub arity: Arity,
}

/// A decoded value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// A `bool`.
    Bool(bool),
    /// A signed integer (`int8` to `int64`), sign-extended.
    Int(i64),
    /// An unsigned integer (`uint8` to `uint64`, `byte`, `char`).
    UInt(u64),
    /// A `float32` (widened to f64 without loss) or a `float64`; infinities and NaN kept.
    Float(f64),
    /// A `string` without its NUL terminator; invalid UTF-8 replaced by U+FFFD.
    Str(String),
    /// The values of a fixed-length array or a sequence, in wire order.
    Array(Vec<Value>),
}

impl fmt::Display for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Value::Bool(v) => write!(f, "{v}"),
            Value::Int(v) => write!(f, "{v}"),
            Value::UInt(v) => write!(f, "{v}"),
            Value::Float(v) => write!(f, "{v}"),
            Value::Str(v) => write!(f, "{v:?}"),
            Value::Array(vs) => {
                write!(f, "[")?;
                for (i, v) in vs.iter().enumerate() {
                    write!(f, "{}{v}", if i > 0 { ", " } else { "" })?;
                }
                write!(f, "]")
            }
        }
    }
}

/// A flat ros2msg message definition (primitive fields, arrays and sequences of them).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MessageDefinition {
    /// The fields in schema order, which is the wire order; constants are not fields.
    pub fields: Vec<Field>,
}

impl MessageDefinition {
    /// Parses a ros2msg text. Constants (`uint8 A=1`) and default values are skipped: they
    /// take no space on the wire. Nested message types are not supported (error).
    pub fn parse(text: &str) -> Result<Self, String> {
        let mut fields = Vec::new();
        for (lineno, raw) in text.lines().enumerate() {
            let line = raw.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let mut parts = line.split_whitespace();
            let (Some(ty), Some(rest)) = (parts.next(), parts.next()) else {
                return Err(format!(
                    "line {}: expected `type name`: {raw:?}",
                    lineno + 1
                ));
            };
            // A constant is `type NAME=value`, with or without spaces around the `=`
            // (`check_schema_text` accepts both); a field is `type name [default]`.
            if line[ty.len()..].contains('=') {
                continue;
            }
            let (base, arity) = match ty.find('[') {
                None => (ty, Arity::Single),
                Some(at) => {
                    let inner = ty[at + 1..].strip_suffix(']').ok_or_else(|| {
                        format!("line {}: unclosed array bracket in {ty:?}", lineno + 1)
                    })?;
                    let arity = if inner.is_empty() || inner.starts_with("<=") {
                        Arity::Sequence
                    } else {
                        Arity::Fixed(inner.parse().map_err(|_| {
                            format!("line {}: bad array length in {ty:?}", lineno + 1)
                        })?)
                    };
                    (&ty[..at], arity)
                }
            };
            let ty = Primitive::parse(base).ok_or_else(|| {
                format!(
                    "line {}: type {base:?} is not a ros2msg primitive (nested types are not supported)",
                    lineno + 1
                )
            })?;
            fields.push(Field {
                name: rest.to_string(),
                ty,
                arity,
            });
        }
        Ok(Self { fields })
    }

    /// Decodes one CDR message (with its 4-byte encapsulation header) into named values.
    pub fn decode(&self, bytes: &[u8]) -> Result<Vec<(String, Value)>, String> {
        let mut cur = Cursor::new(bytes)?;
        let mut out = Vec::with_capacity(self.fields.len());
        for field in &self.fields {
            let value = match field.arity {
                Arity::Single => cur.value(field.ty)?,
                Arity::Fixed(n) => Value::Array(cur.values(field.ty, n)?),
                Arity::Sequence => {
                    let n = cur.uint(4)? as usize;
                    Value::Array(cur.values(field.ty, n)?)
                }
            };
            out.push((field.name.clone(), value));
        }
        Ok(out)
    }
}

/// A read position in a CDR body with its byte order.
struct Cursor<'a> {
    body: &'a [u8],
    pos: usize,
    big_endian: bool,
}

impl<'a> Cursor<'a> {
    fn new(bytes: &'a [u8]) -> Result<Self, String> {
        let big_endian = match bytes.get(..2) {
            Some([0x00, 0x01]) => false,
            Some([0x00, 0x00]) => true,
            _ => return Err(format!("no plain-CDR encapsulation header in {bytes:02x?}")),
        };
        Ok(Self {
            body: bytes.get(4..).ok_or("message shorter than its header")?,
            pos: 0,
            big_endian,
        })
    }

    fn bytes(&mut self, n: usize, align: usize) -> Result<&'a [u8], String> {
        self.pos = self.pos.div_ceil(align) * align;
        let slice = self
            .body
            .get(self.pos..self.pos + n)
            .ok_or_else(|| format!("message ends at body offset {}", self.body.len()))?;
        self.pos += n;
        Ok(slice)
    }

    fn uint(&mut self, size: usize) -> Result<u64, String> {
        let raw = self.bytes(size, size)?;
        let mut v = 0u64;
        for i in 0..size {
            let b = if self.big_endian {
                raw[i]
            } else {
                raw[size - 1 - i]
            };
            v = (v << 8) | b as u64;
        }
        Ok(v)
    }

    fn int(&mut self, size: usize) -> Result<i64, String> {
        let shift = 64 - 8 * size as u32;
        Ok(((self.uint(size)? << shift) as i64) >> shift)
    }

    fn value(&mut self, ty: Primitive) -> Result<Value, String> {
        let size = ty.size();
        Ok(match ty {
            Primitive::Bool => match self.uint(1)? {
                0 => Value::Bool(false),
                1 => Value::Bool(true),
                v => return Err(format!("bool holds {v}")),
            },
            Primitive::Byte | Primitive::Char | Primitive::UInt8 | Primitive::UInt16 => {
                Value::UInt(self.uint(size)?)
            }
            Primitive::UInt32 | Primitive::UInt64 => Value::UInt(self.uint(size)?),
            Primitive::Int8 | Primitive::Int16 | Primitive::Int32 | Primitive::Int64 => {
                Value::Int(self.int(size)?)
            }
            Primitive::Float32 => Value::Float(f32::from_bits(self.uint(4)? as u32) as f64),
            Primitive::Float64 => Value::Float(f64::from_bits(self.uint(8)?)),
            Primitive::String => {
                let n = self.uint(4)? as usize;
                let raw = self.bytes(n, 1)?;
                let text = raw.strip_suffix(&[0]).unwrap_or(raw);
                Value::Str(String::from_utf8_lossy(text).into_owned())
            }
        })
    }

    fn values(&mut self, ty: Primitive, n: usize) -> Result<Vec<Value>, String> {
        if n > self.body.len() {
            return Err(format!("array of {n} values cannot fit the message"));
        }
        (0..n).map(|_| self.value(ty)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_constants_arrays_sequences_and_strings() {
        let def = MessageDefinition::parse(
            "uint8 A=1 # constant\nint16 x\nfloat64[3] v  # fixed\nstring<=8 name\nuint32[] s\nbool[<=2] b\n",
        )
        .unwrap();
        let arities: Vec<_> = def.fields.iter().map(|f| (f.ty, f.arity)).collect();
        assert_eq!(
            arities,
            [
                (Primitive::Int16, Arity::Single),
                (Primitive::Float64, Arity::Fixed(3)),
                (Primitive::String, Arity::Single),
                (Primitive::UInt32, Arity::Sequence),
                (Primitive::Bool, Arity::Sequence),
            ]
        );
        // A constant spelled with spaces is still a constant, not a field named `A`.
        let spaced = MessageDefinition::parse("uint8 A = 1\nint16 x\n").unwrap();
        let names: Vec<_> = spaced.fields.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["x"]);
        assert!(
            MessageDefinition::parse("geometry_msgs/Point p")
                .unwrap_err()
                .contains("nested")
        );
    }

    #[test]
    fn decodes_hand_made_message_with_alignment() {
        let def =
            MessageDefinition::parse("int8 a\nint16 b\nstring s\nfloat64 d\nuint8[] q").unwrap();
        let mut m = vec![0x00, 0x01, 0, 0];
        m.push(0xff); // a = -1 @0
        m.push(0); // pad to 2
        m.extend((-2i16).to_le_bytes()); // b @2
        m.extend(3u32.to_le_bytes()); // s length (with NUL) @4
        m.extend(b"hi\0"); // @8..11
        m.extend([0; 5]); // pad to 16
        m.extend(1.5f64.to_le_bytes()); // d @16
        m.extend(2u32.to_le_bytes()); // q count @24
        m.extend([7, 8]);
        let values = def.decode(&m).unwrap();
        let got: Vec<_> = values.iter().map(|(_, v)| v.clone()).collect();
        assert_eq!(
            got,
            [
                Value::Int(-1),
                Value::Int(-2),
                Value::Str("hi".into()),
                Value::Float(1.5),
                Value::Array(vec![Value::UInt(7), Value::UInt(8)]),
            ]
        );
        assert!(def.decode(&m[..m.len() - 1]).is_err());
    }
}
