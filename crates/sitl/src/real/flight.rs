//! Flying one landing against a real autopilot (see [`super`]).

use std::path::{Path, PathBuf};

use tokio::net::UdpSocket;
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;
use tracing::info;

use super::ardupilot::{
    self as real, ArdupilotDir, CompanionFault, Launch, TruthLink, Vehicle, VehicleProcess,
    VehicleTruth,
};
use super::inject::Injector;
use super::px4::{Px4Dir, Px4Process};
use super::score::Score;
use super::serial::SerialLine;
use crate::SitlError;
use crate::link::DaemonLink;
use crate::scenario::MavlinkTransport;
use crate::scenario::{SITL_ORIGIN, Scenario};
use crate::summary::{BoatVehicle, RealAutopilot, SitlSummary, VehicleText};
use crate::tasks::SitlOptions;
use crate::vehicle::autopilot::StreamStats;
use crate::vehicle::hull::{Hull, HullStart};
use crate::vehicle::plant::Surface;
use rendezvous_core::config::Config;
use rendezvous_core::mavlink::{
    Autopilot, Frames, GeoOrigin, Mode, copter_mode, enu_to_ned, ned_to_enu, yaw_ned_enu,
};
use rendezvous_daemon::DaemonError;
use rendezvous_daemon::boat::{self, BoatOptions};
use rendezvous_daemon::drone::DroneOptions;

/// Time given to the vehicles to start and pass their pre-arm checks, on top of the
/// scenario's timeout [s] (ArduPilot's EKF needs about 38 s for GPS).
const START_ALLOWANCE_S: f64 = 120.0;
/// After the drone daemon ends: the truth is followed for at least this long [s] ...
const SETTLE_S: f64 = 2.0;
/// ... and, while the autopilot is landing and still armed, up to this long [s].
const SETTLE_MAX_S: f64 = 10.0;

/// Which real autopilot flies as the drone, from which folder.
#[derive(Clone, Copy, Debug)]
pub enum RealDrone<'a> {
    /// ArduCopter from an ArduPilot SITL folder (which also holds ArduRover).
    Ardupilot(&'a Path),
    /// PX4 with its SIH quadrotor.
    Px4(&'a Path),
}

impl RealDrone<'_> {
    pub fn autopilot(self) -> Autopilot {
        match self {
            Self::Ardupilot(_) => Autopilot::Ardupilot,
            Self::Px4(_) => Autopilot::Px4,
        }
    }

    /// `ardupilot` or `px4`: the flag without its dashes, the flight folder's suffix.
    fn name(self) -> &'static str {
        match self {
            Self::Ardupilot(_) => "ardupilot",
            Self::Px4(_) => "px4",
        }
    }
}

/// The drone's simulator folder, checked.
enum DroneDir {
    Ardupilot(ArdupilotDir),
    Px4(Px4Dir),
}

/// The drone's simulator process.
enum DroneProcess {
    Copter(VehicleProcess),
    Px4(Px4Process),
}

impl DroneProcess {
    fn instance(&self) -> u16 {
        match self {
            Self::Copter(p) => p.instance,
            Self::Px4(p) => p.instance,
        }
    }

    async fn stop(self) {
        match self {
            Self::Copter(p) => p.stop().await,
            Self::Px4(p) => p.stop().await,
        }
    }
}

