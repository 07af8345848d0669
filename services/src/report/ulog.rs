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

use std::collections::BTreeMap;
use std::io::{self, Seek, SeekFrom, Write};
use std::path::Path;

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

    /// Parses an `F` text. A row must fit one `D` message, so array counts
    /// and the row size are bounded by [`MAX_ROW_BYTES`] before anything is
    /// allocated for them (a crafted `float[4000000000] x` is an error, not
    /// a 16 GB allocation or an overflow).
    fn parse(text: &str) -> Result<Self, String> {
        let (name, rest) = text
            .split_once(':')
            .ok_or_else(|| format!("format {text:?} has no ':'"))?;
        let mut fields = vec![];
        let mut row_bytes = 0usize;
        for part in rest.split(';').filter(|p| !p.is_empty()) {
            let (ty, fname) = part
                .split_once(' ')
                .ok_or_else(|| format!("format {name}: field {part:?} has no name"))?;
            let (base, count) = match ty.split_once('[') {
                Some((b, n)) => (
                    b,
                    n.strip_suffix(']')
                        .and_then(|n| n.parse::<usize>().ok())
                        .ok_or_else(|| format!("format {name}: bad array {ty:?}"))?,
                ),
                None => (ty, 0),
            };
            let ty = FieldType::from_c_name(base).ok_or_else(|| {
                format!(
                    "format {name}: field {fname}: nested or unknown type {base:?} (not supported)"
                )
            })?;
            row_bytes = ty
                .size()
                .checked_mul(count.max(1))
                .and_then(|n| n.checked_add(row_bytes))
                .filter(|n| *n <= MAX_ROW_BYTES)
                .ok_or_else(|| {
                    format!(
                        "format {name}: field {fname} ({}[{count}]): a row would exceed \
                         {MAX_ROW_BYTES} bytes, the most a ULog data message holds",
                        ty.c_name()
                    )
                })?;
            fields.push(Field::new(ty, count, fname));
        }
        Ok(Self {
            name: name.to_string(),
            fields,
        })
    }
}

/// Appends ULog messages to an in-memory buffer.
#[derive(Debug, Default)]
pub struct Encoder {
    buf: Vec<u8>,
    row_start: Option<usize>,
}

impl Encoder {
    pub fn with_capacity(n: usize) -> Self {
        Self {
            buf: Vec::with_capacity(n),
            row_start: None,
        }
    }

    pub fn bytes(&self) -> &[u8] {
        &self.buf
    }

    pub fn len(&self) -> usize {
        self.buf.len()
    }

    pub fn is_empty(&self) -> bool {
        self.buf.is_empty()
    }

    /// Hands the encoded bytes over and starts an empty buffer of the same capacity.
    pub fn take(&mut self) -> Vec<u8> {
        let cap = self.buf.capacity();
        std::mem::replace(&mut self.buf, Vec::with_capacity(cap))
    }

    fn message(&mut self, kind: u8, payload: &[u8]) {
        // Longer payloads cannot be framed: cut (only texts can be that long).
        let n = payload.len().min(u16::MAX as usize);
        self.buf.extend_from_slice(&(n as u16).to_le_bytes());
        self.buf.push(kind);
        self.buf.extend_from_slice(&payload[..n]);
    }

    /// The file header with the log's start time, µs.
    pub fn header(&mut self, timestamp_us: u64) {
        self.buf.extend_from_slice(&MAGIC);
        self.buf.push(VERSION);
        self.buf.extend_from_slice(&timestamp_us.to_le_bytes());
    }

    /// `B`: no compatibility flags, no appended data (must follow the header).
    pub fn flag_bits(&mut self) {
        self.message(b'B', &[0u8; 40]);
    }

    pub fn format(&mut self, f: &Format) {
        self.message(b'F', f.definition().as_bytes());
    }

    fn keyed(&mut self, kind: u8, key: &str, value: &[u8]) {
        let mut p = Vec::with_capacity(1 + key.len() + value.len());
        p.push(key.len().min(255) as u8);
        p.extend_from_slice(&key.as_bytes()[..key.len().min(255)]);
        p.extend_from_slice(value);
        self.message(kind, &p);
    }

    /// `I` with a string value (`char[n] key`).
    pub fn info_str(&mut self, key: &str, value: &str) {
        self.keyed(
            b'I',
            &format!("char[{}] {key}", value.len()),
            value.as_bytes(),
        );
    }

