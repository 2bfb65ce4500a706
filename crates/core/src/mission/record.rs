//! The decision records: one per control step of each daemon, as the flight log keeps them
//! (`drone.decisions.jsonl`, `boat.decisions.jsonl`). The missions build them; the daemons
//! write them; `rendezvous review` reads them. Field names are a stable interface.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::control::boat::UsvStep;
use crate::control::drone::UavStep;
use crate::plan::PlanarState;
use crate::qp::SolveInfo;

/// The files of a flight folder (`DIR/YYYYMMDD-HHMMSS-ROLE/`): what each daemon writes and
/// `rendezvous review` reads.
pub const DRONE_TLOG: &str = "drone.tlog";
pub const BOAT_TLOG: &str = "boat.tlog";
pub const DRONE_DECISIONS: &str = "drone.decisions.jsonl";
pub const BOAT_DECISIONS: &str = "boat.decisions.jsonl";
/// `rendezvous sitl`'s summary, scored from the simulator's truth.
pub const SUMMARY: &str = "summary.json";

/// The previous part of a rotated log at `path`: `a/b.tlog` → `a/b.1.tlog`.
pub fn previous_part(path: &Path) -> PathBuf {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned());
    let ext = path.extension().map(|s| s.to_string_lossy().into_owned());
    let name = match (stem, ext) {
        (Some(s), Some(e)) => format!("{s}.1.{e}"),
        (Some(s), None) => format!("{s}.1"),
        _ => "log.1".to_string(),
    };
    path.with_file_name(name)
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
    /// The bias [m/s, east, north] taken out of the autopilot's horizontal velocity: what it
    /// reported less what its position did (`mission::velocity`); `own` is corrected.
    #[serde(default)]
    pub velocity_bias_mps: Option<[f64; 2]>,
    /// The climb rate's unexplained downward part [m/s] (`control::gusts`; `null` until its
    /// window is full), and whether the drone is waiting over the deck for a lull
    /// (`mission::lull`).
    #[serde(default)]
    pub climb_disturbance_mps: Option<f64>,
    #[serde(default)]
    pub awaiting_lull: bool,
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
