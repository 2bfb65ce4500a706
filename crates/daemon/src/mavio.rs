//! The MAVLink side of a daemon: one connection (serial, UDP or TCP, by connection string),
//! a reader task, and the `.tlog` of every frame received and sent.
//!
//! The reader runs as its own task because a `recv` cancelled inside `select!` could lose a
//! partly read frame; it hands messages to the driver loop through a channel. Frames are
//! logged as they arrived (raw bytes, signature included if any); sent messages are logged
//! as the MAVLink 2 frame they serialise to. Timestamps come from the daemon's clock
//! (`unix_at`), so a flight on the simulated clock has a `.tlog` in simulated time.
//!
//! With a [`Signer`] (MAVLink 2 signing, `rendezvous_core::mavlink::signing`) every frame sent is signed and
//! every frame received is checked before it is parsed; a refused frame reaches the driver
//! as [`Inbound::Rejected`] and is not written to the `.tlog` (a reviewer of the log sees
//! what the daemon acted on, not what an attacker sent).

use std::sync::{Arc, Mutex};

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{AsyncMavConnection, MAVLinkMessageRaw, MavHeader, Message};
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;
use tracing::{error, warn};

use crate::error::ConnectError;
use crate::logs::tlog::{TlogHandle, TlogWriter};
use rendezvous_core::mavlink::signing::{Rejection, Signer, SigningStats};

/// After the MAVLink connection closed, how long a daemon tries to open it again before it
/// gives up on asking anything of the autopilot [s] (ArduPilot's SITL and a MAVLink router
/// take a new TCP connection at once; a serial adapter re-enumerates in about a second).
pub const REOPEN_WINDOW_S: f64 = 3.0;
/// How often the connection is tried again within [`REOPEN_WINDOW_S`] [s].
pub const REOPEN_EVERY_S: f64 = 0.25;

/// What the reader delivers.
// Messages are the common case; boxing them to shrink the rare error variant would cost an
// allocation per message.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
pub enum Inbound {
    Message {
        system_id: u32,
        component_id: u8,
        message: MavMessage,
    },
    /// A frame or read that failed (counted, logged at debug).
    Error(ReadError),
    /// A frame the signing layer refused (counted, the first ones logged).
    Rejected {
        system_id: u32,
        message_id: u32,
        reason: Rejection,
    },
}

/// A frame the reader could not deliver.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// A frame that passed its checksum (and signature) but whose payload does not parse as
    /// the message its id names.
    #[error("message id {message_id} from system {system_id}: {error}")]
    Parse {
        system_id: u32,
        message_id: u32,
        #[source]
        error: mavlink::error::ParserError,
    },
    /// The connection's reader failed (a corrupt frame, an I/O error that is not the end).
    #[error("MAVLink read failed: {0}")]
    Read(#[source] mavlink::error::MessageReadError),
}

/// Opens a connection string.
async fn open(address: &str) -> Result<Arc<Connection>, ConnectError> {
    mavlink::connect_async::<MavMessage>(address)
        .await
        .map(Arc::new)
        .map_err(|e| ConnectError {
            address: address.to_string(),
            reason: e.to_string(),
        })
}

/// Unix time [µs] of "now" on the daemon's clock.
#[derive(Clone, Copy, Debug)]
pub struct UnixClock {
    start: tokio::time::Instant,
    start_unix_us: u64,
}

impl UnixClock {
    pub fn new() -> Self {
        Self {
            start: tokio::time::Instant::now(),
            start_unix_us: crate::logs::tlog::unix_now_us(),
        }
    }

    pub fn now_us(&self) -> u64 {
        self.start_unix_us + self.start.elapsed().as_micros() as u64
    }
}

impl Default for UnixClock {
    fn default() -> Self {
        Self::new()
    }
}

type Connection = mavlink::AsyncConnection<MavMessage>;

