//! Flight logs on disk: MAVLink telemetry logs (`.tlog`) and bounded, regularly flushed log
//! files.
//!
//! A `.tlog` is what MAVProxy, QGroundControl and pymavlink's `mavlogdump.py` read: records
//! of an 8-byte big-endian timestamp (microseconds since the Unix epoch) followed by one raw
//! MAVLink frame (v1 or v2, as on the wire). There is no file header and no record length:
//! a reader finds the frame's length from its own header. [`read_tlog`] reads such files
//! whatever wrote them, and recovers from truncation and garbage by resynchronising on the
//! next record whose frame checksum is right.
//!
//! [`LogFile`] is the writer under both the `.tlog` and the JSON-lines decision logs: it
//! flushes at least once a second (a crash or Ctrl-C loses at most the last second) and
//! rotates at a size limit, keeping the current file and one previous part, so that a long
//! run cannot fill the disk.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};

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

    /// The path of the previous part for a log at `path`: `a/b.tlog` → `a/b.1.tlog`.
    pub fn previous_part(path: &Path) -> PathBuf {
        let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned());
        let ext = path.extension().map(|s| s.to_string_lossy().into_owned());
        let name = match (stem, ext) {
            (Some(s), Some(e)) => format!("{s}.1.{e}"),
            (Some(s), None) => format!("{s}.1"),
            _ => "log.1".to_string(),
        };
        path.with_file_name(name)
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

/// Writes MAVLink frames as `.tlog` records, on its own writer thread
/// ([`crate::logsink`]): the owner closes it; [`TlogHandle`]s write from anywhere.
#[derive(Debug)]
pub struct TlogWriter {
    sink: crate::logsink::LogSink,
    handle: TlogHandle,
}

impl TlogWriter {
    pub fn create(path: &Path) -> io::Result<Self> {
        let sink = crate::logsink::LogSink::create(path, DEFAULT_ROTATE_BYTES)?;
        let handle = TlogHandle(sink.handle());
        Ok(Self { sink, handle })
    }

    /// The handle to write through (clone it for another task; it never blocks).
    pub fn handle(&self) -> &TlogHandle {
        &self.handle
    }

    /// Flushes and stops the writer: what it wrote and dropped.
    pub fn close(self) -> crate::logsink::LogStats {
        self.sink.close()
    }
}

/// Where `.tlog` records are handed over (to the writer thread of a [`TlogWriter`]).
#[derive(Clone, Debug)]
pub struct TlogHandle(crate::logsink::LogHandle);

impl TlogHandle {
    /// Records one raw frame received or sent at `unix_us`.
    pub fn record_frame(&self, unix_us: u64, frame: &[u8]) {
        let mut record = Vec::with_capacity(8 + frame.len());
        record.extend_from_slice(&unix_us.to_be_bytes());
        record.extend_from_slice(frame);
        self.0.write(record);
    }

    /// Records `message` as the MAVLink 2 frame it is (unsigned) with `header`.
    pub fn record_message(&self, unix_us: u64, header: MavHeader, message: &MavMessage) {
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message(header, message);
        self.record_frame(unix_us, raw.raw_bytes());
    }

    /// Frames handed to the writer.
    pub fn frames(&self) -> u64 {
        self.0.records()
    }

    /// Frames dropped because the writer was behind.
    pub fn dropped(&self) -> u64 {
        self.0.dropped()
    }
}

/// One decoded record of a `.tlog`.
#[derive(Clone, Debug, PartialEq)]
pub struct TlogRecord {
    /// Record timestamp [µs since the Unix epoch].
    pub unix_us: u64,
    pub system_id: u32,
    pub component_id: u8,
    pub message: MavMessage,
}

/// What [`read_tlog`] found.
#[derive(Clone, Debug, Default)]
pub struct TlogRead {
    pub records: Vec<TlogRecord>,
    /// Bytes that belonged to no valid record (garbage, corrupted frames).
    pub skipped_bytes: usize,
    /// Places where the reader lost and found the record stream again.
    pub resyncs: usize,
    /// Well-formed frames of messages this dialect does not know (skipped).
    pub unknown_messages: usize,
    /// Frames with a valid checksum whose payload did not decode.
    pub undecodable: usize,
    /// The file ends inside a record.
    pub truncated_tail: bool,
    pub total_bytes: usize,
}

const MAGIC_V1: u8 = 0xFE;
const MAGIC_V2: u8 = 0xFD;
const SIGNED_FLAG: u8 = 0x01;
const SIGNATURE_LEN: usize = 13;

