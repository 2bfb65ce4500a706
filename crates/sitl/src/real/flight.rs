//! Flying one landing against a real autopilot (see [`super`]).

use std::path::{Path, PathBuf};

use tokio::net::UdpSocket;
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;
use tracing::info;

use super::ardupilot::{
    self as real, ArdupilotDir, Launch, TruthLink, Vehicle, VehicleProcess, VehicleTruth,
};
use super::px4::{Px4Dir, Px4Process};
use crate::link::DaemonLink;
use crate::scenario::{SITL_ORIGIN, Scenario};
use crate::summary::{BoatVehicle, RealAutopilot, SitlSummary, VehicleText};
use crate::tasks::SitlOptions;
use crate::vehicle::hull::{Hull, HullStart};
use crate::vehicle::plant::Surface;
use rendezvous_core::config::Config;
use rendezvous_core::mavlink::{
    Autopilot, Frames, GeoOrigin, Mode, copter_mode, enu_to_ned, ned_to_enu, yaw_ned_enu,
};
use rendezvous_core::score::{LandingScore, TruthSample};
use rendezvous_daemon::boat::{self, BoatOptions};
use rendezvous_daemon::drone::DroneOptions;

/// Below this height above the ground [m] (truth) the copter is on it. The scorer's, from
/// the simulator's truth; the daemon's own `mission::phase::CONTACT_HEIGHT_M` (0.03 m) is
/// about its estimate, which is noisier.
const TRUTH_ON_GROUND_BELOW_M: f64 = 0.02;
/// The copter's take-off counts as done, for scoring, this far below its target [m] ...
const ACTIVE_BELOW_TARGET_M: f64 = 0.3;
/// ... or, once the climb has stopped (below `CLIMB_STOPPED_MPS`), this far below [m]: the
/// daemon climbs to its target by the autopilot's estimate, which on PX4 SIH was up to
/// 0.8 m high (the truth then topped out at 6.2-6.4 m for a 7 m target, and the scorer never
/// saw the take-off end).
const ACTIVE_BELOW_TARGET_STOPPED_M: f64 = 1.0;
const CLIMB_STOPPED_MPS: f64 = 0.2;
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
    config: Config,
    scenario: Scenario,
    options: SitlOptions,
    drone: RealDrone<'_>,
    boat_vehicle: BoatVehicle,
) -> anyhow::Result<SitlSummary> {
    let autopilot = drone.autopilot();
    if scenario.autopilot != autopilot {
        anyhow::bail!(
            "--{} flies the {autopilot:?} profile: the scenario (or --autopilot) says {:?}",
            drone.name(),
            scenario.autopilot
        );
    }
    let boat_vehicle = if scenario.boat.autopilot {
        BoatVehicle::Ardurover
    } else {
        boat_vehicle
    };
    // The drone's folder, checked once and used for the start.
    let drone_dir = match drone {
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
                anyhow::bail!(
                    "--px4: PX4's SIH simulates no wind, so the scenario's wind ({:?} m/s, gusts {} m/s) cannot be flown; use a scenario without [wind]",
                    wind,
                    scenario.wind.gust_std_mps
                );
            }
            DroneDir::Px4(dir)
        }
    };
    let rover_dir = match (boat_vehicle, &drone_dir) {
        (BoatVehicle::Hull, _) => None,
        (BoatVehicle::Ardurover, DroneDir::Ardupilot(dir)) => {
            dir.files(Vehicle::Rover)?;
            Some(dir)
        }
        (BoatVehicle::Ardurover, DroneDir::Px4(_)) => anyhow::bail!(
            "the ArduRover boat comes from the --ardupilot folder: with --px4 the boat is the simulated hull (--boat hull, and no boat.autopilot in the scenario)"
        ),
    };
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

    // The shared frame's zero is the copter's EKF origin, i.e. where it starts.
    let home = SITL_ORIGIN.offset_by([
        scenario.drone.position_m[0],
        scenario.drone.position_m[1],
        0.0,
    ]);
    let boat_shared = [
        scenario.boat.position_m[0] - scenario.drone.position_m[0],
        scenario.boat.position_m[1] - scenario.drone.position_m[1],
    ];
    let (copter, relay_socket, truth_port) = match &drone_dir {
        DroneDir::Ardupilot(dir) => {
            let launch = Launch {
                vehicle: Vehicle::Copter,
                home,
                heading_deg: yaw_ned_enu(scenario.drone.heading_deg.to_radians()).to_degrees(),
                params: copter_params(&scenario),
                rundir: scratch.path().join("copter"),
            };
            let relay_socket = UdpSocket::bind("127.0.0.1:0").await?;
            let copter = real::spawn(dir, &launch, relay_socket.local_addr()?.port())?;
            info!(instance = copter.instance, "ArduCopter SITL started");
            let port = copter.serial1_port();
            (DroneProcess::Copter(copter), relay_socket, port)
        }
        DroneDir::Px4(dir) => {
            let (px4, onboard) = super::px4::spawn(dir, home, &scratch.path().join("px4"))?;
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
    let stream = tokio::spawn(real::relay(
        relay_socket,
        ([127, 0, 0, 1], daemon_port).into(),
        shutdown.clone(),
    ));
    let copter_truth = TruthLink::connect(autopilot, truth_port, shutdown.clone()).await?;

    let (rover, rover_truth, boat_mavlink) = if let Some(dir) = rover_dir {
        let launch = Launch {
            vehicle: Vehicle::Rover,
            home: home.offset_by([boat_shared[0], boat_shared[1], 0.0]),
            heading_deg: yaw_ned_enu(scenario.boat.heading_deg.to_radians()).to_degrees(),
            params: Vec::new(),
            rundir: scratch.path().join("rover"),
        };
        let port = real::free_udp_port()?;
        let rover = real::spawn(dir, &launch, port)?;
        info!(instance = rover.instance, "ArduRover SITL started");
        let truth =
            TruthLink::connect(Autopilot::Ardupilot, rover.serial1_port(), shutdown.clone())
                .await?;
        (
            Some(rover),
            Some(truth),
            Some(format!("udpin:127.0.0.1:{port}")),
        )
    } else {
        (None, None, None)
    };

    // The daemons' link, through the scenario's impairment.
    let DaemonLink {
        drone_socket,
        boat_socket,
        drone_addr,
        boat_addr,
        key,
        relay: link_relay,
        ..
    } = DaemonLink::start(&scenario, shutdown.clone()).await?;
    let timeout_s = scenario.timeout_s + START_ALLOWANCE_S;

    let (hull_tx, hull_rx) = watch::channel(Surface {
        deck_ned: nalgebra::Vector3::from(enu_to_ned([boat_shared[0], boat_shared[1], 0.0])),
        deck_vel: nalgebra::Vector3::zeros(),
        radius_m: scenario.deck_radius_m,
    });
    // The real simulators' deck is the ground: it does not heave.
    let hull = boat_mavlink.is_none().then(|| {
        let start = HullStart {
            position_m: boat_shared,
            velocity_mps: scenario.boat.velocity_mps,
            heading_enu_rad: scenario.boat.heading_deg.to_radians(),
            deck_height_m: 0.0,
            deck_radius_m: scenario.deck_radius_m,
            heave: None,
            heave_measured: true,
        };
        Box::new(Hull::new(&config, start, Some(hull_tx)))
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
            mavlink: boat_mavlink.clone(),
            allow_arm: true,
            signing: None,
        },
        boat_socket,
        hull,
        shutdown.clone(),
    ));
    let drone_opts = DroneOptions {
        mavlink: format!("udpin:127.0.0.1:{daemon_port}"),
        peer: boat_addr,
        autopilot,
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
        log_dir: flight_dir.clone(),
        signing: None,
    };
    let drone = crate::tasks::spawn_drone(
        crate::tasks::Clock::Wall,
        drone_opts,
        Vec::new(),
        drone_socket,
        shutdown.clone(),
    )?;

    let mut score = Score::new(&config, autopilot, scenario.drone.height_m, home.alt_mm);
    let mut truth_rx = copter_truth.truth.clone();
    let rover_rx = rover_truth.as_ref().map(|t| t.truth.clone());
    let pilot_modes = copter_truth.modes.clone();
    let pilot_hold_after_s = scenario.faults.pilot_hold_at_s;
    let scoring = async {
        let mut pilot_done = false;
        while truth_rx.changed().await.is_ok() {
            let t = *truth_rx.borrow_and_update();
            let deck = match &rover_rx {
                Some(rx) => deck_of_rover(&rx.borrow(), t.origin),
                None => Some(ned_to_enu(hull_rx.borrow().deck_ned.into())),
            };
            score.sample(&t, deck);
            if let (Some(after), Some(active)) = (pilot_hold_after_s, score.active_since)
                && !pilot_done
                && t.t_s - active >= after
            {
                info!(
                    mode = autopilot.copter().name_of(Mode::Hold),
                    "SITL fault: the pilot switches the drone to its hold mode"
                );
                pilot_done = true;
                let _ = pilot_modes.send(Mode::Hold).await;
            }
        }
    };
    let drone_result = tokio::select! {
        r = drone => r,
        _ = scoring => Err(anyhow::anyhow!("the drone's truth link closed before the drone daemon finished")),
    };
    // Let the autopilot's LAND finish what the daemon handed over, for the final mode: until
    // it disarms (PX4 waits COM_DISARM_LAND after its land detector), at most SETTLE_MAX_S,
    // and no longer than SETTLE_S if it is not landing.
    let settle_start = tokio::time::Instant::now();
    let settle_until = settle_start + std::time::Duration::from_secs_f64(SETTLE_MAX_S);
    let land = copter_mode(autopilot, Mode::Land);
    let mut truth_rx = copter_truth.truth.clone();
    while tokio::time::timeout_at(settle_until, truth_rx.changed())
        .await
        .is_ok_and(|r| r.is_ok())
    {
        let t = *truth_rx.borrow_and_update();
        let landing = t.armed && t.custom_mode == Some(land);
        if !landing && settle_start.elapsed().as_secs_f64() >= SETTLE_S {
            break;
        }
        let deck = match &rover_truth {
            Some(rt) => deck_of_rover(&rt.truth.borrow(), t.origin),
            None => Some(ned_to_enu(hull_rx.borrow().deck_ned.into())),
        };
        score.sample(&t, deck);
    }
    let final_truth = *copter_truth.truth.borrow();
    shutdown.cancel();
    let drone_report = drone_result?;
    let boat_report = boat.await??;
    let stats = stream.await??;
    link_relay.await?;
    let mut texts: Vec<VehicleText> = copter_truth
        .finish()
        .await
        .into_iter()
        .map(|text| VehicleText {
            vehicle: Vehicle::Copter,
            text,
        })
        .collect();
    if let Some(rt) = rover_truth {
        texts.extend(rt.finish().await.into_iter().map(|text| VehicleText {
            vehicle: Vehicle::Rover,
            text,
        }));
    }
    let copter_instance = copter.instance();
    copter.stop().await;
    let rover_instance = rover.as_ref().map(|r| r.instance);
    if let Some(r) = rover {
        r.stop().await;
    }
    let (rate, gap) = stats.rate_and_gap();
    let summary = SitlSummary {
        algorithm: config.mpc.algorithm,
        autopilot,
        horizon: config.horizon(),
        landed: score.score.landed(),
        landing_time_s: score
            .score
            .touchdown()
            .zip(score.active_since)
            .map(|(t, a)| t.t_s - a),
        max_safety_violation_m: score.score.max_violation_m(),
        max_vertical_violation_m: score.score.max_vertical_violation_m(),
        touchdown_speed_mps: score.score.touchdown().map(|t| t.climb_mps),
        touchdown_distance_m: score.score.touchdown().map(|t| t.distance_m),
        contact_speed_mps: score.score.contact_mps(),
        setpoints_sent: drone_report.setpoints_sent,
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
        solver_failures: drone_report.solver_failures + boat_report.solver_failures,
        flood_datagrams_sent: 0,
        final_phase: drone_report.phase,
        autopilot_final_mode: final_truth
            .custom_mode
            .map(|m| autopilot.copter().mode_name(m).to_string()),
        safe_mode_after_stop_s: None,
        boat_autopilot: None,
        flight_dir: flight_dir.clone(),
        real_autopilot: Some(RealAutopilot {
            copter_instance,
            rover_instance,
            final_mode: final_truth
                .custom_mode
                .map(|m| autopilot.copter().mode_name(m).to_string()),
            final_armed: final_truth.armed,
            boat: boat_vehicle,
            takeoff_s: score.takeoff_s(),
            statustext: texts,
        }),
        drone: drone_report,
        boat: boat_report,
    };
    summary.write_to_flight_dir()?;
    Ok(summary)
}