/// A MAVLink connection with its reader task and optional `.tlog`.
pub struct MavIo {
    conn: Arc<Connection>,
    rx: mpsc::Receiver<Inbound>,
    stop: CancellationToken,
    reader: tokio::task::JoinHandle<()>,
    tlog: Option<TlogWriter>,
    signer: Option<Arc<Mutex<Signer>>>,
    /// Frames not sent or refused because the signer was unusable (a poisoned lock, the
    /// link fails closed), and the bytes of every frame read.
    counters: Arc<Counters>,
    /// The bytes of every frame sent.
    bytes_out: u64,
    clock: UnixClock,
    system_id: u8,
    component_id: u8,
    seq: u8,
    send_errors: u64,
}

impl MavIo {
    /// Opens `address` (a connection string) as `system_id`/`component_id`, signing and
    /// checking frames with `signer` if given.
    pub async fn connect(
        address: &str,
        system_id: u8,
        component_id: u8,
        tlog: Option<TlogWriter>,
        clock: UnixClock,
        signer: Option<Signer>,
    ) -> Result<Self, ConnectError> {
        let conn = open(address).await?;
        let signer = signer.map(|s| Arc::new(Mutex::new(s)));
        let counters = Arc::new(Counters::default());
        let (tx, rx) = mpsc::channel(256);
        let stop = CancellationToken::new();
        let reader = tokio::spawn(read_loop(
            conn.clone(),
            tx,
            tlog.as_ref().map(|t| t.handle().clone()),
            signer.clone(),
            counters.clone(),
            clock,
            stop.clone(),
        ));
        Ok(Self {
            conn,
            rx,
            stop,
            reader,
            tlog,
            signer,
            counters,
            bytes_out: 0,
            clock,
            system_id,
            component_id,
            seq: 0,
            send_errors: 0,
        })
    }

    /// Opens `address` again after the connection closed (a TCP peer that hung up, a serial
    /// adapter that came back), keeping the `.tlog`, the signer and the sequence: a new
    /// reader on a new connection.
    pub async fn reopen(&mut self, address: &str) -> Result<(), ConnectError> {
        let conn = open(address).await?;
        self.stop.cancel();
        let (tx, rx) = mpsc::channel(256);
        let stop = CancellationToken::new();
        let reader = tokio::spawn(read_loop(
            conn.clone(),
            tx,
            self.tlog.as_ref().map(|t| t.handle().clone()),
            self.signer.clone(),
            self.counters.clone(),
            self.clock,
            stop.clone(),
        ));
        let old = std::mem::replace(&mut self.reader, reader);
        let _ = old.await;
        self.conn = conn;
        self.rx = rx;
        self.stop = stop;
        Ok(())
    }

    /// Tries [`Self::reopen`] every [`REOPEN_EVERY_S`] for up to `window_s`: whether the link
    /// is back.
    pub async fn reopen_within(&mut self, address: &str, window_s: f64) -> bool {
        let until = tokio::time::Instant::now() + std::time::Duration::from_secs_f64(window_s);
        loop {
            match self.reopen(address).await {
                Ok(()) => {
                    tracing::info!(address, "MAVLink connection reopened");
                    return true;
                }
                Err(e) => tracing::debug!(error = %e, "MAVLink connection not back yet"),
            }
            let next =
                tokio::time::Instant::now() + std::time::Duration::from_secs_f64(REOPEN_EVERY_S);
            if next > until {
                return false;
            }
            tokio::time::sleep_until(next).await;
        }
    }

    /// The next message or read error; `None` once the connection has closed.
    pub async fn recv(&mut self) -> Option<Inbound> {
        self.rx.recv().await
    }

