//! One driver loop for both daemons: the I/O around a [`Mission`] (the drone's or the boat's,
//! or a wrapper the SITL builds around one).
//!
//! The loop owns the sockets, the clock and the blocking pool, and nothing else: it sleeps
//! until the mission's [`Mission::poll_timeout`] or until something arrives, hands it in, and
//! carries out every [`Mission::poll_action`] in order. It runs no tick of its own — the
//! control period, the housekeeping and the exit hand-over are the mission's timers
//! (`rendezvous_core::mission::timers`). One wake, one event: a `select!` with `biased`
//! order — shutdown, the mission's timer, a finished outer solve, a MAVLink frame, a peer
//! datagram — so that what happens at one instant happens in the same order on every run
//! (the simulated clock's flights are deterministic).
//!
//! Once the mission is exiting, only its timers and the autopilot link are read (the
//! hand-over waits for the autopilot to show the mode it asked for); the loop ends when the
//! mission has no timer left, or when the autopilot link closes during the hand-over.
//!
//! Time: the mission's seconds since [`drive`] began; a deadline becomes an instant at
//! microsecond resolution (tokio's timer wheel rounds it up to its millisecond).

use std::net::SocketAddr;
use std::time::Duration;

use tokio::net::UdpSocket;
use tokio::task::JoinHandle;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;
use tracing::{debug, error, info, warn};

use crate::logs::JsonLog;
use crate::mavio::{Inbound, MavIo, REOPEN_WINDOW_S};
use rendezvous_core::control::planner::OuterSolve;
use rendezvous_core::mavlink::signing::SigningStats;
use rendezvous_core::mission::exit::ExitCause;
use rendezvous_core::mission::{Action, Mission};
use rendezvous_core::stats::Percentiles;

/// The autopilot link: the connection and the string it was opened from (to open it again
/// when it closes).
pub struct AutopilotLink {
    pub mav: MavIo,
    pub address: String,
}

/// What the loop does I/O with.
pub struct DriverIo {
    /// `None`: no autopilot (a boat on a simulated hull).
    pub autopilot: Option<AutopilotLink>,
    /// The peer daemon's socket, and where its datagrams go.
    pub socket: UdpSocket,
    pub peer: SocketAddr,
    /// The decision log (`None`: no logs).
    pub decisions: Option<JsonLog>,
    /// Run outer solves in the loop instead of the blocking pool: on a simulated clock, where
    /// a solve takes no time, this keeps flights deterministic (tokio's paused clock does not
    /// wait for blocking tasks).
    pub inline_solves: bool,
    /// systemd's notifications: `READY=1` as the loop starts, `WATCHDOG=1` on its timer
    /// wakes (a stalled loop stops them), `STOPPING=1` on a shutdown.
    pub notify: Option<crate::notify::Notifier>,
}

/// What only the driver measures, for the daemon's report.
#[derive(Clone, Debug, Default)]
pub struct DriverStats {
    /// Errors reading the peer socket (counted; the peer's staleness is the failsafe).
    pub peer_socket_errors: u64,
    /// From a timer's deadline to each setpoint its step produced, handed to the MAVLink
    /// socket [ms].
    pub setpoint_latency_ms: Percentiles,
    /// MAVLink frames written to the `.tlog`.
    pub tlog_frames: u64,
    /// `.tlog` frames and decision records dropped because a writer fell behind.
    pub log_records_dropped: u64,
    /// What MAVLink signing signed, accepted and refused (`None` without signing).
    pub mavlink_signing: Option<SigningStats>,
    /// The autopilot link's bytes, read and sent (`None` without an autopilot).
    pub mavlink_bytes: Option<(u64, u64)>,
    /// How long the loop ran [s].
    pub elapsed_s: f64,
}