/// Flies one landing against the real autopilot `drone` (the multi-threaded wall-clock
/// runtime: the autopilots run in real time).
pub async fn run(
    mut config: Config,
    mut scenario: Scenario,
    options: SitlOptions,
    drone: RealDrone<'_>,
    boat_vehicle: BoatVehicle,
) -> Result<SitlSummary, SitlError> {
    let folders = Folders::check(drone, &scenario, boat_vehicle)?;
    // ArduPilot's ship is a vessel; so is a vessel scenario's hull, on either side's word.
    if folders.boat_vehicle == BoatVehicle::Ship {
        scenario.boat.cooperative = false;
    }
    crate::scenario::agree_on_vessel(&mut config, &mut scenario);
    let shutdown = CancellationToken::new();
    let _stop_all = shutdown.clone().drop_guard();
    let flight_dir = match &options.log_dir {
        Some(root) => Some(rendezvous_daemon::logs::create_flight_dir(
            root,
            drone.name(),
        )?),
        None => None,
    };
    // The vehicles' run folders: inside the flight folder, or a temporary one removed after.
    let scratch = TempDir::new(flight_dir.as_deref())?;
    let frame = SharedFrame::of(&scenario);
    // ArduPilot's ship: a vessel, tracked by the boat daemon from the ship's own reports.
    let ship = match folders.boat_vehicle {
        BoatVehicle::Ship => Some(super::ship::ShipLink::start(shutdown.clone())?),
        _ => None,
    };
    let ship_params = ship.as_ref().map_or_else(Vec::new, |_| {
        super::ship::params(&scenario, frame.boat_m, config.safety.dl_m)
    });
    let vehicles = Vehicles::start(
        &folders,
        &scenario,
        &frame,
        (scratch.path(), ship_params),
        &shutdown,
    )
    .await?;
    let carry = ship.as_ref().map(|s| {
        super::ship::CarryRecorder::start(vehicles.copter_truth.truth.clone(), s.truth.clone())
    });
    let daemons = Daemons::start(
        &config,
        &scenario,
        &frame,
        (&vehicles, ship.as_ref()),
        flight_dir.clone(),
        scratch.path().join("state"),
        &shutdown,
    )
    .await?;
    let autopilot = drone.autopilot();
    let mut score = Score::new(
        &config,
        autopilot,
        scenario.drone.height_m,
        frame.home.alt_mm,
    );
    let deck = Deck {
        rover: vehicles.rover_truth.as_ref().map(|t| t.truth.clone()),
        hull: daemons.hull.clone(),
        ship: ship.as_ref().map(|s| s.truth.clone()),
    };
    // The ship sets off when the landing starts (it would be far away after the take-off).
    let ship_enable = ship.as_ref().map(|_| vehicles.copter_truth.params.clone());
    let kills = daemons.kills.clone();
    let mut injector = Injector::new(
        &scenario.faults.inject,
        vehicles.copter_truth.params.clone(),
        vehicles.companion.clone(),
    );
    let drone_result = tokio::select! {
        r = daemons.drone => r,
        _ = score_flight(&mut score, &vehicles.copter_truth, &deck, scenario.faults.pilot_hold_at_s, ship_enable, &mut injector) => {
            Err(SitlError::EndedEarly("drone's truth link"))
        }
    };
    settle(&mut score, &vehicles.copter_truth, &deck).await;
    let carried = match carry {
        Some(c) => {
            let touchdown = score.score.touchdown().map(|t| t.t_s);
            c.finish(&vehicles.copter_truth.truth, touchdown, config.safety.dl_m)
                .await
        }
        None => None,
    };
    let final_truth = *vehicles.copter_truth.truth.borrow();
    shutdown.cancel();
    let drone_report = drone_result?;
    let boat_report = daemons.boat.await??;
    let link_traffic = daemons.link_relay.await?;
    let ended = vehicles.stop().await?;
    let final_mode = final_truth
        .custom_mode
        .map(|m| autopilot.copter().mode_name(m).to_string());
    let real = RealAutopilot {
        copter_instance: ended.copter_instance,
        rover_instance: ended.rover_instance,
        final_mode: final_mode.clone(),
        final_armed: final_truth.armed,
        final_height_m: final_truth
            .position
            .map(|p| f64::from(p.alt_mm - frame.home.alt_mm) * 1e-3),
        daemon_kills: kills.load(std::sync::atomic::Ordering::Relaxed),
        boat: folders.boat_vehicle,
        takeoff_s: score.takeoff_s(),
        statustext: ended.texts,
        commanded: score.commanded_report(),
        released: score.release_report(&ended.stream),
        hardest_contact_mps: score.hardest_contact_mps,
        injected: injector.fired,
    };
    let summary = summary(
        &config,
        autopilot,
        &score,
        &ended.stream,
        final_mode,
        flight_dir,
        real,
        (drone_report, boat_report, link_traffic),
    );
    let mut summary = summary;
    summary.carried_by_ship_s = carried.map(|c| c.carried_by_ship_s);
    summary.distance_to_ship_m = carried.map(|c| c.distance_to_ship_m);
    summary.write_to_flight_dir()?;
    Ok(summary)
}

