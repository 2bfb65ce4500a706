//! The boat daemon: its half of the landing control, over UDP to the drone daemon.
//!
//! Two plants:
//! - **A simulated hull** ([`SimulatedHull`], as in the thesis, whose boat was simulated): the
//!   daemon hands it each step's acceleration command and reads its state, in the shared
//!   frame directly. The hull's physics are the simulator's (`rendezvous_sitl::hull`).
//! - **A boat autopilot over MAVLink** (`--mavlink`, ArduRover): telemetry from
//!   LOCAL_POSITION_NED; the acceleration command a is sent in GUIDED as the velocity
//!   target `v + a·τ` (SET_POSITION_TARGET_LOCAL_NED, velocity only, acceleration masked
//!   out as Rover requires), τ = `boat_autopilot.velocity_tau_s`.
//!
//! The shared frame is the drone autopilot's local frame: the drone sends its origin
//! (GPS_GLOBAL_ORIGIN) over the link, and the boat adds the offset of its own autopilot's
//! origin from it to every position. Until both origins are known the boat does not take
//! part (it could not say where it is).
//!
//! Mode policy with `--mavlink` (decided in [`rendezvous_core::mission::boat`], the sans-IO
//! supervisor this loop drives): the daemon arms and asks for GUIDED only with
//! `--allow-arm`; otherwise it waits for the pilot to do so. Once it has commanded, the pilot
//! leaving GUIDED releases the boat for good: no more targets, but the boat keeps sending
//! its state and plans so that the drone can still land on a boat steered by hand.
//! Telemetry older than 0.5 s: no targets (Rover stops by its guided timeout) and nothing
//! sent to the drone, whose lost-link failsafe then climbs and holds. Every exit while
//! driving the boat leaves it in HOLD, asked for until a HEARTBEAT shows it.

use std::net::SocketAddr;
use std::time::Duration;

use tokio::net::UdpSocket;
use tokio_util::sync::CancellationToken;
use tracing::{debug, error, info, warn};

use crate::logs::{self as flightlog, JsonLog};
use crate::mavio::{Inbound, MavIo, REOPEN_WINDOW_S, UnixClock};
use rendezvous_core::config::Config;
use rendezvous_core::control::boat::UsvController;
use rendezvous_core::control::{ControlParams, DriverOptions};
use rendezvous_core::link::wire::{Key, Role};
use rendezvous_core::link::{Incoming, PeerSession};
use rendezvous_core::mavlink;
use rendezvous_core::mission::boat::{BoatAction, BoatMission, HOUSEKEEPING_PERIOD_S, Plant};
use rendezvous_core::mission::exit::ExitCause;
use rendezvous_core::plan::PlanarState;

pub use rendezvous_core::mission::boat::{BoatReport, TELEMETRY_RATE_HZ, TELEMETRY_STALE_AFTER_S};

/// How the daemon is run.
#[derive(Clone, Debug)]
pub struct BoatOptions {
    pub peer: SocketAddr,
    pub config: Config,
    pub key: Key,
    pub timeout_s: f64,
    /// Give each QP a wall-time limit (off on a simulated clock, where solves take no time).
    pub solver_time_limit: bool,
    /// Run cascading outer solves in the driver loop instead of the blocking pool: on a
    /// simulated clock, where a solve takes no time, this keeps flights deterministic
    /// (tokio's paused clock does not wait for blocking tasks).
    pub inline_solves: bool,
    /// Flight folder for `boat.decisions.jsonl` (and `boat.tlog`); `None`: no logs.
    pub log_dir: Option<std::path::PathBuf>,
    /// A boat autopilot's MAVLink connection string instead of the simulated hull.
    pub mavlink: Option<String>,
    /// With `mavlink`: arm and switch to GUIDED without a pilot.
    pub allow_arm: bool,
    /// With `mavlink`: MAVLink 2 signing on the boat autopilot link; `None`: unsigned.
    pub signing: Option<rendezvous_core::mavlink::signing::LinkSigning>,
    /// SITL fault `boat_restart_at_s`: at this time the link and the controller start
    /// afresh, as after a restart of the companion computer (the hull keeps its state).
    pub restart_at_s: Option<f64>,
}

/// A simulated hull the daemon drives in place of a boat autopilot (`usv --simulated-hull`,
/// the SITL). Its physics are the simulator's; the daemon hands it each step's command and
/// reads its state.
pub trait SimulatedHull: Send {
    /// The hull moved on to `t_s` [s since the daemon started] under `command` [m/s², ENU]
    /// since the last call: its state then, in the shared frame, and what the boat measures of
    /// its deck's heave (`None`: nothing).
    fn advance(&mut self, t_s: f64, command: [f64; 2]) -> HullReading;
}

