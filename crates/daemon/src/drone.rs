//! The drone's companion daemon: MAVLink to the autopilot, UDP to the boat, the landing
//! controller at Ts between them.
//!
//! Phases (logged on every change):
//! `WaitingTelemetry` → `Streaming` (setpoints flow, the external mode is requested once the
//! stream is established — PX4 refuses OFFBOARD without one; on the ground the setpoints are
//! level with a descent demand, so nothing lifts off) → `Takeoff` (only from the ground, with
//! `--allow-arm`: external mode first, then arm, then a level climb to the take-off height
//! before the MPC commands anything) → `Active` (the autopilot is in the external mode and
//! the drone is airborne: the MPC flies) → `Touchdown` (at the landed height within the
//! landing radius of a fresh boat estimate) → `Handover` (contact: the autopilot's LAND
//! takes the last centimetres) → `Done`. The pilot leaving the external mode while `Active` → `Released`: the
//! daemon stops commanding at once and for good. Stale telemetry → no setpoints until it is
//! fresh again (the autopilot's own loss-of-offboard failsafe holds the vehicle).

use std::net::SocketAddr;
use std::time::Duration;

use tokio::net::UdpSocket;
use tokio_util::sync::CancellationToken;
use tracing::{debug, error, info, warn};

use crate::logs::{self as flightlog, JsonLog};
use crate::mavio::{Inbound, MavIo, REOPEN_WINDOW_S, UnixClock};
use rendezvous_core::config::Config;
use rendezvous_core::control::ControlError;
use rendezvous_core::control::drone::UavController;
use rendezvous_core::control::{ControlParams, DriverOptions};
use rendezvous_core::link::wire::{Key, Role};
use rendezvous_core::link::{Incoming, PeerSession};
use rendezvous_core::mavlink::{self as mav, Autopilot, Frames};
use rendezvous_core::mission::drone::{
    Action, DroneMission, HOUSEKEEPING_PERIOD_S, MissionOptions,
};
use rendezvous_core::mission::exit::ExitCause;

pub use rendezvous_core::mission::drone::DroneReport;
pub use rendezvous_core::mission::phase::Phase;

/// How the daemon is run.
#[derive(Clone, Debug)]
pub struct DroneOptions {
    /// MAVLink connection string (`udpout:…`, `udpin:…`, `tcpout:…`, `serial:…`).
    pub mavlink: String,
    pub peer: SocketAddr,
    pub autopilot: Autopilot,
    pub config: Config,
    pub key: Key,
    /// Arm and take control without a pilot (SITL, or a field test that says so); from the
    /// ground the daemon then takes off itself.
    pub allow_arm: bool,
    /// Height above the deck [m] the daemon's own take-off climbs to (`None`: `safety.hs_m`).
    pub takeoff_height_m: Option<f64>,
    pub frames: Frames,
    /// Stop after this long even if not landed [s].
    pub timeout_s: f64,
    /// Give each QP a wall-time limit (off on a simulated clock, where solves take no time).
    pub solver_time_limit: bool,
    /// Run cascading outer solves in the driver loop instead of the blocking pool: on a
    /// simulated clock, where a solve takes no time, this keeps flights deterministic
    /// (tokio's paused clock does not wait for blocking tasks).
    pub inline_solves: bool,
    /// Flight folder for `drone.tlog` and `drone.decisions.jsonl`; `None`: no logs.
    pub log_dir: Option<std::path::PathBuf>,
    /// MAVLink 2 signing on the autopilot link; `None`: unsigned.
    pub signing: Option<rendezvous_core::mavlink::signing::LinkSigning>,
}

/// The controller's parameters for `opts`: its configuration with the autopilot's response
/// model (`[profile.*]`), and the driver's clock for the solvers.
pub fn control_params(opts: &DroneOptions) -> Result<ControlParams, ControlError> {
    let config = &opts.config.for_autopilot(opts.autopilot);
    let driver = DriverOptions {
        solver_time_limit: opts.solver_time_limit,
        stopwatch: Some(crate::clock::STOPWATCH),
    };
    ControlParams::new(config, driver)
}

/// Runs the drone daemon until landed, released, timed out or `shutdown`: the I/O around
/// [`DroneMission`], which decides everything else.
pub async fn run(
    opts: DroneOptions,
    peer_socket: UdpSocket,
    shutdown: CancellationToken,
) -> anyhow::Result<DroneReport> {
    let uav = UavController::new(control_params(&opts)?)?;
    run_with(opts, uav, peer_socket, shutdown).await
}

