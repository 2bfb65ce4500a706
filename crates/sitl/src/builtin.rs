//! `rendezvous sitl`: the simulated autopilot, the boat daemon and the drone daemon as tasks
//! talking over real loopback sockets, scored from the simulator's truth.

use std::net::SocketAddr;
use std::path::Path;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use tokio::net::UdpSocket;
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;

use crate::vehicle::autopilot::{self, AutopilotSetup, StreamStats, Truth};
use crate::vehicle::flight::FlightMode;
use crate::vehicle::hull::{Hull, HullStart};
use crate::vehicle::plant::{DroneParams, DroneState, Surface};
use rendezvous_core::config::{Algorithm, Config, ConfigError};
use rendezvous_core::control::planner::SolverFault;
use rendezvous_core::link::wire::Key;
use rendezvous_core::mavlink::{Autopilot, Frames, enu_to_ned, yaw_ned_enu};
use rendezvous_core::safety::SafetyGeometry;
use rendezvous_daemon::boat::{self, BoatOptions, BoatReport};
use rendezvous_daemon::drone::{self, DroneOptions, DroneReport, Phase};

/// The built-in scenario, also shipped as `sitl/thesis.toml`.
pub const THESIS_SCENARIO: &str = include_str!("../../../sitl/thesis.toml");

/// A SITL scenario file. Frames: ENU, heights above the deck.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub autopilot: Autopilot,
    pub timeout_s: f64,
    pub deck_height_m: f64,
    pub deck_radius_m: f64,
    pub seed: u64,
    pub drone: DroneStart,
    pub boat: BoatStart,
    pub wind: Wind,
    pub noise: Noise,
    /// The drone–boat link between the daemons (a relay in the middle).
    #[serde(default)]
    pub link: LinkImpairment,
    /// Faults the simulated drone autopilot injects.
    #[serde(default)]
    pub faults: crate::vehicle::autopilot::AutopilotFaults,
    /// The simulated autopilot's parameters that differ from its own defaults
    /// (`sitl::autopilot::default_params`), e.g. `GUID_OPTIONS = 8`.
    #[serde(default)]
    pub autopilot_params: std::collections::BTreeMap<String, f32>,
    /// Sign the autopilot links (MAVLink 2 signing with a random key per link for the
    /// flight, unsigned frames refused at both ends): the drone's, and the boat's with
    /// `boat.autopilot`.
    #[serde(default)]
    pub mavlink_signing: bool,
}

/// Impairments applied to every datagram between the two daemons, both ways.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkImpairment {
    /// One-way delay [ms].
    pub delay_ms: f64,
    /// Extra delay drawn uniformly from [0, jitter_ms] per datagram [ms]; datagrams overtake
    /// each other when it exceeds their spacing (reordering).
    pub jitter_ms: f64,
    /// Probability that a datagram is lost.
    pub loss: f64,
    /// Probability that a datagram is delivered twice.
    pub duplicate: f64,
    /// Windows [from, to) [s after the start] in which every datagram is lost; a `to` of
    /// 1e9 is a permanent loss.
    pub outages_s: Vec<[f64; 2]>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DroneStart {
    pub position_m: [f64; 2],
    pub height_m: f64,
    pub heading_deg: f64,
    /// How the simulated ArduPilot answers the climb-rate demand (ArduPilot profile).
    #[serde(default)]
    pub climb_response: ClimbResponse,
}

/// The built-in ArduPilot profile's vertical response.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClimbResponse {
    /// The thesis's first-order response (`uav.tau_w_s`), no shaping: the thesis scenario's,
    /// which reproduces the thesis's model.
    FirstOrder,
    /// Like the real ArduCopter 4.6 (the default): the demand shaped with WPNAV_ACCEL_Z and
    /// PSC_JERK_Z behind a fast velocity loop (`sitl::plant::ArducopterClimb`, checked against
    /// the real SITL's measured step response).
    #[default]
    Arducopter,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoatStart {
    pub position_m: [f64; 2],
    pub velocity_mps: [f64; 2],
    pub heading_deg: f64,
    /// Fly the boat as a simulated ArduRover over MAVLink (`usv --mavlink`) instead of the
    /// boat daemon's built-in hull.
    #[serde(default)]
    pub autopilot: bool,
    /// With `autopilot`: where the rover's frame origin lies from the drone autopilot's,
    /// east and north [m] (each autopilot has its own EKF origin).
    #[serde(default)]
    pub origin_offset_m: [f64; 2],
    /// With `autopilot`, fault injection: the boat's pilot switches to HOLD this long [s]
    /// after GUIDED was entered (the boat daemon must let go).
    #[serde(default)]
    pub pilot_hold_after_s: Option<f64>,
    /// The deck's heave, `A sin(2πt/T + φ)` [m] above the deck height (built-in hull only):
    /// amplitude [m] (0: a flat deck), period [s], phase at the boat daemon's start [rad].
    #[serde(default)]
    pub heave_amplitude_m: f64,
    #[serde(default = "default_heave_period_s")]
    pub heave_period_s: f64,
    #[serde(default)]
    pub heave_phase_rad: f64,
    /// Whether the boat daemon estimates its heave and sends it (false: the drone plans for
    /// a flat deck, the thesis's design, for comparison).
    #[serde(default = "default_true")]
    pub heave_estimate: bool,
}