/// Runs `mission` until it has no timer left (or the autopilot link closes during its
/// hand-over): its report, and the driver's own figures.
pub async fn drive<M: Mission>(
    mut mission: M,
    mut io: DriverIo,
    shutdown: CancellationToken,
) -> (M::Report, DriverStats) {
    let start = Instant::now();
    let now_s = move || start.elapsed().as_secs_f64();
    let mut job: Option<JoinHandle<<M::Job as OuterSolve>::Done>> = None;
    let mut stats = DriverStats::default();
    let mut latencies_ms = Vec::new();
    let mut buf = vec![0u8; 65_536];
    let mut pinged = None;
    if let Some(n) = &io.notify {
        n.ready("landing control running");
    }
    while let Some(next_s) = mission.poll_timeout() {
        let deadline = start + Duration::from_micros((next_s.max(0.0) * 1e6).round() as u64);
        let running = !mission.exiting();
        let mut woke_for = None;
        tokio::select! {
            biased;
            _ = shutdown.cancelled(), if running => {
                info!("shutdown requested");
                if let Some(n) = &io.notify {
                    n.stopping();
                }
                mission.handle_exit(now_s(), ExitCause::Shutdown);
            }
            _ = tokio::time::sleep_until(deadline) => {
                woke_for = Some(deadline);
                mission.handle_timeout(now_s());
                if let Some(n) = &io.notify {
                    n.ping(&mut pinged, Instant::now());
                }
            }
            // An outer solve finished on the blocking pool.
            done = async { job.as_mut().expect("guarded by the condition").await }, if running && job.is_some() => {
                job = None;
                match done {
                    Ok(done) => mission.handle_job_result(done),
                    Err(e) => {
                        error!(error = %e, "the outer solve's task failed");
                        mission.handle_exit(now_s(), ExitCause::Failure);
                    }
                }
            }
            item = recv(&mut io.autopilot) => match item {
                Some(Inbound::Message { system_id, component_id, message }) => {
                    mission.handle_mavlink(now_s(), system_id, component_id, &message);
                }
                Some(Inbound::Error(e)) => {
                    mission.handle_mavlink_error();
                    debug!(error = %e, "MAVLink read error");
                }
                Some(Inbound::Rejected { system_id, message_id, reason }) => {
                    if let Some(a) = &io.autopilot {
                        a.mav.log_rejected(system_id, message_id, reason);
                    }
                }
                // Closed during the hand-over: nothing more can be asked.
                None if !running => break,
                None => {
                    error!("MAVLink connection closed: opening it again to hand over");
                    let reopened = match io.autopilot.as_mut() {
                        Some(a) => a.mav.reopen_within(&a.address, REOPEN_WINDOW_S).await,
                        None => false,
                    };
                    mission.handle_link_closed(now_s(), reopened);
                }
            },
            r = io.socket.recv_from(&mut buf), if running => match r {
                Ok((n, _)) => {
                    if let Err(e) = mission.handle_datagram(now_s(), &buf[..n]) {
                        debug!(error = %e, "peer datagram rejected");
                    }
                }
                Err(e) => note_socket_error(&mut stats.peer_socket_errors, &e),
            },
        }
        io.carry_out(&mut mission, woke_for, &mut job, &mut latencies_ms)
            .await;
    }
    let report = mission.into_report();
    stats.elapsed_s = now_s();
    stats.setpoint_latency_ms = Percentiles::of(&latencies_ms);
    if let Some(a) = io.autopilot.take() {
        stats.tlog_frames = a.mav.logged_frames();
        stats.log_records_dropped += a.mav.dropped_log_frames();
        stats.mavlink_signing = a.mav.signing_stats();
        stats.mavlink_bytes = Some(a.mav.bytes());
        a.mav.close().await;
    }
    if let Some(d) = io.decisions.take() {
        stats.log_records_dropped += close_log(d).await;
    }
    (report, stats)
}

impl DriverIo {
    /// Does what the mission asks, in order; `woke_for`: the timer deadline this wake was for
    /// (a setpoint's latency counts from it).
    async fn carry_out<M: Mission>(
        &mut self,
        mission: &mut M,
        woke_for: Option<Instant>,
        job: &mut Option<JoinHandle<<M::Job as OuterSolve>::Done>>,
        latencies_ms: &mut Vec<f64>,
    ) {
        while let Some(action) = mission.poll_action() {
            match action {
                Action::Setpoint(m) => {
                    if let Some(a) = self.autopilot.as_mut() {
                        a.mav.send(&m).await;
                    }
                    if let Some(at) = woke_for {
                        latencies_ms.push(at.elapsed().as_secs_f64() * 1e3);
                    }
                }
                Action::Mavlink(m) => {
                    if let Some(a) = self.autopilot.as_mut() {
                        a.mav.send(&m).await;
                    }
                }
                Action::Target(id) => {
                    if let Some(a) = self.autopilot.as_mut() {
                        a.mav.set_system_id(id);
                    }
                }
                // A failed send (no route, buffer full) is a lost datagram: the link
                // tolerates loss, the loop must not stop.
                Action::Datagram(d) => {
                    if let Err(e) = self.socket.send_to(&d, self.peer).await {
                        debug!(error = %e, peer = %self.peer, "peer datagram not sent");
                    }
                }
                Action::Solve(j) if self.inline_solves => mission.handle_job_result(j.run()),
                Action::Solve(j) => *job = Some(tokio::task::spawn_blocking(move || j.run())),
                Action::Log(record) => {
                    if let Some(d) = self.decisions.as_mut() {
                        d.write(&*record);
                    }
                }
                Action::FlushLogs => {
                    if let Some(d) = self.decisions.as_mut() {
                        d.flush();
                    }
                }
            }
        }
    }
}

/// The autopilot's next frame; never, without an autopilot.
async fn recv(autopilot: &mut Option<AutopilotLink>) -> Option<Inbound> {
    match autopilot {
        Some(a) => a.mav.recv().await,
        None => std::future::pending().await,
    }
}

/// A failed read of the peer socket (an ICMP unreachable from a peer not up yet, a full
/// buffer): counted in `count`, logged at the first and every 100th, never fatal — the peer's
/// staleness is the failsafe.
fn note_socket_error(count: &mut u64, error: &std::io::Error) {
    *count += 1;
    if *count == 1 || count.is_multiple_of(100) {
        warn!(%error, count = *count, "peer socket error");
    }
}

/// Closes a decision log off the runtime's threads (the writer is joined): records dropped.
async fn close_log(log: JsonLog) -> u64 {
    let stats = tokio::task::spawn_blocking(move || log.close()).await;
    match stats {
        Ok(s) => {
            if let Some(e) = &s.error {
                warn!(error = %e, "a decision log could not be written in full");
            }
            s.dropped
        }
        Err(_) => 0,
    }
}