/// [`run`] with a controller built by the caller (from [`control_params`]; the SITL's
/// solver faults wrap its planner).
pub async fn run_with(
    opts: DroneOptions,
    mut uav: UavController,
    peer_socket: UdpSocket,
    shutdown: CancellationToken,
) -> anyhow::Result<DroneReport> {
    // The controller's model of this autopilot's climb response ([profile.*]).
    let config = &opts.config.for_autopilot(opts.autopilot);
    info!(
        autopilot = ?opts.autopilot,
        tau_w_s = config.uav.tau_w_s,
        climb_delay_s = config.uav.climb_delay_s,
        "climb response model"
    );
    uav.warm_up();
    let clock = UnixClock::new();
    let tlog = flightlog::open_tlog(opts.log_dir.as_deref(), flightlog::DRONE_TLOG)?;
    let decisions = JsonLog::open(opts.log_dir.as_deref(), flightlog::DRONE_DECISIONS)?;
    let signer = opts.signing.as_ref().map(|s| s.signer());
    let component = mav::ONBOARD_COMPUTER_COMPONENT;
    let mav = MavIo::connect(&opts.mavlink, 1, component, tlog, clock, signer).await?;
    // The link agrees on the shared configuration, not on the drone's model of its autopilot.
    let link = PeerSession::new(
        opts.key.clone(),
        Role::Drone,
        &opts.config,
        crate::peer::os_rng()?,
    );
    let mut mission = DroneMission::new(
        config,
        uav,
        MissionOptions {
            autopilot: opts.autopilot,
            allow_arm: opts.allow_arm,
            takeoff_height_m: opts.takeoff_height_m,
            frames: opts.frames,
            timeout_s: opts.timeout_s,
            log_decisions: decisions.is_some(),
        },
    );
    let start = tokio::time::Instant::now();
    let now_s = move || start.elapsed().as_secs_f64();
    let now_us = move || start.elapsed().as_micros() as i64;
    let mut control = tokio::time::interval(Duration::from_secs_f64(config.timing.ts_s));
    control.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut housekeeping = tokio::time::interval(Duration::from_secs_f64(HOUSEKEEPING_PERIOD_S));
    let mut io = DroneIo {
        mav,
        link,
        socket: peer_socket,
        peer: opts.peer,
        decisions,
        latencies_ms: Vec::new(),
        job: None,
        inline_solves: opts.inline_solves,
    };
    let mut peer_socket_errors = 0;
    let mut buf = vec![0u8; 65_536];
    while !mission.exiting() {
        tokio::select! {
            biased;
            _ = shutdown.cancelled() => {
                info!("shutdown requested");
                mission.handle_exit(now_s(), ExitCause::Shutdown);
            }
            tick_at = control.tick() => {
                let started = std::time::Instant::now();
                mission.handle_tick(now_s());
                let step_ms = started.elapsed().as_secs_f64() * 1e3;
                io.carry_out(&mut mission, Some(Tick { at: tick_at, step_ms })).await;
            }
            _ = housekeeping.tick() => {
                if let Some(d) = io.decisions.as_mut() {
                    d.flush();
                }
                io.link.handle_timer(now_us());
                if let Some(o) = mission.origin() {
                    io.link.send_origin(o);
                }
                crate::peer::flush(&mut io.link, &io.socket, io.peer).await;
                mission.handle_housekeeping(now_s());
            }
            // Cascading: an outer solve finished on the blocking pool.
            done = async { io.job.as_mut().expect("guarded by the condition").await }, if io.job.is_some() => {
                io.job = None;
                match done {
                    Ok(done) => mission.handle_job_result(done),
                    Err(e) => {
                        error!(error = %e, "the outer solve's task failed");
                        mission.handle_exit(now_s(), ExitCause::Failure);
                    }
                }
            }
            item = io.mav.recv() => match item {
                Some(Inbound::Message { system_id, component_id, message }) => {
                    mission.handle_mavlink(now_s(), system_id, component_id, &message);
                }
                Some(Inbound::Error(e)) => {
                    mission.handle_mavlink_error();
                    debug!(error = %e, "MAVLink read error");
                }
                Some(Inbound::Rejected { system_id, message_id, reason }) => {
                    io.mav.log_rejected(system_id, message_id, reason);
                }
                None => {
                    error!("MAVLink connection closed: opening it again to hand over");
                    let reopened = io.mav.reopen_within(&opts.mavlink, REOPEN_WINDOW_S).await;
                    mission.handle_link_closed(now_s(), reopened);
                }
            },
            r = io.socket.recv_from(&mut buf) => match r {
                Ok((n, _)) => {
                    let incoming = crate::peer::take_datagram(&mut io.link, now_us(), &buf[..n], || {
                        mission.handle_peer_restart()
                    });
                    match incoming {
                        Ok(Incoming::Control(m)) => mission.handle_peer(m),
                        Ok(_) => {}
                        Err(e) => debug!(error = %e, "peer datagram rejected"),
                    }
                }
                Err(e) => crate::peer::note_socket_error(&mut peer_socket_errors, &e),
            },
        }
        io.carry_out(&mut mission, None).await;
    }
    // Every way out: the hand-over to a mode that flies itself (mission::exit), until the
    // autopilot shows it or its deadline passes.
    while let Some(next) = mission.poll_timeout() {
        let wake = start + Duration::from_secs_f64(next.max(0.0));
        tokio::select! {
            biased;
            _ = tokio::time::sleep_until(wake) => mission.handle_timeout(now_s()),
            item = io.mav.recv() => match item {
                Some(Inbound::Message { system_id, component_id, message }) => {
                    mission.handle_mavlink(now_s(), system_id, component_id, &message);
                }
                Some(_) => {}
                None => break,
            },
        }
        io.carry_out(&mut mission, None).await;
    }
    let mut report = mission.into_report();
    report.peer_socket_errors = peer_socket_errors;
    report.setpoint_latency_ms = rendezvous_core::stats::Percentiles::of(&io.latencies_ms);
    report.tlog_frames = io.mav.logged_frames();
    report.log_records_dropped = io.mav.dropped_log_frames();
    report.mavlink_signing = io.mav.signing_stats();
    io.mav.close().await;
    if let Some(d) = io.decisions.take() {
        report.log_records_dropped += close_log(d).await;
    }
    report.link = io.link.stats.clone();
    Ok(report)
}

