//! The logger's writer side: [`Storage`] takes whole chunks, and
//! [`ChunkWriter`] rolls a partly written chunk back on a write error and
//! marks the lost flight time with a dropout.

use std::io::{self, Seek, SeekFrom, Write};

use super::Encoder;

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