    /// `I` with an `int32_t` value.
    pub fn info_i32(&mut self, key: &str, value: i32) {
        self.keyed(b'I', &format!("int32_t {key}"), &value.to_le_bytes());
    }

    /// `P`: a `float` parameter (initial value in the definitions, a change
    /// in the data section).
    pub fn param_f32(&mut self, name: &str, value: f32) {
        self.keyed(b'P', &format!("float {name}"), &value.to_le_bytes());
    }

    /// `A`: subscribes `format` under `msg_id`.
    pub fn add_logged(&mut self, msg_id: u16, multi_id: u8, format: &str) {
        let mut p = Vec::with_capacity(3 + format.len());
        p.push(multi_id);
        p.extend_from_slice(&msg_id.to_le_bytes());
        p.extend_from_slice(format.as_bytes());
        self.message(b'A', &p);
    }

    /// `L`: a log line.
    pub fn logging(&mut self, level: u8, timestamp_us: u64, text: &str) {
        let mut p = Vec::with_capacity(9 + text.len());
        p.push(level);
        p.extend_from_slice(&timestamp_us.to_le_bytes());
        p.extend_from_slice(text.as_bytes());
        self.message(b'L', &p);
    }

    /// `S`: lets a reader resynchronise after corruption.
    pub fn sync(&mut self) {
        self.message(b'S', &SYNC_MAGIC);
    }

    /// `O`: data of about `duration_ms` were lost here.
    pub fn dropout(&mut self, duration_ms: u16) {
        self.message(b'O', &duration_ms.to_le_bytes());
    }

    /// Starts a `D` row of `msg_id`; push the fields in format order (the
    /// timestamp first), then [`end_row`](Self::end_row).
    pub fn begin_row(&mut self, msg_id: u16) {
        self.row_start = Some(self.buf.len());
        self.buf.extend_from_slice(&[0, 0, b'D']);
        self.buf.extend_from_slice(&msg_id.to_le_bytes());
    }

    /// Patches the row's size; returns its payload size (without the
    /// 3-byte header), which must equal 2 + the format's size.
    pub fn end_row(&mut self) -> usize {
        let Some(start) = self.row_start.take() else {
            return 0;
        };
        let n = self.buf.len() - start - 3;
        self.buf[start..start + 2].copy_from_slice(&(n as u16).to_le_bytes());
        n
    }

    #[inline]
    pub fn u8(&mut self, v: u8) -> &mut Self {
        self.buf.push(v);
        self
    }
    #[inline]
    pub fn u16s(&mut self, v: &[u16]) -> &mut Self {
        for x in v {
            self.buf.extend_from_slice(&x.to_le_bytes());
        }
        self
    }
    #[inline]
    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }
    #[inline]
    pub fn u64(&mut self, v: u64) -> &mut Self {
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }
    #[inline]
    pub fn f32s(&mut self, v: &[f32]) -> &mut Self {
        for x in v {
            self.buf.extend_from_slice(&x.to_le_bytes());
        }
        self
    }
    #[inline]
    pub fn f64s(&mut self, v: &[f64]) -> &mut Self {
        for x in v {
            self.buf.extend_from_slice(&x.to_le_bytes());
        }
        self
    }
}

/// Where encoded chunks go: `append` whole chunks; after a failed append
/// `rollback` cuts the file back to the end of the last good chunk.
pub trait Storage {
    fn append(&mut self, bytes: &[u8]) -> io::Result<()>;
    fn rollback(&mut self, len: u64) -> io::Result<()>;
    fn finish(&mut self) -> io::Result<()>;
}

impl Storage for std::fs::File {
    fn append(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.write_all(bytes)
    }
    fn rollback(&mut self, len: u64) -> io::Result<()> {
        // A character device (/dev/full) cannot be truncated: seeking is enough there.
        let _ = self.set_len(len);
        self.seek(SeekFrom::Start(len)).map(|_| ())
    }
    fn finish(&mut self) -> io::Result<()> {
        self.flush()?;
        let _ = self.sync_data();
        Ok(())
    }
}

/// One chunk of encoded messages and the flight time it covers.
#[derive(Debug, Clone, Default)]
pub struct Chunk {
    pub bytes: Vec<u8>,
    pub first_us: u64,
    pub last_us: u64,
    /// The header and definitions: retried until written (nothing after
    /// it can be read without it).
    pub definitions: bool,
}