/// The simulator folders a flight needs, checked before anything starts.
struct Folders {
    drone: DroneDir,
    /// The boat: the simulated hull, or ArduRover from the drone's ArduPilot folder.
    boat_vehicle: BoatVehicle,
}

impl Folders {
    /// `drone`'s folder (and, for an ArduRover boat, the rover's files in it) for
    /// `scenario`, which must fly `drone`'s profile (and, on PX4's SIH, no wind).
    fn check(
        drone: RealDrone<'_>,
        scenario: &Scenario,
        boat_vehicle: BoatVehicle,
    ) -> Result<Self, SitlError> {
        let autopilot = drone.autopilot();
        if scenario.autopilot != autopilot {
            return Err(SitlError::WrongProfile {
                flag: drone.name(),
                autopilot,
                scenario: scenario.autopilot,
            });
        }
        let boat_vehicle = match (scenario.boat.autopilot, boat_vehicle) {
            // Refused below, by name.
            (true, BoatVehicle::Ship) => BoatVehicle::Ship,
            (true, _) => BoatVehicle::Ardurover,
            (false, b) => b,
        };
        let drone = match drone {
            RealDrone::Ardupilot(dir) => {
                let dir = ArdupilotDir::new(dir);
                dir.files(Vehicle::Copter)?;
                DroneDir::Ardupilot(dir)
            }
            RealDrone::Px4(dir) => {
                let dir = Px4Dir::new(dir);
                dir.check()?;
                let wind = scenario.wind.steady_mps;
                if wind[0] != 0.0 || wind[1] != 0.0 || scenario.wind.gust_std_mps != 0.0 {
                    return Err(SitlError::Px4Wind {
                        steady_mps: wind,
                        gust_std_mps: scenario.wind.gust_std_mps,
                    });
                }
                DroneDir::Px4(dir)
            }
        };
        match (boat_vehicle, &drone) {
            (BoatVehicle::Hull, _) => {}
            (BoatVehicle::Ship, DroneDir::Ardupilot(_)) if !scenario.boat.autopilot => {}
            (BoatVehicle::Ship, _) => return Err(SitlError::ShipNeedsArducopter),
            (BoatVehicle::Ardurover, DroneDir::Ardupilot(dir)) => {
                dir.files(Vehicle::Rover)?;
            }
            (BoatVehicle::Ardurover, DroneDir::Px4(_)) => {
                return Err(SitlError::RoverNeedsArdupilot);
            }
        }
        Ok(Self {
            drone,
            boat_vehicle,
        })
    }

    /// The ArduPilot folder to start ArduRover from, when the boat is one.
    fn rover(&self) -> Option<&ArdupilotDir> {
        match (&self.drone, self.boat_vehicle) {
            (DroneDir::Ardupilot(dir), BoatVehicle::Ardurover) => Some(dir),
            _ => None,
        }
    }
}

/// The shared frame: its zero is the copter's EKF origin, i.e. where it starts.
struct SharedFrame {
    /// The copter's start, in geodetic coordinates.
    home: GeoOrigin,
    /// The boat's start in the shared frame [m, ENU].
    boat_m: [f64; 2],
}

impl SharedFrame {
    fn of(scenario: &Scenario) -> Self {
        let drone = scenario.drone.position_m;
        Self {
            home: SITL_ORIGIN.offset_by([drone[0], drone[1], 0.0]),
            boat_m: [
                scenario.boat.position_m[0] - drone[0],
                scenario.boat.position_m[1] - drone[1],
            ],
        }
    }
}

/// ArduCopter's LOITER, the pilot's position hold (custom mode 5).
const ARDUCOPTER_LOITER: u32 = 5;