/// What a [`SimulatedHull`] reports.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HullReading {
    pub state: PlanarState,
    /// The deck's displacement above nominal [m] and its rate [m/s].
    pub heave: Option<(f64, f64)>,
}

/// Runs until the drone says it is finished, timeout or `shutdown`: the I/O around
/// [`BoatMission`], on `hull` or (`opts.mavlink`) a boat autopilot.
pub async fn run(
    opts: BoatOptions,
    socket: UdpSocket,
    hull: Option<Box<dyn SimulatedHull>>,
    shutdown: CancellationToken,
) -> anyhow::Result<BoatReport> {
    let config = &opts.config;
    let driver = DriverOptions {
        solver_time_limit: opts.solver_time_limit,
        stopwatch: Some(crate::clock::STOPWATCH),
    };
    // The controller and the link, at start and after the fault `restart_at_s`.
    let new_controller = || -> anyhow::Result<UsvController> {
        let mut usv = UsvController::new(ControlParams::new(config, driver)?)?;
        usv.warm_up();
        Ok(usv)
    };
    let new_link = || -> anyhow::Result<PeerSession> {
        Ok(PeerSession::new(
            opts.key.clone(),
            Role::Boat,
            config,
            crate::peer::os_rng()?,
        ))
    };
    let usv = new_controller()?;
    let clock = UnixClock::new();
    let (mut hull, mav, plant) = match (&opts.mavlink, hull) {
        (None, Some(hull)) => (Some(hull), None, Plant::Hull),
        (None, None) => anyhow::bail!("the boat daemon needs a boat autopilot or a simulated hull"),
        (Some(_), Some(_)) => {
            anyhow::bail!("the boat daemon drives a boat autopilot or a simulated hull, not both")
        }
        (Some(address), None) => {
            let tlog = flightlog::open_tlog(opts.log_dir.as_deref(), flightlog::BOAT_TLOG)?;
            let signer = opts.signing.as_ref().map(|s| s.signer());
            let component = mavlink::ONBOARD_COMPUTER_COMPONENT;
            let mav = MavIo::connect(address, 1, component, tlog, clock, signer).await?;
            (None, Some(Box::new(mav)), Plant::Autopilot)
        }
    };
    let decisions = JsonLog::open(opts.log_dir.as_deref(), flightlog::BOAT_DECISIONS)?;
    let logging = decisions.is_some();
    let mut mission = BoatMission::new(config, usv, plant, opts.allow_arm, opts.timeout_s, logging);
    let start = tokio::time::Instant::now();
    let now_s = move || start.elapsed().as_secs_f64();
    let now_us = move || start.elapsed().as_micros() as i64;
    let link = new_link()?;
    let mut control = tokio::time::interval(Duration::from_secs_f64(config.timing.ts_s));
    control.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut housekeeping = tokio::time::interval(Duration::from_secs_f64(HOUSEKEEPING_PERIOD_S));
    let mut buf = vec![0u8; 65_536];
    let mut peer_socket_errors = 0;
    if let Some(h) = hull.as_mut() {
        // The hull's state at the start, for whoever watches it.
        let _ = h.advance(0.0, [0.0; 2]);
    }
    let mut io = BoatIo {
        mav,
        link,
        socket,
        peer: opts.peer,
        decisions,
        job: None,
        inline_solves: opts.inline_solves,
        step_ms: None,
    };
    let restart = async {
        match opts.restart_at_s {
            Some(t) => tokio::time::sleep_until(start + Duration::from_secs_f64(t)).await,
            None => std::future::pending().await,
        }
    };
    tokio::pin!(restart);
    let mut restarted = false;
    while !mission.exiting() {
        tokio::select! {
            biased;
            _ = shutdown.cancelled() => {
                info!("shutdown requested");
                mission.handle_exit(now_s(), ExitCause::Shutdown);
            }
            _ = &mut restart, if !restarted => {
                restarted = true;
                warn!("fault: the boat's link and controller restart");
                mission.replace_controller(new_controller()?);
                let mut link = new_link()?;
                // The old session's counts stay in the report.
                link.stats = io.link.stats.clone();
                io.link = link;
            }
            _ = control.tick() => {
                let t = now_s();
                if let Some(h) = hull.as_mut() {
                    let reading = h.advance(t, mission.command());
                    mission.handle_hull_state(reading.state);
                    if let Some((z, vz)) = reading.heave {
                        mission.handle_deck_height(t, z, vz);
                    }
                }
                let started = std::time::Instant::now();
                mission.handle_tick(t, io.link.ready());
                io.step_ms = Some(started.elapsed().as_secs_f64() * 1e3);
            }
            _ = housekeeping.tick() => {
                if let Some(d) = io.decisions.as_mut() {
                    d.flush();
                }
                io.link.handle_timer(now_us());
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
            item = recv(&mut io.mav) => match item {
                Some(Inbound::Message { system_id, component_id, message }) => {
                    mission.handle_mavlink(now_s(), system_id, component_id, &message);
                }
                Some(Inbound::Error(e)) => {
                    mission.handle_mavlink_error();
                    debug!(error = %e, "boat MAVLink read error");
                }
                Some(Inbound::Rejected { system_id, message_id, reason }) => {
                    if let Some(mav) = &io.mav {
                        mav.log_rejected(system_id, message_id, reason);
                    }
                }
                None => {
                    error!("boat MAVLink connection closed: opening it again to hand over");
                    let reopened = match (io.mav.as_mut(), opts.mavlink.as_deref()) {
                        (Some(mav), Some(address)) => mav.reopen_within(address, REOPEN_WINDOW_S).await,
                        _ => false,
                    };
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
                        Ok(Incoming::Finished { landed }) => mission.handle_finished(now_s(), landed),
                        Ok(Incoming::Origin(o)) => mission.handle_origin(o),
                        Ok(Incoming::Internal) => {}
                        Err(e) => debug!(error = %e, "peer datagram rejected"),
                    }
                }
                Err(e) => crate::peer::note_socket_error(&mut peer_socket_errors, &e),
            },
        }
        io.carry_out(&mut mission).await;
    }
    // The exit hand-over (a boat the daemon was driving: HOLD, until shown or the deadline).
    while let Some(next) = mission.poll_timeout() {
        let wake = start + Duration::from_secs_f64(next.max(0.0));
        tokio::select! {
            biased;
            _ = tokio::time::sleep_until(wake) => mission.handle_timeout(now_s()),
            item = recv(&mut io.mav) => match item {
                Some(Inbound::Message { system_id, component_id, message }) => {
                    mission.handle_mavlink(now_s(), system_id, component_id, &message);
                }
                Some(_) => {}
                None => break,
            },
        }
        io.carry_out(&mut mission).await;
    }
    let mut report = mission.into_report();
    report.peer_socket_errors = peer_socket_errors;
    if let Some(mav) = io.mav.take() {
        report.mavlink_signing = mav.signing_stats();
        report.log_records_dropped += mav.dropped_log_frames();
        mav.close().await;
    }
    if let Some(d) = io.decisions.take() {
        report.log_records_dropped += crate::drone::close_log(d).await;
    }
    report.link = io.link.stats.clone();
    Ok(report)
}