    /// Sends `message` from us, logging it; a failed send is logged and counted.
    pub async fn send(&mut self, message: &MavMessage) {
        let header = MavHeader {
            system_id: self.system_id.into(),
            component_id: self.component_id,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        let signed = match sign(self.signer.as_deref(), self.clock.now_us(), header, message) {
            Ok(signed) => signed,
            Err(FailClosed) => {
                let n = self
                    .counters
                    .fail_closed
                    .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                if n.is_power_of_two() || n == 0 {
                    error!(
                        message = message.message_name(),
                        count = n + 1,
                        "the signer is unusable: frame not sent (fail closed)"
                    );
                }
                return;
            }
        };
        if let Some(t) = self.tlog.as_ref().map(TlogWriter::handle) {
            match &signed {
                Some(raw) => t.record_frame(self.clock.now_us(), raw.raw_bytes()),
                None => t.record_message(self.clock.now_us(), header, message),
            }
        }
        let sent = match signed {
            Some(raw) => self.conn.send_raw(&MAVLinkMessageRaw::V2(raw)).await,
            None => self.conn.send(&header, message).await,
        };
        if let Ok(n) = &sent {
            self.bytes_out += *n as u64;
        }
        if let Err(e) = sent {
            self.send_errors += 1;
            warn!(error = %e, message = message.message_name(), "MAVLink send failed");
        }
    }

    /// Our system id (the vehicle's, once known).
    pub fn set_system_id(&mut self, id: u8) {
        self.system_id = id;
    }

    pub fn send_errors(&self) -> u64 {
        self.send_errors
    }

    /// The bytes of the frames read and sent so far (each way, whole frames).
    pub fn bytes(&self) -> (u64, u64) {
        let read = self
            .counters
            .bytes_in
            .load(std::sync::atomic::Ordering::Relaxed);
        (read, self.bytes_out)
    }

    /// Logs a frame the signing layer refused: the first, second, fourth, … (a flood of
    /// unsigned frames cannot flood the log), with the running count.
    pub fn log_rejected(&self, system_id: u32, message_id: u32, reason: Rejection) {
        let n = self.signing_stats().map_or(0, |s| s.rejected());
        if n.is_power_of_two() {
            warn!(system_id, message_id, %reason, count = n, "MAVLink frame refused by signing");
        }
    }

    /// What the signing layer signed, accepted and refused (`None` without signing); with a
    /// poisoned signer, only the frames refused because of it.
    pub fn signing_stats(&self) -> Option<SigningStats> {
        self.signer.as_ref().map(|s| {
            let mut stats = s.lock().map(|s| s.stats()).unwrap_or_default();
            stats.fail_closed = self
                .counters
                .fail_closed
                .load(std::sync::atomic::Ordering::Relaxed);
            stats
        })
    }

    /// Frames logged so far (0 without a `.tlog`).
    pub fn logged_frames(&self) -> u64 {
        self.tlog.as_ref().map_or(0, |t| t.handle().frames())
    }

    /// Frames the `.tlog` writer could not keep up with (dropped, counted).
    pub fn dropped_log_frames(&self) -> u64 {
        self.tlog.as_ref().map_or(0, |t| t.handle().dropped())
    }

    /// Stops the reader, then flushes and closes the `.tlog` (off the control path: the
    /// flight is over).
    pub async fn close(self) {
        self.stop.cancel();
        let _ = self.reader.await;
        if let Some(t) = self.tlog {
            let stats = tokio::task::spawn_blocking(move || t.close()).await;
            if let Ok(crate::logs::sink::LogStats { error: Some(e), .. }) = stats {
                warn!(error = %e, "the .tlog could not be written in full");
            }
        }
    }
}

/// What the reader task and the link share.
#[derive(Debug, Default)]
struct Counters {
    fail_closed: std::sync::atomic::AtomicU64,
    bytes_in: std::sync::atomic::AtomicU64,
}

/// The signer could not be used (its lock is poisoned: a thread panicked holding it).
#[derive(Debug, PartialEq, Eq)]
pub struct FailClosed;

/// `message` signed if the link signs; an unusable signer refuses rather than sending the
/// frame unsigned.
pub fn sign(
    signer: Option<&Mutex<Signer>>,
    now_us: u64,
    header: MavHeader,
    message: &MavMessage,
) -> Result<Option<mavlink::MAVLinkV2MessageRaw>, FailClosed> {
    match signer {
        None => Ok(None),
        Some(s) => s
            .lock()
            .map(|mut s| Some(s.sign(now_us, header, message)))
            .map_err(|_| FailClosed),
    }
}

/// Whether an incoming frame passes the signing checks; an unusable signer refuses it rather
/// than letting it in unchecked.
pub fn check(
    signer: Option<&Mutex<Signer>>,
    now_us: u64,
    raw: &MAVLinkMessageRaw,
) -> Result<(), Rejection> {
    match signer {
        None => Ok(()),
        Some(s) => s
            .lock()
            .map_err(|_| Rejection::SignerUnavailable)
            .and_then(|mut s| s.check(now_us, raw)),
    }
}

/// A received frame's bytes as they came on the wire, MAVLink 1 or 2.
pub fn frame_bytes(raw: &MAVLinkMessageRaw) -> &[u8] {
    match raw {
        MAVLinkMessageRaw::V1(m) => m.raw_bytes(),
        MAVLinkMessageRaw::V2(m) => m.raw_bytes(),
    }
}

async fn read_loop(
    conn: Arc<Connection>,
    tx: mpsc::Sender<Inbound>,
    tlog: Option<TlogHandle>,
    signer: Option<Arc<Mutex<Signer>>>,
    counters: Arc<Counters>,
    clock: UnixClock,
    stop: CancellationToken,
) {
    loop {
        let item = tokio::select! {
            biased;
            _ = stop.cancelled() => break,
            r = conn.recv_raw() => match r {
                Ok(raw) => {
                    counters.bytes_in.fetch_add(
                        frame_bytes(&raw).len() as u64,
                        std::sync::atomic::Ordering::Relaxed,
                    );
                    let verdict = check(signer.as_deref(), clock.now_us(), &raw);
                    if verdict == Err(Rejection::SignerUnavailable) {
                        counters
                            .fail_closed
                            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    }
                    if let Err(reason) = verdict {
                        if tx
                            .send(Inbound::Rejected {
                                system_id: raw.system_id(),
                                message_id: raw.message_id(),
                                reason,
                            })
                            .await
                            .is_err()
                        {
                            break;
                        }
                        continue;
                    }
                    if let Some(t) = &tlog {
                        t.record_frame(clock.now_us(), frame_bytes(&raw));
                    }
                    match MavMessage::parse(raw.version(), raw.message_id(), raw.payload()) {
                        Ok(message) => Inbound::Message {
                            system_id: raw.system_id(),
                            component_id: raw.component_id(),
                            message,
                        },
                        Err(error) => Inbound::Error(ReadError::Parse {
                            system_id: raw.system_id(),
                            message_id: raw.message_id(),
                            error,
                        }),
                    }
                }
                Err(mavlink::error::MessageReadError::Io(e))
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::UnexpectedEof | std::io::ErrorKind::ConnectionReset
                    ) =>
                {
                    warn!(error = %e, "MAVLink connection closed");
                    break;
                }
                Err(e) => Inbound::Error(ReadError::Read(e)),
            }
        };
        if tx.send(item).await.is_err() {
            break;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rendezvous_core::mavlink::signing::SigningKey;

    /// A Unix time in 2027 [µs].
    const NOW_US: u64 = 1_800_000_000_000_000;

    fn poisoned() -> Mutex<Signer> {
        let m = Mutex::new(Signer::new(SigningKey::from_bytes([7; 32]), 1, false));
        let _ = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            let _guard = m.lock().unwrap();
            panic!("poison the signer");
        }));
        assert!(m.is_poisoned());
        m
    }

    /// A poisoned signer neither lets a frame out unsigned nor one in unchecked.
    #[test]
    fn a_poisoned_signer_fails_closed_both_ways() {
        let header = MavHeader {
            system_id: 1,
            component_id: 191,
            sequence: 0,
        };
        let msg = rendezvous_core::mavlink::onboard_heartbeat();
        let m = poisoned();
        assert_eq!(sign(Some(&m), NOW_US, header, &msg).err(), Some(FailClosed));
        // Unsigned is what a link without signing sends; with one, never.
        assert!(matches!(sign(None, NOW_US, header, &msg), Ok(None)));
        let healthy = Mutex::new(Signer::new(SigningKey::from_bytes([7; 32]), 1, false));
        let raw = sign(Some(&healthy), NOW_US, header, &msg).unwrap().unwrap();
        let raw = MAVLinkMessageRaw::V2(raw);
        assert_eq!(
            check(Some(&m), NOW_US, &raw),
            Err(Rejection::SignerUnavailable)
        );
        assert_eq!(check(None, NOW_US, &raw), Ok(()));
    }
}
