//! `rendezvous review`: what a flight's logs say, in numbers, pictures and one verdict.
//!
//! Input is a `.tlog` (ours, or one written by pymavlink, MAVProxy or an autopilot) or a
//! flight folder (see [`rendezvous_core::mission::record`]). Everything is read leniently: a
//! truncated, garbage-filled or empty file gives partial results and a note in `problems`,
//! never a panic. The figures:
//!
//! - the setpoint stream (SET_ATTITUDE_TARGET): count, rate, inter-arrival p50/p99, longest
//!   gap, type_mask consistency, quaternion norm error, tilt and thrust ranges, time at
//!   saturation;
//! - telemetry from the autopilot: rate and longest gap per message, mode changes, arming,
//!   landed-state transitions;
//! - with a decision log: landing time, touchdown speed and distance, smallest safety
//!   margin, failsafe episodes, step and solve time percentiles, solver failures, peer plan
//!   age; with the SITL's `summary.json`, the simulator's true safety violation too.
//!
//! The verdict: `landed_safely`, `landed_with_violations` or `not_landed`. Safety is judged
//! from the simulator's truth when there is a `summary.json`, else from the decision log
//! (the drone's own estimate of the boat); a `.tlog` alone cannot show safety
//! (`safety_checked: false`) and is judged on the landed state and the stream alone.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use mavlink::Message;
use mavlink::dialects::ardupilotmega::{MavAutopilot, MavLandedState, MavMessage, MavModeFlag};
use serde::Serialize;
use thiserror::Error;

use crate::tlog::{TlogRead, TlogRecord, read_tlog_file};
use rendezvous_core::config::Config;
use rendezvous_core::mavlink::{Autopilot, Mode, ONBOARD_COMPUTER_COMPONENT};
use rendezvous_core::mission::record::{
    BOAT_DECISIONS, BoatDecision, DRONE_DECISIONS, DRONE_TLOG, DroneDecision, SUMMARY,
};
use rendezvous_core::safety::SafetyGeometry;

pub use rendezvous_core::safety::{MAX_SAFE_GAP_MS, SAFE_VIOLATION_M};

/// Why a review could not start at all (anything less gives partial results).
#[derive(Debug, Error)]
pub enum ReviewError {
    #[error("{path}: no such file or folder")]
    Missing { path: String },
    #[error("{path}: no .tlog and no decision log in this folder")]
    Empty { path: String },
    #[error("cannot read {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
}

/// What was read from disk.
#[derive(Debug, Default)]
pub struct FlightLogs {
    pub tlog_path: Option<PathBuf>,
    pub tlog: Option<TlogRead>,
    pub drone: Vec<DroneDecision>,
    pub boat: Vec<BoatDecision>,
    pub summary: Option<serde_json::Value>,
    pub problems: Vec<String>,
}

/// Reads a `.tlog` or a flight folder.
pub fn load(path: &Path) -> Result<FlightLogs, ReviewError> {
    let name = path.display().to_string();
    if !path.exists() {
        return Err(ReviewError::Missing { path: name });
    }
    let mut logs = FlightLogs::default();
    let tlog_path = if path.is_dir() {
        let drone = path.join(DRONE_TLOG);
        if drone.exists() {
            Some(drone)
        } else {
            first_with_extension(path, "tlog")
        }
    } else {
        Some(path.to_path_buf())
    };
    if let Some(p) = &tlog_path {
        let read = read_tlog_file(p).map_err(|source| ReviewError::Io {
            path: p.display().to_string(),
            source,
        })?;
        note_tlog_problems(&read, p, &mut logs.problems);
        logs.tlog = Some(read);
        logs.tlog_path = tlog_path.clone();
    }
    if path.is_dir() {
        logs.drone = read_jsonl(&path.join(DRONE_DECISIONS), &mut logs.problems);
        logs.boat = read_jsonl(&path.join(BOAT_DECISIONS), &mut logs.problems);
        let summary = path.join(SUMMARY);
        if summary.exists() {
            match std::fs::read(&summary)
                .map_err(|e| e.to_string())
                .and_then(|b| serde_json::from_slice(&b).map_err(|e| e.to_string()))
            {
                Ok(v) => logs.summary = Some(v),
                Err(e) => logs.problems.push(format!("{}: {e}", summary.display())),
            }
        }
        if logs.tlog.is_none() && logs.drone.is_empty() && logs.boat.is_empty() {
            return Err(ReviewError::Empty { path: name });
        }
    }
    Ok(logs)
}

