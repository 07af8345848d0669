//! The writer thread and the queue in front of it. The poll loop never
//! blocks on the disk (except for the definitions and the last chunk): a
//! chunk that does not fit the queue is dropped, its bytes counted, and the
//! gap is marked in the file with a ULog dropout when the next chunk starts.

use std::sync::mpsc::{sync_channel, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};

use super::schema::RowEncoder;
use flight_report::ulog::{Chunk, ChunkWriter, WriterStats};

/// What the writer thread reports: its counters and its last error.
type Shared = Arc<Mutex<(WriterStats, Option<String>)>>;

/// The sending side of the writer thread.
pub struct Outlet {
    tx: Option<SyncSender<Chunk>>,
    handle: Option<std::thread::JoinHandle<()>>,
    shared: Shared,
    /// Sample times (µs) of the rows in the chunk being encoded.
    chunk_span: Option<(u64, u64)>,
    /// Sample times (µs) of the chunks dropped since the last one sent.
    dropped_span: Option<(u64, u64)>,
    pub queue_lost_bytes: u64,
    pub chunks_dropped_queue_full: u64,
}

impl Outlet {
    /// Starts the writer thread with a queue of `queue` chunks.
    pub fn spawn(file: std::fs::File, queue: usize) -> Self {
        let shared: Shared = Arc::default();
        let (tx, rx) = sync_channel::<Chunk>(queue);
        let thread_shared = shared.clone();
        let handle = std::thread::spawn(move || {
            let mut w = ChunkWriter::new(file);
            for chunk in rx {
                w.write(&chunk);
                if let Ok(mut s) = thread_shared.lock() {
                    *s = (w.stats, w.last_error.clone());
                }
            }
            if let Err(e) = w.finish() {
                w.last_error = Some(e.to_string());
            }
            if let Ok(mut s) = thread_shared.lock() {
                *s = (w.stats, w.last_error.clone());
            }
        });
        Self {
            tx: Some(tx),
            handle: Some(handle),
            shared,
            chunk_span: None,
            dropped_span: None,
            queue_lost_bytes: 0,
            chunks_dropped_queue_full: 0,
        }
    }

    /// Rows are about to be encoded into an empty chunk: it starts with the
    /// dropout of what was lost before it, and a sync marker.
    pub fn open_chunk(&mut self, rows: &mut RowEncoder) {
        if let Some((a, b)) = self.dropped_span.take() {
            rows.enc
                .dropout(((b.saturating_sub(a)) / 1000).min(u16::MAX as u64) as u16);
        }
        rows.enc.sync();
    }

    /// The chunk now also holds rows of sample times `lo..=hi` µs.
    pub fn extend_span(&mut self, lo: u64, hi: u64) {
        let (a, b) = self.chunk_span.unwrap_or((lo, hi));
        self.chunk_span = Some((a.min(lo), b.max(hi)));
    }

    /// Hands the encoded rows to the writer; `block` (or `definitions`)
    /// waits for room in the queue, otherwise a full queue drops the chunk.
    pub fn send(&mut self, rows: &mut RowEncoder, definitions: bool, block: bool) {
        if rows.enc.is_empty() {
            return;
        }
        let (first_us, last_us) = self.chunk_span.take().unwrap_or((0, 0));
        let chunk = Chunk {
            bytes: rows.enc.take(),
            first_us,
            last_us,
            definitions,
        };
        let result = match &self.tx {
            Some(tx) if block || definitions => {
                tx.send(chunk).map_err(|e| TrySendError::Disconnected(e.0))
            }
            Some(tx) => tx.try_send(chunk),
            None => Err(TrySendError::Disconnected(chunk)),
        };
        if let Err(TrySendError::Full(c)) | Err(TrySendError::Disconnected(c)) = result {
            self.chunks_dropped_queue_full += 1;
            self.queue_lost_bytes += c.bytes.len() as u64;
            let (a, b) = self.dropped_span.unwrap_or((c.first_us, c.last_us));
            self.dropped_span = Some((a.min(c.first_us), b.max(c.last_us)));
        }
    }

    /// The writer's counters and last error, as it last reported them.
    pub fn writer_stats(&self) -> Option<(WriterStats, Option<String>)> {
        self.shared.lock().ok().map(|s| (s.0, s.1.clone()))
    }

    /// Closes the queue and waits for the writer to finish the file.
    pub fn finish(&mut self) {
        self.tx = None;
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}