fn default_true() -> bool {
    true
}

fn default_heave_period_s() -> f64 {
    8.0
}

impl BoatStart {
    /// The deck's heave, `None` for a flat deck.
    pub fn heave(&self) -> Option<rendezvous_core::heave::Heave> {
        (self.heave_amplitude_m > 0.0).then_some(rendezvous_core::heave::Heave {
            amplitude_m: self.heave_amplitude_m,
            period_s: self.heave_period_s,
            phase_rad: self.heave_phase_rad,
        })
    }
}

/// The drone autopilot's frame origin in every SITL flight (a lake near KTH, Stockholm).
pub const SITL_ORIGIN: rendezvous_core::mavlink::GeoOrigin = rendezvous_core::mavlink::GeoOrigin {
    lat_e7: 593_497_000,
    lon_e7: 180_788_000,
    alt_mm: 0,
};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Wind {
    /// Steady wind, the direction the air moves toward, ENU [m/s].
    pub steady_mps: [f64; 2],
    pub gust_std_mps: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Noise {
    pub position_m: f64,
    pub velocity_mps: f64,
}

impl Scenario {
    /// Parses a scenario file's text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let table: toml::Table = toml::from_str(text).map_err(|e| ConfigError::Syntax {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        let s: Scenario = rendezvous_core::config::from_table(table, origin)?;
        let bad = |key: &str, v: f64, reason: &str| ConfigError::Invalid {
            key: key.into(),
            value: v.to_string(),
            reason: reason.into(),
        };
        if !(s.timeout_s.is_finite() && s.timeout_s > 0.0) {
            return Err(bad("timeout_s", s.timeout_s, "must be greater than 0"));
        }
        let b = &s.boat;
        let mut finite: Vec<(String, f64)> = vec![
            ("drone.heading_deg".into(), s.drone.heading_deg),
            ("boat.heading_deg".into(), b.heading_deg),
        ];
        for (key, v) in [
            ("drone.position_m", s.drone.position_m),
            ("boat.position_m", b.position_m),
            ("boat.velocity_mps", b.velocity_mps),
            ("boat.origin_offset_m", b.origin_offset_m),
            ("wind.steady_mps", s.wind.steady_mps),
        ] {
            finite.extend(
                v.iter()
                    .enumerate()
                    .map(|(i, x)| (format!("{key}[{i}]"), *x)),
            );
        }
        if let Some((key, v)) = finite.iter().find(|(_, v)| !v.is_finite()) {
            return Err(bad(key, *v, "must be a finite number"));
        }
        let heave = rendezvous_core::heave::Heave {
            amplitude_m: b.heave_amplitude_m,
            period_s: b.heave_period_s,
            phase_rad: b.heave_phase_rad,
        };
        if let Some(field) = heave.invalid_field() {
            let v = match field {
                "heave_amplitude_m" => b.heave_amplitude_m,
                "heave_period_s" => b.heave_period_s,
                _ => b.heave_phase_rad,
            };
            return Err(bad(
                &format!("boat.{field}"),
                v,
                "must be finite (amplitude >= 0, period > 0)",
            ));
        }
        if b.autopilot && b.heave_amplitude_m > 0.0 {
            return Err(bad(
                "boat.heave_amplitude_m",
                b.heave_amplitude_m,
                "a heaving deck needs the built-in hull (boat.autopilot = false)",
            ));
        }
        if let Some(v) = b.pilot_hold_after_s
            && !(v.is_finite() && v >= 0.0)
        {
            return Err(bad("boat.pilot_hold_after_s", v, "must be a time >= 0"));
        }
        if !(s.deck_radius_m.is_finite() && s.deck_radius_m > 0.0) {
            return Err(bad(
                "deck_radius_m",
                s.deck_radius_m,
                "must be greater than 0",
            ));
        }
        if !(s.drone.height_m.is_finite() && s.drone.height_m > 0.0) {
            return Err(bad(
                "drone.height_m",
                s.drone.height_m,
                "must be greater than 0",
            ));
        }
        if !(s.link.delay_ms.is_finite() && (0.0..=10_000.0).contains(&s.link.delay_ms)) {
            return Err(bad(
                "link.delay_ms",
                s.link.delay_ms,
                "must be in [0, 10000]",
            ));
        }
        if !(0.0..1.0).contains(&s.link.loss) {
            return Err(bad("link.loss", s.link.loss, "must be in [0, 1)"));
        }
        if !(0.0..1.0).contains(&s.link.duplicate) {
            return Err(bad("link.duplicate", s.link.duplicate, "must be in [0, 1)"));
        }
        if !(s.link.jitter_ms.is_finite() && (0.0..=10_000.0).contains(&s.link.jitter_ms)) {
            return Err(bad(
                "link.jitter_ms",
                s.link.jitter_ms,
                "must be in [0, 10000]",
            ));
        }
        for &[from, to] in &s.link.outages_s {
            if !(from.is_finite() && from >= 0.0 && to > from) {
                return Err(bad(
                    "link.outages_s",
                    from,
                    "each window must be [from, to) with 0 <= from < to",
                ));
            }
        }
        let f = &s.faults;
        for (k, w) in [
            ("faults.telemetry_stall_s", f.telemetry_stall_s),
            ("faults.nan_telemetry_s", f.nan_telemetry_s),
            ("faults.absurd_telemetry_s", f.absurd_telemetry_s),
            ("faults.spoofed_position_s", f.spoofed_position_s),
            ("faults.second_vehicle_s", f.second_vehicle_s),
            ("faults.solver_failure_s", f.solver_failure_s),
            ("faults.solver_timeout_s", f.solver_timeout_s),
        ] {
            if let Some([from, to]) = w
                && !(from.is_finite() && from >= 0.0 && to > from)
            {
                return Err(bad(k, from, "must be [from, to) with 0 <= from < to"));
            }
        }
        for (k, v) in [
            ("faults.pilot_hold_at_s", f.pilot_hold_at_s),
            ("faults.reboot_at_s", f.reboot_at_s),
            ("faults.daemon_stop_at_s", f.daemon_stop_at_s),
            ("faults.boat_restart_at_s", f.boat_restart_at_s),
            ("faults.mavlink_closed_at_s", f.mavlink_closed_at_s),
        ] {
            if let Some(v) = v
                && !(v.is_finite() && v >= 0.0)
            {
                return Err(bad(k, v, "must be a time >= 0"));
            }
        }
        if let Some(hz) = f.telemetry_rate_hz
            && !(hz.is_finite() && hz > 0.0)
        {
            return Err(bad(
                "faults.telemetry_rate_hz",
                hz,
                "must be greater than 0",
            ));
        }
        for (k, v) in [
            ("deck_height_m", s.deck_height_m),
            ("wind.gust_std_mps", s.wind.gust_std_mps),
            ("noise.position_m", s.noise.position_m),
            ("noise.velocity_mps", s.noise.velocity_mps),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(k, v, "must be a finite number, not negative"));
            }
        }
        Ok(s)
    }

    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    pub fn thesis() -> Self {
        // Invariant: the shipped scenario parses (checked by the tests).
        Self::from_toml_str(THESIS_SCENARIO, "built-in scenario")
            .expect("built-in scenario is valid")
    }
}