fn first_with_extension(dir: &Path, ext: &str) -> Option<PathBuf> {
    let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == ext))
        .filter(|p| !p.to_string_lossy().ends_with(&format!(".1.{ext}")))
        .collect();
    found.sort();
    found.into_iter().next()
}

fn note_tlog_problems(read: &TlogRead, path: &Path, problems: &mut Vec<String>) {
    let p = path.display();
    if read.total_bytes == 0 {
        problems.push(format!("{p}: empty file"));
    }
    if read.skipped_bytes > 0 {
        problems.push(format!(
            "{p}: {} bytes that are no valid record were skipped ({} places)",
            read.skipped_bytes, read.resyncs
        ));
    }
    if read.truncated_tail {
        problems.push(format!("{p}: the file ends inside a record (truncated)"));
    }
    if read.undecodable > 0 {
        problems.push(format!(
            "{p}: {} frames with a valid checksum did not decode",
            read.undecodable
        ));
    }
    if read.unknown_messages > 0 {
        problems.push(format!(
            "{p}: {} frames of messages outside the ardupilotmega dialect were skipped",
            read.unknown_messages
        ));
    }
}

/// Reads a JSON-lines decision log (with its rotated previous part); bad lines are noted.
fn read_jsonl<T: serde::de::DeserializeOwned>(path: &Path, problems: &mut Vec<String>) -> Vec<T> {
    let mut out = Vec::new();
    for part in [
        rendezvous_core::mission::record::previous_part(path),
        path.to_path_buf(),
    ] {
        let Ok(bytes) = std::fs::read(&part) else {
            continue;
        };
        let text = String::from_utf8_lossy(&bytes);
        let mut bad = 0usize;
        let mut first_bad = None;
        let lines: Vec<&str> = text.lines().collect();
        for (i, line) in lines.iter().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            match serde_json::from_str::<T>(line) {
                Ok(r) => out.push(r),
                Err(e) => {
                    // A last line cut by a crash is expected; anything else is noted.
                    bad += 1;
                    first_bad.get_or_insert((i + 1, e.to_string()));
                }
            }
        }
        if let Some((line, e)) = first_bad {
            problems.push(format!(
                "{}: {bad} unreadable line(s), first at line {line}: {e}",
                part.display()
            ));
        }
    }
    out
}

pub use rendezvous_core::stats::Percentiles;

/// One message type's telemetry figures.
#[derive(Clone, Debug, Serialize)]
pub struct MessageRate {
    pub name: String,
    pub count: usize,
    pub rate_hz: f64,
    pub max_gap_ms: f64,
}

/// A change of state seen in telemetry, at `t_s` since the log's first record.
#[derive(Clone, Debug, Serialize)]
pub struct Event {
    pub t_s: f64,
    pub value: String,
}

/// A run of consecutive control steps in one failsafe state.
#[derive(Clone, Debug, Serialize)]
pub struct Episode {
    /// `telemetry_stale`, `peer_lost`, `descent_guard`, `fallback`, `hover`.
    pub kind: String,
    pub start_s: f64,
    pub end_s: f64,
    pub steps: usize,
}

/// The drone's decision log, summarised.
#[derive(Clone, Debug, Default, Serialize)]
pub struct DecisionFigures {
    pub steps: usize,
    pub landed: bool,
    /// From the first `active` step to the landed height [s].
    pub landing_time_s: Option<f64>,
    pub touchdown_speed_mps: Option<f64>,
    pub touchdown_distance_m: Option<f64>,
    /// Margin of the touchdown vertical speed over the touchdown limit [m/s] (< 0: too fast).
    pub touchdown_speed_margin_mps: Option<f64>,
    /// Smallest h − h_min(d) under control [m] (negative: inside the unsafe region), by
    /// the drone's estimate of the boat.
    pub min_safety_margin_m: Option<f64>,
    pub failsafe_episodes: Vec<Episode>,
    pub step_ms: Percentiles,
    pub solve_ms: Percentiles,
    pub solver_failures: usize,
    pub max_peer_age_steps: Option<usize>,
    pub mean_peer_age_steps: Option<f64>,
    pub boat_steps: usize,
    pub boat_solver_failures: usize,
}