/// The copter's parameters over ArduPilot's SITL defaults: the scenario's wind, and the
/// truth link as its ground station (ArduPilot takes RC overrides, the pilot's sticks in the
/// takeover case, only from SYSID_MYGCS).
fn copter_params(scenario: &Scenario) -> Vec<(String, f64)> {
    let mut p = real::wind_params(scenario.wind.steady_mps, scenario.wind.gust_std_mps);
    p.push(("SYSID_MYGCS".into(), f64::from(real::TRUTH_SYSTEM_ID)));
    p
}

/// The rover's deck (its simulated position, ENU in the shared frame), once both origins
/// are known.
fn deck_of_rover(rover: &VehicleTruth, copter_origin: Option<GeoOrigin>) -> Option<[f64; 3]> {
    let origin = copter_origin?;
    let p = rover.position?;
    Some(origin.enu_of(&p))
}

/// The landing scored from the copter's truth (`rendezvous_core::score`), from the end of
/// the daemon's own take-off: the deck is the ground at the boat's position.
struct Score {
    autopilot: Autopilot,
    score: LandingScore,
    takeoff_target_m: f64,
    /// Altitude [mm] of the drone on the ground before it armed (the ground's, for it).
    ground_alt_mm: i32,
    took_off_at: Option<f64>,
    active_since: Option<f64>,
}