/// The outcome of one SITL landing. Field names are a stable interface (`--json`).
#[derive(Clone, Debug, Serialize)]
pub struct SitlSummary {
    pub algorithm: Algorithm,
    pub autopilot: Autopilot,
    pub horizon: usize,
    pub landed: bool,
    /// From the autopilot accepting the external mode to the drone at the landed height [s].
    pub landing_time_s: Option<f64>,
    /// Deepest entry of the true trajectory into the unsafe region [m], while under control:
    /// the Euclidean distance to the safe set in the (distance, height) plane.
    pub max_safety_violation_m: f64,
    /// The same measured straight down (≥ the above).
    pub max_vertical_violation_m: f64,
    /// Climb rate [m/s] when the drone came within the landed height of the deck.
    pub touchdown_speed_mps: Option<f64>,
    pub touchdown_distance_m: Option<f64>,
    /// Climb rate [m/s] at the first contact with the deck (or the water), the instant before
    /// the contact stopped it: what the touchdown limit (`uav.wmin_land_mps`) is about.
    pub contact_speed_mps: Option<f64>,
    pub setpoints_sent: u64,
    /// Rate [Hz] and largest gap [ms] of the stream as the autopilot received it.
    pub setpoint_rate_hz: f64,
    pub max_setpoint_gap_ms: f64,
    /// Control steps without a setpoint at the autopilot (a gap over 1.5 Ts counts
    /// `round(gap / Ts) − 1`), from the first setpoint to the last.
    pub missed_setpoints: u64,
    /// Those gaps, when and how long (the first 100).
    pub setpoint_gaps: Vec<crate::vehicle::autopilot::SetpointGap>,
    /// The zero of `setpoint_gaps[].at_s` on the wall clock (wall-clock runs).
    #[serde(skip)]
    pub autopilot_started: Option<std::time::Instant>,
    pub max_quaternion_norm_error: f64,
    pub min_thrust: f32,
    pub max_thrust: f32,
    pub wrong_type_mask: u64,
    /// Setpoints the autopilot could not use (non-finite or far from a unit quaternion).
    pub unusable_setpoints: u64,
    /// The autopilot's signing counts (scenario `mavlink_signing`); the drone daemon's are
    /// in `drone.mavlink_signing`.
    pub autopilot_signing: Option<rendezvous_core::mavlink::signing::SigningStats>,
    /// Unsigned position frames an intruder sent (fault `spoofed_position_s`).
    pub spoofed_frames: u64,
    /// Frames the second vehicle on the link sent (fault `second_vehicle_s`).
    pub second_vehicle_frames: u64,
    /// The drone daemon's STATUSTEXT as the simulated autopilot received them (what a ground
    /// station would show).
    pub autopilot_statustext: Vec<String>,
    pub solver_failures: u64,
    /// Junk datagrams the flood (`SitlOptions::peer_flood_hz`) sent to the drone's peer port.
    pub flood_datagrams_sent: u64,
    pub final_phase: Phase,
    /// The drone autopilot's mode when the flight ended, by its own name (LAND, LOITER,
    /// GUIDED_NOGPS, HOLD…): never the external mode with nobody commanding it.
    pub autopilot_final_mode: Option<String>,
    /// With the fault `daemon_stop_at_s`: from the stop to the autopilot in its position hold
    /// or landing mode [s], from the autopilot's own state (`null` if it never got there).
    pub safe_mode_after_stop_s: Option<f64>,
    /// The simulated boat autopilot's view of the velocity targets (boat.autopilot = true).
    pub boat_autopilot: Option<crate::vehicle::rover::RoverStats>,
    /// The flight folder with the logs, if logging.
    pub flight_dir: Option<std::path::PathBuf>,
    /// With `--ardupilot`: the real vehicles' side (`null` in the built-in SITL).
    pub real_autopilot: Option<RealAutopilot>,
    pub drone: DroneReport,
    pub boat: BoatReport,
}