/// What the driver does I/O with.
struct BoatIo {
    mav: Option<Box<MavIo>>,
    link: PeerSession,
    socket: UdpSocket,
    peer: SocketAddr,
    decisions: Option<JsonLog>,
    /// A cascading outer solve on the blocking pool.
    job: Option<tokio::task::JoinHandle<rendezvous_core::control::planner::UsvJobDone>>,
    inline_solves: bool,
    /// The wall time [ms] of the control step whose actions are carried out next.
    step_ms: Option<f64>,
}

impl BoatIo {
    /// Sends what the mission asks for, in order.
    async fn carry_out(&mut self, mission: &mut BoatMission) {
        let tick = self.step_ms.take();
        while let Some(action) = mission.poll_action() {
            match action {
                BoatAction::Mavlink(m) => {
                    if let Some(mav) = self.mav.as_mut() {
                        mav.send(&m).await;
                    }
                }
                BoatAction::Target(id) => {
                    if let Some(mav) = self.mav.as_mut() {
                        mav.set_system_id(id);
                    }
                }
                BoatAction::Peer(m) => self.link.send(&m),
                BoatAction::Solve(j) if self.inline_solves => mission.handle_job_result(j.run()),
                BoatAction::Solve(j) => {
                    self.job = Some(tokio::task::spawn_blocking(move || j.run()))
                }
                BoatAction::Log(mut record) => {
                    // The step's wall time, which only the driver can measure.
                    if let Some(ms) = tick {
                        record.step_ms = ms;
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

/// The boat autopilot's next frame; never, with a simulated hull.
async fn recv(mav: &mut Option<Box<MavIo>>) -> Option<Inbound> {
    match mav {
        Some(mav) => mav.recv().await,
        None => std::future::pending().await,
    }
}