/// What the writer has done so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct WriterStats {
    pub bytes_written: u64,
    pub chunks_written: u64,
    pub bytes_lost: u64,
    pub chunks_lost: u64,
    pub write_errors: u64,
    pub dropouts_marked: u64,
}

/// Writes chunks in order; on an error the partial chunk is rolled back
/// and counted lost, and the next chunk that goes through is preceded by a
/// dropout (`O`) marker spanning the lost time.
pub struct ChunkWriter<S: Storage> {
    storage: S,
    good_len: u64,
    pending_definitions: Option<Vec<u8>>,
    lost_span: Option<(u64, u64)>,
    pub stats: WriterStats,
    pub last_error: Option<String>,
}

impl<S: Storage> ChunkWriter<S> {
    pub fn new(storage: S) -> Self {
        Self {
            storage,
            good_len: 0,
            pending_definitions: None,
            lost_span: None,
            stats: WriterStats::default(),
            last_error: None,
        }
    }

    fn try_append(&mut self, bytes: &[u8]) -> bool {
        match self.storage.append(bytes) {
            Ok(()) => {
                self.good_len += bytes.len() as u64;
                true
            }
            Err(e) => {
                self.stats.write_errors += 1;
                self.last_error = Some(e.to_string());
                let _ = self.storage.rollback(self.good_len);
                false
            }
        }
    }

    /// Lost chunks are skipped in the file: returns whether this chunk was written.
    pub fn write(&mut self, chunk: &Chunk) -> bool {
        if let Some(defs) = self.pending_definitions.take() {
            if !self.try_append(&defs) {
                self.pending_definitions = Some(defs);
                self.lose(chunk);
                return false;
            }
            self.stats.bytes_written += defs.len() as u64;
        }
        if chunk.definitions {
            if self.try_append(&chunk.bytes) {
                self.stats.bytes_written += chunk.bytes.len() as u64;
                self.stats.chunks_written += 1;
                return true;
            }
            self.pending_definitions = Some(chunk.bytes.clone());
            return false;
        }
        let mut bytes = Vec::new();
        let prefix = self.lost_span.map(|(a, b)| {
            let mut e = Encoder::default();
            e.dropout(((b.saturating_sub(a)) / 1000).min(u16::MAX as u64) as u16);
            e.sync();
            e.take()
        });
        let data: &[u8] = match &prefix {
            Some(p) => {
                bytes.extend_from_slice(p);
                bytes.extend_from_slice(&chunk.bytes);
                &bytes
            }
            None => &chunk.bytes,
        };
        if self.try_append(data) {
            self.stats.bytes_written += data.len() as u64;
            self.stats.chunks_written += 1;
            if prefix.is_some() {
                self.stats.dropouts_marked += 1;
                self.lost_span = None;
            }
            true
        } else {
            self.lose(chunk);
            false
        }
    }

    /// Counts a chunk that never reached the storage (also one the logger
    /// dropped because the writer fell behind).
    pub fn lose(&mut self, chunk: &Chunk) {
        self.stats.bytes_lost += chunk.bytes.len() as u64;
        self.stats.chunks_lost += 1;
        let (a, b) = self.lost_span.unwrap_or((chunk.first_us, chunk.last_us));
        self.lost_span = Some((a.min(chunk.first_us), b.max(chunk.last_us)));
    }

    pub fn finish(&mut self) -> io::Result<()> {
        self.storage.finish()
    }

    pub fn into_storage(self) -> S {
        self.storage
    }
}

// ---- Reading ----

/// A parse failure, naming the byte offset.
#[derive(Debug, thiserror::Error)]
pub enum UlogError {
    #[error("{source}")]
    Read { source: io::Error },
    #[error("not a ULog file (bad magic)")]
    Magic,
    #[error("byte {offset}: {message}")]
    Malformed { offset: usize, message: String },
    #[error("{bytes} bytes: larger than the {limit} bytes a log is read whole up to")]
    TooLarge { bytes: u64, limit: u64 },
}

/// A logged topic: one column per scalar (arrays flattened as `name[i]`,
/// as pyulog names them), every value as f64.
#[derive(Debug, Clone, Default)]
pub struct TopicData {
    pub name: String,
    pub multi_id: u8,
    pub columns: Vec<String>,
    pub data: Vec<Vec<f64>>,
}