/// The real simulators, running: the copter (or PX4) with the relay of its setpoint stream
/// and its truth link, and ArduRover when the boat is one.
struct Vehicles {
    copter: DroneProcess,
    /// The relay between the copter's MAVLink port and the drone daemon, counting setpoints.
    stream: tokio::task::JoinHandle<std::io::Result<StreamStats>>,
    /// The drone daemon's connection to its autopilot: the UDP relay, or the serial line.
    daemon_mavlink: String,
    /// The UDP relay's fault switch (`faults.inject`'s companion faults).
    companion: watch::Sender<CompanionFault>,
    /// The serial line's ptys (kept open while the vehicles run).
    #[allow(dead_code)]
    serial: Option<SerialLine>,
    copter_truth: TruthLink,
    rover: Option<VehicleProcess>,
    rover_truth: Option<TruthLink>,
    /// The boat daemon's connection string to ArduRover.
    boat_mavlink: Option<String>,
}

/// What the vehicles left when stopped.
struct Ended {
    stream: StreamStats,
    texts: Vec<VehicleText>,
    copter_instance: u16,
    rover_instance: Option<u16>,
}

impl Vehicles {
    /// `extra`: the run folder, and parameters for the copter beyond the scenario's (the ship's).
    async fn start(
        folders: &Folders,
        scenario: &Scenario,
        frame: &SharedFrame,
        (scratch, extra): (&Path, Vec<(String, f64)>),
        shutdown: &CancellationToken,
    ) -> Result<Self, SitlError> {
        let autopilot = scenario.autopilot;
        let serial = match (&folders.drone, scenario.link.mavlink) {
            (_, MavlinkTransport::Udp) => None,
            (DroneDir::Ardupilot(_), MavlinkTransport::Serial) => {
                Some(SerialLine::open(scratch, scenario.link.baud())?)
            }
            (DroneDir::Px4(_), MavlinkTransport::Serial) => {
                return Err(SitlError::Unsupported(
                    "[link] mavlink = \"serial\" flies the real ArduCopter (SERIAL2) or the built-in autopilot, not PX4",
                ));
            }
        };
        let (copter, relay_socket, truth_port) = match &folders.drone {
            DroneDir::Ardupilot(dir) => {
                let mut params = copter_params(scenario);
                params.extend(extra);
                if let Some(line) = &serial {
                    params.extend(serial2_params(line));
                }
                let launch = Launch {
                    vehicle: Vehicle::Copter,
                    home: frame.home,
                    heading_deg: yaw_ned_enu(scenario.drone.heading_deg.to_radians()).to_degrees(),
                    params,
                    rundir: scratch.join("copter"),
                    serial2: serial.as_ref().map(|l| (l.autopilot.path.clone(), l.baud)),
                };
                let relay_socket = UdpSocket::bind("127.0.0.1:0").await?;
                let copter = real::spawn(dir, &launch, relay_socket.local_addr()?.port())?;
                info!(instance = copter.instance, "ArduCopter SITL started");
                let port = copter.serial1_port();
                (DroneProcess::Copter(copter), relay_socket, port)
            }
            DroneDir::Px4(dir) => {
                let (px4, onboard) = super::px4::spawn(
                    dir,
                    frame.home,
                    &scenario_params(scenario),
                    &scratch.join("px4"),
                )?;
                info!(
                    instance = px4.instance,
                    system = px4.system_id(),
                    "PX4 SITL (SIH) started"
                );
                onboard.set_nonblocking(true)?;
                let port = px4.gcs_port();
                (DroneProcess::Px4(px4), UdpSocket::from_std(onboard)?, port)
            }
        };
        let daemon_port = real::free_udp_port()?;
        let (companion, companion_rx) = watch::channel(CompanionFault::default());
        let companion_faults = scenario
            .faults
            .inject
            .iter()
            .any(|i| i.companion_cut || i.companion_delay_s.is_some());
        if serial.is_some() && companion_faults {
            return Err(SitlError::Unsupported(
                "faults.inject's companion_delay_s and companion_cut act on the UDP relay, not the serial line",
            ));
        }
        let stream = match &serial {
            // SERIAL0 still sends to the UDP relay, which nobody answers: the daemon is on
            // the serial line, and its stream is counted there.
            Some(line) => {
                let serial_relay = super::serial::relay(
                    &line.autopilot,
                    &line.drone,
                    Some(line.baud),
                    shutdown.clone(),
                )?;
                drop(relay_socket);
                tokio::spawn(async move {
                    let (stream, bytes) = serial_relay.await.map_err(std::io::Error::other)?;
                    info!(
                        to_autopilot_bytes = bytes.to_autopilot_bytes,
                        to_drone_bytes = bytes.to_drone_bytes,
                        "serial line relay ended"
                    );
                    Ok(stream)
                })
            }
            None => tokio::spawn(real::relay(
                relay_socket,
                ([127, 0, 0, 1], daemon_port).into(),
                companion_rx,
                shutdown.clone(),
            )),
        };
        let copter_truth = TruthLink::connect(autopilot, truth_port, shutdown.clone()).await?;
        let daemon_mavlink = match &serial {
            Some(line) => line.daemon_mavlink(),
            None => format!("udpin:127.0.0.1:{daemon_port}"),
        };
        let mut vehicles = Self {
            copter,
            stream,
            daemon_mavlink,
            companion,
            serial,
            copter_truth,
            rover: None,
            rover_truth: None,
            boat_mavlink: None,
        };
        if let Some(dir) = folders.rover() {
            let launch = Launch {
                vehicle: Vehicle::Rover,
                home: frame
                    .home
                    .offset_by([frame.boat_m[0], frame.boat_m[1], 0.0]),
                heading_deg: yaw_ned_enu(scenario.boat.heading_deg.to_radians()).to_degrees(),
                params: Vec::new(),
                rundir: scratch.join("rover"),
                serial2: None,
            };
            let port = real::free_udp_port()?;
            let rover = real::spawn(dir, &launch, port)?;
            info!(instance = rover.instance, "ArduRover SITL started");
            let truth =
                TruthLink::connect(Autopilot::Ardupilot, rover.serial1_port(), shutdown.clone())
                    .await?;
            vehicles.rover = Some(rover);
            vehicles.rover_truth = Some(truth);
            vehicles.boat_mavlink = Some(format!("udpin:127.0.0.1:{port}"));
        }
        Ok(vehicles)
    }