/// A control tick: its scheduled instant, and the wall time the mission's step took [ms]
/// (the core reads no clock, so the driver measures it).
#[derive(Clone, Copy)]
struct Tick {
    at: tokio::time::Instant,
    step_ms: f64,
}

/// What the driver does I/O with.
struct DroneIo {
    mav: MavIo,
    link: PeerSession,
    socket: UdpSocket,
    peer: SocketAddr,
    decisions: Option<JsonLog>,
    latencies_ms: Vec<f64>,
    /// A cascading outer solve on the blocking pool.
    job: Option<tokio::task::JoinHandle<rendezvous_core::control::planner::UavJobDone>>,
    inline_solves: bool,
}

impl DroneIo {
    /// Sends what the mission asks for, in order (the boat's datagrams before the next
    /// MAVLink frame); `tick`: the control tick it came from (a setpoint's latency counts
    /// from its instant; the step's record gets its wall time).
    async fn carry_out(&mut self, mission: &mut DroneMission, tick: Option<Tick>) {
        while let Some(action) = mission.poll_action() {
            match action {
                Action::Setpoint(m) => {
                    crate::peer::flush(&mut self.link, &self.socket, self.peer).await;
                    self.mav.send(&m).await;
                    if let Some(t) = tick {
                        self.latencies_ms.push(t.at.elapsed().as_secs_f64() * 1e3);
                    }
                }
                Action::Mavlink(m) => {
                    crate::peer::flush(&mut self.link, &self.socket, self.peer).await;
                    self.mav.send(&m).await;
                }
                Action::Target(id) => self.mav.set_system_id(id),
                Action::Peer(m) => self.link.send(&m),
                Action::PeerFinished { landed } => self.link.send_finished(landed),
                Action::Solve(j) if self.inline_solves => mission.handle_job_result(j.run()),
                Action::Solve(j) => self.job = Some(tokio::task::spawn_blocking(move || j.run())),
                Action::Log(mut record) => {
                    // The step's wall time, which only the driver can measure.
                    if let Some(t) = tick {
                        record.step_ms = t.step_ms;
                    }
                    if let Some(d) = self.decisions.as_mut() {
                        d.write(&*record);
                    }
                }
            }
        }
        crate::peer::flush(&mut self.link, &self.socket, self.peer).await;
    }
}

/// Closes a decision log off the runtime's threads (the writer is joined): records dropped.
pub(crate) async fn close_log(log: JsonLog) -> u64 {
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
