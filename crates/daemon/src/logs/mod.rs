//! Per-flight log folders and the decision logs.
//!
//! A flight folder (`--log-dir DIR`, default `logs/`) is `DIR/YYYYMMDD-HHMMSS-ROLE/` (UTC,
//! with `-2`, `-3`, … if taken) and holds, as each daemon runs:
//!
//! | file | written by | content |
//! |---|---|---|
//! | `drone.tlog` | drone daemon | every MAVLink frame to and from the autopilot |
//! | `drone.decisions.jsonl` | drone daemon | one [`DroneDecision`] per control step |
//! | `boat.tlog` | boat daemon with `--mavlink` | frames to and from the boat autopilot |
//! | `boat.decisions.jsonl` | boat daemon | one [`BoatDecision`] per control step |
//! | `summary.json` | `rendezvous sitl` | the run's summary, scored from the simulator's truth |
//!
//! Neither the link key nor any MAVLink signing secret is ever written. Files flush at
//! least once a second and rotate at [`file::DEFAULT_ROTATE_BYTES`] (see [`file::LogFile`]),
//! each behind its own writer thread ([`sink`]). `rendezvous review FOLDER` reads them. The
//! daemons keep the flight folders under a total size, the oldest whole flights going first
//! ([`retention`]).

use std::path::{Path, PathBuf};

use serde::Serialize;

pub use rendezvous_core::mission::record::{
    BOAT_DECISIONS, BOAT_TLOG, DRONE_DECISIONS, DRONE_TLOG, SUMMARY,
};

pub mod file;
pub mod retention;
pub mod sink;
pub mod tlog;

use file::DEFAULT_ROTATE_BYTES;
use tlog::TlogWriter;

/// Creates a fresh flight folder under `root` for `role` (`drone`, `boat`, `sitl`).
pub fn create_flight_dir(root: &Path, role: &str) -> std::io::Result<PathBuf> {
    std::fs::create_dir_all(root)?;
    let stamp = utc_stamp(tlog::unix_now_us() / 1_000_000);
    for n in 1..1000 {
        let name = if n == 1 {
            format!("{stamp}-{role}")
        } else {
            format!("{stamp}-{role}-{n}")
        };
        let dir = root.join(name);
        match std::fs::create_dir(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e),
        }
    }
    Err(std::io::Error::other(format!(
        "no free flight folder name under {}",
        root.display()
    )))
}

/// `YYYYMMDD-HHMMSS` of a Unix time in UTC (civil-from-days, proleptic Gregorian).
pub fn utc_stamp(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let secs = unix_s % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}{month:02}{day:02}-{:02}{:02}{:02}",
        secs / 3600,
        secs / 60 % 60,
        secs % 60
    )
}

/// Opens the `.tlog` `name` in `dir`, if logging.
pub fn open_tlog(dir: Option<&Path>, name: &str) -> std::io::Result<Option<TlogWriter>> {
    dir.map(|d| TlogWriter::create(&d.join(name))).transpose()
}

/// A JSON-lines log: one serialised record a line, written on its own thread
/// ([`sink`]): the control loop serialises and hands over, nothing more.
#[derive(Debug)]
pub struct JsonLog {
    sink: sink::LogSink,
    handle: sink::LogHandle,
}

impl JsonLog {
    /// Opens `name` in `dir`, if logging.
    pub fn open(dir: Option<&Path>, name: &str) -> std::io::Result<Option<Self>> {
        dir.map(|d| {
            sink::LogSink::create(&d.join(name), DEFAULT_ROTATE_BYTES).map(|sink| {
                let handle = sink.handle();
                Self { sink, handle }
            })
        })
        .transpose()
    }

    pub fn write<T: Serialize>(&mut self, record: &T) {
        match serde_json::to_vec(record) {
            Ok(mut line) => {
                line.push(b'\n');
                self.handle.write(line);
            }
            Err(e) => tracing::warn!(error = %e, "decision record not serialisable"),
        }
    }

    /// Asks the writer to flush (it also does every second on its own).
    pub fn flush(&mut self) {
        self.handle.flush();
    }

    /// Flushes and stops the writer: what it wrote and dropped.
    pub fn close(self) -> sink::LogStats {
        self.sink.close()
    }
}

#[cfg(test)]
mod tests {
    use super::utc_stamp;

    #[test]
    fn utc_stamps() {
        assert_eq!(utc_stamp(0), "19700101-000000");
        assert_eq!(utc_stamp(951_782_400), "20000229-000000");
        assert_eq!(utc_stamp(1_797_000_000), "20261211-144000");
    }
}