/// What a flight against the real ArduPilot SITL adds to the summary.
#[derive(Clone, Debug, Serialize)]
pub struct RealAutopilot {
    /// The SITL instances flown (ports 5760 + 10·I onwards).
    pub copter_instance: u16,
    pub rover_instance: Option<u16>,
    /// The copter's mode and arming state at the end (ArduCopter's mode name).
    pub final_mode: Option<String>,
    pub final_armed: bool,
    /// What flew as the boat.
    pub boat: crate::real::BoatVehicle,
    /// From leaving the ground to the end of the daemon's take-off [s] (truth).
    pub takeoff_s: Option<f64>,
    /// Every STATUSTEXT the vehicles sent on the truth links.
    pub statustext: Vec<crate::real::VehicleText>,
}

impl SitlSummary {
    /// The `sitl` verdict (exit status 0): landed on the deck, no entry into the unsafe region
    /// over `safety::SAFE_VIOLATION_M`, and a setpoint stream at the control rate 1/`ts_s`
    /// ± 1 Hz with no gap over 100 ms (`safety::stream_ok`).
    pub fn passes(&self, ts_s: f64) -> bool {
        self.landed
            && self.max_safety_violation_m <= rendezvous_core::safety::SAFE_VIOLATION_M
            && rendezvous_core::safety::stream_ok(
                self.setpoint_rate_hz,
                self.max_setpoint_gap_ms,
                ts_s,
            )
    }

