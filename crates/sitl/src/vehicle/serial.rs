//! A serial endpoint in front of the simulated autopilot's UDP socket: the flight
//! controller's TELEM port as a UART (`rendezvous autopilot --listen serial:PATH:BAUD`, and
//! the built-in SITL's `[link] mavlink = "serial"`).
//!
//! The endpoint opens a serial device (a pseudo-terminal in the tests; a USB adapter
//! looped to the companion's UART on a bench) and is the autopilot's one client: whole
//! MAVLink frames cross between the line's bytes and the autopilot's datagrams, as in
//! [`super::tcp`]. A pty carries bytes as fast as they come, so the endpoint is also what
//! makes it a line at `baud`:
//!
//! - **to the daemon**, the autopilot's UART: frames leave at baud/10 bytes a second from a
//!   transmit buffer of [`TX_BUFFER_BYTES`]; a frame that does not fit is dropped whole
//!   (`dropped_frames`), as a flight controller's MAVLink drops a stream message when the
//!   port is short of space (`core::mavlink::budget::UartTx`). Telemetry asked for beyond
//!   what the line carries is lost, not late;
//! - **from the daemon**, the companion's UART: the frames reach the autopilot no faster than
//!   the line carries them (a sender's UART makes it wait; nothing is dropped).

use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use serde::Serialize;
use tokio_util::sync::CancellationToken;

use super::tcp::take_frames;
use rendezvous_core::mavlink::budget::UartTx;

/// The autopilot UART's transmit buffer [bytes]: ours, of the order of a flight controller's
/// (ArduPilot's and PX4's serial buffers are a few hundred bytes to a few KiB by board).
pub const TX_BUFFER_BYTES: usize = 2048;
/// How often a blocked read looks at the shutdown.
const POLL: Duration = Duration::from_millis(50);

/// Why the endpoint could not start.
#[derive(Debug, thiserror::Error)]
pub enum EndpointError {
    #[error("cannot open the serial device {path} at {baud} baud")]
    Open {
        path: PathBuf,
        baud: u32,
        #[source]
        source: std::io::Error,
    },
    #[error("serial endpoint: {0}")]
    Io(#[from] std::io::Error),
}

/// What the endpoint counted, each way.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct SerialEndpointStats {
    pub baud: u32,
    /// Bytes of whole frames from the daemon, passed to the autopilot.
    pub from_daemon_bytes: u64,
    /// Bytes the autopilot's UART sent to the daemon.
    pub to_daemon_bytes: u64,
    /// Frames from the autopilot dropped because its transmit buffer was full.
    pub dropped_frames: u64,
}

/// Lets bytes through at no more than the line's rate, waiting (never dropping): a sender's
/// UART.
pub struct Pace {
    tx: Option<UartTx>,
    start: Instant,
}

impl Pace {
    /// At `baud` (`None`: as fast as they come).
    pub fn new(baud: Option<u32>) -> Self {
        Self {
            tx: baud.map(|b| UartTx::new(b, usize::MAX)),
            start: Instant::now(),
        }
    }

    /// Waits until `n` more bytes have left the line.
    pub fn wait_for(&mut self, n: usize) {
        let Some(tx) = &mut self.tx else { return };
        let now = self.start.elapsed().as_secs_f64();
        if let Some(due) = tx.offer(now, n)
            && due > now
        {
            std::thread::sleep(Duration::from_secs_f64(due - now));
        }
    }
}

/// The endpoint, running.
pub struct SerialEndpoint {
    /// The address the endpoint speaks to the autopilot from: an output the autopilot may
    /// send to from the start, as a flight controller streams on its UART unasked.
    pub udp_addr: SocketAddr,
    /// What it counted, when the shutdown comes.
    pub stats: tokio::task::JoinHandle<SerialEndpointStats>,
}

/// The endpoint on the serial device `path` at `baud`, for the autopilot at `autopilot`,
/// until `shutdown`. Blocking threads (a serial device is a file).
pub fn start(
    path: &Path,
    baud: u32,
    autopilot: SocketAddr,
    shutdown: CancellationToken,
) -> Result<SerialEndpoint, EndpointError> {
    let open_err = |source: std::io::Error| EndpointError::Open {
        path: path.to_path_buf(),
        baud,
        source,
    };
    let port = serialport::new(path.to_string_lossy(), baud)
        .timeout(POLL)
        .open_native()
        .map_err(|e| open_err(e.into()))?;
    let port_out = port.try_clone_native().map_err(|e| open_err(e.into()))?;
    let udp = UdpSocket::bind("127.0.0.1:0")?;
    udp.connect(autopilot)?;
    udp.set_read_timeout(Some(POLL))?;
    let udp_in = udp.try_clone()?;
    let udp_addr = udp.local_addr()?;
    let counts = Arc::new(Mutex::new(SerialEndpointStats {
        baud,
        ..SerialEndpointStats::default()
    }));
    {
        let (counts, stop) = (counts.clone(), shutdown.clone());
        std::thread::spawn(move || from_daemon(port, udp, baud, &stop, &counts));
    }
    let (queue, queued) = mpsc::channel::<(f64, Vec<u8>)>();
    let start = Instant::now();
    {
        let (counts, stop) = (counts.clone(), shutdown.clone());
        std::thread::spawn(move || autopilot_uart(udp_in, queue, baud, start, &stop, &counts));
    }
    {
        let (counts, stop) = (counts.clone(), shutdown.clone());
        std::thread::spawn(move || to_daemon(queued, port_out, start, &stop, &counts));
    }
    let stats = tokio::spawn(async move {
        shutdown.cancelled().await;
        counts.lock().map(|c| *c).unwrap_or_default()
    });
    Ok(SerialEndpoint { udp_addr, stats })
}