impl TopicData {
    pub fn len(&self) -> usize {
        self.data.first().map_or(0, Vec::len)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The column called `name`.
    pub fn column(&self, name: &str) -> Option<&[f64]> {
        let i = self.columns.iter().position(|c| c == name)?;
        Some(&self.data[i])
    }
}

/// What a ULog file holds.
#[derive(Debug, Clone, Default)]
pub struct UlogFile {
    pub start_timestamp_us: u64,
    pub info: BTreeMap<String, String>,
    pub initial_params: BTreeMap<String, f64>,
    /// (timestamp of the data before it, name, value)
    pub changed_params: Vec<(u64, String, f64)>,
    pub topics: Vec<TopicData>,
    /// (level, timestamp, text)
    pub messages: Vec<(u8, u64, String)>,
    /// Durations of the dropouts marked, ms.
    pub dropouts_ms: Vec<u16>,
    /// Bytes at the end that did not form a whole message.
    pub truncated_bytes: usize,
}

impl UlogFile {
    /// Topic `name`, first instance.
    pub fn topic(&self, name: &str) -> Option<&TopicData> {
        self.topics.iter().find(|t| t.name == name)
    }
}

pub fn read(path: &Path) -> Result<UlogFile, UlogError> {
    // The caller names the file (every error of a read is about it).
    let len = std::fs::metadata(path)
        .map_err(|source| UlogError::Read { source })?
        .len();
    if len > MAX_FILE_BYTES {
        return Err(UlogError::TooLarge {
            bytes: len,
            limit: MAX_FILE_BYTES,
        });
    }
    let bytes = std::fs::read(path).map_err(|source| UlogError::Read { source })?;
    parse(&bytes)
}

fn keyed(p: &[u8], offset: usize) -> Result<(String, String, &[u8]), UlogError> {
    let bad = |m: &str| UlogError::Malformed {
        offset,
        message: m.to_string(),
    };
    let n = *p.first().ok_or_else(|| bad("empty key"))? as usize;
    let key = std::str::from_utf8(
        p.get(1..1 + n)
            .ok_or_else(|| bad("key runs past the message"))?,
    )
    .map_err(|_| bad("key is not UTF-8"))?;
    let (ty, name) = key.split_once(' ').ok_or_else(|| bad("key has no type"))?;
    Ok((ty.to_string(), name.to_string(), &p[1 + n..]))
}

fn scalar(ty: &str, v: &[u8]) -> Option<f64> {
    let t = FieldType::from_c_name(ty)?;
    (v.len() >= t.size()).then(|| t.decode(v))
}

/// A subscribed id: index into the topics, row size, (offset, type) per column.
type Subscription = (usize, usize, Vec<(usize, FieldType)>);

/// Parses a whole file (formats without nested types).
pub fn parse(b: &[u8]) -> Result<UlogFile, UlogError> {
    if b.len() < 16 || b[..7] != MAGIC {
        return Err(UlogError::Magic);
    }
    let mut out = UlogFile {
        start_timestamp_us: u64::from_le_bytes(b[8..16].try_into().expect("8 bytes")),
        ..UlogFile::default()
    };
    let mut formats: BTreeMap<String, Format> = BTreeMap::new();
    let mut subs: BTreeMap<u16, Subscription> = BTreeMap::new();
    let mut last_ts = 0u64;
    let mut total_columns = 0usize;
    let mut at = 16;
    while at + 3 <= b.len() {
        let size = u16::from_le_bytes([b[at], b[at + 1]]) as usize;
        let kind = b[at + 2];
        let start = at + 3;
        if start + size > b.len() {
            out.truncated_bytes = b.len() - at;
            break;
        }
        let p = &b[start..start + size];
        let bad = |m: String| UlogError::Malformed {
            offset: at,
            message: m,
        };
        match kind {
            b'F' => {
                let text = std::str::from_utf8(p).map_err(|_| bad("format is not UTF-8".into()))?;
                let f = Format::parse(text).map_err(bad)?;
                formats.insert(f.name.clone(), f);
            }
            b'I' | b'P' => {
                let (ty, name, v) = keyed(p, at)?;
                if kind == b'I' {
                    let value = if ty.starts_with("char[") {
                        String::from_utf8_lossy(v).into_owned()
                    } else {
                        scalar(&ty, v).map_or(String::new(), |x| x.to_string())
                    };
                    out.info.insert(name, value);
                } else if let Some(x) = scalar(&ty, v) {
                    if subs.is_empty() {
                        out.initial_params.insert(name, x);
                    } else {
                        out.changed_params.push((last_ts, name, x));
                    }
                }
            }
            b'A' => {
                if p.len() < 3 {
                    return Err(bad("short add-logged message".into()));
                }
                let multi_id = p[0];
                let msg_id = u16::from_le_bytes([p[1], p[2]]);
                let name = String::from_utf8_lossy(&p[3..]).into_owned();
                let f = formats
                    .get(&name)
                    .ok_or_else(|| bad(format!("subscription of unknown format {name:?}")))?;
                let n_columns: usize = f.fields.iter().map(|f| f.count.max(1)).sum();
                total_columns += n_columns;
                if total_columns > MAX_COLUMNS {
                    return Err(bad(format!(
                        "subscription of {name:?} brings the columns to {total_columns}, \
                         more than the {MAX_COLUMNS} a log may have"
                    )));
                }
                let mut columns = Vec::with_capacity(n_columns);
                let mut layout = Vec::with_capacity(n_columns);
                let mut off = 0;
                for fld in &f.fields {
                    let skip = fld.name.starts_with("_padding") || fld.ty == FieldType::Char;
                    for i in 0..fld.count.max(1) {
                        if !skip {
                            columns.push(if fld.count > 0 {
                                format!("{}[{i}]", fld.name)
                            } else {
                                fld.name.clone()
                            });
                            layout.push((off, fld.ty));
                        }
                        off += fld.ty.size();
                    }
                }
                out.topics.push(TopicData {
                    name,
                    multi_id,
                    data: vec![vec![]; columns.len()],
                    columns,
                });
                subs.insert(msg_id, (out.topics.len() - 1, f.size(), layout));
            }
            b'D' => {
                if p.len() < 2 {
                    return Err(bad("short data message".into()));
                }
                let msg_id = u16::from_le_bytes([p[0], p[1]]);
                let (ti, size, layout) = subs
                    .get(&msg_id)
                    .ok_or_else(|| bad(format!("data of unsubscribed id {msg_id}")))?;
                let row = &p[2..];
                if row.len() != *size {
                    return Err(bad(format!(
                        "row of {} has {} bytes, its format {}",
                        out.topics[*ti].name,
                        row.len(),
                        size
                    )));
                }
                if row.len() >= 8 {
                    last_ts = u64::from_le_bytes(row[..8].try_into().expect("8 bytes"));
                }
                let t = &mut out.topics[*ti];
                for (col, (off, ty)) in t.data.iter_mut().zip(layout) {
                    col.push(ty.decode(&row[*off..]));
                }
            }
            b'L' => {
                if p.len() < 9 {
                    return Err(bad("short logging message".into()));
                }
                let ts = u64::from_le_bytes(p[1..9].try_into().expect("8 bytes"));
                out.messages
                    .push((p[0], ts, String::from_utf8_lossy(&p[9..]).into_owned()));
            }
            b'O' if p.len() >= 2 => out.dropouts_ms.push(u16::from_le_bytes([p[0], p[1]])),
            // flag bits, sync, multi-info, removal, tagged logging: nothing to keep
            _ => {}
        }
        at = start + size;
    }
    if at < b.len() && out.truncated_bytes == 0 {
        out.truncated_bytes = b.len() - at;
    }
    Ok(out)
}

/// Writes each topic as `<dir>/<stem>_<topic>_<multi_id>.csv` (pyulog's
/// `ulog2csv` naming) and the log lines as `<stem>_messages.csv`.
/// Returns the files written.
pub fn export_csv(log: &UlogFile, dir: &Path, stem: &str) -> io::Result<Vec<std::path::PathBuf>> {
    std::fs::create_dir_all(dir)?;
    let mut written = vec![];
    for t in &log.topics {
        let path = dir.join(format!("{stem}_{}_{}.csv", t.name, t.multi_id));
        let mut w = io::BufWriter::new(std::fs::File::create(&path)?);
        writeln!(w, "{}", t.columns.join(","))?;
        for r in 0..t.len() {
            for (c, col) in t.data.iter().enumerate() {
                if c > 0 {
                    w.write_all(b",")?;
                }
                let v = col[r];
                if v.fract() == 0.0 && v.abs() < 1e15 {
                    write!(w, "{}", v as i64)?;
                } else {
                    write!(w, "{v}")?;
                }
            }
            w.write_all(b"\n")?;
        }
        w.flush()?;
        written.push(path);
    }
    let path = dir.join(format!("{stem}_messages.csv"));
    let mut w = io::BufWriter::new(std::fs::File::create(&path)?);
    writeln!(w, "timestamp,level,text")?;
    for (lvl, ts, text) in &log.messages {
        writeln!(w, "{ts},{},\"{}\"", *lvl as char, text.replace('"', "\"\""))?;
    }
    w.flush()?;
    written.push(path);
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn demo() -> (Format, Vec<u8>) {
        let f = Format::new(
            "demo",
            &[
                (FieldType::U32, 0, "flags"),
                (FieldType::F64, 3, "x"),
                (FieldType::U16, 2, "pwm"),
                (FieldType::F32, 0, "y"),
                (FieldType::U8, 0, "k"),
            ],
        );
        let mut e = Encoder::default();
        e.header(1_000);
        e.flag_bits();
        e.format(&f);
        e.info_str("sys_name", "quadctl");
        e.info_i32("time_ref_utc", 0);
        e.param_f32("ATT_PD_ALPHA", 4.5);
        e.add_logged(0, 0, "demo");
        for i in 0..5u64 {
            e.begin_row(0);
            e.u64(1_000 + i)
                .u32(i as u32)
                .f64s(&[i as f64 * 0.1, -1.0, 1e-9])
                .u16s(&[971, 2062])
                .f32s(&[0.5])
                .u8(7);
            assert_eq!(e.end_row(), 2 + f.size());
        }
        e.param_f32("ATT_PD_ALPHA", 9.0);
        e.logging(level::WARNING, 1_004, "armed");
        e.sync();
        (f, e.take())
    }

    #[test]
    fn header_flag_bits_and_definitions_follow_the_spec() {
        let (f, b) = demo();
        assert_eq!(&b[..8], &[0x55, 0x4c, 0x6f, 0x67, 0x01, 0x12, 0x35, 0x01]);
        assert_eq!(u64::from_le_bytes(b[8..16].try_into().unwrap()), 1_000);
        // the flag-bits message comes first and is 40 bytes long
        assert_eq!((u16::from_le_bytes([b[16], b[17]]), b[18]), (40, b'B'));
        assert_eq!(
            f.definition(),
            "demo:uint64_t timestamp;uint32_t flags;double[3] x;uint16_t[2] pwm;float y;uint8_t k;"
        );
        assert_eq!(f.size(), 8 + 4 + 24 + 4 + 4 + 1);
    }

    #[test]
    fn written_rows_read_back_exactly() {
        let (_, b) = demo();
        let log = parse(&b).unwrap();
        assert_eq!(log.start_timestamp_us, 1_000);
        assert_eq!(log.info["sys_name"], "quadctl");
        assert_eq!(log.info["time_ref_utc"], "0");
        assert_eq!(log.initial_params["ATT_PD_ALPHA"], 4.5);
        assert_eq!(
            log.changed_params,
            vec![(1_004, "ATT_PD_ALPHA".into(), 9.0)]
        );
        let t = log.topic("demo").unwrap();
        assert_eq!(t.len(), 5);
        assert_eq!(
            t.columns,
            [
                "timestamp",
                "flags",
                "x[0]",
                "x[1]",
                "x[2]",
                "pwm[0]",
                "pwm[1]",
                "y",
                "k"
            ]
        );
        assert_eq!(
            t.column("timestamp").unwrap(),
            &[1000.0, 1001.0, 1002.0, 1003.0, 1004.0]
        );
        assert_eq!(t.column("x[0]").unwrap()[3], 0.30000000000000004);
        assert_eq!(t.column("x[2]").unwrap()[0], 1e-9);
        assert_eq!(t.column("pwm[1]").unwrap()[4], 2062.0);
        assert_eq!(t.column("k").unwrap()[2], 7.0);
        assert_eq!(log.messages, vec![(b'4', 1_004, "armed".to_string())]);
        assert_eq!(log.truncated_bytes, 0);
    }

    #[test]
    fn a_truncated_file_keeps_the_whole_rows() {
        let (_, b) = demo();
        let cut = &b[..b.len() - 30];
        let log = parse(cut).unwrap();
        assert!(log.truncated_bytes > 0);
        assert!(log.topic("demo").unwrap().len() >= 4);
        assert!(matches!(
            parse(b"not a ulog file at all"),
            Err(UlogError::Magic)
        ));
    }

    /// Fails the appends whose numbers are in `fail`.
    struct Flaky {
        data: Vec<u8>,
        n: usize,
        fail: Vec<usize>,
    }

    impl Storage for Flaky {
        fn append(&mut self, bytes: &[u8]) -> io::Result<()> {
            self.n += 1;
            if self.fail.contains(&self.n) {
                // half a chunk reaches the disk before the error
                self.data.extend_from_slice(&bytes[..bytes.len() / 2]);
                return Err(io::Error::other("No space left on device"));
            }
            self.data.extend_from_slice(bytes);
            Ok(())
        }
        fn rollback(&mut self, len: u64) -> io::Result<()> {
            self.data.truncate(len as usize);
            Ok(())
        }
        fn finish(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    fn chunks() -> (Chunk, Vec<Chunk>) {
        let f = Format::new("t", &[(FieldType::U32, 0, "i")]);
        let mut e = Encoder::default();
        e.header(0);
        e.flag_bits();
        e.format(&f);
        e.add_logged(0, 0, "t");
        let defs = Chunk {
            bytes: e.take(),
            definitions: true,
            ..Chunk::default()
        };
        let data = (0..6u32)
            .map(|c| {
                for i in 0..10 {
                    e.begin_row(0);
                    let n = c * 10 + i;
                    e.u64(1000 * n as u64).u32(n);
                    e.end_row();
                }
                Chunk {
                    bytes: e.take(),
                    first_us: 10_000 * c as u64,
                    last_us: 10_000 * c as u64 + 9_000,
                    definitions: false,
                }
            })
            .collect();
        (defs, data)
    }

    #[test]
    fn write_errors_lose_whole_chunks_and_mark_a_dropout() {
        let (defs, data) = chunks();
        // appends: 1 defs, 2–7 data; the 3rd and 4th (data chunks 1 and 2) fail
        let mut w = ChunkWriter::new(Flaky {
            data: vec![],
            n: 0,
            fail: vec![3, 4],
        });
        assert!(w.write(&defs));
        let ok: Vec<bool> = data.iter().map(|c| w.write(c)).collect();
        assert_eq!(ok, [true, false, false, true, true, true]);
        assert_eq!((w.stats.chunks_lost, w.stats.write_errors), (2, 2));
        assert_eq!(w.stats.dropouts_marked, 1);
        let log = parse(&w.into_storage().data).unwrap();
        assert_eq!(log.truncated_bytes, 0, "rolled back: no half rows");
        let i = log.topic("t").unwrap().column("i").unwrap().to_vec();
        let expect: Vec<f64> = (0..10).chain(30..60).map(|v| v as f64).collect();
        assert_eq!(i, expect);
        // chunks 1–2 spanned 10 ms … 29 ms of flight time
        assert_eq!(log.dropouts_ms, vec![19]);
    }

    #[test]
    fn definitions_that_failed_are_written_before_the_next_chunk() {
        let (defs, data) = chunks();
        let mut w = ChunkWriter::new(Flaky {
            data: vec![],
            n: 0,
            fail: vec![1],
        });
        assert!(!w.write(&defs));
        assert!(w.write(&data[0]));
        let log = parse(&w.into_storage().data).unwrap();
        assert_eq!(log.topic("t").unwrap().len(), 10);
    }

    #[test]
    fn csv_export_names_files_like_ulog2csv() {
        let (_, b) = demo();
        let log = parse(&b).unwrap();
        let dir = std::env::temp_dir().join(format!("ulog-csv-{}", std::process::id()));
        let files = export_csv(&log, &dir, "flight").unwrap();
        let demo = std::fs::read_to_string(dir.join("flight_demo_0.csv")).unwrap();
        let mut lines = demo.lines();
        assert_eq!(
            lines.next(),
            Some("timestamp,flags,x[0],x[1],x[2],pwm[0],pwm[1],y,k")
        );
        assert_eq!(lines.next(), Some("1000,0,0,-1,0.000000001,971,2062,0.5,7"));
        assert_eq!(files.len(), 2);
        let _ = std::fs::remove_dir_all(dir);
    }
}
