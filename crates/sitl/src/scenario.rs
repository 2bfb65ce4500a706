//! A SITL scenario file (`sitl/*.toml`): where the vehicles start, the wind and noise, the
//! link between the daemons, and the faults to inject. Frames: ENU, heights above the deck.
//! Every value is checked when the file is read, and a bad one is named by its key.

use std::path::Path;

use rendezvous_core::config::ConfigError;
use rendezvous_core::heave::Heave;
use rendezvous_core::mavlink::{Autopilot, GeoOrigin};
use serde::{Deserialize, Serialize};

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
    pub faults: AutopilotFaults,
    /// The simulated autopilot's parameters that differ from its own defaults
    /// (`vehicle::autopilot::default_params`), e.g. `GUID_OPTIONS = 8`.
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
    /// Not the boat link's: how the drone daemon reaches its autopilot. `udp` (the default)
    /// or `serial`: a line at `mavlink_baud` through ptys and a relay that paces it
    /// (`real::serial`; the real ArduCopter on its SERIAL2).
    pub mavlink: MavlinkTransport,
    /// With `mavlink = "serial"`: the line's baud rate [default 921600].
    pub mavlink_baud: Option<u32>,
    /// A radio between the daemons (`sitl::link`, docs/wire.md "Over a radio"): its air
    /// rate [kbit/s]; absent, the link is as fast as the loopback.
    pub bandwidth_kbps: Option<f64>,
    /// The radio's largest frame [bytes]: a longer datagram goes as several frames, each
    /// lost with `loss`, and is lost with any of them [default: one frame per datagram].
    pub mtu_bytes: Option<usize>,
    /// Framing the radio adds to every frame [bytes] (preamble, header, CRC).
    pub frame_overhead_bytes: usize,
    /// Both directions share one channel (a SiK-class radio): a datagram waits for the
    /// other way's too.
    pub half_duplex: bool,
    /// The radio's transmit buffer [bytes, each way]: a datagram that does not fit is
    /// dropped [default 4096].
    pub queue_bytes: Option<usize>,
}

/// How the drone daemon reaches its autopilot in a SITL flight.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MavlinkTransport {
    #[default]
    Udp,
    Serial,
}

/// ArduPilot's SERIALn_BAUD codes for the rates it takes (a code is the rate in thousands,
/// rounded down, but for the few it names otherwise).
pub const SERIAL_BAUDS: [(u32, u32); 8] = [
    (9_600, 9),
    (19_200, 19),
    (38_400, 38),
    (57_600, 57),
    (115_200, 115),
    (230_400, 230),
    (460_800, 460),
    (921_600, 921),
];

impl LinkImpairment {
    /// The serial line's baud rate (default 921600).
    pub fn baud(&self) -> u32 {
        self.mavlink_baud.unwrap_or(921_600)
    }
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
    /// PSC_JERK_Z behind a fast velocity loop (`vehicle::plant::ArducopterClimb`, checked against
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
    /// false: a vessel that does not cooperate (built-in hull only). It keeps its speed and
    /// course (`velocity_mps`) and turns at `turn_rate_deg_s` (counter-clockwise) whatever
    /// the boat daemon says, and reports its position and velocity at `report_hz` with the
    /// noise given; both daemons then run with `usv.cooperative = false`.
    #[serde(default = "default_true")]
    pub cooperative: bool,
    #[serde(default)]
    pub turn_rate_deg_s: f64,
    #[serde(default = "default_report_hz")]
    pub report_hz: f64,
    #[serde(default = "default_report_noise")]
    pub report_position_noise_m: f64,
    #[serde(default = "default_report_noise")]
    pub report_velocity_noise_mps: f64,
}

fn default_report_hz() -> f64 {
    5.0
}

fn default_report_noise() -> f64 {
    0.05
}

