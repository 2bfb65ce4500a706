//! The boat daemon: its half of the landing control, over UDP to the drone daemon.
//!
//! Two plants:
//! - **A simulated hull** ([`SimulatedHull`], as in the thesis, whose boat was simulated): the
//!   mission hands it each step's acceleration command and reads its state, in the shared
//!   frame directly. The hull's physics are the simulator's (`rendezvous_sitl::vehicle::hull`).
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
//!
//! This module opens what the mission needs and hands it to the one driver loop
//! ([`crate::driver`]); [`run_wrapped`] lets the SITL put its fault injection around the mission.

use std::net::SocketAddr;

use tokio::net::UdpSocket;
use tokio_util::sync::CancellationToken;

use crate::driver::{AutopilotLink, DriverIo, drive};
use crate::error::{DaemonError, log_error};
use crate::logs::{self as flightlog, JsonLog};
use crate::mavio::{MavIo, UnixClock};
use rendezvous_core::config::Config;
use rendezvous_core::control::boat::UsvController;
use rendezvous_core::control::{ControlParams, DriverOptions};
use rendezvous_core::link::PeerSession;
use rendezvous_core::link::wire::{Key, Role};
use rendezvous_core::mavlink;
use rendezvous_core::mission::Mission;
use rendezvous_core::mission::boat::{BoatMission, BoatMissionOptions, Plant};

pub use rendezvous_core::mission::boat::{
    BoatReport, HullReading, SimulatedHull, TELEMETRY_RATE_HZ, TELEMETRY_STALE_AFTER_S,
};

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
    /// systemd's notification socket (`READY=1`, `WATCHDOG=1`); `None`: not a service.
    pub notify: Option<crate::notify::Notifier>,
    /// Beside a vessel that does not cooperate (`usv.cooperative = false`), with `mavlink`:
    /// the vessel's MAVLink system id (`usv --vessel-sysid`), whose GLOBAL_POSITION_INT are
    /// its reports; `None`: the boat autopilot's own telemetry.
    pub vessel_system: Option<u8>,
}

/// The boat controller for `opts`, warmed up (its first solve's allocations done).
pub fn controller(opts: &BoatOptions) -> Result<UsvController, DaemonError> {
    let driver = DriverOptions {
        solver_time_limit: opts.solver_time_limit,
        stopwatch: Some(crate::clock::STOPWATCH),
    };
    let mut usv = UsvController::new(ControlParams::new(&opts.config, driver)?)?;
    usv.warm_up();
    Ok(usv)
}

/// A link session to the drone for `opts`, its nonces from the operating system.
pub fn link(opts: &BoatOptions) -> Result<PeerSession, DaemonError> {
    Ok(PeerSession::new(
        opts.key.clone(),
        Role::Boat,
        &opts.config,
        crate::peer::os_rng().map_err(DaemonError::Randomness)?,
    ))
}

/// Runs until the drone says it is finished, timeout or `shutdown`: the I/O around
/// [`BoatMission`], on `hull` or (`opts.mavlink`) a boat autopilot.
pub async fn run(
    opts: BoatOptions,
    socket: UdpSocket,
    hull: Option<Box<dyn SimulatedHull>>,
    shutdown: CancellationToken,
) -> Result<BoatReport, DaemonError> {
    run_wrapped(opts, socket, hull, shutdown, |mission| mission).await
}

/// [`run`] with the mission inside a wrapper of the caller's (the SITL's fault injection:
/// `rendezvous_sitl::faults`).
pub async fn run_wrapped<W: Mission<Report = BoatReport>>(
    opts: BoatOptions,
    socket: UdpSocket,
    hull: Option<Box<dyn SimulatedHull>>,
    shutdown: CancellationToken,
    wrap: impl FnOnce(BoatMission) -> W,
) -> Result<BoatReport, DaemonError> {
    let config = &opts.config;
    let usv = controller(&opts)?;
    let clock = UnixClock::new();
    let (plant, autopilot) = match (&opts.mavlink, hull) {
        (None, Some(hull)) => (Plant::Hull(hull), None),
        (None, None) => return Err(DaemonError::NoPlant),
        (Some(_), Some(_)) => return Err(DaemonError::TwoPlants),
        (Some(address), None) => {
            let dir = opts.log_dir.as_deref();
            let tlog = flightlog::open_tlog(dir, flightlog::BOAT_TLOG)
                .map_err(log_error(dir, flightlog::BOAT_TLOG))?;
            let signer = opts.signing.as_ref().map(|s| s.signer());
            let component = mavlink::ONBOARD_COMPUTER_COMPONENT;
            let mav = MavIo::connect(address, 1, component, tlog, clock, signer).await?;
            let address = address.clone();
            (Plant::Autopilot, Some(AutopilotLink { mav, address }))
        }
    };
    let dir = opts.log_dir.as_deref();
    let decisions = JsonLog::open(dir, flightlog::BOAT_DECISIONS)
        .map_err(log_error(dir, flightlog::BOAT_DECISIONS))?;
    let mission_opts = BoatMissionOptions {
        allow_arm: opts.allow_arm,
        timeout_s: opts.timeout_s,
        log_decisions: decisions.is_some(),
        vessel_system: opts.vessel_system,
    };
    let mission = BoatMission::new(config, usv, link(&opts)?, plant, mission_opts);
    let io = DriverIo {
        autopilot,
        socket,
        peer: opts.peer,
        decisions,
        inline_solves: opts.inline_solves,
        notify: opts.notify.clone(),
    };
    let (mut report, driven) = drive(wrap(mission), io, shutdown).await;
    report.peer_socket_errors = driven.peer_socket_errors;
    report.mavlink_signing = driven.mavlink_signing;
    report.log_records_dropped += driven.log_records_dropped;
    Ok(report)
}
