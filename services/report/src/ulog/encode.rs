//! [`Encoder`]: appends ULog messages to an in-memory buffer, a data row
//! without allocating.

use super::{Format, MAGIC, SYNC_MAGIC, VERSION};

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