/// A vessel's own motion and reports: it holds its speed and turns at a constant rate
/// whatever it is told, and reports its position and velocity at its own rate with noise.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VesselMotion {
    /// Counter-clockwise, seen from above [rad/s].
    pub turn_rps: f64,
    pub report_hz: f64,
    pub position_noise_m: f64,
    pub velocity_noise_mps: f64,
    /// Seed of the reports' noise.
    pub seed: u64,
}

impl VesselMotion {
    /// What the vessel reports of its true `state` at `t_s`: the state with its noise, each a
    /// standard normal draw of `normal` scaled (position east, north, then velocity east,
    /// north).
    pub fn report(
        &self,
        mut normal: impl FnMut() -> f64,
        t_s: f64,
        state: &rendezvous_core::plan::PlanarState,
    ) -> rendezvous_core::vessel::VesselReport {
        let (p, v) = (self.position_noise_m, self.velocity_noise_mps);
        let mut n = |sigma: f64| sigma * normal();
        rendezvous_core::vessel::VesselReport {
            t_s,
            state: rendezvous_core::plan::PlanarState::new(
                state.px + n(p),
                state.py + n(p),
                state.vx + n(v),
                state.vy + n(v),
            ),
        }
    }
}

/// A vessel in either the scenario (`boat.cooperative = false`) or the configuration
/// (`usv.cooperative = false`) is a vessel in both: the daemons track it, the hull keeps its
/// course.
pub fn agree_on_vessel(config: &mut rendezvous_core::config::Config, scenario: &mut Scenario) {
    let vessel = !(config.usv.cooperative && scenario.boat.cooperative);
    config.usv.cooperative = !vessel;
    scenario.boat.cooperative = !vessel;
}

fn default_true() -> bool {
    true
}

fn default_heave_period_s() -> f64 {
    8.0
}

impl BoatStart {
    /// The deck's heave, `None` for a flat deck.
    pub fn heave(&self) -> Option<Heave> {
        (self.heave_amplitude_m > 0.0).then_some(Heave {
            amplitude_m: self.heave_amplitude_m,
            period_s: self.heave_period_s,
            phase_rad: self.heave_phase_rad,
        })
    }

    /// The vessel's motion, `None` for a boat that cooperates.
    pub fn vessel(&self, seed: u64) -> Option<VesselMotion> {
        (!self.cooperative).then_some(VesselMotion {
            turn_rps: self.turn_rate_deg_s.to_radians(),
            report_hz: self.report_hz,
            position_noise_m: self.report_position_noise_m,
            velocity_noise_mps: self.report_velocity_noise_mps,
            seed: seed ^ 0x7e55e1,
        })
    }
}

