//! `rendezvous sitl`: the simulated autopilot, the boat daemon and the drone daemon as tasks
//! talking over real loopback sockets, scored from the simulator's truth.
//!
//! The order in which the sockets are bound and the tasks spawned is part of the result on
//! the simulated clock (tasks that wake at one instant run in the order they were queued):
//! keep it when changing this file, and compare `bench faults --json` before and after.

use std::path::PathBuf;

use tokio::net::UdpSocket;
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

use crate::SitlError;
use crate::faults::solver_faults;
use crate::link::{DaemonLink, Flood};
use crate::scenario::Scenario;
use crate::summary::{SerialLineStats, SitlSummary};
use crate::tasks::{Clock, SitlOptions, random_signing_key, runtime, spawn_drone};
use crate::vehicle::autopilot::{self, AutopilotSetup, StreamStats, Truth};
use crate::vehicle::flight::FlightMode;
use crate::vehicle::hull::{Hull, HullStart};
use crate::vehicle::plant::Surface;
use crate::vehicle::rover::{self, RoverSetup, RoverStats};
use rendezvous_core::config::Config;
use rendezvous_core::mavlink::Frames;
use rendezvous_core::mavlink::signing::LinkSigning;
use rendezvous_core::score::{LandingScore, TruthSample};
use rendezvous_daemon::boat::{BoatOptions, BoatReport, SimulatedHull};
use rendezvous_daemon::drone::{DroneOptions, DroneReport};

/// How long the flight waits for the boat daemon after the drone daemon has ended [s].
const BOAT_END_WAIT_S: f64 = 5.0;

/// Builds the runtime `clock` needs and flies one landing on it.
///
/// [`Clock::Sim`] uses tokio's paused clock on a single-threaded runtime: time advances
/// only when every task waits, straight to the next timer. Loopback datagrams are in the
/// receiver's queue as soon as `send` returns, so no message is overtaken by the clock;
/// a cascading outer solve on the blocking pool holds the clock until it returns.
pub fn fly(
    config: Config,
    scenario: Scenario,
    options: SitlOptions,
) -> Result<SitlSummary, SitlError> {
    runtime(options.clock)?.block_on(run(config, scenario, options))
}

