//! systemd's service notifications (`sd_notify(3)`), in the few lines they take: datagrams
//! such as `READY=1` on the Unix socket named by `$NOTIFY_SOCKET` (a path, or `@name` for
//! an abstract socket).
//!
//! The daemons say `READY=1` once their sockets, logs and autopilot link are open, and
//! `WATCHDOG=1` from the driver loop (the control loop) on its timer wakes, at most every
//! quarter of `$WATCHDOG_USEC`: well inside the half that systemd asks for, so one late wake
//! does not trip it. A loop that stalls — a solve that hangs, a blocked thread — sends
//! nothing, and systemd kills and restarts the daemon after `WatchdogSec`. `STOPPING=1`
//! goes out when a shutdown is asked for. Without `$NOTIFY_SOCKET` (started by hand, in a
//! test) nothing is sent.

use std::io;
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use tokio::time::Instant;
use tracing::{debug, info};

/// Where the notifications go, and how often the watchdog wants to hear.
#[derive(Clone, Debug)]
pub struct Notifier {
    socket: Arc<UnixDatagram>,
    to: Arc<SocketAddr>,
    /// `$WATCHDOG_USEC` when it is set for this process.
    watchdog: Option<Duration>,
}

/// A `$NOTIFY_SOCKET` or `$WATCHDOG_USEC` that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum NotifyError {
    #[error("NOTIFY_SOCKET {0:?} is not a usable socket address: {1}")]
    Address(String, #[source] io::Error),
    #[error("WATCHDOG_USEC {0:?} is not a positive whole number of microseconds")]
    Watchdog(String),
}

impl Notifier {
    /// The notifier systemd set up for this process (`$NOTIFY_SOCKET`, `$WATCHDOG_USEC` when
    /// `$WATCHDOG_PID` is absent or names this process); `None` when not started by systemd
    /// with `Type=notify`.
    pub fn from_env() -> Result<Option<Self>, NotifyError> {
        let Some(socket) = std::env::var_os("NOTIFY_SOCKET") else {
            return Ok(None);
        };
        let socket = socket.to_string_lossy().into_owned();
        let ours = std::env::var("WATCHDOG_PID")
            .map_or(true, |pid| pid.trim() == std::process::id().to_string());
        let watchdog = match std::env::var("WATCHDOG_USEC") {
            Ok(usec) if ours => Some(parse_usec(&usec)?),
            _ => None,
        };
        Self::new(&socket, watchdog).map(Some)
    }

    /// A notifier to `address` (a socket path, or `@name` for an abstract socket); `watchdog`:
    /// the interval the watchdog expects a ping within.
    pub fn new(address: &str, watchdog: Option<Duration>) -> Result<Self, NotifyError> {
        let bad = |e| NotifyError::Address(address.to_string(), e);
        let to = match address.strip_prefix('@') {
            Some(name) => abstract_address(name).map_err(bad)?,
            None => SocketAddr::from_pathname(Path::new(address)).map_err(bad)?,
        };
        let socket = UnixDatagram::unbound().map_err(bad)?;
        socket.set_nonblocking(true).map_err(bad)?;
        Ok(Self {
            socket: Arc::new(socket),
            to: Arc::new(to),
            watchdog,
        })
    }

    /// The watchdog's interval, if it is on.
    pub fn watchdog(&self) -> Option<Duration> {
        self.watchdog
    }

    /// `READY=1`, with a status line.
    pub fn ready(&self, status: &str) {
        info!(
            watchdog_ms = self.watchdog.map(|w| w.as_millis() as u64),
            "telling systemd the daemon is ready"
        );
        self.send(&format!("READY=1\nSTATUS={status}\n"));
    }

    /// `STOPPING=1`: a shutdown was asked for, the hand-over runs.
    pub fn stopping(&self) {
        self.send("STOPPING=1\n");
    }

    /// A ping for the watchdog, if it is on and the last one is a quarter interval old.
    pub fn ping(&self, last: &mut Option<Instant>, now: Instant) {
        let Some(interval) = self.watchdog else {
            return;
        };
        if last.is_none_or(|l| now.duration_since(l) >= interval / 4) {
            *last = Some(now);
            self.send("WATCHDOG=1\n");
        }
    }

    /// Best effort: a notification that cannot be sent is logged, never fatal (the service
    /// manager then acts on its own timeouts).
    fn send(&self, message: &str) {
        if let Err(e) = self.socket.send_to_addr(message.as_bytes(), &self.to) {
            debug!(error = %e, "service notification not sent");
        }
    }
}

fn parse_usec(text: &str) -> Result<Duration, NotifyError> {
    match text.trim().parse::<u64>() {
        Ok(us) if us > 0 => Ok(Duration::from_micros(us)),
        _ => Err(NotifyError::Watchdog(text.to_string())),
    }
}

#[cfg(target_os = "linux")]
fn abstract_address(name: &str) -> io::Result<SocketAddr> {
    use std::os::linux::net::SocketAddrExt;
    SocketAddr::from_abstract_name(name.as_bytes())
}

#[cfg(not(target_os = "linux"))]
fn abstract_address(_: &str) -> io::Result<SocketAddr> {
    Err(io::Error::new(
        io::ErrorKind::Unsupported,
        "abstract sockets are Linux's",
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_arrive_and_the_watchdog_is_throttled() {
        let dir = std::env::temp_dir().join(format!("rdv-notify-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("notify.sock");
        let _ = std::fs::remove_file(&path);
        let listener = UnixDatagram::bind(&path).unwrap();
        listener.set_nonblocking(true).unwrap();
        let n = Notifier::new(path.to_str().unwrap(), Some(Duration::from_millis(400))).unwrap();
        n.ready("waiting for telemetry");
        let t0 = Instant::now();
        let mut last = None;
        for ms in [0, 50, 99, 100, 150, 199, 200] {
            n.ping(&mut last, t0 + Duration::from_millis(ms));
        }
        let mut got = Vec::new();
        let mut buf = [0u8; 256];
        while let Ok(k) = listener.recv(&mut buf) {
            got.push(String::from_utf8_lossy(&buf[..k]).into_owned());
        }
        assert_eq!(
            got,
            [
                "READY=1\nSTATUS=waiting for telemetry\n",
                "WATCHDOG=1\n",
                "WATCHDOG=1\n",
                "WATCHDOG=1\n"
            ]
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn bad_watchdog_values_are_named() {
        assert!(matches!(parse_usec("0"), Err(NotifyError::Watchdog(_))));
        assert!(matches!(parse_usec("soon"), Err(NotifyError::Watchdog(_))));
        assert_eq!(parse_usec("3000000\n").unwrap(), Duration::from_secs(3));
    }
}