/// The drone autopilot's frame origin in every SITL flight (a lake near KTH, Stockholm).
pub const SITL_ORIGIN: GeoOrigin = GeoOrigin {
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

/// Faults the simulated autopilot can inject, each at a time [s] since it started (scenario
/// table `[faults]`). Every field is optional.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AutopilotFaults {
    /// No LOCAL_POSITION_NED or ATTITUDE in [from, to) (heartbeats go on).
    pub telemetry_stall_s: Option<[f64; 2]>,
    /// Telemetry no faster than this, whatever SET_MESSAGE_INTERVAL asked [Hz].
    pub telemetry_rate_hz: Option<f64>,
    /// The pilot switches to position hold at this time.
    pub pilot_hold_at_s: Option<f64>,
    /// LOCAL_POSITION_NED and ATTITUDE carry NaN in [from, to).
    pub nan_telemetry_s: Option<[f64; 2]>,
    /// LOCAL_POSITION_NED claims a position 10 km away in [from, to).
    pub absurd_telemetry_s: Option<[f64; 2]>,
    /// The autopilot's MAVLink side restarts at this time: sequence numbers and
    /// time_boot_ms start again from 0 and the message intervals fall back to their
    /// defaults (the vehicle flies on in its mode).
    pub reboot_at_s: Option<f64>,
    /// An intruder on the link in [from, to): beside each LOCAL_POSITION_NED, an unsigned
    /// one 3 m further north, from the same system and component. Only signing (scenario
    /// `mavlink_signing = true`) tells the two apart.
    pub spoofed_position_s: Option<[f64; 2]>,
    /// A second vehicle on the link in [from, to): system `vehicle::autopilot::SECOND_VEHICLE_SYSTEM_ID`, an
    /// ArduCopter/PX4 quadrotor of the same profile, disarmed in its position hold, sends
    /// HEARTBEAT, LOCAL_POSITION_NED (10 m east of the drone) and ATTITUDE beside the
    /// autopilot's own, as on a shared router. Only the daemon's vehicle lock tells them
    /// apart.
    pub second_vehicle_s: Option<[f64; 2]>,
    /// Not the autopilot's: every solve of the drone daemon fails in [from, to) (as
    /// MaxIterations), as a solver bug or a corrupt problem would.
    pub solver_failure_s: Option<[f64; 2]>,
    /// Not the autopilot's: every solve of the drone daemon runs out of time in [from, to)
    /// (as MaxTime), as on an overloaded computer.
    pub solver_timeout_s: Option<[f64; 2]>,
    /// Not the autopilot's: the drone daemon's first solve in [from, to) hangs until `to`
    /// (wall time: the thread blocks), stalling its control loop as a solver stuck in a loop
    /// would; systemd's watchdog is what notices (`rendezvous_daemon::notify`).
    pub solver_hang_s: Option<[f64; 2]>,
    /// Not the autopilot's: the drone daemon is told to stop at this time, as by SIGTERM or
    /// Ctrl-C (its exit hand-over is what is under test).
    pub daemon_stop_at_s: Option<f64>,
    /// Not the autopilot's: the boat daemon restarts its link and controller at this time,
    /// as after a restart of the boat's companion computer (a new link session, a fresh
    /// controller; the simulated hull keeps its state). The drone must see a new session and
    /// count the interval as a lost link.
    pub boat_restart_at_s: Option<f64>,
    /// Not the autopilot's (real autopilots only): the drone daemon is killed, as by
    /// SIGKILL (no hand-over, its sockets gone), when it descends through this height above
    /// the deck after its take-off [m].
    pub daemon_kill_at_m: Option<f64>,
    /// With `daemon_kill_at_m`: a new drone daemon with the same options starts this long
    /// after each kill [s] (as systemd's `RestartSec`), its state record (`state::Guard`)
    /// counting the starts; none: the vehicle is left to its own failsafe.
    pub daemon_restart_after_s: Option<f64>,
    /// With a restart: how many times the daemon is killed in the landing (default 1); each
    /// kill after the first comes 2 s after the restart before it.
    pub daemon_kills: Option<u32>,
    /// The daemon reaches the autopilot over TCP (a SITL/router endpoint, `vehicle::tcp`) and
    /// the endpoint hangs up at this time, taking the next connection as the first.
    pub mavlink_closed_at_s: Option<f64>,
    /// Real autopilots only: faults injected into the simulator mid-landing
    /// (`[[faults.inject]]`, [`crate::injection`]).
    pub inject: Vec<crate::injection::Injection>,
    /// Real autopilots only: the outcomes this scenario may end in as a fault row (`bench
    /// faults --ardupilot` / `--px4`), e.g. `["autopilot_took_over"]`; a row ending in any
    /// other is not as expected. Empty: any safe outcome.
    pub expect: Vec<crate::injection::RealOutcome>,
}