/// Everything `review` reports. Field names are a stable interface (`--json`).
#[derive(Clone, Debug, Serialize)]
pub struct Review {
    pub path: String,
    pub tlog_records: usize,
    pub setpoint_count: usize,
    pub setpoint_rate_hz: f64,
    pub setpoint_interval_p50_ms: f64,
    pub setpoint_interval_p99_ms: f64,
    pub max_setpoint_gap_ms: f64,
    /// The most common SET_ATTITUDE_TARGET type_mask, and whether every setpoint had it.
    pub type_mask: Option<u8>,
    pub type_mask_consistent: bool,
    pub max_quaternion_norm_error: f64,
    pub min_tilt_deg: f64,
    pub max_tilt_deg: f64,
    pub min_thrust: f64,
    pub max_thrust: f64,
    /// Time the thrust was at 0 or 1 [s].
    pub thrust_saturated_s: f64,
    /// Time the tilt was at the configured limit [s].
    pub tilt_saturated_s: f64,
    pub telemetry: Vec<MessageRate>,
    pub mode_changes: Vec<Event>,
    /// The daemon's STATUSTEXT to the operator (`mission::status`): "SEVERITY text".
    pub statustext: Vec<Event>,
    pub arming: Vec<Event>,
    pub landed_states: Vec<Event>,
    pub decisions: Option<DecisionFigures>,
    /// The simulator's true deepest entry into the unsafe region [m] (SITL flights).
    pub truth_max_safety_violation_m: Option<f64>,
    /// Whether the verdict rests on a safety measurement (decision log or simulator truth).
    pub safety_checked: bool,
    pub problems: Vec<String>,
    /// Why the verdict is not `landed_safely`.
    pub violations: Vec<String>,
    pub verdict: Verdict,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    LandedSafely,
    LandedWithViolations,
    NotLanded,
}

impl Verdict {
    pub fn sentence(self) -> &'static str {
        match self {
            Verdict::LandedSafely => "landed safely",
            Verdict::LandedWithViolations => "landed with violations",
            Verdict::NotLanded => "did not land",
        }
    }
}

/// Reviews loaded logs against `config` (limits: tilt, landed height, safety geometry).
pub fn review(path: &Path, logs: &FlightLogs, config: &Config) -> Review {
    let records: &[TlogRecord] = logs.tlog.as_ref().map_or(&[], |t| &t.records);
    let t0 = records.first().map_or(0, |r| r.unix_us);
    let clock = TlogClock { t0_us: t0 };
    let stream = SetpointStream::of(records, clock, config.uav.tilt_limit_deg);
    let told = Told::of(records, clock);
    let geometry = SafetyGeometry::new(config);
    let decisions = (!logs.drone.is_empty() || !logs.boat.is_empty())
        .then(|| decision_figures(&logs.drone, &logs.boat, config, &geometry));
    let truth = logs
        .summary
        .as_ref()
        .and_then(|s| s.get("max_safety_violation_m"))
        .and_then(serde_json::Value::as_f64);
    let landed_by_telemetry = told.landed_states.iter().any(|e| e.value == "on_ground")
        && told
            .landed_states
            .iter()
            .any(|e| e.value == "in_air" || e.value == "landing");
    let landed = match &decisions {
        Some(d) if !logs.drone.is_empty() => d.landed,
        _ => landed_by_telemetry,
    };
    let safety_checked = truth.is_some()
        || decisions
            .as_ref()
            .is_some_and(|d| d.min_safety_margin_m.is_some());
    let mut violations = safety_violations(truth, decisions.as_ref(), config);
    violations.extend(stream.violations(&logs.drone));
    let verdict = match (landed, violations.is_empty()) {
        (false, _) => Verdict::NotLanded,
        (true, true) => Verdict::LandedSafely,
        (true, false) => Verdict::LandedWithViolations,
    };
    let range = |v: &[f64], f: fn(f64, f64) -> f64, init: f64| {
        if v.is_empty() {
            0.0
        } else {
            v.iter().copied().fold(init, f)
        }
    };
    let interval_p = Percentiles::of(&stream.intervals_ms);
    Review {
        path: path.display().to_string(),
        tlog_records: records.len(),
        setpoint_count: stream.arrivals.len(),
        setpoint_rate_hz: stream.rate_hz(),
        setpoint_interval_p50_ms: interval_p.p50,
        setpoint_interval_p99_ms: interval_p.p99,
        max_setpoint_gap_ms: interval_p.max,
        type_mask: stream
            .masks
            .iter()
            .max_by_key(|(_, n)| **n)
            .map(|(m, _)| *m),
        type_mask_consistent: stream.masks.len() <= 1,
        max_quaternion_norm_error: stream.quaternion_error,
        min_tilt_deg: range(&stream.tilts_deg, f64::min, f64::INFINITY),
        max_tilt_deg: range(&stream.tilts_deg, f64::max, f64::NEG_INFINITY),
        min_thrust: range(&stream.thrusts, f64::min, f64::INFINITY),
        max_thrust: range(&stream.thrusts, f64::max, f64::NEG_INFINITY),
        thrust_saturated_s: stream.thrust_saturated_s(),
        tilt_saturated_s: stream.tilt_saturated_s(),
        telemetry: told.rates,
        mode_changes: told.mode_changes,
        statustext: told.statustext,
        arming: told.arming,
        landed_states: told.landed_states,
        decisions,
        truth_max_safety_violation_m: truth,
        safety_checked,
        problems: logs.problems.clone(),
        violations,
        verdict,
    }
}