/// Flies one landing on the current runtime (see [`fly`] for the clock).
pub async fn run(
    mut config: Config,
    mut scenario: Scenario,
    options: SitlOptions,
) -> Result<SitlSummary, SitlError> {
    crate::scenario::agree_on_vessel(&mut config, &mut scenario);
    let serial = scenario.link.mavlink == crate::scenario::MavlinkTransport::Serial;
    if serial && options.clock != Clock::Wall {
        return Err(SitlError::SerialNeedsWallClock);
    }
    if scenario.faults.daemon_kill_at_m.is_some() {
        return Err(SitlError::Unsupported(
            "faults.daemon_kill_at_m kills the drone daemon over a real autopilot (sitl --ardupilot / --px4); the built-in SITL's daemons are killed as processes in tests/it/service.rs",
        ));
    }
    if !scenario.faults.inject.is_empty() {
        return Err(SitlError::Unsupported(
            "faults.inject sets a real autopilot's simulator parameters (sitl --ardupilot / --px4); the built-in SITL's faults are the other keys of [faults]",
        ));
    }
    if options.peer_flood_hz.is_some() && options.clock != Clock::Wall {
        return Err(SitlError::FloodNeedsWallClock);
    }
    let shutdown = CancellationToken::new();
    // Whatever way this returns, every task and the drone's thread stop with it.
    let _stop_all = shutdown.clone().drop_guard();
    let flight_dir = flight_dir(&options)?;
    let ap_socket = UdpSocket::bind("127.0.0.1:0").await?;
    let ap_addr = ap_socket.local_addr()?;
    let link = DaemonLink::start(&scenario, shutdown.clone()).await?;
    let mut vehicles = Vehicles::start(&config, &scenario, ap_socket, &shutdown).await?;
    let boat_opts = BoatOptions {
        peer: link.drone_addr,
        config: config.clone(),
        key: link.key.clone(),
        timeout_s: scenario.timeout_s + 5.0,
        solver_time_limit: options.clock == Clock::Wall,
        inline_solves: options.clock == Clock::Sim,
        log_dir: flight_dir.clone(),
        mavlink: vehicles.boat_mavlink.clone(),
        allow_arm: true,
        signing: vehicles.boat_signing.clone(),
        notify: None,
        vessel_system: None,
    };
    let hull = vehicles.hull.take();
    let mut boat = tokio::spawn(crate::faults::run_boat(
        boat_opts,
        link.boat_socket,
        hull,
        scenario.faults.boat_restart_at_s,
        shutdown.clone(),
    ));
    let (drone_mavlink, serial_line) = drone_mavlink(&scenario, ap_addr, &shutdown).await?;
    let drone_opts = DroneOptions {
        mavlink: drone_mavlink,
        peer: link.boat_addr,
        autopilot: scenario.autopilot,
        config: config.clone(),
        key: link.key,
        allow_arm: true,
        takeoff_height_m: None,
        frames: Frames {
            origin_enu_m: [0.0; 3],
            deck_height_m: scenario.deck_height_m,
        },
        timeout_s: scenario.timeout_s,
        solver_time_limit: options.clock == Clock::Wall,
        inline_solves: options.clock == Clock::Sim,
        log_dir: flight_dir.clone(),
        signing: vehicles.drone_signing.clone(),
        notify: options.notify.clone(),
        crash_loop: false,
    };
    // The drone daemon's own stop (fault `daemon_stop_at_s`, as SIGTERM would), beside the
    // flight's end which stops everything.
    let drone_stop = shutdown.child_token();
    if let Some(at) = scenario.faults.daemon_stop_at_s {
        let stop = drone_stop.clone();
        tokio::spawn(async move {
            tokio::time::sleep(std::time::Duration::from_secs_f64(at)).await;
            stop.cancel();
        });
    }
    let faults = solver_faults(&scenario);
    let drone = spawn_drone(
        options.clock,
        drone_opts,
        faults,
        link.drone_socket,
        drone_stop,
    )?;
    let flood = options
        .peer_flood_hz
        .map(|hz| Flood::start(link.drone_real, hz))
        .transpose()?;
    let mut truth = TruthScore::new(&config, &scenario);
    let drone_result = tokio::select! {
        r = drone => r,
        // The truth channel only closes when the autopilot task ends, which needs
        // `shutdown`.
        _ = truth.follow(&mut vehicles.truth, &vehicles.deck) => {
            Err(SitlError::EndedEarly("simulated autopilot"))
        }
    };
    let flood_datagrams_sent = flood.map_or(0, Flood::stop);
    let drone_report = drone_result?;
    // The boat daemon ends on the drone's "finished", after its own hand-over to the
    // rover's hold: the vehicles run until it has (at most BOAT_END_WAIT_S), so that what it
    // sends reaches them (with a drone that learns of its disarm sooner, the rover stopped
    // while the boat daemon still sent targets).
    let boat_ended = tokio::time::timeout(
        std::time::Duration::from_secs_f64(BOAT_END_WAIT_S),
        &mut boat,
    )
    .await;
    // What the daemons sent last (a STATUSTEXT, a mode request) reaches the autopilots
    // before they stop.
    tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    let final_truth = *vehicles.truth.borrow();
    shutdown.cancel();
    let stats: StreamStats = vehicles.autopilot.await??;
    let boat_report = match boat_ended {
        Ok(ended) => ended??,
        Err(_) => boat.await??,
    };
    let boat_autopilot = match vehicles.rover {
        Some(task) => Some(task.await??),
        None => None,
    };
    let link_traffic = link.relay.await?;
    let serial_line = match serial_line {
        Some(line) => Some(line.finish().await?),
        None => None,
    };
    let ended = Ended {
        stats,
        final_truth,
        drone: drone_report,
        boat: boat_report,
        boat_autopilot,
        flood_datagrams_sent,
        serial_line,
        link_traffic,
    };
    let summary = ended.summary(&config, &scenario, &options, &truth, flight_dir);
    summary.write_to_flight_dir()?;
    Ok(summary)
}

