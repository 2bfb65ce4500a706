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
//!
//! This module opens what the mission needs (the MAVLink connection, the logs, the link
//! session) and hands it to the one driver loop ([`crate::driver`]).

use std::net::SocketAddr;

use tokio::net::UdpSocket;
use tokio_util::sync::CancellationToken;
use tracing::info;

use crate::driver::{AutopilotLink, DriverIo, drive};
use crate::error::{DaemonError, log_error};
use crate::logs::{self as flightlog, JsonLog};
use crate::mavio::{MavIo, UnixClock};
use rendezvous_core::config::Config;
use rendezvous_core::control::ControlError;
use rendezvous_core::control::drone::UavController;
use rendezvous_core::control::{ControlParams, DriverOptions};
use rendezvous_core::link::PeerSession;
use rendezvous_core::link::wire::{Key, Role};
use rendezvous_core::mavlink::{self as mav, Autopilot, Frames};
use rendezvous_core::mission::drone::{DroneMission, MavlinkBytes, MissionOptions};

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
    /// systemd's notification socket (`READY=1`, `WATCHDOG=1`); `None`: not a service.
    pub notify: Option<crate::notify::Notifier>,
    /// This start is the third into one landing (`crate::state`): hand over, do not resume.
    pub crash_loop: bool,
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
) -> Result<DroneReport, DaemonError> {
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
) -> Result<DroneReport, DaemonError> {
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
    let dir = opts.log_dir.as_deref();
    let tlog = flightlog::open_tlog(dir, flightlog::DRONE_TLOG)
        .map_err(log_error(dir, flightlog::DRONE_TLOG))?;
    let decisions = JsonLog::open(dir, flightlog::DRONE_DECISIONS)
        .map_err(log_error(dir, flightlog::DRONE_DECISIONS))?;
    let signer = opts.signing.as_ref().map(|s| s.signer());
    let component = mav::ONBOARD_COMPUTER_COMPONENT;
    let mav = MavIo::connect(&opts.mavlink, 1, component, tlog, clock, signer).await?;
    // The link agrees on the shared configuration, not on the drone's model of its autopilot.
    let link = PeerSession::new(
        opts.key.clone(),
        Role::Drone,
        &opts.config,
        crate::peer::os_rng().map_err(DaemonError::Randomness)?,
    );
    let mission = DroneMission::new(
        config,
        uav,
        link,
        MissionOptions {
            autopilot: opts.autopilot,
            allow_arm: opts.allow_arm,
            takeoff_height_m: opts.takeoff_height_m,
            frames: opts.frames,
            timeout_s: opts.timeout_s,
            log_decisions: decisions.is_some(),
            line_baud: rendezvous_core::mavlink::budget::serial_baud(&opts.mavlink),
            signed_link: opts.signing.is_some(),
            crash_loop: opts.crash_loop,
        },
    );
    let io = DriverIo {
        autopilot: Some(AutopilotLink {
            mav,
            address: opts.mavlink.clone(),
        }),
        socket: peer_socket,
        peer: opts.peer,
        decisions,
        inline_solves: opts.inline_solves,
        notify: opts.notify.clone(),
    };
    let (mut report, driven) = drive(mission, io, shutdown).await;
    report.peer_socket_errors = driven.peer_socket_errors;
    report.setpoint_latency_ms = driven.setpoint_latency_ms;
    report.tlog_frames = driven.tlog_frames;
    report.log_records_dropped += driven.log_records_dropped;
    report.mavlink_signing = driven.mavlink_signing;
    report.mavlink_bytes = driven
        .mavlink_bytes
        .map(|(read, sent)| MavlinkBytes::over(read, sent, driven.elapsed_s));
    Ok(report)
}