/// A `.tlog`'s time as seconds since its first frame.
#[derive(Clone, Copy)]
struct TlogClock {
    t0_us: u64,
}

impl TlogClock {
    fn secs(self, us: u64) -> f64 {
        us.saturating_sub(self.t0_us) as f64 * 1e-6
    }
}

/// The SET_ATTITUDE_TARGET stream of a `.tlog`.
struct SetpointStream {
    /// Arrival times [s].
    arrivals: Vec<f64>,
    /// Between consecutive arrivals [ms].
    intervals_ms: Vec<f64>,
    /// How many setpoints carried each type_mask.
    masks: BTreeMap<u8, usize>,
    /// Largest |‖q‖ − 1|.
    quaternion_error: f64,
    tilts_deg: Vec<f64>,
    thrusts: Vec<f64>,
    tilt_limit_deg: f64,
}

impl SetpointStream {
    fn of(records: &[TlogRecord], clock: TlogClock, tilt_limit_deg: f64) -> Self {
        let mut stream = Self {
            arrivals: Vec::new(),
            intervals_ms: Vec::new(),
            masks: BTreeMap::new(),
            quaternion_error: 0.0,
            tilts_deg: Vec::new(),
            thrusts: Vec::new(),
            tilt_limit_deg,
        };
        for r in records {
            if let MavMessage::SET_ATTITUDE_TARGET(s) = &r.message {
                stream.arrivals.push(clock.secs(r.unix_us));
                *stream.masks.entry(s.type_mask.bits()).or_default() += 1;
                let [w, x, y, z] = s.q.map(f64::from);
                let norm = (w * w + x * x + y * y + z * z).sqrt();
                stream.quaternion_error = stream.quaternion_error.max((norm - 1.0).abs());
                let cos_tilt = if norm > 0.0 {
                    1.0 - 2.0 * (x * x + y * y) / (norm * norm)
                } else {
                    1.0
                };
                stream
                    .tilts_deg
                    .push(cos_tilt.clamp(-1.0, 1.0).acos().to_degrees());
                stream.thrusts.push(f64::from(s.thrust));
            }
        }
        stream.intervals_ms = stream
            .arrivals
            .windows(2)
            .map(|w| (w[1] - w[0]) * 1e3)
            .collect();
        stream
    }

    /// Setpoints per second over the stream.
    fn rate_hz(&self) -> f64 {
        let a = &self.arrivals;
        match a.len() {
            n if n >= 2 && a[n - 1] > a[0] => (n - 1) as f64 / (a[n - 1] - a[0]),
            _ => 0.0,
        }
    }

    /// How long setpoint `i` was in force [s] (until the next).
    fn held_s(&self, i: usize) -> f64 {
        self.intervals_ms.get(i).copied().unwrap_or(0.0) * 1e-3
    }

