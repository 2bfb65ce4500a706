//! rendezvous-sitl — landings flown in simulation, each scored from the simulator's truth
//! (`rendezvous_core::score`):
//!
//! - [`local`]: the thesis's local setup (both vehicles on their linear models in one
//!   process, a simulated link and clock): `rendezvous simulate`;
//! - [`vehicle`]: the built-in SITL's simulated vehicles, which speak MAVLink as ArduCopter,
//!   PX4 and ArduRover do: a nonlinear drone with wind, a hull, their modes and failsafes,
//!   written apart from the daemons' own tables and models;
//! - [`builtin`]: a landing with both daemons over real loopback sockets against those
//!   vehicles, on the wall clock or one simulated clock: `rendezvous sitl`;
//! - [`real`]: the same against the real ArduCopter/ArduRover and PX4 SITLs, as child
//!   processes: `rendezvous sitl --ardupilot DIR`, `--px4 DIR`;
//!
//! and what they share: the [`scenario`] file, the daemons' [`link`] through an impairment
//! relay, the [`tasks`] and clocks a flight runs on, and its [`summary`]; the [`faults`] the
//! SITL injects into the daemons through wrappers of their types; the simulated autopilots on
//! their own ([`standalone`]: `rendezvous autopilot`). What stops a flight is a
//! [`SitlError`].

pub mod builtin;
pub mod faults;
pub mod injection;
pub mod link;
pub mod local;
pub mod real;
pub mod scenario;
pub mod standalone;
pub mod summary;
pub mod tasks;
pub mod vehicle;

pub use builtin::{fly, run};
pub use scenario::{SITL_ORIGIN, Scenario, THESIS_SCENARIO};
pub use summary::{RealAutopilot, SitlSummary};
pub use tasks::{Clock, SitlOptions, runtime};

use std::path::PathBuf;

use rendezvous_core::config::Autopilot;
use rendezvous_core::control::ControlError;
use rendezvous_daemon::DaemonError;

use real::ardupilot::ArdupilotError;
use real::px4::Px4Error;

/// Why a SITL flight could not be flown to its end.
#[derive(Debug, thiserror::Error)]
pub enum SitlError {
    /// A loopback socket, a runtime or a thread could not be had.
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// The flight folder could not be created.
    #[error("cannot create a flight folder under {root}: {source}")]
    FlightDir {
        root: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The summary could not be written into the flight folder.
    #[error("cannot write {path}: {source}")]
    Summary {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A daemon could not run.
    #[error(transparent)]
    Daemon(#[from] DaemonError),
    /// The drone's controller could not be built.
    #[error(transparent)]
    Control(#[from] ControlError),
    /// The real ArduPilot SITL could not be started.
    #[error(transparent)]
    Ardupilot(#[from] ArdupilotError),
    /// The real PX4 SITL could not be started.
    #[error(transparent)]
    Px4(#[from] Px4Error),
    /// The serial line's ptys or relay could not start.
    #[error(transparent)]
    Serial(#[from] crate::real::serial::SerialError),
    /// The scenario asks for what this flight cannot do.
    #[error("{0}")]
    Unsupported(&'static str),
    /// The built-in autopilot's serial endpoint could not start.
    #[error(transparent)]
    SerialEndpoint(#[from] crate::vehicle::serial::EndpointError),
    /// A peer flood was asked for on the simulated clock.
    #[error("a peer flood runs in real time: it needs the wall clock")]
    FloodNeedsWallClock,
    /// A serial line was asked for on the simulated clock.
    #[error(
        "[link] mavlink = \"serial\" runs a line in real time (ptys and a paced relay): it needs --clock wall"
    )]
    SerialNeedsWallClock,
    /// The scenario flies another profile than the real autopilot chosen.
    #[error(
        "--{flag} flies the {autopilot:?} profile: the scenario (or --autopilot) says {scenario:?}"
    )]
    WrongProfile {
        flag: &'static str,
        autopilot: Autopilot,
        scenario: Autopilot,
    },
    /// PX4's SIH simulates no wind.
    #[error(
        "--px4: PX4's SIH simulates no wind, so the scenario's wind ({steady_mps:?} m/s, gusts {gust_std_mps} m/s) cannot be flown; use a scenario without [wind]"
    )]
    Px4Wind {
        steady_mps: [f64; 2],
        gust_std_mps: f64,
    },
    /// An ArduRover boat needs the ArduPilot folder.
    #[error(
        "the ArduRover boat comes from the --ardupilot folder: with --px4 the boat is the simulated hull (--boat hull, and no boat.autopilot in the scenario)"
    )]
    RoverNeedsArdupilot,
    /// ArduPilot's ship is in the ArduCopter SITL: not with PX4, nor with an ArduRover boat.
    #[error(
        "--boat ship is ArduPilot's SIM_SHIP, in the ArduCopter SITL: it needs --ardupilot and a scenario without boat.autopilot"
    )]
    ShipNeedsArducopter,
    /// ArduPilot's ship connects to a fixed TCP port, which something else holds.
    #[error(
        "ArduPilot's ship reports to TCP 127.0.0.1:{port}, which is taken (another ship flight, or an ArduPilot SITL instance 0): ship flights run one at a time"
    )]
    ShipPortTaken { port: u16 },
    /// What the drone daemon depends on ended before it did.
    #[error("the {0} ended before the drone daemon finished")]
    EndedEarly(&'static str),
    /// The drone daemon was killed as SIGKILL would (fault `daemon_kill_at_m`): it ended
    /// without a report or a hand-over.
    #[error("the drone daemon was killed")]
    Killed,
    /// A task of the flight panicked or was cancelled.
    #[error("a SITL task failed: {0}")]
    Task(#[from] tokio::task::JoinError),
}