    /// Stops the simulators (after the flight's shutdown): what they said and counted.
    async fn stop(self) -> Result<Ended, SitlError> {
        let stream = self.stream.await??;
        let mut texts: Vec<VehicleText> = self
            .copter_truth
            .finish()
            .await
            .into_iter()
            .map(|text| VehicleText {
                vehicle: Vehicle::Copter,
                text,
            })
            .collect();
        if let Some(rt) = self.rover_truth {
            texts.extend(rt.finish().await.into_iter().map(|text| VehicleText {
                vehicle: Vehicle::Rover,
                text,
            }));
        }
        let copter_instance = self.copter.instance();
        self.copter.stop().await;
        let rover_instance = self.rover.as_ref().map(|r| r.instance);
        if let Some(r) = self.rover {
            r.stop().await;
        }
        Ok(Ended {
            stream,
            texts,
            copter_instance,
            rover_instance,
        })
    }
}

/// The two daemons, flying: the drone's beside the copter, the boat's on ArduRover or the
/// simulated hull, linked through the scenario's impairment.
struct Daemons<D> {
    drone: D,
    boat: tokio::task::JoinHandle<Result<rendezvous_daemon::boat::BoatReport, DaemonError>>,
    link_relay: tokio::task::JoinHandle<crate::link::LinkTraffic>,
    /// The simulated hull's deck, as it moves (its start, with an ArduRover boat).
    hull: watch::Receiver<Surface>,
    /// How many times the drone daemon was killed (fault `daemon_kill_at_m`).
    kills: std::sync::Arc<std::sync::atomic::AtomicU32>,
}