    /// Time [s] the thrust sat at 0 or 1.
    fn thrust_saturated_s(&self) -> f64 {
        (0..self.thrusts.len())
            .filter(|&i| self.thrusts[i] <= 1e-6 || self.thrusts[i] >= 1.0 - 1e-6)
            .map(|i| self.held_s(i))
            .sum::<f64>()
            + 0.0
    }

    /// Time [s] the tilt sat at its limit.
    fn tilt_saturated_s(&self) -> f64 {
        (0..self.tilts_deg.len())
            .filter(|&i| self.tilts_deg[i] >= self.tilt_limit_deg - 0.05)
            .map(|i| self.held_s(i))
            .sum::<f64>()
            + 0.0
    }

    /// What is wrong with the stream: a gap while in control, a quaternion off unit norm,
    /// thrust outside [0, 1], mixed type_masks.
    fn violations(&self, drone: &[DroneDecision]) -> Vec<String> {
        let mut violations = Vec::new();
        if self.arrivals.is_empty() {
            return violations;
        }
        let max_gap = self.intervals_ms.iter().copied().fold(0.0, f64::max);
        if max_gap > MAX_SAFE_GAP_MS && controlled_gap(&self.arrivals, drone) {
            violations.push(format!(
                "setpoint gap of {:.0} ms while in control (limit {MAX_SAFE_GAP_MS} ms)",
                Percentiles::of(&self.intervals_ms).max
            ));
        }
        let qerr = self.quaternion_error;
        if qerr > 1e-3 {
            violations.push(format!("quaternion norm off by {qerr:.1e}"));
        }
        if self.thrusts.iter().any(|t| !(0.0..=1.0).contains(t)) {
            violations.push("thrust outside [0, 1]".into());
        }
        if self.masks.len() > 1 {
            violations.push(format!(
                "{} different type_masks in one stream",
                self.masks.len()
            ));
        }
        violations
    }
}

/// What the autopilot's side of a `.tlog` says (everyone's but the companion computer's),
/// and the operator's STATUSTEXT from the companion.
struct Told {
    rates: Vec<MessageRate>,
    statustext: Vec<Event>,
    mode_changes: Vec<Event>,
    arming: Vec<Event>,
    landed_states: Vec<Event>,
}

impl Told {
    fn of(records: &[TlogRecord], clock: TlogClock) -> Self {
        let statustext = records
            .iter()
            .filter(|r| r.component_id == ONBOARD_COMPUTER_COMPONENT)
            .filter_map(|r| match &r.message {
                MavMessage::STATUSTEXT(st) => Some(Event {
                    t_s: clock.secs(r.unix_us),
                    value: format!(
                        "{} {}",
                        format!("{:?}", st.severity).trim_start_matches("MAV_SEVERITY_"),
                        rendezvous_core::mavlink::statustext_text(st)
                    ),
                }),
                _ => None,
            })
            .collect();
        let mut told = Self {
            rates: Vec::new(),
            statustext,
            mode_changes: Vec::new(),
            arming: Vec::new(),
            landed_states: Vec::new(),
        };
        let mut by_name: BTreeMap<&'static str, Vec<f64>> = BTreeMap::new();
        let (mut last_mode, mut last_armed, mut last_landed) = (None, None, None);
        for r in records {
            if r.component_id == ONBOARD_COMPUTER_COMPONENT {
                continue;
            }
            let t_s = clock.secs(r.unix_us);
            by_name
                .entry(r.message.message_name())
                .or_default()
                .push(t_s);
            match &r.message {
                MavMessage::HEARTBEAT(h) if h.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID => {
                    let profile = match h.autopilot {
                        MavAutopilot::MAV_AUTOPILOT_PX4 => Autopilot::Px4,
                        _ => Autopilot::Ardupilot,
                    };
                    let mode = mode_name(profile.copter().mode(h.custom_mode));
                    if last_mode.as_ref() != Some(&mode) {
                        told.mode_changes.push(Event {
                            t_s,
                            value: mode.clone(),
                        });
                        last_mode = Some(mode);
                    }
                    let armed = h
                        .base_mode
                        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                    if last_armed != Some(armed) {
                        let value = if armed { "armed" } else { "disarmed" };
                        told.arming.push(Event {
                            t_s,
                            value: value.into(),
                        });
                        last_armed = Some(armed);
                    }
                }
                MavMessage::EXTENDED_SYS_STATE(e) if last_landed != Some(e.landed_state) => {
                    told.landed_states.push(Event {
                        t_s,
                        value: landed_name(e.landed_state).into(),
                    });
                    last_landed = Some(e.landed_state);
                }
                _ => {}
            }
        }
        told.rates = by_name
            .into_iter()
            .map(|(name, t)| {
                let gap = t.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
                let span = t.last().copied().unwrap_or(0.0) - t.first().copied().unwrap_or(0.0);
                MessageRate {
                    name: name.to_string(),
                    count: t.len(),
                    rate_hz: if span > 0.0 {
                        (t.len() - 1) as f64 / span
                    } else {
                        0.0
                    },
                    max_gap_ms: gap * 1e3,
                }
            })
            .collect();
        told
    }
}

