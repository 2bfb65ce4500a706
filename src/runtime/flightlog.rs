//! Per-flight log folders and the decision logs.
//!
//! A flight folder (`--log-dir DIR`, default `logs/`) is `DIR/YYYYMMDD-HHMMSS-ROLE/` (UTC,
//! with `-2`, `-3`, … if taken) and holds, as each daemon runs:
//!
//! | file | written by | content |
//! |---|---|---|
//! | `drone.tlog` | drone daemon | every MAVLink frame to and from the autopilot |
//! | `drone.decisions.jsonl` | drone daemon | one [`DroneDecision`] per control step |
//! | `boat.tlog` | boat daemon with `--mavlink` | frames to and from the boat autopilot |
//! | `boat.decisions.jsonl` | boat daemon | one [`BoatDecision`] per control step |
//! | `summary.json` | `rendezvous sitl` | the run's summary, scored from the simulator's truth |
//!
//! Neither the link key nor any MAVLink signing secret is ever written. Files flush at
//! least once a second and rotate at [`crate::tlog::DEFAULT_ROTATE_BYTES`] (see
//! [`crate::tlog::LogFile`]). `rendezvous review FOLDER` reads them.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::control::uav::UavStep;
use crate::control::usv::UsvStep;
use crate::plan::PlanarState;
use crate::qp::SolveInfo;
use crate::tlog::{DEFAULT_ROTATE_BYTES, TlogWriter};

pub const DRONE_TLOG: &str = "drone.tlog";
pub const BOAT_TLOG: &str = "boat.tlog";
pub const DRONE_DECISIONS: &str = "drone.decisions.jsonl";
pub const BOAT_DECISIONS: &str = "boat.decisions.jsonl";
pub const SUMMARY: &str = "summary.json";

/// Creates a fresh flight folder under `root` for `role` (`drone`, `boat`, `sitl`).
pub fn create_flight_dir(root: &Path, role: &str) -> std::io::Result<PathBuf> {
    std::fs::create_dir_all(root)?;
    let stamp = utc_stamp(crate::tlog::unix_now_us() / 1_000_000);
    for n in 1..1000 {
        let name = if n == 1 {
            format!("{stamp}-{role}")
        } else {
            format!("{stamp}-{role}-{n}")
        };
        let dir = root.join(name);
        match std::fs::create_dir(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e),
        }
    }
    Err(std::io::Error::other(format!(
        "no free flight folder name under {}",
        root.display()
    )))
}

/// `YYYYMMDD-HHMMSS` of a Unix time in UTC (civil-from-days, proleptic Gregorian).
pub fn utc_stamp(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let secs = unix_s % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}{month:02}{day:02}-{:02}{:02}{:02}",
        secs / 3600,
        secs / 60 % 60,
        secs % 60
    )
}

/// Opens the `.tlog` `name` in `dir`, if logging.
pub fn open_tlog(dir: Option<&Path>, name: &str) -> std::io::Result<Option<TlogWriter>> {
    dir.map(|d| TlogWriter::create(&d.join(name))).transpose()
}

/// A JSON-lines log: one serialised record a line, written on its own thread
/// ([`crate::logsink`]): the control loop serialises and hands over, nothing more.
#[derive(Debug)]
pub struct JsonLog {
    sink: crate::logsink::LogSink,
    handle: crate::logsink::LogHandle,
}

impl JsonLog {
    /// Opens `name` in `dir`, if logging.
    pub fn open(dir: Option<&Path>, name: &str) -> std::io::Result<Option<Self>> {
        dir.map(|d| {
            crate::logsink::LogSink::create(&d.join(name), DEFAULT_ROTATE_BYTES).map(|sink| {
                let handle = sink.handle();
                Self { sink, handle }
            })
        })
        .transpose()
    }

    pub fn write<T: Serialize>(&mut self, record: &T) {
        match serde_json::to_vec(record) {
            Ok(mut line) => {
                line.push(b'\n');
                self.handle.write(line);
            }
            Err(e) => tracing::warn!(error = %e, "decision record not serialisable"),
        }
    }

    /// Asks the writer to flush (it also does every second on its own).
    pub fn flush(&mut self) {
        self.handle.flush();
    }

    /// Flushes and stops the writer: what it wrote and dropped.
    pub fn close(self) -> crate::logsink::LogStats {
        self.sink.close()
    }
}