impl Daemons<()> {
    async fn start(
        config: &Config,
        scenario: &Scenario,
        frame: &SharedFrame,
        (vehicles, ship): (&Vehicles, Option<&super::ship::ShipLink>),
        flight_dir: Option<PathBuf>,
        state_dir: PathBuf,
        shutdown: &CancellationToken,
    ) -> Result<
        Daemons<
            std::pin::Pin<
                Box<
                    dyn std::future::Future<
                            Output = Result<rendezvous_daemon::drone::DroneReport, SitlError>,
                        > + Send,
                >,
            >,
        >,
        SitlError,
    > {
        let DaemonLink {
            drone_socket,
            boat_socket,
            drone_addr,
            boat_addr,
            key,
            relay: link_relay,
            ..
        } = DaemonLink::start(scenario, shutdown.clone()).await?;
        let timeout_s = scenario.timeout_s + START_ALLOWANCE_S;
        let (hull_tx, hull_rx) = watch::channel(Surface {
            deck_ned: nalgebra::Vector3::from(enu_to_ned([frame.boat_m[0], frame.boat_m[1], 0.0])),
            deck_vel: nalgebra::Vector3::zeros(),
            radius_m: scenario.deck_radius_m,
        });
        // The boat daemon's MAVLink: ArduRover, or the ship's relayed reports.
        let boat_mavlink = match ship {
            Some(s) => Some(s.daemon_mavlink.clone()),
            None => vehicles.boat_mavlink.clone(),
        };
        // The real simulators' deck is the ground: it does not heave.
        let hull = boat_mavlink.is_none().then(|| {
            let start = HullStart {
                position_m: frame.boat_m,
                velocity_mps: scenario.boat.velocity_mps,
                heading_enu_rad: scenario.boat.heading_deg.to_radians(),
                deck_height_m: 0.0,
                deck_radius_m: scenario.deck_radius_m,
                heave: None,
                heave_measured: true,
                vessel: scenario.boat.vessel(scenario.seed),
            };
            Box::new(Hull::new(config, start, Some(hull_tx)))
                as Box<dyn rendezvous_daemon::boat::SimulatedHull>
        });
        let boat = tokio::spawn(boat::run(
            BoatOptions {
                peer: drone_addr,
                config: config.clone(),
                key: key.clone(),
                timeout_s: timeout_s + 5.0,
                solver_time_limit: true,
                inline_solves: false,
                log_dir: flight_dir.clone(),
                mavlink: boat_mavlink,
                allow_arm: true,
                signing: None,
                notify: None,
                vessel_system: ship.map(|_| super::ship::SHIP_SYSTEM_ID),
            },
            boat_socket,
            hull,
            shutdown.clone(),
        ));
        let drone_opts = DroneOptions {
            mavlink: vehicles.daemon_mavlink.clone(),
            peer: boat_addr,
            autopilot: scenario.autopilot,
            config: config.clone(),
            key,
            allow_arm: true,
            takeoff_height_m: Some(scenario.drone.height_m),
            frames: Frames {
                origin_enu_m: [0.0; 3],
                deck_height_m: 0.0,
            },
            timeout_s,
            solver_time_limit: true,
            inline_solves: false,
            log_dir: flight_dir,
            signing: None,
            notify: None,
            crash_loop: false,
        };
        let f = &scenario.faults;
        let kills = std::sync::Arc::new(std::sync::atomic::AtomicU32::new(0));
        let drone: std::pin::Pin<Box<dyn std::future::Future<Output = _> + Send>> =
            match f.daemon_kill_at_m {
                Some(at_m) => Box::pin(super::kill::supervise(
                    drone_opts,
                    drone_socket,
                    (vehicles.copter_truth.truth.clone(), frame.home.alt_mm),
                    super::kill::KillPlan {
                        at_m,
                        restart_after_s: f.daemon_restart_after_s,
                        kills: f.daemon_kills.unwrap_or(1),
                    },
                    state_dir,
                    kills.clone(),
                    shutdown.clone(),
                )),
                None => Box::pin(crate::tasks::spawn_drone(
                    crate::tasks::Clock::Wall,
                    drone_opts,
                    Vec::new(),
                    drone_socket,
                    shutdown.clone(),
                )?),
            };
        Ok(Daemons {
            drone,
            boat,
            link_relay,
            hull: hull_rx,
            kills,
        })
    }
}

/// Where the deck is, by the simulators' truth: ArduRover's position, or the hull's.
struct Deck {
    rover: Option<watch::Receiver<VehicleTruth>>,
    hull: watch::Receiver<Surface>,
    ship: Option<watch::Receiver<super::ship::ShipTruth>>,
}