enum Frame {
    /// A whole frame of this many bytes, with a valid checksum.
    Valid {
        len: usize,
        version: MavlinkVersion,
        system_id: u32,
        component_id: u8,
        message_id: u32,
        payload: std::ops::Range<usize>,
    },
    /// A frame of a message id the dialect does not know (its checksum cannot be checked).
    Unknown { len: usize },
    /// Not a frame here.
    Invalid,
    /// Could be a frame, but the data end first.
    Short,
}

/// Looks for a MAVLink frame at the start of `b`.
fn frame_at(b: &[u8]) -> Frame {
    let Some(&magic) = b.first() else {
        return Frame::Short;
    };
    let (header_len, version) = match magic {
        MAGIC_V2 => (10, MavlinkVersion::V2),
        MAGIC_V1 => (6, MavlinkVersion::V1),
        _ => return Frame::Invalid,
    };
    if b.len() < header_len {
        return Frame::Short;
    }
    let payload_len = usize::from(b[1]);
    let (len, system_id, component_id, message_id) = match version {
        MavlinkVersion::V2 => {
            let flags = b[2];
            if flags & !SIGNED_FLAG != 0 {
                return Frame::Invalid;
            }
            let signature = if flags & SIGNED_FLAG != 0 {
                SIGNATURE_LEN
            } else {
                0
            };
            let id = u32::from(b[7]) | u32::from(b[8]) << 8 | u32::from(b[9]) << 16;
            (
                header_len + payload_len + 2 + signature,
                u32::from(b[5]),
                b[6],
                id,
            )
        }
        MavlinkVersion::V1 => (
            header_len + payload_len + 2,
            u32::from(b[3]),
            b[4],
            u32::from(b[5]),
        ),
    };
    if b.len() < header_len + payload_len + 2 {
        return Frame::Short;
    }
    let Some(extra) = known_extra_crc(message_id) else {
        return if b.len() >= len {
            Frame::Unknown { len }
        } else {
            Frame::Short
        };
    };
    let crc_end = header_len + payload_len;
    let crc = mavlink::calculate_crc(&b[1..crc_end], extra);
    if crc != u16::from_le_bytes([b[crc_end], b[crc_end + 1]]) {
        return Frame::Invalid;
    }
    if b.len() < len {
        return Frame::Short;
    }
    Frame::Valid {
        len,
        version,
        system_id,
        component_id,
        message_id,
        payload: header_len..crc_end,
    }
}

/// The CRC seed of a message id, if the dialect knows it.
fn known_extra_crc(id: u32) -> Option<u8> {
    // HEARTBEAT (id 0) is known and has a nonzero extra CRC; the generated code answers 0
    // for ids it does not know.
    let extra = MavMessage::extra_crc(id);
    (extra != 0 || MavMessage::default_message_from_id(id).is_some()).then_some(extra)
}

/// Reads every record of a `.tlog` image. Never fails: what cannot be read is counted.
pub fn read_tlog(bytes: &[u8]) -> TlogRead {
    let mut out = TlogRead {
        total_bytes: bytes.len(),
        ..TlogRead::default()
    };
    let mut pos = 0;
    let mut lost = false;
    while pos < bytes.len() {
        let rest = &bytes[pos..];
        if rest.len() < 9 {
            out.truncated_tail = true;
            break;
        }
        let unix_us = u64::from_be_bytes(rest[..8].try_into().expect("8 bytes"));
        match frame_at(&rest[8..]) {
            Frame::Valid {
                len,
                version,
                system_id,
                component_id,
                message_id,
                payload,
            } => {
                let body = &rest[8..][payload];
                match MavMessage::parse(version, message_id, body) {
                    Ok(message) => out.records.push(TlogRecord {
                        unix_us,
                        system_id,
                        component_id,
                        message,
                    }),
                    Err(_) => out.undecodable += 1,
                }
                pos += 8 + len;
                lost = false;
            }
            Frame::Unknown { len } if !lost => {
                out.unknown_messages += 1;
                pos += 8 + len;
            }
            Frame::Short if !lost => {
                out.truncated_tail = true;
                break;
            }
            Frame::Unknown { .. } | Frame::Short | Frame::Invalid => {
                if !lost {
                    out.resyncs += 1;
                    lost = true;
                }
                out.skipped_bytes += 1;
                pos += 1;
            }
        }
    }
    out
}

/// Reads a `.tlog` file, with its previous rotated part first if there is one.
pub fn read_tlog_file(path: &Path) -> io::Result<TlogRead> {
    let previous = LogFile::previous_part(path);
    let mut bytes = Vec::new();
    if previous.exists() {
        bytes = std::fs::read(&previous)?;
    }
    bytes.extend(std::fs::read(path)?);
    Ok(read_tlog(&bytes))
}

/// Microseconds since the Unix epoch now, by the system clock.
pub fn unix_now_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}