/// The safety findings: the unsafe region entered (by the simulator's truth when there is
/// one, else by the drone's estimate), a touchdown too fast or outside the landing zone.
fn safety_violations(
    truth: Option<f64>,
    decisions: Option<&DecisionFigures>,
    config: &Config,
) -> Vec<String> {
    let mut violations = Vec::new();
    if let Some(v) = truth {
        if v > SAFE_VIOLATION_M {
            violations.push(format!(
                "entered the unsafe region by {v:.3} m (simulator truth; limit {SAFE_VIOLATION_M} m)"
            ));
        }
    } else if let Some(m) = decisions.and_then(|d| d.min_safety_margin_m)
        && m < -SAFE_VIOLATION_M
    {
        violations.push(format!(
            "entered the unsafe region by {:.3} m (drone's estimate; limit {SAFE_VIOLATION_M} m)",
            -m
        ));
    }
    if let Some(d) = decisions {
        if let (Some(w), Some(m)) = (d.touchdown_speed_mps, d.touchdown_speed_margin_mps)
            && m < 0.0
        {
            violations.push(format!(
                "touchdown at {w:.2} m/s, {:.2} m/s faster than the touchdown limit",
                -m
            ));
        }
        if let Some(dist) = d.touchdown_distance_m
            && dist > config.safety.dl_m
        {
            violations.push(format!(
                "touchdown {dist:.2} m from the deck centre, outside the {:.2} m landing zone",
                config.safety.dl_m
            ));
        }
    }
    violations
}

/// Whether the longest setpoint gap fell while the drone was in control. Without a
/// decision log every gap counts.
fn controlled_gap(arrivals: &[f64], drone: &[DroneDecision]) -> bool {
    if drone.is_empty() {
        return true;
    }
    // The stream ends on purpose at the handover; a gap between the last setpoints of the
    // active phase is what matters, and the decision log's step times give the same rate.
    let active: Vec<f64> = drone
        .iter()
        .filter(|d| (d.phase == "active" || d.phase == "touchdown") && d.setpoint.is_some())
        .map(|d| d.t_s)
        .collect();
    let gap = active.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
    gap * 1e3 > MAX_SAFE_GAP_MS || arrivals.len() < 2
}

