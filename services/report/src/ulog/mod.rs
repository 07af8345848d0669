//! PX4's ULog flight-log format, written and read here from the published
//! specification (PX4 user guide, "ULog File Format"), so pyulog, PX4
//! Flight Review and PlotJuggler open our logs.
//!
//! A file is a 16-byte header (magic `ULog` 01 12 35, version 1, start
//! time in µs), then messages of `u16 size, u8 type, payload` (size counts
//! the payload only, little endian throughout):
//! - definitions: `B` flag bits (first, fixed size 40), `F` formats
//!   (`name:type field;…`, the first field `uint64_t timestamp` in µs), `I`
//!   information (`char[n] sys_name` = value), `P` initial parameters;
//! - data, from the first `A` (subscribe a format under a `u16` id): `D`
//!   rows (id + packed fields, no padding), `L` log lines (level '0'–'7',
//!   µs, text), `P` parameter changes, `S` sync markers, `O` dropouts (ms).
//!
//! [`Encoder`] appends messages to a buffer without allocating per row;
//! [`Storage`] is where the logger process's writer thread puts the bytes
//! (rolling back a partly written chunk on a write error, so a full disk
//! loses data but never corrupts the file); [`parse`] reads a file back into
//! columns (for `quadctl plot`, `quadctl export` and the tests).
//!
//! The pieces: this module holds the format definitions both sides share;
//! `encode` ([`Encoder`]), `writer` ([`Storage`], [`ChunkWriter`]),
//! `reader` ([`parse`], [`read`] and what they return) and `export`
//! ([`export_csv`]).

mod encode;
mod export;
mod reader;
#[cfg(test)]
mod tests;
mod writer;

pub use encode::Encoder;
pub use export::export_csv;
pub use reader::{count_rows, parse, read, RowCounts, TopicData, UlogError, UlogFile};
pub use writer::{Chunk, ChunkWriter, Storage, WriterStats};

const MAGIC: [u8; 7] = [0x55, 0x4c, 0x6f, 0x67, 0x01, 0x12, 0x35];
const VERSION: u8 = 1;
const SYNC_MAGIC: [u8; 8] = [0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12];

/// The largest row of a format: a `D` payload (u16 size) less its u16 id.
pub const MAX_ROW_BYTES: usize = u16::MAX as usize - 2;
/// The most columns all subscriptions of one file may add up to (a PX4 log
/// has a few thousand): each costs a name and a vector even before any row,
/// so a few bytes of `A` messages must not become gigabytes.
pub const MAX_COLUMNS: usize = 200_000;
/// The largest file [`read`] loads: reading holds the file and its decoded
/// columns (≤ 8 bytes of f64 per byte of row, vectors doubling) in memory.
pub const MAX_FILE_BYTES: u64 = 2 << 30;

/// Log levels of `L` messages (syslog numbering as ASCII digits).
pub mod level {
    pub const CRITICAL: u8 = b'2';
    pub const ERROR: u8 = b'3';
    pub const WARNING: u8 = b'4';
    pub const NOTICE: u8 = b'5';
    pub const INFO: u8 = b'6';
}

/// A ULog field type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FieldType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
    Bool,
    Char,
}

impl FieldType {
    pub fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 | Self::Bool | Self::Char => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::I64 | Self::U64 | Self::F64 => 8,
        }
    }

    pub fn c_name(self) -> &'static str {
        match self {
            Self::I8 => "int8_t",
            Self::U8 => "uint8_t",
            Self::I16 => "int16_t",
            Self::U16 => "uint16_t",
            Self::I32 => "int32_t",
            Self::U32 => "uint32_t",
            Self::I64 => "int64_t",
            Self::U64 => "uint64_t",
            Self::F32 => "float",
            Self::F64 => "double",
            Self::Bool => "bool",
            Self::Char => "char",
        }
    }

    fn from_c_name(s: &str) -> Option<Self> {
        Some(match s {
            "int8_t" => Self::I8,
            "uint8_t" => Self::U8,
            "int16_t" => Self::I16,
            "uint16_t" => Self::U16,
            "int32_t" => Self::I32,
            "uint32_t" => Self::U32,
            "int64_t" => Self::I64,
            "uint64_t" => Self::U64,
            "float" => Self::F32,
            "double" => Self::F64,
            "bool" => Self::Bool,
            "char" => Self::Char,
            _ => return None,
        })
    }

    fn decode(self, b: &[u8]) -> f64 {
        let a = |n: usize| -> [u8; 8] {
            let mut x = [0u8; 8];
            x[..n].copy_from_slice(&b[..n]);
            x
        };
        match self {
            Self::I8 => b[0] as i8 as f64,
            Self::U8 | Self::Bool | Self::Char => b[0] as f64,
            Self::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            Self::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            Self::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Self::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Self::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Self::I64 => i64::from_le_bytes(a(8)) as f64,
            Self::U64 => u64::from_le_bytes(a(8)) as f64,
            Self::F64 => f64::from_le_bytes(a(8)),
        }
    }
}

/// One field of a format: `type[count] name` (count 0 = a scalar).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Field {
    pub ty: FieldType,
    pub count: usize,
    pub name: String,
}

impl Field {
    pub fn new(ty: FieldType, count: usize, name: &str) -> Self {
        Self {
            ty,
            count,
            name: name.to_string(),
        }
    }

    pub fn size(&self) -> usize {
        self.ty.size() * self.count.max(1)
    }
}

/// A message format (`F`): a name and its fields, the first being
/// `uint64_t timestamp`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Format {
    pub name: String,
    pub fields: Vec<Field>,
}

impl Format {
    /// Fields as `(type, count, name)`; `timestamp` is put first.
    pub fn new(name: &str, fields: &[(FieldType, usize, &str)]) -> Self {
        let mut all = vec![Field::new(FieldType::U64, 0, "timestamp")];
        all.extend(fields.iter().map(|(t, n, f)| Field::new(*t, *n, f)));
        Self {
            name: name.to_string(),
            fields: all,
        }
    }

    /// Bytes of one data row.
    pub fn size(&self) -> usize {
        self.fields.iter().map(Field::size).sum()
    }

    /// The `F` message text: `name:uint64_t timestamp;double[3] x;`.
    pub fn definition(&self) -> String {
        let mut s = format!("{}:", self.name);
        for f in &self.fields {
            if f.count > 0 {
                s.push_str(&format!("{}[{}] {};", f.ty.c_name(), f.count, f.name));
            } else {
                s.push_str(&format!("{} {};", f.ty.c_name(), f.name));
            }
        }
        s
    }
}
