//! `.tlog` writing: records of an 8-byte big-endian timestamp (µs since the Unix epoch) and
//! one raw MAVLink frame, as MAVProxy, QGroundControl and pymavlink read them, handed to a
//! writer thread ([`super::sink`]) so that the control loop never waits for a disk.

use std::io;
use std::path::Path;

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader};

use super::file::DEFAULT_ROTATE_BYTES;
use super::sink::{LogHandle, LogSink, LogStats};

/// Writes MAVLink frames as `.tlog` records, on its own writer thread
/// ([`super::sink`]): the owner closes it; [`TlogHandle`]s write from anywhere.
#[derive(Debug)]
pub struct TlogWriter {
    sink: LogSink,
    handle: TlogHandle,
}

impl TlogWriter {
    pub fn create(path: &Path) -> io::Result<Self> {
        let sink = LogSink::create(path, DEFAULT_ROTATE_BYTES)?;
        let handle = TlogHandle(sink.handle());
        Ok(Self { sink, handle })
    }

    /// The handle to write through (clone it for another task; it never blocks).
    pub fn handle(&self) -> &TlogHandle {
        &self.handle
    }

    /// Flushes and stops the writer: what it wrote and dropped.
    pub fn close(self) -> LogStats {
        self.sink.close()
    }
}

/// Where `.tlog` records are handed over (to the writer thread of a [`TlogWriter`]).
#[derive(Clone, Debug)]
pub struct TlogHandle(LogHandle);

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

/// Microseconds since the Unix epoch now, by the system clock.
pub fn unix_now_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}