impl Deck {
    /// The deck now (ENU, shared frame), given the copter's origin; `None` until known.
    fn at(&self, copter_origin: Option<GeoOrigin>) -> Option<[f64; 3]> {
        if let Some(ship) = &self.ship {
            let [e, n] = ship
                .borrow()
                .enu_at(&copter_origin?, tokio::time::Instant::now())?;
            return Some([e, n, 0.0]);
        }
        match &self.rover {
            Some(rx) => deck_of_rover(&rx.borrow(), copter_origin),
            None => Some(ned_to_enu(self.hull.borrow().deck_ned.into())),
        }
    }
}

/// Scores every truth sample of the copter until its truth link closes; the scenario's
/// pilot takes the drone to its hold mode `pilot_hold_after_s` into the MPC's flight.
async fn score_flight(
    score: &mut Score,
    copter: &TruthLink,
    deck: &Deck,
    pilot_hold_after_s: Option<f64>,
    mut ship_enable: Option<tokio::sync::mpsc::Sender<real::TruthCommand>>,
    injector: &mut Injector,
) {
    let mut truth_rx = copter.truth.clone();
    let mut pilot_done = false;
    while truth_rx.changed().await.is_ok() {
        let t = *truth_rx.borrow_and_update();
        score.sample(&t, deck.at(t.origin));
        if let (Some(active), Some(h)) = (score.active_since, score.height_m) {
            injector.step(t.t_s, h, active).await;
        }
        if score.active_since.is_some()
            && let Some(tx) = ship_enable.take()
        {
            info!("the landing starts: ArduPilot's ship sets off (SIM_SHIP_ENABLE = 1)");
            let _ = tx.send(super::ship::enable()).await;
        }
        if let (Some(after), Some(active)) = (pilot_hold_after_s, score.active_since)
            && !pilot_done
            && t.t_s - active >= after
        {
            // The pilot's hold is LOITER on ArduCopter (the daemon's own is BRAKE), Hold on PX4.
            let hold = match score.autopilot {
                Autopilot::Ardupilot => Mode::Other(ARDUCOPTER_LOITER),
                Autopilot::Px4 => Mode::Hold,
            };
            info!(
                mode = score.autopilot.copter().name_of(hold),
                "SITL fault: the pilot switches the drone to its hold mode"
            );
            pilot_done = true;
            let _ = copter.modes.send(hold).await;
        }
    }
}

/// Lets the autopilot's LAND finish what the daemon handed over, for the final mode: until
/// it disarms (PX4 waits COM_DISARM_LAND after its land detector), at most SETTLE_MAX_S,
/// and no longer than SETTLE_S if it is not landing; still scoring.
async fn settle(score: &mut Score, copter: &TruthLink, deck: &Deck) {
    let settle_start = tokio::time::Instant::now();
    let settle_until = settle_start + std::time::Duration::from_secs_f64(SETTLE_MAX_S);
    let land = copter_mode(score.autopilot, Mode::Land);
    let mut truth_rx = copter.truth.clone();
    while tokio::time::timeout_at(settle_until, truth_rx.changed())
        .await
        .is_ok_and(|r| r.is_ok())
    {
        let t = *truth_rx.borrow_and_update();
        let landing = t.armed && t.custom_mode == Some(land);
        if !landing && settle_start.elapsed().as_secs_f64() >= SETTLE_S {
            break;
        }
        score.sample(&t, deck.at(t.origin));
    }
}