/// The flight folder, if the flight is logged.
fn flight_dir(options: &SitlOptions) -> Result<Option<PathBuf>, SitlError> {
    let Some(root) = &options.log_dir else {
        return Ok(None);
    };
    let dir = rendezvous_daemon::logs::create_flight_dir(root, "sitl").map_err(|source| {
        SitlError::FlightDir {
            root: root.clone(),
            source,
        }
    })?;
    Ok(Some(dir))
}

/// The drone daemon's connection string: over a serial line (`[link] mavlink = "serial"`),
/// over TCP through an endpoint that hangs up (fault `mavlink_closed_at_s`), else UDP.
async fn drone_mavlink(
    scenario: &Scenario,
    ap_addr: std::net::SocketAddr,
    shutdown: &CancellationToken,
) -> Result<(String, Option<BuiltinSerial>), SitlError> {
    if scenario.link.mavlink == crate::scenario::MavlinkTransport::Serial {
        let line = BuiltinSerial::open(scenario.link.baud(), ap_addr, shutdown)?;
        return Ok((line.line.daemon_mavlink(), Some(line)));
    }
    Ok(match scenario.faults.mavlink_closed_at_s {
        Some(at) => {
            let endpoint = crate::vehicle::tcp::TcpEndpoint::bind(ap_addr).await?;
            let addr = endpoint.local_addr()?;
            tokio::spawn(endpoint.run(Some(at), shutdown.clone()));
            (format!("tcpout:{addr}"), None)
        }
        None => (format!("udpout:{ap_addr}"), None),
    })
}

/// The built-in autopilot on a serial line: its endpoint on one pty, the daemon on the
/// other, the relay between their masters pacing the line (`real::serial`, as for the real
/// ArduCopter's SERIAL2).
struct BuiltinSerial {
    line: crate::real::serial::SerialLine,
    endpoint: JoinHandle<crate::vehicle::serial::SerialEndpointStats>,
    relay: JoinHandle<(StreamStats, crate::real::serial::SerialStats)>,
    /// Holds the pty links; removed at the end.
    _dir: crate::real::flight::TempDir,
}

impl BuiltinSerial {
    fn open(
        baud: u32,
        ap_addr: std::net::SocketAddr,
        shutdown: &CancellationToken,
    ) -> Result<Self, SitlError> {
        let dir = crate::real::flight::TempDir::new(None)?;
        let line = crate::real::serial::SerialLine::open(dir.path(), baud)?;
        let endpoint =
            crate::vehicle::serial::start(&line.autopilot.path, baud, ap_addr, shutdown.clone())?
                .stats;
        let relay =
            crate::real::serial::relay(&line.autopilot, &line.drone, Some(baud), shutdown.clone())?;
        Ok(Self {
            line,
            endpoint,
            relay,
            _dir: dir,
        })
    }

    /// What the line carried, after the flight's shutdown.
    async fn finish(self) -> Result<SerialLineStats, SitlError> {
        let endpoint = self.endpoint.await?;
        let (_, relay) = self.relay.await?;
        Ok(SerialLineStats {
            baud: endpoint.baud,
            to_drone_bytes: relay.to_drone_bytes,
            to_autopilot_bytes: relay.to_autopilot_bytes,
            autopilot_dropped_frames: endpoint.dropped_frames,
        })
    }
}

