//! Logs written off the control path: one writer thread per log file behind a bounded
//! channel. The control loop only hands a record over (`try_send`, no lock, no system call);
//! the thread does the buffered writing, the flushing every [`FLUSH_INTERVAL`]
//! and the rotation. A slow SD card then fills the channel instead of stretching a control
//! step: records beyond [`CHANNEL_RECORDS`] waiting are dropped and counted, never waited
//! for. [`LogSink::close`] flushes and joins the thread, so a normal exit (landing, Ctrl-C,
//! SIGTERM, a failure path that returns) loses nothing; on a panic the thread still
//! flushes what it has when the channel closes.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};

use serde::Serialize;

use super::file::{FLUSH_INTERVAL, LogFile};

/// How many records may wait for the writer thread.
pub const CHANNEL_RECORDS: usize = 4096;

enum Command {
    Record(Vec<u8>),
    Flush,
    Close,
}

#[derive(Debug, Default)]
struct Counters {
    records: AtomicU64,
    dropped: AtomicU64,
}

/// What a log's writer did (in the daemons' reports).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct LogStats {
    /// Records handed to the writer.
    pub records: u64,
    /// Records dropped because the writer was behind (channel full) or gone.
    pub dropped: u64,
    /// Rotations of the file at its size limit.
    pub rotations: u32,
    /// The first write error, if writing stopped.
    pub error: Option<String>,
}

/// The handle the control path writes through: cheap to clone, never blocks.
#[derive(Clone, Debug)]
pub struct LogHandle {
    tx: SyncSender<Command>,
    counters: Arc<Counters>,
}

impl LogHandle {
    /// Hands `record` (written whole) to the writer; dropped and counted if it is behind.
    pub fn write(&self, record: Vec<u8>) {
        match self.tx.try_send(Command::Record(record)) {
            Ok(()) => {
                self.counters.records.fetch_add(1, Ordering::Relaxed);
            }
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.counters.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Asks the writer to flush now (dropped if it is behind: it flushes on its own).
    pub fn flush(&self) {
        let _ = self.tx.try_send(Command::Flush);
    }

    /// Records handed over so far.
    pub fn records(&self) -> u64 {
        self.counters.records.load(Ordering::Relaxed)
    }

    /// Records dropped so far.
    pub fn dropped(&self) -> u64 {
        self.counters.dropped.load(Ordering::Relaxed)
    }
}

/// A log file and its writer thread.
#[derive(Debug)]
pub struct LogSink {
    handle: LogHandle,
    thread: Option<std::thread::JoinHandle<(u32, Option<String>)>>,
}

impl LogSink {
    /// Creates (truncates) `path`, rotating at `rotate_bytes`, with its writer thread.
    pub fn create(path: &Path, rotate_bytes: u64) -> std::io::Result<Self> {
        let file = LogFile::create(path, rotate_bytes)?;
        Self::with_writer(path, move |rx| writer(file, rx))
    }

    /// The sink with `run` as its writer thread (tests put a stalled writer here).
    fn with_writer(
        path: &Path,
        run: impl FnOnce(Receiver<Command>) -> (u32, Option<String>) + Send + 'static,
    ) -> std::io::Result<Self> {
        let (tx, rx) = mpsc::sync_channel(CHANNEL_RECORDS);
        let name = path
            .file_name()
            .map_or("log".into(), |n| n.to_string_lossy().into_owned());
        let thread = std::thread::Builder::new()
            .name(format!("log {name}"))
            .spawn(move || run(rx))?;
        Ok(Self {
            handle: LogHandle {
                tx,
                counters: Arc::default(),
            },
            thread: Some(thread),
        })
    }

    pub fn handle(&self) -> LogHandle {
        self.handle.clone()
    }

    /// Flushes everything handed over, stops the thread and says what it did. Blocks until
    /// the writer is done (off the control path: at the end of a flight).
    pub fn close(mut self) -> LogStats {
        // A blocking send: the writer must see Close after every record already queued.
        let _ = self.handle.tx.send(Command::Close);
        let (rotations, error) = self
            .thread
            .take()
            .and_then(|t| t.join().ok())
            .unwrap_or((0, Some("the log writer thread panicked".into())));
        LogStats {
            records: self.handle.records(),
            dropped: self.handle.dropped(),
            rotations,
            error,
        }
    }
}

impl Drop for LogSink {
    fn drop(&mut self) {
        if let Some(t) = self.thread.take() {
            let _ = self.handle.tx.send(Command::Close);
            let _ = t.join();
        }
    }
}

/// The writer thread: writes, flushes at least every FLUSH_INTERVAL, stops on Close or
/// when every handle is gone (flushing first).
fn writer(mut file: LogFile, rx: Receiver<Command>) -> (u32, Option<String>) {
    loop {
        match rx.recv_timeout(FLUSH_INTERVAL) {
            Ok(Command::Record(r)) => file.write(&r),
            Ok(Command::Flush) | Err(mpsc::RecvTimeoutError::Timeout) => file.flush(),
            Ok(Command::Close) | Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
    }
    file.flush();
    (file.rotations(), file.error().map(|e| e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> std::path::PathBuf {
        let d =
            std::env::temp_dir().join(format!("rendezvous-logsink-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn records_arrive_whole_and_in_order_and_close_flushes() {
        let path = dir("order").join("a.log");
        let sink = LogSink::create(&path, 1 << 20).unwrap();
        let h = sink.handle();
        for i in 0..1000 {
            h.write(format!("{i}\n").into_bytes());
        }
        let stats = sink.close();
        assert_eq!((stats.records, stats.dropped, stats.error), (1000, 0, None));
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<usize> = text.lines().map(|l| l.parse().unwrap()).collect();
        assert_eq!(lines, (0..1000).collect::<Vec<_>>());
    }

    /// A writer that cannot keep up (stalled until released) never blocks the writer of
    /// records: the channel fills, the rest is dropped and counted, and what was queued
    /// reaches the file once the writer goes on.
    #[test]
    fn a_stalled_writer_drops_and_counts_instead_of_blocking() {
        let path = dir("stall").join("b.log");
        let (release_tx, release_rx) = mpsc::channel::<()>();
        let file = LogFile::create(&path, 1 << 30).unwrap();
        let sink = LogSink::with_writer(&path, move |rx| {
            let _ = release_rx.recv();
            writer(file, rx)
        })
        .unwrap();
        let h = sink.handle();
        let extra = 100;
        for i in 0..CHANNEL_RECORDS + extra {
            h.write(format!("{i}\n").into_bytes());
        }
        // Every call above returned though nothing was written: this line is reached.
        assert_eq!(h.records() as usize, CHANNEL_RECORDS);
        assert_eq!(h.dropped() as usize, extra);
        release_tx.send(()).unwrap();
        let stats = sink.close();
        assert_eq!(stats.dropped as usize, extra);
        let n = std::fs::read_to_string(&path).unwrap().lines().count();
        assert_eq!(n, CHANNEL_RECORDS);
    }

    #[test]
    fn writes_after_close_are_counted_as_dropped() {
        let path = dir("closed").join("c.log");
        let sink = LogSink::create(&path, 1 << 20).unwrap();
        let h = sink.handle();
        h.write(b"x\n".to_vec());
        let _ = sink.close();
        h.write(b"y\n".to_vec());
        assert_eq!(h.dropped(), 1);
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "x\n");
    }
}
