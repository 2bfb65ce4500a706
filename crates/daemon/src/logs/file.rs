//! A bounded log file: it flushes at least once a second (a crash or Ctrl-C loses at most the
//! last second) and rotates at a size limit, keeping the current file and one previous part,
//! so that a long run cannot fill the disk. The writer under both the `.tlog` and the
//! JSON-lines decision logs; it runs on a log's writer thread ([`super::sink`]).

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Rotation size of one log file [bytes] (the current file and one previous part are kept).
pub const DEFAULT_ROTATE_BYTES: u64 = 64 * 1024 * 1024;
/// Longest time between flushes.
pub const FLUSH_INTERVAL: Duration = Duration::from_secs(1);

/// An append-only log file that flushes at least every [`FLUSH_INTERVAL`] and rotates at a
/// size limit: `name.ext` is renamed `name.1.ext` (replacing an older one) and a new
/// `name.ext` is started. Write errors are remembered and reported once by [`Self::error`],
/// never panicked on: a full disk must not stop the flight.
#[derive(Debug)]
pub struct LogFile {
    path: PathBuf,
    out: Option<BufWriter<File>>,
    written: u64,
    limit: u64,
    last_flush: Instant,
    error: Option<io::Error>,
    rotations: u32,
}

impl LogFile {
    /// Creates (truncates) `path`, rotating at `limit` bytes.
    pub fn create(path: &Path, limit: u64) -> io::Result<Self> {
        let file = File::create(path)?;
        Ok(Self {
            path: path.to_path_buf(),
            out: Some(BufWriter::with_capacity(64 * 1024, file)),
            written: 0,
            limit: limit.max(1),
            last_flush: Instant::now(),
            error: None,
            rotations: 0,
        })
    }

    /// The path of the previous part for a log at `path` (see
    /// [`rendezvous_core::mission::record::previous_part`]).
    pub fn previous_part(path: &Path) -> PathBuf {
        rendezvous_core::mission::record::previous_part(path)
    }

    /// Appends one record (written whole, never split across a rotation).
    pub fn write(&mut self, record: &[u8]) {
        if self.written > 0 && self.written + record.len() as u64 > self.limit {
            self.rotate();
        }
        let Some(out) = self.out.as_mut() else {
            return;
        };
        if let Err(e) = out.write_all(record) {
            self.fail(e);
            return;
        }
        self.written += record.len() as u64;
        if self.last_flush.elapsed() >= FLUSH_INTERVAL {
            self.flush();
        }
    }

    /// Writes buffered records to the file.
    pub fn flush(&mut self) {
        self.last_flush = Instant::now();
        if let Some(out) = self.out.as_mut()
            && let Err(e) = out.flush()
        {
            self.fail(e);
        }
    }

    /// How often the file was rotated.
    pub fn rotations(&self) -> u32 {
        self.rotations
    }

    /// The first write error, if any (writing stops after it).
    pub fn error(&self) -> Option<&io::Error> {
        self.error.as_ref()
    }

    fn rotate(&mut self) {
        self.flush();
        self.out = None;
        let previous = Self::previous_part(&self.path);
        let reopened =
            std::fs::rename(&self.path, &previous).and_then(|()| File::create(&self.path));
        match reopened {
            Ok(f) => {
                self.out = Some(BufWriter::with_capacity(64 * 1024, f));
                self.written = 0;
                self.rotations += 1;
            }
            Err(e) => self.fail(e),
        }
    }

    fn fail(&mut self, e: io::Error) {
        tracing::error!(path = %self.path.display(), error = %e, "log write failed: logging stops");
        self.out = None;
        self.error.get_or_insert(e);
    }
}

impl Drop for LogFile {
    fn drop(&mut self) {
        self.flush();
    }
}