/// The drone's own state as the controller saw it (ENU, heights above the deck).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DroneState {
    pub px: f64,
    pub py: f64,
    pub vx: f64,
    pub vy: f64,
    pub h: f64,
    pub w: f64,
}

/// The setpoint sent to the autopilot.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Setpoint {
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub heading_enu_rad: f64,
    /// As sent: a climb-rate stick (ArduPilot) or normalised thrust (PX4), in [0, 1].
    pub thrust: f32,
    pub tilt_limited: bool,
}

/// One drone control step. Field names are a stable interface (`rendezvous review`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DroneDecision {
    pub k: u64,
    /// Time since the daemon started [s], on its clock.
    pub t_s: f64,
    /// Mission phase (`streaming`, `active`, `handover`, …).
    pub phase: String,
    /// Controller mode (`planned`, `tracking`, `fallback`, `hover`, `waiting_for_peer`), or
    /// `telemetry_stale` when the step sent nothing, or `autopilot_land` in the hand-over
    /// (the autopilot's LAND flies; no setpoint).
    pub mode: String,
    /// The descent guard raised the climb command.
    pub guarded: bool,
    /// Boat data older than the lost-link limit: climbing to hs and holding.
    pub peer_lost: bool,
    pub own: Option<DroneState>,
    /// The boat's state at this step as the drone believes it.
    pub boat: Option<PlanarState>,
    /// Age [steps] of the boat data used.
    pub peer_age_steps: Option<usize>,
    pub plan_index: Option<usize>,
    pub horizontal: Option<SolveInfo>,
    pub vertical: Option<SolveInfo>,
    pub failure: Option<String>,
    /// Virtual inputs: ax, ay [m/s²] and the climb command w_des [m/s].
    pub command: Option<[f64; 3]>,
    pub setpoint: Option<Setpoint>,
    /// Horizontal distance to the boat [m].
    pub distance_m: Option<f64>,
    /// Height above the unsafe region at this distance [m]: h − h_min(d); negative inside.
    pub safety_margin_m: Option<f64>,
    /// Stages of the followed plan inside the landing zone (b = 1).
    pub stages_in_zone: usize,
    /// Wall time of the whole control step [ms].
    pub step_ms: f64,
    /// The deck's height above its mean [m] and its rate [m/s] at this step, predicted
    /// from the boat's heave estimate; `null` before any estimate.
    #[serde(default)]
    pub deck_z_m: Option<f64>,
    #[serde(default)]
    pub deck_vz_mps: Option<f64>,
}

impl DroneDecision {
    /// Fills the controller's part of the record from `step`.
    pub fn with_step(mut self, step: &UavStep) -> Self {
        let r = &step.report;
        self.mode = r.mode.name().to_string();
        self.guarded = r.guarded;
        self.peer_lost = r.peer_lost;
        self.boat = r.boat_estimate;
        self.peer_age_steps = r.peer_age_steps;
        self.plan_index = r.plan_index;
        self.horizontal = r.horizontal;
        self.vertical = r.vertical;
        self.failure = r.failure.clone();
        self.stages_in_zone = r.stages_in_zone;
        self.command = Some([step.command.ax, step.command.ay, step.command.w_des]);
        self
    }
}

/// One boat control step. Field names are a stable interface (`rendezvous review`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BoatDecision {
    pub k: u64,
    pub t_s: f64,
    pub mode: String,
    pub own: PlanarState,
    pub peer_age_steps: Option<usize>,
    pub solve: Option<SolveInfo>,
    pub failure: Option<String>,
    /// Acceleration command [m/s², ENU].
    pub command: [f64; 2],
    /// Velocity setpoint sent to a boat autopilot [m/s, ENU] (with `--mavlink`).
    pub velocity_setpoint: Option<[f64; 2]>,
    pub step_ms: f64,
}

impl BoatDecision {
    pub fn of(t_s: f64, own: PlanarState, step: &UsvStep, step_ms: f64) -> Self {
        let r = &step.report;
        Self {
            k: r.k,
            t_s,
            mode: r.mode.name().to_string(),
            own,
            peer_age_steps: r.peer_age_steps,
            solve: r.info,
            failure: r.failure.clone(),
            command: step.command,
            velocity_setpoint: None,
            step_ms,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::utc_stamp;

    #[test]
    fn utc_stamps() {
        assert_eq!(utc_stamp(0), "19700101-000000");
        assert_eq!(utc_stamp(951_782_400), "20000229-000000");
        assert_eq!(utc_stamp(1_797_000_000), "20261211-144000");
    }
}
