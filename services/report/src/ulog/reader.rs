//! Reading: [`parse`] turns a whole file into columns ([`UlogFile`]),
//! [`read`] loads one from disk first.

use std::collections::BTreeMap;
use std::io;
use std::path::Path;

use super::{Field, FieldType, Format, MAGIC, MAX_COLUMNS, MAX_FILE_BYTES, MAX_ROW_BYTES};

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

impl Format {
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

/// Rows per topic of a log of any length, read message by message (a
/// half-hour soak's log is too large to [`read`] whole).
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct RowCounts {
    /// Data rows per topic name (all instances).
    pub rows: BTreeMap<String, u64>,
    pub messages: u64,
    pub dropouts: u64,
    /// Bytes at the end that did not form a whole message.
    pub truncated_bytes: u64,
    /// The earliest and the latest timestamp of a data row, µs (None: no
    /// row with a time; 0 is none); every format starts with `uint64_t timestamp`.
    pub first_timestamp_us: Option<u64>,
    pub last_timestamp_us: Option<u64>,
}

/// Counts the rows of every topic in the log at `path`, streaming it.
pub fn count_rows(path: &Path) -> Result<RowCounts, UlogError> {
    use std::io::Read;
    let file = std::fs::File::open(path).map_err(|source| UlogError::Read { source })?;
    let mut r = std::io::BufReader::with_capacity(1 << 20, file);
    let mut head = [0u8; 16];
    r.read_exact(&mut head).map_err(|_| UlogError::Magic)?;
    if head[..7] != MAGIC {
        return Err(UlogError::Magic);
    }
    let mut out = RowCounts::default();
    // msg_id → (topic, rows)
    let mut subs: BTreeMap<u16, (String, u64)> = BTreeMap::new();
    let (mut at, mut buf) = (16usize, vec![0u8; u16::MAX as usize]);
    let done = |mut out: RowCounts, subs: BTreeMap<u16, (String, u64)>| {
        for (name, n) in subs.into_values() {
            *out.rows.entry(name).or_default() += n;
        }
        Ok(out)
    };
    loop {
        let mut h = [0u8; 3];
        let got = read_up_to(&mut r, &mut h).map_err(|source| UlogError::Read { source })?;
        if got < 3 {
            out.truncated_bytes = got as u64;
            return done(out, subs);
        }
        let size = u16::from_le_bytes([h[0], h[1]]) as usize;
        let p = &mut buf[..size];
        let got = read_up_to(&mut r, p).map_err(|source| UlogError::Read { source })?;
        if got < size {
            out.truncated_bytes = (3 + got) as u64;
            return done(out, subs);
        }
        out.messages += 1;
        match h[2] {
            b'A' if size >= 3 => {
                let name = String::from_utf8_lossy(&p[3..]).into_owned();
                subs.insert(u16::from_le_bytes([p[1], p[2]]), (name, 0));
            }
            b'D' if size >= 2 => {
                let id = u16::from_le_bytes([p[0], p[1]]);
                subs.get_mut(&id)
                    .ok_or_else(|| malformed(at, format!("data for unsubscribed id {id}")))?
                    .1 += 1;
                // 0 is a row logged before any sample time (not a time).
                if size >= 10 && p[2..10] != [0; 8] {
                    let t = u64::from_le_bytes(p[2..10].try_into().expect("8 bytes"));
                    out.first_timestamp_us = Some(out.first_timestamp_us.map_or(t, |f| f.min(t)));
                    out.last_timestamp_us = Some(out.last_timestamp_us.map_or(t, |l| l.max(t)));
                }
            }
            b'O' => out.dropouts += 1,
            _ => {}
        }
        at += 3 + size;
    }
}

/// Reads until `buf` is full or the end; how much came.
fn read_up_to(r: &mut impl std::io::Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

/// A `Malformed` error at the message that starts at byte `offset`.
fn malformed(offset: usize, message: String) -> UlogError {
    UlogError::Malformed { offset, message }
}

/// Parses a whole file (formats without nested types).
pub fn parse(b: &[u8]) -> Result<UlogFile, UlogError> {
    if b.len() < 16 || b[..7] != MAGIC {
        return Err(UlogError::Magic);
    }
    let mut p = Parser::new(u64::from_le_bytes(b[8..16].try_into().expect("8 bytes")));
    let mut at = 16;
    while at + 3 <= b.len() {
        let size = u16::from_le_bytes([b[at], b[at + 1]]) as usize;
        let kind = b[at + 2];
        let start = at + 3;
        if start + size > b.len() {
            p.out.truncated_bytes = b.len() - at;
            break;
        }
        p.message(kind, &b[start..start + size], at)?;
        at = start + size;
    }
    let mut out = p.out;
    if at < b.len() && out.truncated_bytes == 0 {
        out.truncated_bytes = b.len() - at;
    }
    Ok(out)
}

/// What [`parse`] has read so far: the file, and the formats and
/// subscriptions the messages after them refer to.
struct Parser {
    out: UlogFile,
    formats: BTreeMap<String, Format>,
    subs: BTreeMap<u16, Subscription>,
    /// The timestamp of the last data row (a parameter change is put there).
    last_ts: u64,
    total_columns: usize,
}

impl Parser {
    fn new(start_timestamp_us: u64) -> Self {
        Self {
            out: UlogFile {
                start_timestamp_us,
                ..UlogFile::default()
            },
            formats: BTreeMap::new(),
            subs: BTreeMap::new(),
            last_ts: 0,
            total_columns: 0,
        }
    }

    /// One message: its kind, its payload `p` and the offset `at` where it
    /// starts (for the errors).
    fn message(&mut self, kind: u8, p: &[u8], at: usize) -> Result<(), UlogError> {
        match kind {
            b'F' => {
                let text = std::str::from_utf8(p)
                    .map_err(|_| malformed(at, "format is not UTF-8".into()))?;
                let f = Format::parse(text).map_err(|m| malformed(at, m))?;
                self.formats.insert(f.name.clone(), f);
            }
            b'I' | b'P' => self.info_or_param(kind, p, at)?,
            b'A' => self.subscribe(p, at)?,
            b'D' => self.data(p, at)?,
            b'L' => {
                if p.len() < 9 {
                    return Err(malformed(at, "short logging message".into()));
                }
                let ts = u64::from_le_bytes(p[1..9].try_into().expect("8 bytes"));
                self.out
                    .messages
                    .push((p[0], ts, String::from_utf8_lossy(&p[9..]).into_owned()));
            }
            b'O' if p.len() >= 2 => self.out.dropouts_ms.push(u16::from_le_bytes([p[0], p[1]])),
            // flag bits, sync, multi-info, removal, tagged logging: nothing to keep
            _ => {}
        }
        Ok(())
    }

    /// `I` (information) or `P` (a parameter: initial before the first
    /// subscription, a change after it).
    fn info_or_param(&mut self, kind: u8, p: &[u8], at: usize) -> Result<(), UlogError> {
        let (ty, name, v) = keyed(p, at)?;
        if kind == b'I' {
            let value = if ty.starts_with("char[") {
                String::from_utf8_lossy(v).into_owned()
            } else {
                scalar(&ty, v).map_or(String::new(), |x| x.to_string())
            };
            self.out.info.insert(name, value);
        } else if let Some(x) = scalar(&ty, v) {
            if self.subs.is_empty() {
                self.out.initial_params.insert(name, x);
            } else {
                self.out.changed_params.push((self.last_ts, name, x));
            }
        }
        Ok(())
    }

    /// `A`: a topic of a known format under a message id, its columns
    /// bounded by [`MAX_COLUMNS`] before they are allocated.
    fn subscribe(&mut self, p: &[u8], at: usize) -> Result<(), UlogError> {
        if p.len() < 3 {
            return Err(malformed(at, "short add-logged message".into()));
        }
        let multi_id = p[0];
        let msg_id = u16::from_le_bytes([p[1], p[2]]);
        let name = String::from_utf8_lossy(&p[3..]).into_owned();
        let f = self
            .formats
            .get(&name)
            .ok_or_else(|| malformed(at, format!("subscription of unknown format {name:?}")))?;
        let n_columns: usize = f.fields.iter().map(|f| f.count.max(1)).sum();
        self.total_columns += n_columns;
        let total_columns = self.total_columns;
        if total_columns > MAX_COLUMNS {
            return Err(malformed(
                at,
                format!(
                    "subscription of {name:?} brings the columns to {total_columns}, \
                     more than the {MAX_COLUMNS} a log may have"
                ),
            ));
        }
        let (columns, layout) = columns_of(f, n_columns);
        self.out.topics.push(TopicData {
            name,
            multi_id,
            data: vec![vec![]; columns.len()],
            columns,
        });
        self.subs
            .insert(msg_id, (self.out.topics.len() - 1, f.size(), layout));
        Ok(())
    }

    /// `D`: a row of a subscribed id, decoded into its topic's columns.
    fn data(&mut self, p: &[u8], at: usize) -> Result<(), UlogError> {
        if p.len() < 2 {
            return Err(malformed(at, "short data message".into()));
        }
        let msg_id = u16::from_le_bytes([p[0], p[1]]);
        let (ti, size, layout) = self
            .subs
            .get(&msg_id)
            .ok_or_else(|| malformed(at, format!("data of unsubscribed id {msg_id}")))?;
        let row = &p[2..];
        if row.len() != *size {
            return Err(malformed(
                at,
                format!(
                    "row of {} has {} bytes, its format {}",
                    self.out.topics[*ti].name,
                    row.len(),
                    size
                ),
            ));
        }
        if row.len() >= 8 {
            self.last_ts = u64::from_le_bytes(row[..8].try_into().expect("8 bytes"));
        }
        let t = &mut self.out.topics[*ti];
        for (col, (off, ty)) in t.data.iter_mut().zip(layout) {
            col.push(ty.decode(&row[*off..]));
        }
        Ok(())
    }
}

/// The column names of a format (arrays flattened as `name[i]`; padding
/// and `char` fields left out) and each column's (offset, type) in a row.
fn columns_of(f: &Format, n_columns: usize) -> (Vec<String>, Vec<(usize, FieldType)>) {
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
    (columns, layout)
}