/// The simulated vehicles of a flight: the drone autopilot, and as the boat a simulated
/// ArduRover or the hull the boat daemon drives.
struct Vehicles {
    autopilot: JoinHandle<std::io::Result<StreamStats>>,
    truth: watch::Receiver<Truth>,
    deck: watch::Receiver<Surface>,
    rover: Option<JoinHandle<std::io::Result<RoverStats>>>,
    /// The boat daemon's MAVLink connection to the rover, if there is one.
    boat_mavlink: Option<String>,
    /// The hull, when there is no rover (the boat daemon takes it).
    hull: Option<Box<dyn SimulatedHull>>,
    drone_signing: Option<LinkSigning>,
    boat_signing: Option<LinkSigning>,
}

impl Vehicles {
    async fn start(
        config: &Config,
        scenario: &Scenario,
        ap_socket: UdpSocket,
        shutdown: &CancellationToken,
    ) -> std::io::Result<Self> {
        let (mut setup, deck) = AutopilotSetup::for_scenario(config, scenario);
        let drone_signing = scenario.mavlink_signing.then(|| LinkSigning {
            key: random_signing_key(),
            link_id: 0,
            require: true,
        });
        setup.signing = drone_signing
            .clone()
            .map(|s| LinkSigning { link_id: 1, ..s });
        let (deck_tx, deck_rx) = watch::channel(deck);
        let (truth_tx, truth_rx) = watch::channel(Truth {
            t_s: 0.0,
            drone: setup.start,
            mode: FlightMode::Hold,
            armed: true,
        });
        let autopilot = tokio::spawn(autopilot::run(
            ap_socket,
            setup,
            deck_rx.clone(),
            truth_tx,
            shutdown.clone(),
        ));
        // A simulated boat autopilot, if the scenario asks: it owns the deck then.
        let boat_signing =
            (scenario.mavlink_signing && scenario.boat.autopilot).then(|| LinkSigning {
                key: random_signing_key(),
                link_id: 0,
                require: true,
            });
        let (rover, boat_mavlink, hull) = if scenario.boat.autopilot {
            let socket = UdpSocket::bind("127.0.0.1:0").await?;
            let addr = socket.local_addr()?;
            let mut setup = RoverSetup::for_scenario(config, scenario);
            setup.signing = boat_signing
                .clone()
                .map(|s| LinkSigning { link_id: 1, ..s });
            let task = tokio::spawn(rover::run(socket, setup, deck_tx, shutdown.clone()));
            (Some(task), Some(format!("udpout:{addr}")), None)
        } else {
            let hull = Hull::new(config, HullStart::for_scenario(scenario), Some(deck_tx));
            (None, None, Some(Box::new(hull) as Box<dyn SimulatedHull>))
        };
        Ok(Self {
            autopilot,
            truth: truth_rx,
            deck: deck_rx,
            rover,
            boat_mavlink,
            hull,
            drone_signing,
            boat_signing,
        })
    }
}

/// The landing scored from the simulated autopilot's truth while the drone daemon flies.
struct TruthScore {
    autopilot: rendezvous_core::mavlink::Autopilot,
    score: LandingScore,
    /// When the autopilot first flew the daemon's setpoints (the external mode) [s].
    active_since: Option<f64>,
    /// Since when the autopilot has been in its hold or landing mode [s].
    safe_mode_since: Option<f64>,
}

impl TruthScore {
    fn new(config: &Config, scenario: &Scenario) -> Self {
        Self {
            autopilot: scenario.autopilot,
            score: LandingScore::new(config),
            active_since: None,
            safe_mode_since: None,
        }
    }

    /// Takes every truth sample until the channel closes (the autopilot stopped).
    async fn follow(
        &mut self,
        truth: &mut watch::Receiver<Truth>,
        deck: &watch::Receiver<Surface>,
    ) {
        while truth.changed().await.is_ok() {
            let t = *truth.borrow_and_update();
            let deck = *deck.borrow();
            self.sample(&t, &deck);
        }
    }