fn decision_figures(
    drone: &[DroneDecision],
    boat: &[BoatDecision],
    config: &Config,
    geometry: &SafetyGeometry,
) -> DecisionFigures {
    let landed_h = config.safety.landed_height_m;
    let active: Vec<&DroneDecision> = drone.iter().filter(|d| d.phase == "active").collect();
    let start = active.first().map(|d| d.t_s);
    let touchdown = active
        .iter()
        .find(|d| d.own.is_some_and(|o| o.h <= landed_h))
        .or_else(|| {
            drone
                .iter()
                .any(|d| d.phase == "handover" || d.phase == "done")
                .then(|| active.last())
                .flatten()
        });
    // The safety margin counts down to the deck: the touchdown phase (landed height to
    // contact) is still under the drone's control.
    let min_margin = drone
        .iter()
        .filter(|d| d.phase == "active" || d.phase == "touchdown")
        .filter_map(|d| d.safety_margin_m)
        .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.min(v))));
    let mut episodes: Vec<Episode> = Vec::new();
    let mut open: BTreeMap<&'static str, (f64, f64, usize)> = BTreeMap::new();
    for d in drone {
        let kinds: [(&'static str, bool); 5] = [
            ("telemetry_stale", d.mode == "telemetry_stale"),
            ("peer_lost", d.peer_lost),
            ("descent_guard", d.guarded),
            ("fallback", d.mode == "fallback"),
            ("hover", d.mode == "hover"),
        ];
        for (kind, on) in kinds {
            match (on, open.get_mut(kind)) {
                (true, Some(e)) => {
                    e.1 = d.t_s;
                    e.2 += 1;
                }
                (true, None) => {
                    open.insert(kind, (d.t_s, d.t_s, 1));
                }
                (false, Some(_)) => {
                    let (s, e, n) = open.remove(kind).expect("present");
                    episodes.push(Episode {
                        kind: kind.into(),
                        start_s: s,
                        end_s: e,
                        steps: n,
                    });
                }
                (false, None) => {}
            }
        }
    }
    for (kind, (s, e, n)) in open {
        episodes.push(Episode {
            kind: kind.into(),
            start_s: s,
            end_s: e,
            steps: n,
        });
    }
    episodes.sort_by(|a, b| a.start_s.total_cmp(&b.start_s));
    let step_ms: Vec<f64> = drone
        .iter()
        .filter(|d| d.setpoint.is_some())
        .map(|d| d.step_ms)
        .collect();
    let solve_ms: Vec<f64> = drone
        .iter()
        .map(|d| {
            d.horizontal.map_or(0.0, |i| i.solve_time_s)
                + d.vertical.map_or(0.0, |i| i.solve_time_s)
        })
        .filter(|&s| s > 0.0)
        .map(|s| s * 1e3)
        .collect();
    let ages: Vec<usize> = drone.iter().filter_map(|d| d.peer_age_steps).collect();
    DecisionFigures {
        steps: drone.len(),
        landed: touchdown.is_some(),
        landing_time_s: touchdown.zip(start).map(|(d, s)| d.t_s - s),
        touchdown_speed_mps: touchdown.and_then(|d| d.own.map(|o| o.w)),
        touchdown_distance_m: touchdown.and_then(|d| d.distance_m),
        touchdown_speed_margin_mps: touchdown
            .and_then(|d| d.own.map(|o| geometry.touchdown_margin(o.h, o.w))),
        min_safety_margin_m: min_margin,
        failsafe_episodes: episodes,
        step_ms: Percentiles::of(&step_ms),
        solve_ms: Percentiles::of(&solve_ms),
        solver_failures: drone.iter().filter(|d| d.failure.is_some()).count(),
        max_peer_age_steps: ages.iter().copied().max(),
        mean_peer_age_steps: (!ages.is_empty())
            .then(|| ages.iter().sum::<usize>() as f64 / ages.len() as f64),
        boat_steps: boat.len(),
        boat_solver_failures: boat.iter().filter(|b| b.failure.is_some()).count(),
    }
}

fn mode_name(m: Mode) -> String {
    match m {
        Mode::External => "external".into(),
        Mode::Land => "land".into(),
        Mode::Hold => "hold".into(),
        Mode::Other(c) => format!("custom_mode {c}"),
    }
}

fn landed_name(s: MavLandedState) -> &'static str {
    match s {
        MavLandedState::MAV_LANDED_STATE_UNDEFINED => "undefined",
        MavLandedState::MAV_LANDED_STATE_ON_GROUND => "on_ground",
        MavLandedState::MAV_LANDED_STATE_IN_AIR => "in_air",
        MavLandedState::MAV_LANDED_STATE_TAKEOFF => "takeoff",
        MavLandedState::MAV_LANDED_STATE_LANDING => "landing",
    }
}