impl Scenario {
    /// Parses a scenario file's text; `origin` names it in errors. Every value is checked,
    /// and the first bad one is named with its key.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let table: toml::Table = toml::from_str(text).map_err(|e| ConfigError::Syntax {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        let s: Scenario = rendezvous_core::config::from_table(table, origin)?;
        s.check_start()?;
        s.check_boat()?;
        s.link.check()?;
        s.faults.check()?;
        Ok(s)
    }

    /// Reads a scenario file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = rendezvous_daemon::files::read_text(path)?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// The built-in scenario (`sitl/thesis.toml`).
    pub fn thesis() -> Self {
        // Invariant: the shipped scenario parses (checked by the tests).
        Self::from_toml_str(THESIS_SCENARIO, "built-in scenario")
            .expect("built-in scenario is valid")
    }

    /// The timeout, the deck, the drone's start, the wind and the noise.
    fn check_start(&self) -> Result<(), ConfigError> {
        if !(self.timeout_s.is_finite() && self.timeout_s > 0.0) {
            return Err(bad("timeout_s", self.timeout_s, "must be greater than 0"));
        }
        let mut finite: Vec<(String, f64)> =
            vec![("drone.heading_deg".into(), self.drone.heading_deg)];
        for (key, v) in [
            ("drone.position_m", self.drone.position_m),
            ("wind.steady_mps", self.wind.steady_mps),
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
        for (key, v) in [
            ("deck_radius_m", self.deck_radius_m),
            ("drone.height_m", self.drone.height_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(key, v, "must be greater than 0"));
            }
        }
        for (k, v) in [
            ("deck_height_m", self.deck_height_m),
            ("wind.gust_std_mps", self.wind.gust_std_mps),
            ("noise.position_m", self.noise.position_m),
            ("noise.velocity_mps", self.noise.velocity_mps),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(k, v, "must be a finite number, not negative"));
            }
        }
        Ok(())
    }

    /// The boat's start, its heave and its pilot.
    fn check_boat(&self) -> Result<(), ConfigError> {
        let b = &self.boat;
        let mut finite: Vec<(String, f64)> = vec![("boat.heading_deg".into(), b.heading_deg)];
        for (key, v) in [
            ("boat.position_m", b.position_m),
            ("boat.velocity_mps", b.velocity_mps),
            ("boat.origin_offset_m", b.origin_offset_m),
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
        let heave = Heave {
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
        if b.autopilot && !b.cooperative {
            return Err(ConfigError::Invalid {
                key: "boat.cooperative".into(),
                value: "false".into(),
                reason: "a vessel is the built-in hull (boat.autopilot = false) or ArduPilot's ship (sitl --ardupilot --boat ship)".into(),
            });
        }
        let max_turn = rendezvous_core::vessel::MAX_TURN_RPS.to_degrees();
        if !(b.turn_rate_deg_s.is_finite() && b.turn_rate_deg_s.abs() <= max_turn) {
            return Err(bad(
                "boat.turn_rate_deg_s",
                b.turn_rate_deg_s,
                &format!(
                    "must be within ±{max_turn:.1} °/s, the fastest turn the vessel tracker estimates"
                ),
            ));
        }
        if !(b.report_hz.is_finite() && b.report_hz > 0.0) {
            return Err(bad("boat.report_hz", b.report_hz, "must be greater than 0"));
        }
        for (key, v) in [
            ("boat.report_position_noise_m", b.report_position_noise_m),
            (
                "boat.report_velocity_noise_mps",
                b.report_velocity_noise_mps,
            ),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(key, v, "must be a finite number >= 0"));
            }
        }
        Ok(())
    }
}

