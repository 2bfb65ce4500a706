//! How a SITL flight runs its tasks: on the wall clock (real time, the drone daemon on its own
//! thread as it would be its own process) or on one simulated clock for every task (tokio's
//! paused clock on a single thread: time jumps to the next timer when every task waits).

use serde::{Deserialize, Serialize};
use tokio::net::UdpSocket;
use tokio_util::sync::CancellationToken;

use rendezvous_core::control::drone::UavController;
use rendezvous_daemon::drone::{self, DroneOptions, DroneReport};

use crate::SitlError;
use crate::faults::{FaultyPlanner, SolverFault};

/// Which clock the SITL's tasks run on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Clock {
    /// Real time: a landing takes as long as it would in flight, and solve times count.
    #[default]
    Wall,
    /// One simulated clock shared by the autopilot, both daemons and the link relay: it jumps
    /// to the next timer whenever every task is idle, so a landing runs as fast as the CPU
    /// allows. Solves take no simulated time, and their wall-time limits are off.
    Sim,
}

impl std::str::FromStr for Clock {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "wall" => Ok(Self::Wall),
            "sim" => Ok(Self::Sim),
            other => Err(format!("unknown clock `{other}` (expected wall or sim)")),
        }
    }
}

/// A fresh random MAVLink signing key for one flight's link (never written anywhere).
pub fn random_signing_key() -> rendezvous_core::mavlink::signing::SigningKey {
    rendezvous_core::mavlink::signing::SigningKey::from_bytes(rand::random())
}

/// How a SITL flight is run (not what is flown: that is the [`Scenario`]).
#[derive(Clone, Debug, Default)]
pub struct SitlOptions {
    pub clock: Clock,
    /// Where the flight folder goes (`DIR/YYYYMMDD-HHMMSS-sitl/`); `None`: no logs.
    pub log_dir: Option<std::path::PathBuf>,
    /// Flood the drone daemon's peer port with this many junk datagrams per second from
    /// another thread (`bench flood`; wall clock only).
    pub peer_flood_hz: Option<f64>,
    /// The drone daemon's systemd notifications (tests of the watchdog); `None` for the boat.
    pub notify: Option<rendezvous_daemon::notify::Notifier>,
}

/// The tokio runtime for `clock`: multi-threaded on the wall clock, single-threaded and
/// paused on the simulated one.
pub fn runtime(clock: Clock) -> std::io::Result<tokio::runtime::Runtime> {
    match clock {
        Clock::Wall => tokio::runtime::Builder::new_multi_thread()
            .enable_all()
            .build(),
        Clock::Sim => tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .start_paused(true)
            .build(),
    }
}

/// Starts the drone daemon. On the simulated clock it is one more task on the shared
/// runtime (the paused clock needs every task on it). On the wall clock it gets its own
/// thread with its own single-threaded runtime, as it would be its own process on the
/// companion computer: the simulated autopilot, rover, boat daemon and relay then cannot
/// hold up its control steps by queueing on the same tokio workers (the OS still shares
/// the cores between them). `faults`: solver faults to inject (`faults::FaultyPlanner`).
pub(crate) fn spawn_drone(
    clock: Clock,
    opts: DroneOptions,
    faults: Vec<([f64; 2], SolverFault)>,
    socket: UdpSocket,
    shutdown: CancellationToken,
) -> Result<impl std::future::Future<Output = Result<DroneReport, SitlError>> + use<>, SitlError> {
    spawn_killable_drone(
        clock,
        opts,
        faults,
        socket,
        shutdown,
        CancellationToken::new(),
    )
}

/// [`spawn_drone`], killed when `kill` is cancelled as SIGKILL would kill its process: on
/// the wall clock its runtime, tasks and sockets are dropped at once, with no hand-over and
/// no report (`SitlError::Killed`).
pub(crate) fn spawn_killable_drone(
    clock: Clock,
    opts: DroneOptions,
    faults: Vec<([f64; 2], SolverFault)>,
    socket: UdpSocket,
    shutdown: CancellationToken,
    kill: CancellationToken,
) -> Result<impl std::future::Future<Output = Result<DroneReport, SitlError>> + use<>, SitlError> {
    let (tx, rx) = tokio::sync::oneshot::channel();
    match clock {
        Clock::Sim => {
            let task = tokio::spawn(async move {
                let uav = controller(&opts, faults)?;
                Ok(drone::run_with(opts, uav, socket, shutdown).await?)
            });
            tokio::spawn(async move {
                let _ = tx.send(task.await.unwrap_or_else(|e| Err(SitlError::Task(e))));
            });
        }
        Clock::Wall => {
            // The socket moves to the new runtime's reactor.
            let socket = socket.into_std()?;
            std::thread::Builder::new()
                .name("drone-daemon".into())
                .spawn(move || {
                    let result = tokio::runtime::Builder::new_current_thread()
                        .enable_all()
                        .build()
                        .map_err(SitlError::from)
                        .and_then(|rt| {
                            rt.block_on(async {
                                let socket = UdpSocket::from_std(socket)?;
                                let uav = controller(&opts, faults)?;
                                tokio::select! {
                                    r = drone::run_with(opts, uav, socket, shutdown) => Ok(r?),
                                    _ = kill.cancelled() => Err(SitlError::Killed),
                                }
                            })
                        });
                    let _ = tx.send(result);
                })?;
        }
    }
    Ok(async move {
        rx.await
            .unwrap_or(Err(SitlError::EndedEarly("drone daemon's thread")))
    })
}

/// The drone daemon's controller for `opts`, its planner failing in `faults`' windows.
fn controller(
    opts: &DroneOptions,
    faults: Vec<([f64; 2], SolverFault)>,
) -> Result<UavController, SitlError> {
    let params = drone::control_params(opts)?;
    Ok(if faults.is_empty() {
        UavController::new(params)?
    } else {
        UavController::with_planner(params, |planner| {
            Box::new(FaultyPlanner::new(Box::new(planner), faults))
        })?
    })
}