/// The daemon's bytes, cut into frames, to the autopilot at the line's pace.
fn from_daemon(
    mut port: impl std::io::Read,
    udp: UdpSocket,
    baud: u32,
    stop: &CancellationToken,
    counts: &Mutex<SerialEndpointStats>,
) {
    let mut pace = Pace::new(Some(baud));
    let mut buf = [0u8; 512];
    let mut pending = Vec::new();
    while !stop.is_cancelled() {
        match port.read(&mut buf) {
            Ok(0) => std::thread::sleep(POLL),
            Ok(n) => {
                pending.extend_from_slice(&buf[..n]);
                for frame in take_frames(&mut pending) {
                    pace.wait_for(frame.len());
                    let _ = udp.send(&frame);
                    if let Ok(mut c) = counts.lock() {
                        c.from_daemon_bytes += frame.len() as u64;
                    }
                }
            }
            Err(e) if is_timeout(&e) => {}
            // The other end not open yet (a pty without a reader) or gone: wait for it.
            Err(_) => std::thread::sleep(POLL),
        }
    }
}

/// The autopilot's datagrams into its UART's buffer: each frame queued with the time its
/// last byte leaves, or dropped when the buffer is full.
fn autopilot_uart(
    udp: UdpSocket,
    queue: mpsc::Sender<(f64, Vec<u8>)>,
    baud: u32,
    start: Instant,
    stop: &CancellationToken,
    counts: &Mutex<SerialEndpointStats>,
) {
    let mut tx = UartTx::new(baud, TX_BUFFER_BYTES);
    let mut buf = vec![0u8; 65_536];
    while !stop.is_cancelled() {
        match udp.recv(&mut buf) {
            Ok(n) => match tx.offer(start.elapsed().as_secs_f64(), n) {
                Some(due) => {
                    if queue.send((due, buf[..n].to_vec())).is_err() {
                        return;
                    }
                }
                None => {
                    if let Ok(mut c) = counts.lock() {
                        c.dropped_frames += 1;
                    }
                }
            },
            Err(e) if is_timeout(&e) => {}
            Err(_) => std::thread::sleep(POLL),
        }
    }
}

/// The UART's frames onto the line, each when its last byte has left.
fn to_daemon(
    queued: mpsc::Receiver<(f64, Vec<u8>)>,
    mut port: impl std::io::Write,
    start: Instant,
    stop: &CancellationToken,
    counts: &Mutex<SerialEndpointStats>,
) {
    while !stop.is_cancelled() {
        let Ok((due, frame)) = queued.recv_timeout(POLL) else {
            continue;
        };
        let now = start.elapsed().as_secs_f64();
        if due > now {
            std::thread::sleep(Duration::from_secs_f64(due - now));
        }
        if port.write_all(&frame).is_ok()
            && let Ok(mut c) = counts.lock()
        {
            c.to_daemon_bytes += frame.len() as u64;
        }
    }
}

/// A blocked read or receive that timed out (the poll for the shutdown), not a failure.
pub(crate) fn is_timeout(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pace_holds_a_line_to_its_rate() {
        // 11 520 bytes a second (115 200 baud): 2 304 bytes take 0.2 s.
        let mut pace = Pace::new(Some(115_200));
        let t = Instant::now();
        for _ in 0..36 {
            pace.wait_for(64);
        }
        let took = t.elapsed().as_secs_f64();
        // A lower bound only: a sleep is never shorter than asked.
        assert!(took >= 0.19, "{took}");
    }

    #[test]
    fn a_device_that_is_not_there_is_named() {
        let e = start(
            Path::new("/nonexistent/tty"),
            57_600,
            "127.0.0.1:9".parse().unwrap(),
            CancellationToken::new(),
        );
        let e = e.map(|_| ()).unwrap_err().to_string();
        assert!(e.contains("/nonexistent/tty") && e.contains("57600"), "{e}");
    }
}