impl LinkImpairment {
    fn check(&self) -> Result<(), ConfigError> {
        if !(self.delay_ms.is_finite() && (0.0..=10_000.0).contains(&self.delay_ms)) {
            return Err(bad("link.delay_ms", self.delay_ms, "must be in [0, 10000]"));
        }
        if !(0.0..1.0).contains(&self.loss) {
            return Err(bad("link.loss", self.loss, "must be in [0, 1)"));
        }
        if let Some(v) = self.bandwidth_kbps
            && !(v.is_finite() && (1.0..=1e6).contains(&v))
        {
            return Err(bad("link.bandwidth_kbps", v, "must be in [1, 1000000]"));
        }
        if let Some(v) = self.mtu_bytes
            && !(16..=65_535).contains(&v)
        {
            return Err(bad("link.mtu_bytes", v as f64, "must be in [16, 65535]"));
        }
        if self.frame_overhead_bytes > 1024 {
            return Err(bad(
                "link.frame_overhead_bytes",
                self.frame_overhead_bytes as f64,
                "must be at most 1024",
            ));
        }
        if let Some(v) = self.queue_bytes
            && !(64..=1 << 24).contains(&v)
        {
            return Err(bad(
                "link.queue_bytes",
                v as f64,
                "must be in [64, 16777216]",
            ));
        }
        if self.bandwidth_kbps.is_none()
            && (self.mtu_bytes.is_some() || self.half_duplex || self.queue_bytes.is_some())
        {
            return Err(ConfigError::Invalid {
                key: "link.bandwidth_kbps".into(),
                value: "absent".into(),
                reason: "must be set for mtu_bytes, half_duplex or queue_bytes (the radio model)"
                    .into(),
            });
        }
        if !(0.0..1.0).contains(&self.duplicate) {
            return Err(bad("link.duplicate", self.duplicate, "must be in [0, 1)"));
        }
        if !(self.jitter_ms.is_finite() && (0.0..=10_000.0).contains(&self.jitter_ms)) {
            return Err(bad(
                "link.jitter_ms",
                self.jitter_ms,
                "must be in [0, 10000]",
            ));
        }
        for &[from, to] in &self.outages_s {
            if !(from.is_finite() && from >= 0.0 && to > from) {
                return Err(bad(
                    "link.outages_s",
                    from,
                    "each window must be [from, to) with 0 <= from < to",
                ));
            }
        }
        if let Some(baud) = self.mavlink_baud {
            if self.mavlink != MavlinkTransport::Serial {
                return Err(bad(
                    "link.mavlink_baud",
                    f64::from(baud),
                    "is for mavlink = \"serial\"",
                ));
            }
            if !SERIAL_BAUDS.iter().any(|(b, _)| *b == baud) {
                return Err(bad(
                    "link.mavlink_baud",
                    f64::from(baud),
                    "must be one of 9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600",
                ));
            }
        }
        Ok(())
    }
}

impl AutopilotFaults {
    fn check(&self) -> Result<(), ConfigError> {
        let f = self;
        for (k, w) in [
            ("faults.telemetry_stall_s", f.telemetry_stall_s),
            ("faults.nan_telemetry_s", f.nan_telemetry_s),
            ("faults.absurd_telemetry_s", f.absurd_telemetry_s),
            ("faults.spoofed_position_s", f.spoofed_position_s),
            ("faults.second_vehicle_s", f.second_vehicle_s),
            ("faults.solver_failure_s", f.solver_failure_s),
            ("faults.solver_timeout_s", f.solver_timeout_s),
            ("faults.solver_hang_s", f.solver_hang_s),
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
            ("faults.daemon_restart_after_s", f.daemon_restart_after_s),
        ] {
            if let Some(v) = v
                && !(v.is_finite() && v >= 0.0)
            {
                return Err(bad(k, v, "must be a time >= 0"));
            }
        }
        if let Some(h) = f.daemon_kill_at_m
            && !(h.is_finite() && h > 0.0)
        {
            return Err(bad("faults.daemon_kill_at_m", h, "must be a height > 0"));
        }
        if let Some(k) = f.daemon_kills
            && !(1..=5).contains(&k)
        {
            return Err(bad("faults.daemon_kills", f64::from(k), "must be 1 to 5"));
        }
        for (i, injection) in f.inject.iter().enumerate() {
            injection.check(&format!("faults.inject[{i}]"))?;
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
        Ok(())
    }
}

/// A bad value, named by its key.
fn bad(key: &str, v: f64, reason: &str) -> ConfigError {
    ConfigError::Invalid {
        key: key.into(),
        value: v.to_string(),
        reason: reason.into(),
    }
}
