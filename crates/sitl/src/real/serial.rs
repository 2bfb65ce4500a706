//! The autopilot link as a serial line (scenario `[link] mavlink = "serial"`): two
//! pseudo-terminals, with a relay of ours holding their master sides —
//!
//! ```text
//! autopilot ── /dev/pts/M (slave) ═ master ── relay ── master ═ /dev/pts/N (slave) ── uav
//! ```
//!
//! The autopilot opens one slave as its UART (ArduPilot: `--serial2 uart:PATH:BAUD`; the
//! built-in autopilot's `vehicle::serial` endpoint), the drone daemon the other (`--mavlink
//! serial:PATH:BAUD`); each is also linked by name in the flight's scratch folder
//! (`serial/autopilot.pty`, `serial/drone.pty`). A pty carries bytes as fast as they come, so
//! the relay is what makes it a line: with a baud rate it lets through no more than baud/10
//! bytes a second each way (8N1: ten bits a byte), queueing the rest as a UART's buffer
//! would, and it records every SET_ATTITUDE_TARGET on its way to the autopilot, as the UDP
//! relay does. The ptys are the kernel's (`posix_openpt`, through the serialport crate's
//! `TTYPort::pair`): nothing to install.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use mavlink::Message;
use mavlink::dialects::ardupilotmega::MavMessage;
use serialport::{SerialPort, TTYPort};
use tokio_util::sync::CancellationToken;

use crate::vehicle::autopilot::StreamStats;
use crate::vehicle::serial::{Pace, is_timeout};

/// A pseudo-terminal: the slave at `path` (raw) for a program to open as its serial device,
/// the master for the relay. The slave is held open too, so the master never reads a
/// hang-up while the program opens, closes or reopens it.
pub struct PtyPair {
    master: TTYPort,
    _slave: TTYPort,
    /// The slave's device (`/dev/pts/N`).
    pub path: PathBuf,
    /// A link to it by name, removed on drop.
    pub link: PathBuf,
}

/// Why a pty or the relay could not start.
#[derive(Debug, thiserror::Error)]
pub enum SerialError {
    #[error("cannot make a pseudo-terminal (posix_openpt)")]
    Pty(#[source] std::io::Error),
    #[error("cannot write {path}, where the ptys are linked by name")]
    Folder {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

impl PtyPair {
    /// A new pty, its slave linked as `DIR/NAME.pty`.
    pub fn open(dir: &Path, name: &str) -> Result<Self, SerialError> {
        let (master, slave) = TTYPort::pair().map_err(|e| SerialError::Pty(e.into()))?;
        let path = PathBuf::from(
            slave
                .name()
                .ok_or_else(|| SerialError::Pty(std::io::Error::other("the pty has no name")))?,
        );
        let link = dir.join(format!("{name}.pty"));
        let _ = std::fs::remove_file(&link);
        std::os::unix::fs::symlink(&path, &link).map_err(|source| SerialError::Folder {
            path: link.clone(),
            source,
        })?;
        Ok(Self {
            master,
            _slave: slave,
            path,
            link,
        })
    }

    /// The master side, for a relay or a test to read and write (a blocked read returns
    /// `TimedOut` every 100 ms).
    pub fn master(&self) -> Result<TTYPort, SerialError> {
        self.master
            .try_clone_native()
            .map_err(|e| SerialError::Pty(e.into()))
    }
}

impl Drop for PtyPair {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.link);
    }
}

/// A reader that waits through its device's read timeouts until `stop`.
struct Patient<R> {
    inner: R,
    stop: CancellationToken,
}

impl<R: Read> Read for Patient<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        loop {
            match self.inner.read(buf) {
                Err(e) if is_timeout(&e) && !self.stop.is_cancelled() => {}
                r => return r,
            }
        }
    }
}

/// What the relay counted, each way.
#[derive(Clone, Debug, Default)]
pub struct SerialStats {
    pub to_autopilot_bytes: u64,
    pub to_drone_bytes: u64,
}