/// The flight's summary, from the truth's score, the setpoint stream the relay saw, the
/// daemons' reports and what their link carried.
#[allow(clippy::too_many_arguments)]
fn summary(
    config: &Config,
    autopilot: Autopilot,
    score: &Score,
    stats: &StreamStats,
    final_mode: Option<String>,
    flight_dir: Option<PathBuf>,
    real: RealAutopilot,
    (drone, boat, link_traffic): (
        rendezvous_daemon::drone::DroneReport,
        rendezvous_daemon::boat::BoatReport,
        crate::link::LinkTraffic,
    ),
) -> SitlSummary {
    let (rate, gap) = stats.rate_and_gap();
    let s = &score.score;
    SitlSummary {
        algorithm: config.mpc.algorithm,
        autopilot,
        horizon: config.horizon(),
        landed: s.landed(),
        landing_time_s: s
            .touchdown()
            .zip(score.active_since)
            .map(|(t, a)| t.t_s - a),
        max_safety_violation_m: s.max_violation_m(),
        max_vertical_violation_m: s.max_vertical_violation_m(),
        touchdown_speed_mps: s.touchdown().map(|t| t.climb_mps),
        touchdown_distance_m: s.touchdown().map(|t| t.distance_m),
        contact_speed_mps: s.contact_mps(),
        setpoints_sent: drone.setpoints_sent,
        setpoint_rate_hz: rate,
        max_setpoint_gap_ms: gap,
        missed_setpoints: stats.missed_setpoints(config.ts()),
        setpoint_gaps: stats.gaps(config.ts()).into_iter().take(100).collect(),
        autopilot_started: stats.started,
        max_quaternion_norm_error: stats.max_quaternion_norm_error,
        min_thrust: stats.min_thrust,
        max_thrust: stats.max_thrust,
        wrong_type_mask: stats.wrong_type_mask,
        unusable_setpoints: stats.unusable_setpoints,
        autopilot_signing: None,
        spoofed_frames: 0,
        second_vehicle_frames: 0,
        autopilot_statustext: Vec::new(),
        solver_failures: drone.solver_failures + boat.solver_failures,
        flood_datagrams_sent: 0,
        final_phase: drone.phase,
        autopilot_final_mode: final_mode,
        safe_mode_after_stop_s: None,
        boat_autopilot: None,
        flight_dir,
        // The real flights' line counts are the relay's, in the log ("serial line relay
        // ended"), and the daemon's own in `drone.mavlink_bytes`.
        serial_line: None,
        link_traffic,
        carried_by_ship_s: None,
        distance_to_ship_m: None,
        real_autopilot: Some(real),
        drone,
        boat,
    }
}

/// The copter's parameters over ArduPilot's SITL defaults: the scenario's wind, and the
/// truth link as its ground station (ArduPilot takes RC overrides, the pilot's sticks in the
/// takeover case, only from SYSID_MYGCS).
fn copter_params(scenario: &Scenario) -> Vec<(String, f64)> {
    let mut p = real::wind_params(scenario.wind.steady_mps, scenario.wind.gust_std_mps);
    p.push(("SYSID_MYGCS".into(), f64::from(real::TRUTH_SYSTEM_ID)));
    p.extend(scenario_params(scenario));
    p
}

/// The scenario's `[autopilot_params]`, for the real autopilots as for the built-in one
/// (GUID_TIMEOUT, COM_OF_LOSS_T and COM_OBL_RC_ACT in the kill scenarios).
fn scenario_params(scenario: &Scenario) -> Vec<(String, f64)> {
    scenario
        .autopilot_params
        .iter()
        .map(|(k, v)| (k.clone(), f64::from(*v)))
        .collect()
}

/// The rover's deck (its simulated position, ENU in the shared frame), once both origins
/// are known.
fn deck_of_rover(rover: &VehicleTruth, copter_origin: Option<GeoOrigin>) -> Option<[f64; 3]> {
    let origin = copter_origin?;
    let p = rover.position?;
    Some(origin.enu_of(&p))
}

/// A run folder that is removed when dropped unless it lies inside a flight folder.
pub(crate) struct TempDir {
    path: PathBuf,
    remove: bool,
}

impl TempDir {
    pub(crate) fn new(flight_dir: Option<&Path>) -> std::io::Result<Self> {
        let (path, remove) = match flight_dir {
            Some(d) => (d.join("vehicles"), false),
            None => {
                let unique = format!(
                    "rendezvous-sitl-{}-{}",
                    std::process::id(),
                    rendezvous_daemon::logs::tlog::unix_now_us()
                );
                (std::env::temp_dir().join(unique), true)
            }
        };
        std::fs::create_dir_all(&path)?;
        Ok(Self { path, remove })
    }

    pub(crate) fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if self.remove {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}

/// SERIAL2 as MAVLink 2 at the line's rate.
fn serial2_params(line: &SerialLine) -> Vec<(String, f64)> {
    let code = crate::scenario::SERIAL_BAUDS
        .iter()
        .find(|(b, _)| *b == line.baud)
        .map_or(921, |(_, c)| *c);
    vec![
        ("SERIAL2_PROTOCOL".into(), 2.0),
        ("SERIAL2_BAUD".into(), f64::from(code)),
    ]
}
