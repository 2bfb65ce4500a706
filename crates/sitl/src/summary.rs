//! What a SITL flight reports (`rendezvous sitl --json`, `summary.json`): the landing scored
//! from the simulator's truth, the setpoint stream as the autopilot received it, and each
//! daemon's own report. Field names are a stable interface.

use serde::Serialize;

use rendezvous_core::config::Algorithm;
use rendezvous_core::mavlink::Autopilot;
use rendezvous_core::mavlink::signing::SigningStats;
use rendezvous_core::mission::record::SUMMARY;
use rendezvous_core::safety::{SAFE_VIOLATION_M, stream_ok};
use rendezvous_daemon::boat::BoatReport;
use rendezvous_daemon::drone::{DroneReport, Phase};

use crate::vehicle::autopilot::SetpointGap;
use crate::vehicle::rover::RoverStats;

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
    pub setpoint_gaps: Vec<SetpointGap>,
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
    pub autopilot_signing: Option<SigningStats>,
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
    pub boat_autopilot: Option<RoverStats>,
    /// The flight folder with the logs, if logging.
    pub flight_dir: Option<std::path::PathBuf>,
    /// With `[link] mavlink = "serial"` and the built-in autopilot: what the line carried.
    pub serial_line: Option<SerialLineStats>,
    /// What the link between the daemons carried each way, as the relay saw it (rates,
    /// losses, the radio's queue: `[link] bandwidth_kbps`).
    pub link_traffic: crate::link::LinkTraffic,
    /// With `--ardupilot --boat ship`, by ArduPilot's physics: how long [s] after touchdown
    /// the ship carried the copter (within dl of its centre, at its speed within 0.2 m/s;
    /// watched for 15 s), and the farthest [m] it was from the centre meanwhile (`null`
    /// otherwise).
    pub carried_by_ship_s: Option<f64>,
    pub distance_to_ship_m: Option<f64>,
    /// With `--ardupilot`: the real vehicles' side (`null` in the built-in SITL).
    pub real_autopilot: Option<RealAutopilot>,
    pub drone: DroneReport,
    pub boat: BoatReport,
}

/// What a serial line to the autopilot carried over the flight (the relay's counts, and the
/// autopilot UART's drops: `vehicle::serial`).
#[derive(Clone, Copy, Debug, Serialize)]
pub struct SerialLineStats {
    pub baud: u32,
    /// Bytes the line carried to the drone daemon (the autopilot's telemetry).
    pub to_drone_bytes: u64,
    /// Bytes the line carried to the autopilot (the daemon's setpoints and requests).
    pub to_autopilot_bytes: u64,
    /// Frames the autopilot's UART dropped for want of room in its transmit buffer: what it
    /// was asked to send beyond what the line carries.
    pub autopilot_dropped_frames: u64,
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
    /// The copter's height above its start (the ground, the deck) at the end, by the truth [m].
    pub final_height_m: Option<f64>,
    /// How many times the drone daemon was killed (fault `daemon_kill_at_m`).
    pub daemon_kills: u32,
    /// What flew as the boat.
    pub boat: BoatVehicle,
    /// From leaving the ground to the end of the daemon's take-off [s] (truth).
    pub takeoff_s: Option<f64>,
    /// Every STATUSTEXT the vehicles sent on the truth links.
    pub statustext: Vec<VehicleText>,
    /// The landing while the daemon commanded: from the end of its take-off until the
    /// vehicle first left the external mode (truth).
    pub commanded: CommandedScore,
    /// The vehicle's first mode change out of the external mode after the take-off, by the
    /// daemon's hand-over or the autopilot's own doing; none: it never left.
    pub released: Option<ReleaseReport>,
    /// The fastest descent at any contact with the ground, deck or not, whoever commanded
    /// [m/s] (a crash is far below the touchdown limit).
    pub hardest_contact_mps: Option<f64>,
    /// The scenario's `[[faults.inject]]` as they fired.
    pub injected: Vec<crate::injection::Injected>,
}

/// A real landing scored only while the daemon commanded.
#[derive(Clone, Debug, Default, Serialize)]
pub struct CommandedScore {
    pub landed: bool,
    pub max_safety_violation_m: f64,
    /// Climb rate the instant before the first contact [m/s].
    pub contact_speed_mps: Option<f64>,
    pub touchdown_distance_m: Option<f64>,
}

/// When and where the vehicle left the external mode, and what the daemon sent after.
#[derive(Clone, Debug, Serialize)]
pub struct ReleaseReport {
    /// From the end of the take-off [s] (truth).
    pub after_s: f64,
    /// The mode it went to, by the autopilot's own name.
    pub mode: String,
    /// SET_ATTITUDE_TARGETs the daemon sent after the truth link saw the mode change.
    pub setpoints_after: u64,
    /// The daemon's last setpoint, from the mode change [s] (negative: before it).
    pub last_setpoint_after_s: Option<f64>,
}

impl SitlSummary {
    /// The `sitl` verdict (exit status 0): landed on the deck, no entry into the unsafe region
    /// over `safety::SAFE_VIOLATION_M`, and a setpoint stream at the control rate 1/`ts_s`
    /// ± 1 Hz with no gap over 100 ms (`safety::stream_ok`).
    pub fn passes(&self, ts_s: f64) -> bool {
        self.landed
            && self.max_safety_violation_m <= SAFE_VIOLATION_M
            && stream_ok(self.setpoint_rate_hz, self.max_setpoint_gap_ms, ts_s)
    }

    /// Writes the summary into its flight folder (`summary.json`), if it has one.
    pub fn write_to_flight_dir(&self) -> Result<(), crate::SitlError> {
        if let Some(dir) = &self.flight_dir {
            let path = dir.join(SUMMARY);
            let json = serde_json::to_vec_pretty(self).map_err(std::io::Error::other)?;
            std::fs::write(&path, json)
                .map_err(|source| crate::SitlError::Summary { path, source })?;
        }
        Ok(())
    }
}

/// What flies as the boat.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BoatVehicle {
    /// The boat daemon's own simulated hull.
    #[default]
    Hull,
    /// The real ArduRover SITL, commanded by the boat daemon over MAVLink (`usv --mavlink`).
    Ardurover,
    /// ArduPilot's own ship (SIM_SHIP in the copter's SITL): a vessel that does not
    /// cooperate, tracked by the boat daemon from its MAVLink reports (`usv --vessel-sysid`).
    Ship,
}

impl std::str::FromStr for BoatVehicle {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "hull" => Ok(Self::Hull),
            "ardurover" => Ok(Self::Ardurover),
            "ship" => Ok(Self::Ship),
            other => Err(format!(
                "unknown boat `{other}` (expected hull, ardurover or ship)"
            )),
        }
    }
}

/// A vehicle's STATUSTEXT, named.
#[derive(Clone, Debug, Serialize)]
pub struct VehicleText {
    pub vehicle: Vehicle,
    #[serde(flatten)]
    pub text: StatusText,
}

/// Which real ArduPilot vehicle (`real::ardupilot`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Vehicle {
    Copter,
    Rover,
}

/// A STATUSTEXT the vehicle sent.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StatusText {
    /// [s since the truth link started]
    pub t_s: f64,
    pub severity: u8,
    pub text: String,
}