/// Relays between the ptys `autopilot` and `drone` (their master sides) until `shutdown`, at
/// no more than `baud`/10 bytes a second each way when `baud` is given; the setpoint stream to
/// the autopilot and the bytes each way when `shutdown` comes. Blocking threads (a pty is a
/// file); they end within 100 ms of the shutdown.
pub fn relay(
    autopilot: &PtyPair,
    drone: &PtyPair,
    baud: Option<u32>,
    shutdown: CancellationToken,
) -> Result<tokio::task::JoinHandle<(StreamStats, SerialStats)>, SerialError> {
    let (ap, dr) = (autopilot.master()?, drone.master()?);
    let patient = |inner| Patient {
        inner,
        stop: shutdown.clone(),
    };
    let (ap_read, dr_read) = (patient(autopilot.master()?), patient(drone.master()?));
    let counts = Arc::new(Mutex::new(SerialStats::default()));
    // To the drone: bytes as they come, paced.
    let to_drone = {
        let (counts, stop) = (counts.clone(), shutdown.clone());
        std::thread::spawn(move || {
            copy_paced(ap_read, dr, baud, &stop, |n| {
                if let Ok(mut c) = counts.lock() {
                    c.to_drone_bytes += n as u64;
                }
            })
        })
    };
    // To the autopilot: whole frames, paced, each SET_ATTITUDE_TARGET recorded.
    let stream = Arc::new(Mutex::new(StreamStats {
        started: Some(Instant::now()),
        min_thrust: f32::INFINITY,
        max_thrust: f32::NEG_INFINITY,
        ..StreamStats::default()
    }));
    {
        let (counts, stream, stop) = (counts.clone(), stream.clone(), shutdown.clone());
        std::thread::spawn(move || frames_paced(dr_read, ap, baud, &stop, &counts, &stream));
    }
    // The threads end within a read timeout of `shutdown`; what they counted is read at
    // `shutdown` without waiting for them.
    Ok(tokio::spawn(async move {
        shutdown.cancelled().await;
        let _ = to_drone;
        let mut stream = stream.lock().map(|s| s.clone()).unwrap_or_default();
        if stream.setpoints == 0 {
            stream.min_thrust = 0.0;
            stream.max_thrust = 0.0;
        }
        let serial = counts.lock().map(|c| c.clone()).unwrap_or_default();
        (stream, serial)
    }))
}

fn copy_paced(
    mut from: impl Read,
    mut to: impl Write,
    baud: Option<u32>,
    stop: &CancellationToken,
    mut count: impl FnMut(usize),
) {
    let mut pace = Pace::new(baud);
    let mut buf = [0u8; 256];
    while !stop.is_cancelled() {
        match from.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(n) => {
                pace.wait_for(n);
                if to.write_all(&buf[..n]).is_err() {
                    break;
                }
                count(n);
            }
        }
    }
}

fn frames_paced(
    from: impl Read,
    mut to: impl Write,
    baud: Option<u32>,
    stop: &CancellationToken,
    counts: &Mutex<SerialStats>,
    stream: &Mutex<StreamStats>,
) {
    let start = Instant::now();
    let mut pace = Pace::new(baud);
    let mut reader = mavlink::MavlinkReader::new(from);
    while !stop.is_cancelled() {
        let raw = match reader.read_any_raw_message::<MavMessage>() {
            Ok(raw) => raw,
            Err(mavlink::error::MessageReadError::Io(_)) => break,
            Err(_) => {
                if let Ok(mut s) = stream.lock() {
                    s.parse_errors += 1;
                }
                continue;
            }
        };
        let bytes = rendezvous_daemon::mavio::frame_bytes(&raw);
        if let Ok(MavMessage::SET_ATTITUDE_TARGET(sp)) =
            MavMessage::parse(raw.version(), raw.message_id(), raw.payload())
            && let Ok(mut s) = stream.lock()
        {
            s.record_setpoint(start.elapsed().as_secs_f64(), &sp);
        }
        pace.wait_for(bytes.len());
        if to.write_all(bytes).is_err() {
            break;
        }
        if let Ok(mut c) = counts.lock() {
            c.to_autopilot_bytes += bytes.len() as u64;
        }
    }
}

/// A serial line between an autopilot's UART and the drone daemon: a pty on each side of the
/// relay — the autopilot opens `autopilot.path` (the real ArduCopter's SERIAL2, or the
/// built-in autopilot's endpoint), the daemon `drone.path`, and [`relay`] joins their
/// masters.
pub struct SerialLine {
    pub autopilot: PtyPair,
    pub drone: PtyPair,
    pub baud: u32,
}

impl SerialLine {
    /// The two ptys, linked by name in `scratch/serial/`.
    pub fn open(scratch: &Path, baud: u32) -> Result<Self, SerialError> {
        let dir = scratch.join("serial");
        std::fs::create_dir_all(&dir).map_err(|source| SerialError::Folder {
            path: dir.clone(),
            source,
        })?;
        Ok(Self {
            autopilot: PtyPair::open(&dir, "autopilot")?,
            drone: PtyPair::open(&dir, "drone")?,
            baud,
        })
    }

    /// The daemon's connection string for its end.
    pub fn daemon_mavlink(&self) -> String {
        format!("serial:{}:{}", self.drone.path.display(), self.baud)
    }
}