    fn sample(&mut self, t: &Truth, deck: &Surface) {
        if t.mode.holds(self.autopilot) || t.mode == FlightMode::Land {
            self.safe_mode_since.get_or_insert(t.t_s);
        } else {
            self.safe_mode_since = None;
        }
        if t.mode == FlightMode::Attitude && self.active_since.is_none() {
            self.active_since = Some(t.t_s);
        }
        if self.active_since.is_none() {
            return;
        }
        // Height and climb rate relative to the deck (which may heave).
        self.score.sample(&TruthSample {
            t_s: t.t_s,
            distance_m: Some((t.drone.pos.xy() - deck.deck_ned.xy()).norm()),
            height_m: deck.deck_ned.z - t.drone.pos.z,
            climb_mps: deck.deck_vel.z - t.drone.vel.z,
            absolute_climb_mps: -t.drone.vel.z,
            in_contact: t.drone.on_surface,
        });
    }
}

/// What the flight's tasks reported when it ended.
struct Ended {
    stats: StreamStats,
    final_truth: Truth,
    drone: DroneReport,
    boat: BoatReport,
    boat_autopilot: Option<RoverStats>,
    flood_datagrams_sent: u64,
    serial_line: Option<SerialLineStats>,
    link_traffic: crate::link::LinkTraffic,
}

impl Ended {
    fn summary(
        self,
        config: &Config,
        scenario: &Scenario,
        options: &SitlOptions,
        truth: &TruthScore,
        flight_dir: Option<PathBuf>,
    ) -> SitlSummary {
        let Ended {
            stats,
            final_truth,
            drone,
            boat,
            boat_autopilot,
            flood_datagrams_sent,
            serial_line,
            link_traffic,
        } = self;
        let (rate, gap) = stats.rate_and_gap();
        let touchdown = truth.score.touchdown();
        SitlSummary {
            algorithm: config.mpc.algorithm,
            autopilot: scenario.autopilot,
            horizon: config.horizon(),
            landed: truth.score.landed(),
            landing_time_s: touchdown.zip(truth.active_since).map(|(t, a)| t.t_s - a),
            max_safety_violation_m: truth.score.max_violation_m(),
            max_vertical_violation_m: truth.score.max_vertical_violation_m(),
            touchdown_speed_mps: touchdown.map(|t| t.climb_mps),
            touchdown_distance_m: touchdown.map(|t| t.distance_m),
            contact_speed_mps: truth.score.contact_mps(),
            setpoints_sent: drone.setpoints_sent,
            setpoint_rate_hz: rate,
            max_setpoint_gap_ms: gap,
            missed_setpoints: stats.missed_setpoints(config.ts()),
            setpoint_gaps: stats.gaps(config.ts()).into_iter().take(100).collect(),
            autopilot_started: stats.started.filter(|_| options.clock == Clock::Wall),
            max_quaternion_norm_error: stats.max_quaternion_norm_error,
            min_thrust: stats.min_thrust,
            max_thrust: stats.max_thrust,
            wrong_type_mask: stats.wrong_type_mask,
            unusable_setpoints: stats.unusable_setpoints,
            autopilot_signing: stats.signing,
            second_vehicle_frames: stats.second_vehicle_frames,
            autopilot_statustext: stats.statustext,
            spoofed_frames: stats.spoofed_frames,
            solver_failures: drone.solver_failures + boat.solver_failures,
            flood_datagrams_sent,
            final_phase: drone.phase,
            autopilot_final_mode: Some(final_truth.mode.name(scenario.autopilot).to_string()),
            safe_mode_after_stop_s: scenario
                .faults
                .daemon_stop_at_s
                .zip(truth.safe_mode_since)
                .map(|(stop, safe)| (safe - stop).max(0.0)),
            boat_autopilot,
            flight_dir,
            serial_line,
            link_traffic,
            carried_by_ship_s: None,
            distance_to_ship_m: None,
            real_autopilot: None,
            drone,
            boat,
        }
    }
}