/// The human-readable report, ending with the verdict line.
pub fn render_text(r: &Review) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "review of {} ({} MAVLink records)",
        r.path, r.tlog_records
    );
    let _ = writeln!(
        s,
        "setpoints: {} at {:.2} Hz; interval p50 {:.1} ms, p99 {:.1} ms, longest gap {:.1} ms",
        r.setpoint_count,
        r.setpoint_rate_hz,
        r.setpoint_interval_p50_ms,
        r.setpoint_interval_p99_ms,
        r.max_setpoint_gap_ms
    );
    if r.setpoint_count > 0 {
        let _ = writeln!(
            s,
            "  type_mask {} ({}), quaternion norm error {:.1e}, tilt {:.1}..{:.1} deg, thrust {:.3}..{:.3}; at saturation: thrust {:.2} s, tilt {:.2} s",
            r.type_mask.map_or("-".into(), |m| m.to_string()),
            if r.type_mask_consistent {
                "consistent"
            } else {
                "INCONSISTENT"
            },
            r.max_quaternion_norm_error,
            r.min_tilt_deg,
            r.max_tilt_deg,
            r.min_thrust,
            r.max_thrust,
            r.thrust_saturated_s,
            r.tilt_saturated_s
        );
    }
    if !r.telemetry.is_empty() {
        let _ = writeln!(s, "telemetry:");
        for m in &r.telemetry {
            let _ = writeln!(
                s,
                "  {:<24} {:>6} msgs {:>7.2} Hz, longest gap {:>7.1} ms",
                m.name, m.count, m.rate_hz, m.max_gap_ms
            );
        }
    }
    let events = |name: &str, e: &[Event]| {
        let list: Vec<String> = e
            .iter()
            .map(|e| format!("{} at {:.2} s", e.value, e.t_s))
            .collect();
        format!(
            "{name}: {}\n",
            if list.is_empty() {
                "-".into()
            } else {
                list.join(", ")
            }
        )
    };
    s += &events("modes", &r.mode_changes);
    s += &events("status texts", &r.statustext);
    s += &events("arming", &r.arming);
    s += &events("landed state", &r.landed_states);
    if let Some(d) = &r.decisions {
        render_decisions(&mut s, d);
    }
    if let Some(v) = r.truth_max_safety_violation_m {
        let _ = writeln!(
            s,
            "simulator truth: deepest entry into the unsafe region {v:.3} m"
        );
    }
    for p in &r.problems {
        let _ = writeln!(s, "problem: {p}");
    }
    for v in &r.violations {
        let _ = writeln!(s, "violation: {v}");
    }
    let note = if r.safety_checked {
        ""
    } else {
        " (safety not checked: no decision log or simulator truth)"
    };
    let _ = writeln!(s, "verdict: {}{note}", r.verdict.sentence());
    s
}

/// The decision logs' part of the text review.
fn render_decisions(s: &mut String, d: &DecisionFigures) {
    use std::fmt::Write;
    let _ = writeln!(
        s,
        "decisions: {} drone steps, {} boat steps",
        d.steps, d.boat_steps
    );
    match d.landing_time_s {
        Some(t) => {
            let _ = writeln!(
                s,
                "  landed {t:.2} s after taking control: touchdown at {:.2} m/s, {:.2} m from the deck centre",
                d.touchdown_speed_mps.unwrap_or(f64::NAN),
                d.touchdown_distance_m.unwrap_or(f64::NAN)
            );
        }
        None => {
            let _ = writeln!(s, "  no landing in the decision log");
        }
    }
    if let Some(m) = d.min_safety_margin_m {
        let _ = writeln!(
            s,
            "  smallest safety margin {m:.3} m (drone's estimate of the boat)"
        );
    }
    let _ = writeln!(
        s,
        "  step time p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms; solver-reported time p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        d.step_ms.p50, d.step_ms.p99, d.step_ms.max, d.solve_ms.p50, d.solve_ms.p99, d.solve_ms.max
    );
    let _ = writeln!(
        s,
        "  solver failures {} (drone) / {} (boat); peer data age mean {:.2}, max {} steps",
        d.solver_failures,
        d.boat_solver_failures,
        d.mean_peer_age_steps.unwrap_or(f64::NAN),
        d.max_peer_age_steps.map_or("-".into(), |a| a.to_string())
    );
    if d.failsafe_episodes.is_empty() {
        let _ = writeln!(s, "  failsafe episodes: none");
    } else {
        let _ = writeln!(s, "  failsafe episodes:");
        for e in &d.failsafe_episodes {
            let _ = writeln!(
                s,
                "    {:<16} {:7.2}..{:7.2} s ({} steps)",
                e.kind, e.start_s, e.end_s, e.steps
            );
        }
    }
}
