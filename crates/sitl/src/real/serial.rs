//! The autopilot link as a serial line (scenario `[link] mavlink = "serial"`): two pty pairs
//! made by socat, with a relay of ours between them —
//!
//! ```text
//! autopilot ── AP.pty ═socat═ AP-relay.pty ── relay ── DRONE-relay.pty ═socat═ DRONE.pty ── uav
//! ```
//!
//! The autopilot opens one end as its UART (ArduPilot: `--serial2 uart:PATH:BAUD`), the drone
//! daemon the other (`--mavlink serial:PATH:BAUD`). A pty carries bytes as fast as they come
//! (socat does not throttle), so the relay is what makes it a line: with a baud rate it lets
//! through no more than baud/10 bytes a second each way (8N1: ten bits a byte), queueing the
//! rest as a UART's buffer would, and it records every SET_ATTITUDE_TARGET on its way to the
//! autopilot, as the UDP relay does.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavlink::Message;
use mavlink::dialects::ardupilotmega::MavMessage;
use tokio_util::sync::CancellationToken;

use crate::vehicle::autopilot::StreamStats;
use crate::vehicle::serial::Pace;

/// A socat pty pair: two linked pseudo-terminals at `a` and `b`; socat is killed on drop.
pub struct PtyPair {
    child: std::process::Child,
    pub a: PathBuf,
    pub b: PathBuf,
}

/// Why a pty pair or the relay could not start.
#[derive(Debug, thiserror::Error)]
pub enum SerialError {
    #[error("cannot start socat for a pty pair (the Debian package socat): {0}")]
    Socat(#[source] std::io::Error),
    #[error("socat made no pty at {0} within 5 s")]
    NoPty(PathBuf),
    #[error("cannot open the pty {path}: {source}")]
    Open {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

impl PtyPair {
    /// Makes the pair `DIR/NAME.pty` and `DIR/NAME-relay.pty` (raw, no echo).
    pub fn open(dir: &Path, name: &str) -> Result<Self, SerialError> {
        let a = dir.join(format!("{name}.pty"));
        let b = dir.join(format!("{name}-relay.pty"));
        for p in [&a, &b] {
            let _ = std::fs::remove_file(p);
        }
        let end = |p: &Path| format!("pty,raw,echo=0,link={}", p.display());
        let child = std::process::Command::new("socat")
            .args([end(&a), end(&b)])
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .map_err(SerialError::Socat)?;
        let pair = Self { child, a, b };
        let started = Instant::now();
        while !(pair.a.exists() && pair.b.exists()) {
            if started.elapsed() > Duration::from_secs(5) {
                return Err(SerialError::NoPty(pair.a.clone()));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(pair)
    }
}

impl Drop for PtyPair {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// What the relay counted, each way.
#[derive(Clone, Debug, Default)]
pub struct SerialStats {
    pub to_autopilot_bytes: u64,
    pub to_drone_bytes: u64,
}

/// Relays between the pty ends `autopilot` and `drone` until `shutdown`, at no more than
/// `baud`/10 bytes a second each way when `baud` is given; the setpoint stream to the
/// autopilot and the bytes each way when `shutdown` comes. Blocking threads (a pty is a file).
pub fn relay(
    autopilot: &Path,
    drone: &Path,
    baud: Option<u32>,
    shutdown: CancellationToken,
) -> Result<tokio::task::JoinHandle<(StreamStats, SerialStats)>, SerialError> {
    let open = |p: &Path| {
        std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(p)
            .map_err(|source| SerialError::Open {
                path: p.to_path_buf(),
                source,
            })
    };
    let (ap, dr) = (open(autopilot)?, open(drone)?);
    let (ap_read, dr_read) = (
        ap.try_clone().map_err(|source| SerialError::Open {
            path: autopilot.to_path_buf(),
            source,
        })?,
        dr.try_clone().map_err(|source| SerialError::Open {
            path: drone.to_path_buf(),
            source,
        })?,
    );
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
    // The threads end with their pty (or at the next byte after `shutdown`); what they
    // counted is read at `shutdown` without waiting for them.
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
    mut from: std::fs::File,
    mut to: std::fs::File,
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
    from: std::fs::File,
    mut to: std::fs::File,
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

/// A serial line between an autopilot's UART and the drone daemon: a pty pair on each side
/// of the relay — the autopilot opens `autopilot.a` (the real ArduCopter's SERIAL2, or the
/// built-in autopilot's endpoint), the daemon `drone.a`, and [`relay`] joins the `b` ends.
pub struct SerialLine {
    pub autopilot: PtyPair,
    pub drone: PtyPair,
    pub baud: u32,
}

impl SerialLine {
    /// The two pairs in `scratch/serial/`.
    pub fn open(scratch: &Path, baud: u32) -> Result<Self, SerialError> {
        let dir = scratch.join("serial");
        std::fs::create_dir_all(&dir).map_err(|source| SerialError::Open {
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
        format!("serial:{}:{}", self.drone.a.display(), self.baud)
    }
}