    /// Writes the summary into its flight folder (`summary.json`), if it has one.
    pub fn write_to_flight_dir(&self) -> anyhow::Result<()> {
        if let Some(dir) = &self.flight_dir {
            let path = dir.join(rendezvous_daemon::logs::SUMMARY);
            std::fs::write(&path, serde_json::to_vec_pretty(self)?)
                .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
        }
        Ok(())
    }
}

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
}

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
) -> anyhow::Result<SitlSummary> {
    runtime(options.clock)?.block_on(run(config, scenario, options))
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

/// Flies one landing on the current runtime (see [`fly`] for the clock).
pub async fn run(
    config: Config,
    scenario: Scenario,
    options: SitlOptions,
) -> anyhow::Result<SitlSummary> {
    if options.peer_flood_hz.is_some() && options.clock != Clock::Wall {
        anyhow::bail!("a peer flood runs in real time: it needs the wall clock");
    }
    let shutdown = CancellationToken::new();
    // Whatever way this returns, every task and the drone's thread stop with it.
    let _stop_all = shutdown.clone().drop_guard();
    let flight_dir = match &options.log_dir {
        Some(root) => Some(
            rendezvous_daemon::logs::create_flight_dir(root, "sitl").map_err(|e| {
                anyhow::anyhow!(
                    "cannot create a flight folder under {}: {e}",
                    root.display()
                )
            })?,
        ),
        None => None,
    };
    let ap_socket = UdpSocket::bind("127.0.0.1:0").await?;
    let ap_addr = ap_socket.local_addr()?;
    let DaemonLink {
        drone_socket,
        boat_socket,
        drone_real,
        drone_addr,
        boat_addr,
        key,
        relay,
    } = DaemonLink::start(&scenario, shutdown.clone()).await?;

    let (mut setup, deck) = autopilot_setup(&config, &scenario);
    let signing =
        scenario
            .mavlink_signing
            .then(|| rendezvous_core::mavlink::signing::LinkSigning {
                key: random_signing_key(),
                link_id: 0,
                require: true,
            });
    setup.signing = signing
        .clone()
        .map(|s| rendezvous_core::mavlink::signing::LinkSigning { link_id: 1, ..s });
    let (deck_tx, deck_rx) = watch::channel(deck);
    let (truth_tx, mut truth_rx) = watch::channel(Truth {
        t_s: 0.0,
        drone: setup.start,
        mode: FlightMode::Hold,
        armed: true,
    });
    let ap = tokio::spawn(autopilot::run(
        ap_socket,
        setup,
        deck_rx.clone(),
        truth_tx,
        shutdown.clone(),
    ));

    // A simulated boat autopilot, if the scenario asks: it owns the deck then.
    let boat_signing = (scenario.mavlink_signing && scenario.boat.autopilot).then(|| {
        rendezvous_core::mavlink::signing::LinkSigning {
            key: random_signing_key(),
            link_id: 0,
            require: true,
        }
    });
    let (rover, boat_mavlink, hull_deck) = if scenario.boat.autopilot {
        let socket = UdpSocket::bind("127.0.0.1:0").await?;
        let addr = socket.local_addr()?;
        let mut setup = rover_setup(&config, &scenario);
        setup.signing = boat_signing
            .clone()
            .map(|s| rendezvous_core::mavlink::signing::LinkSigning { link_id: 1, ..s });
        let task = tokio::spawn(crate::vehicle::rover::run(
            socket,
            setup,
            deck_tx,
            shutdown.clone(),
        ));
        (Some(task), Some(format!("udpout:{addr}")), None)
    } else {
        (None, None, Some(deck_tx))
    };
    let hull = hull_deck.map(|deck| {
        Box::new(Hull::new(&config, hull_start(&scenario), Some(deck)))
            as Box<dyn rendezvous_daemon::boat::SimulatedHull>
    });
    let boat_opts = BoatOptions {
        peer: drone_addr,
        config: config.clone(),
        key: key.clone(),
        timeout_s: scenario.timeout_s + 5.0,
        solver_time_limit: options.clock == Clock::Wall,
        inline_solves: options.clock == Clock::Sim,
        log_dir: flight_dir.clone(),
        mavlink: boat_mavlink,
        allow_arm: true,
        signing: boat_signing,
        restart_at_s: scenario.faults.boat_restart_at_s,
    };
    let boat = tokio::spawn(boat::run(boat_opts, boat_socket, hull, shutdown.clone()));
    // Over TCP through an endpoint that hangs up (fault `mavlink_closed_at_s`), else UDP.
    let drone_mavlink = match scenario.faults.mavlink_closed_at_s {
        Some(at) => {
            let endpoint = crate::vehicle::tcp::TcpEndpoint::bind(ap_addr).await?;
            let addr = endpoint.local_addr()?;
            tokio::spawn(endpoint.run(Some(at), shutdown.clone()));
            format!("tcpout:{addr}")
        }
        None => format!("udpout:{ap_addr}"),
    };
    let drone_opts = DroneOptions {
        mavlink: drone_mavlink,
        peer: boat_addr,
        autopilot: scenario.autopilot,
        config: config.clone(),
        key,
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
        signing,
        solver_faults: [
            (scenario.faults.solver_failure_s, SolverFault::Failure),
            (scenario.faults.solver_timeout_s, SolverFault::Timeout),
        ]
        .into_iter()
        .filter_map(|(w, f)| w.map(|w| (w, f)))
        .collect(),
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
    let drone = spawn_drone(options.clock, drone_opts, drone_socket, drone_stop)?;
    let flood = options
        .peer_flood_hz
        .map(|hz| Flood::start(drone_real, hz))
        .transpose()?;

    // Score from the truth while the drone daemon flies.
    let geometry = SafetyGeometry::new(&config);
    let mut max_violation: f64 = 0.0;
    let mut max_vertical: f64 = 0.0;
    let mut touchdown: Option<(f64, f64, f64)> = None;
    let mut contact: Option<f64> = None;
    let mut last_airborne_w: Option<f64> = None;
    let mut active_since: Option<f64> = None;
    let landed_height = config.safety.landed_height_m;
    let mut safe_mode_since: Option<f64> = None;
    let score = async {
        while truth_rx.changed().await.is_ok() {
            let t = *truth_rx.borrow_and_update();
            let deck = *deck_rx.borrow();
            if t.mode.holds(scenario.autopilot) || t.mode == FlightMode::Land {
                safe_mode_since.get_or_insert(t.t_s);
            } else {
                safe_mode_since = None;
            }
            if t.mode == FlightMode::Attitude && active_since.is_none() {
                active_since = Some(t.t_s);
            }
            if active_since.is_none() {
                continue;
            }
            if contact.is_none() {
                if t.drone.on_surface {
                    contact = last_airborne_w;
                } else {
                    last_airborne_w = Some(deck.deck_vel.z - t.drone.vel.z);
                }
            }
            if touchdown.is_some() {
                continue;
            }
            // Height and climb rate relative to the deck (which may heave).
            let h = deck.deck_ned.z - t.drone.pos.z;
            let w = deck.deck_vel.z - t.drone.vel.z;
            let d = (t.drone.pos.xy() - deck.deck_ned.xy()).norm();
            max_violation = max_violation.max(geometry.penetration(d, h));
            max_vertical = max_vertical.max(geometry.violation(d, h));
            if h <= landed_height {
                touchdown = Some((t.t_s, w, d));
            }
        }
    };
    let drone_result = tokio::select! {
        r = drone => r,
        _ = score => unreachable_score(),
    };
    let flood_datagrams_sent = flood.map_or(0, Flood::stop);
    let drone_report = drone_result?;
    // What the daemon sent last (a STATUSTEXT, a mode request) reaches the autopilot before
    // it stops.
    tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    let final_truth = *truth_rx.borrow();
    shutdown.cancel();
    let stats: StreamStats = ap.await??;
    let boat_report = boat.await??;
    let boat_autopilot = match rover {
        Some(task) => Some(task.await??),
        None => None,
    };
    relay.await?;
    let (rate, gap) = stats.rate_and_gap();
    let landed = touchdown.is_some_and(|(_, _, d)| d <= config.safety.dl_m);
    let summary = SitlSummary {
        algorithm: config.mpc.algorithm,
        autopilot: scenario.autopilot,
        horizon: config.horizon(),
        landed,
        landing_time_s: touchdown.zip(active_since).map(|((t, _, _), a)| t - a),
        max_safety_violation_m: max_violation,
        max_vertical_violation_m: max_vertical,
        touchdown_speed_mps: touchdown.map(|t| t.1),
        touchdown_distance_m: touchdown.map(|t| t.2),
        contact_speed_mps: contact,
        setpoints_sent: drone_report.setpoints_sent,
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
        autopilot_statustext: stats.statustext.clone(),
        spoofed_frames: stats.spoofed_frames,
        solver_failures: drone_report.solver_failures + boat_report.solver_failures,
        flood_datagrams_sent,
        final_phase: drone_report.phase,
        autopilot_final_mode: Some(final_truth.mode.name(scenario.autopilot).to_string()),
        safe_mode_after_stop_s: scenario
            .faults
            .daemon_stop_at_s
            .zip(safe_mode_since)
            .map(|(stop, safe)| (safe - stop).max(0.0)),
        boat_autopilot,
        flight_dir: flight_dir.clone(),
        real_autopilot: None,
        drone: drone_report,
        boat: boat_report,
    };
    summary.write_to_flight_dir()?;
    Ok(summary)
}

/// The two daemons' sockets, their link through a relay with the scenario's impairment, and
/// a fresh random key for it: what both SITL runners (built-in and real ArduPilot) set up.
pub(crate) struct DaemonLink {
    pub drone_socket: UdpSocket,
    pub boat_socket: UdpSocket,
    /// The drone daemon's own address (the flood's target).
    pub drone_real: SocketAddr,
    /// Where each daemon sends to reach the other (the relay's sockets).
    pub drone_addr: SocketAddr,
    pub boat_addr: SocketAddr,
    pub key: Key,
    pub relay: tokio::task::JoinHandle<()>,
}

impl DaemonLink {
    pub(crate) async fn start(
        scenario: &Scenario,
        shutdown: CancellationToken,
    ) -> anyhow::Result<Self> {
        let drone_socket = UdpSocket::bind("127.0.0.1:0").await?;
        let boat_socket = UdpSocket::bind("127.0.0.1:0").await?;
        let (drone_real, boat_real) = (drone_socket.local_addr()?, boat_socket.local_addr()?);
        // Each daemon talks to the relay, which forwards to the other with the scenario's
        // impairment; with none it forwards at once.
        let relay_for_boat = UdpSocket::bind("127.0.0.1:0").await?; // the boat sends here
        let relay_for_drone = UdpSocket::bind("127.0.0.1:0").await?; // the drone sends here
        let (drone_addr, boat_addr) = (relay_for_boat.local_addr()?, relay_for_drone.local_addr()?);
        let relay = tokio::spawn(relay(
            relay_for_boat,
            relay_for_drone,
            drone_real,
            boat_real,
            scenario.link.clone(),
            scenario.seed,
            shutdown,
        ));
        let mut key_bytes = [0u8; 32];
        rand::Rng::fill(&mut rand::rng(), &mut key_bytes[..]);
        Ok(Self {
            drone_socket,
            boat_socket,
            drone_real,
            drone_addr,
            boat_addr,
            key: Key::new(&key_bytes)?,
            relay,
        })
    }
}

/// A thread sending junk datagrams to one address at a fixed rate, in 1 ms bursts: a third
/// of them random bytes, a third well-formed boat handshake datagrams sealed with a wrong key
/// (each costs the receiver an HMAC under its handshake key), a third random datagrams of 1400 bytes (a full Ethernet frame).
struct Flood {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: std::thread::JoinHandle<u64>,
}

impl Flood {
    fn start(to: SocketAddr, rate_hz: f64) -> std::io::Result<Self> {
        use std::sync::atomic::{AtomicBool, Ordering};
        let socket = std::net::UdpSocket::bind("127.0.0.1:0")?;
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            use rand::{Rng, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0xf100d);
            let wrong = Key::new(b"not the link key, an attacker's").expect("long enough");
            let junk: Vec<Vec<u8>> = (0..64)
                .map(|i| match i % 3 {
                    0 => (0..rng.random_range(1..256))
                        .map(|_| rng.random())
                        .collect(),
                    1 => {
                        let body: Vec<u8> = (0..rng.random_range(8..200))
                            .map(|_| rng.random())
                            .collect();
                        rendezvous_core::link::wire::seal_raw(
                            &wrong,
                            rendezvous_core::link::wire::Role::Boat as u8,
                            rendezvous_core::link::wire::HANDSHAKE_SESSION,
                            i,
                            &body,
                        )
                    }
                    _ => (0..1400).map(|_| rng.random()).collect(),
                })
                .collect();
            let start = std::time::Instant::now();
            let mut sent: u64 = 0;
            while !flag.load(Ordering::Relaxed) {
                let due = (start.elapsed().as_secs_f64() * rate_hz) as u64;
                while sent < due {
                    let _ = socket.send_to(&junk[(sent % 64) as usize], to);
                    sent += 1;
                }
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
            sent
        });
        Ok(Self { stop, thread })
    }

    /// Stops the flood; the datagrams sent.
    fn stop(self) -> u64 {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.thread.join().unwrap_or(0)
    }
}

/// Forwards boat → drone (arriving on `from_boat`) and drone → boat (on `from_drone`), each
/// datagram delayed and possibly dropped.
async fn relay(
    from_boat: UdpSocket,
    from_drone: UdpSocket,
    drone: SocketAddr,
    boat: SocketAddr,
    link: LinkImpairment,
    seed: u64,
    shutdown: CancellationToken,
) {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let start = tokio::time::Instant::now();
    let (mut a, mut b) = (vec![0u8; 65_536], vec![0u8; 65_536]);
    let from_drone = std::sync::Arc::new(from_drone);
    let from_boat = std::sync::Arc::new(from_boat);
    loop {
        // Biased: on the simulated clock both sides can be ready at one instant, and the
        // order (hence each datagram's random draws) must not change from run to run.
        let (bytes, out, to) = tokio::select! {
            biased;
            _ = shutdown.cancelled() => return,
            r = from_boat.recv_from(&mut a) => match r {
                Ok((n, _)) => (a[..n].to_vec(), from_drone.clone(), drone),
                Err(_) => continue,
            },
            r = from_drone.recv_from(&mut b) => match r {
                Ok((n, _)) => (b[..n].to_vec(), from_boat.clone(), boat),
                Err(_) => continue,
            },
        };
        let t = start.elapsed().as_secs_f64();
        if link.outages_s.iter().any(|&[a, b]| t >= a && t < b) {
            continue;
        }
        if link.loss > 0.0 && rng.random::<f64>() < link.loss {
            continue;
        }
        let copies = if link.duplicate > 0.0 && rng.random::<f64>() < link.duplicate {
            2
        } else {
            1
        };
        for _ in 0..copies {
            let jitter = if link.jitter_ms > 0.0 {
                rng.random_range(0.0..link.jitter_ms)
            } else {
                0.0
            };
            let delay = std::time::Duration::from_secs_f64((link.delay_ms + jitter) / 1e3);
            // Sent from the socket the receiver knows as its peer, so replies come back here.
            if delay.is_zero() {
                let _ = out.send_to(&bytes, to).await;
            } else {
                let (out, bytes) = (out.clone(), bytes.clone());
                tokio::spawn(async move {
                    tokio::time::sleep(delay).await;
                    let _ = out.send_to(&bytes, to).await;
                });
            }
        }
    }
}

/// The simulated autopilot's set-up and the initial deck for a scenario.
pub fn autopilot_setup(config: &Config, scenario: &Scenario) -> (AutopilotSetup, Surface) {
    let heading = scenario.drone.heading_deg.to_radians();
    let start_ned = enu_to_ned([
        scenario.drone.position_m[0],
        scenario.drone.position_m[1],
        scenario.drone.height_m + scenario.deck_height_m,
    ]);
    let wind = enu_to_ned([
        scenario.wind.steady_mps[0],
        scenario.wind.steady_mps[1],
        0.0,
    ]);
    let mut params = autopilot::default_params(scenario.autopilot);
    params.extend(
        scenario
            .autopilot_params
            .iter()
            .map(|(k, v)| (k.clone(), *v)),
    );
    let setup = AutopilotSetup {
        autopilot: scenario.autopilot,
        system_id: 1,
        params: DroneParams {
            // ArduCopter's own fast velocity loop sits behind its shaping of the demand
            // (sitl::plant::ArducopterClimb); otherwise the thesis's first-order response.
            tau_w_s: match (scenario.autopilot, scenario.drone.climb_response) {
                (Autopilot::Ardupilot, ClimbResponse::Arducopter) => {
                    crate::vehicle::plant::ArducopterClimb::VELOCITY_LOOP_TAU_S
                }
                _ => config.uav.tau_w_s,
            },
            ..DroneParams::new(config)
        },
        start: DroneState::at_rest(Vector3::from(start_ned), yaw_ned_enu(heading)),
        start_mode: FlightMode::Hold,
        armed: true,
        thrust: autopilot::thrust_of(scenario.autopilot, &params, config.uav.g_mps2),
        wind_ned: Vector3::from(wind),
        gust_std_mps: scenario.wind.gust_std_mps,
        position_noise_m: scenario.noise.position_m,
        velocity_noise_mps: scenario.noise.velocity_mps,
        seed: scenario.seed,
        origin: SITL_ORIGIN,
        faults: scenario.faults.clone(),
        signing: None,
        arducopter_climb: scenario.autopilot == Autopilot::Ardupilot
            && scenario.drone.climb_response == ClimbResponse::Arducopter,
        autopilot_params: params,
        outputs: Vec::new(),
    };
    let boat = enu_to_ned([
        scenario.boat.position_m[0],
        scenario.boat.position_m[1],
        0.0,
    ]);
    let deck = Surface {
        deck_ned: Vector3::new(boat[0], boat[1], -scenario.deck_height_m),
        deck_vel: Vector3::zeros(),
        radius_m: scenario.deck_radius_m,
    };
    (setup, deck)
}

/// The built-in hull's start for a scenario (the boat daemon drives it).
pub fn hull_start(scenario: &Scenario) -> HullStart {
    HullStart {
        position_m: scenario.boat.position_m,
        velocity_mps: scenario.boat.velocity_mps,
        heading_enu_rad: scenario.boat.heading_deg.to_radians(),
        deck_height_m: scenario.deck_height_m,
        deck_radius_m: scenario.deck_radius_m,
        heave: scenario.boat.heave(),
        heave_measured: scenario.boat.heave_estimate,
    }
}

/// The simulated boat autopilot for a scenario with `boat.autopilot`: it starts where the
/// scenario puts the boat (shared frame), in its own frame whose origin is
/// `boat.origin_offset_m` from the drone autopilot's.
pub fn rover_setup(config: &Config, scenario: &Scenario) -> crate::vehicle::rover::RoverSetup {
    let [oe, on] = scenario.boat.origin_offset_m;
    let local = enu_to_ned([
        scenario.boat.position_m[0] - oe,
        scenario.boat.position_m[1] - on,
        0.0,
    ]);
    let vel = enu_to_ned([
        scenario.boat.velocity_mps[0],
        scenario.boat.velocity_mps[1],
        0.0,
    ]);
    crate::vehicle::rover::RoverSetup {
        system_id: 2,
        hull: crate::vehicle::plant::HullParams::new(config),
        start: crate::vehicle::plant::HullState {
            pos: Vector3::from(local),
            vel: Vector3::from(vel),
            heading: yaw_ned_enu(scenario.boat.heading_deg.to_radians()),
            heading_rate: 0.0,
        },
        armed: false,
        origin: SITL_ORIGIN.offset_by([oe, on, 0.0]),
        origin_in_drone_ned: Vector3::from(enu_to_ned([oe, on, 0.0])),
        deck_height_m: scenario.deck_height_m,
        deck_radius_m: scenario.deck_radius_m,
        velocity_tau_s: config.boat_autopilot.velocity_tau_s,
        pilot_hold_after_s: scenario.boat.pilot_hold_after_s,
        signing: None,
    }
}

fn unreachable_score() -> anyhow::Result<DroneReport> {
    // The truth channel only closes when the autopilot task ends, which needs `shutdown`.
    Err(anyhow::anyhow!(
        "the simulated autopilot stopped before the drone daemon"
    ))
}

/// Starts the drone daemon. On the simulated clock it is one more task on the shared
/// runtime (the paused clock needs every task on it). On the wall clock it gets its own
/// thread with its own single-threaded runtime, as it would be its own process on the
/// companion computer: the simulated autopilot, rover, boat daemon and relay then cannot
/// hold up its control steps by queueing on the same tokio workers (the OS still shares
/// the cores between them).
pub(crate) fn spawn_drone(
    clock: Clock,
    opts: DroneOptions,
    socket: UdpSocket,
    shutdown: CancellationToken,
) -> anyhow::Result<impl std::future::Future<Output = anyhow::Result<DroneReport>>> {
    let (tx, rx) = tokio::sync::oneshot::channel();
    match clock {
        Clock::Sim => {
            let task = tokio::spawn(drone::run(opts, socket, shutdown));
            tokio::spawn(async move {
                let _ =
                    tx.send(task.await.unwrap_or_else(|e| {
                        Err(anyhow::anyhow!("the drone daemon task failed: {e}"))
                    }));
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
                        .map_err(anyhow::Error::from)
                        .and_then(|rt| {
                            rt.block_on(async {
                                let socket = UdpSocket::from_std(socket)?;
                                drone::run(opts, socket, shutdown).await
                            })
                        });
                    let _ = tx.send(result);
                })?;
        }
    }
    Ok(async move {
        rx.await.unwrap_or_else(|_| {
            Err(anyhow::anyhow!(
                "the drone daemon thread ended without a report"
            ))
        })
    })
}