impl Score {
    /// `home_alt_mm`: the altitude the vehicle was started at, the ground's until the truth
    /// shows the vehicle standing disarmed (the truth can arrive only after the daemon has
    /// armed: PX4 is ready in seconds, and its truth stream starts on request).
    fn new(config: &Config, autopilot: Autopilot, takeoff_target_m: f64, home_alt_mm: i32) -> Self {
        Self {
            autopilot,
            score: LandingScore::new(config),
            takeoff_target_m,
            ground_alt_mm: home_alt_mm,
            took_off_at: None,
            active_since: None,
        }
    }

    fn takeoff_s(&self) -> Option<f64> {
        self.took_off_at.zip(self.active_since).map(|(a, b)| b - a)
    }

    fn sample(&mut self, t: &VehicleTruth, deck_enu: Option<[f64; 3]>) {
        let Some(pos) = t.position else {
            return;
        };
        if !t.armed && self.took_off_at.is_none() {
            self.ground_alt_mm = pos.alt_mm;
            return;
        }
        let Some(origin) = t.origin else {
            return;
        };
        let ground = self.ground_alt_mm;
        let h = f64::from(pos.alt_mm - ground) * 1e-3;
        let w = -t.velocity_ned_mps[2];
        if self.took_off_at.is_none() && h > TRUTH_ON_GROUND_BELOW_M {
            info!(
                t_s = t.t_s,
                ground_alt_mm = ground,
                alt_mm = pos.alt_mm,
                "truth: the drone left the ground"
            );
            self.took_off_at = Some(t.t_s);
        }
        let external = t.custom_mode == Some(copter_mode(self.autopilot, Mode::External));
        if self.active_since.is_none() {
            let done = h >= self.takeoff_target_m - ACTIVE_BELOW_TARGET_M
                || (h >= self.takeoff_target_m - ACTIVE_BELOW_TARGET_STOPPED_M
                    && w < CLIMB_STOPPED_MPS);
            if external && done {
                info!(
                    t_s = t.t_s,
                    h_m = h,
                    "truth: take-off done in the external mode"
                );
                self.active_since = Some(t.t_s);
            } else {
                return;
            }
        }
        let distance_m = deck_enu.map(|deck| {
            let p = origin.enu_of(&pos);
            (p[0] - deck[0]).hypot(p[1] - deck[1])
        });
        self.score.sample(&TruthSample {
            t_s: t.t_s,
            distance_m,
            height_m: h,
            climb_mps: w,
            absolute_climb_mps: w,
            in_contact: h <= TRUTH_ON_GROUND_BELOW_M,
        });
    }
}

/// A run folder that is removed when dropped unless it lies inside a flight folder.
struct TempDir {
    path: PathBuf,
    remove: bool,
}

impl TempDir {
    fn new(flight_dir: Option<&Path>) -> std::io::Result<Self> {
        let (path, remove) = match flight_dir {
            Some(d) => (d.join("vehicles"), false),
            None => {
                let unique = format!(
                    "rendezvous-ardupilot-{}-{}",
                    std::process::id(),
                    rendezvous_daemon::logs::tlog::unix_now_us()
                );
                (std::env::temp_dir().join(unique), true)
            }
        };
        std::fs::create_dir_all(&path)?;
        Ok(Self { path, remove })
    }

    fn path(&self) -> &Path {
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
