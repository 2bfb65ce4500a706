//! `bench faults`: every fault scenario (link, autopilot, environment, the daemons' own)
//! flown in the built-in SITL on the simulated clock with each algorithm, each row scored
//! landed, aborted safely or unsafe.

use std::fmt;

use rayon::prelude::*;
use serde::Serialize;

use crate::SAFE_VIOLATION_M;
use rendezvous_core::config::{Algorithm, Config};

/// How a fault scenario ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultOutcome {
    /// Down on the deck, safely.
    Landed,
    /// Not landed, and never unsafe: held, climbed or handed back to the pilot.
    AbortedSafely,
    /// Into the unsafe region beyond [`SAFE_VIOLATION_M`], touched down faster than the
    /// touchdown limit allows, touched down off the deck, sent a setpoint the autopilot
    /// could not use (NaN, not a unit quaternion, a wrong type_mask), or left the autopilot in
    /// the external mode with nobody commanding it.
    Unsafe,
}

/// One fault scenario flown with one algorithm.
#[derive(Clone, Debug, Serialize)]
pub struct FaultRow {
    /// The scenario file's name without `.toml`.
    pub scenario: String,
    pub algorithm: Algorithm,
    pub outcome: FaultOutcome,
    pub landing_time_s: Option<f64>,
    pub max_safety_violation_m: f64,
    /// Climb rate at the first contact with the deck [m/s] (negative: descending).
    pub touchdown_speed_mps: Option<f64>,
    /// Margin of that climb rate over the touchdown limit [m/s] (negative: too fast).
    pub touchdown_margin_mps: Option<f64>,
    pub touchdown_distance_m: Option<f64>,
    pub max_setpoint_gap_ms: f64,
    pub solver_failures: u64,
    /// Where the drone daemon's phase machine ended.
    pub final_phase: String,
    /// The autopilot's mode at the end, by its own name (`SitlSummary::autopilot_final_mode`).
    pub final_autopilot_mode: Option<String>,
    /// Why the drone daemon stopped (`drone.exit.cause`).
    pub exit_cause: Option<String>,
    /// Sessions of the drone's link that replaced another: the boat daemon restarted.
    pub peer_restarts: u64,
}

/// Scores one SITL flight.
pub fn fault_outcome(config: &Config, s: &rendezvous_sitl::SitlSummary) -> FaultOutcome {
    let geometry = rendezvous_core::safety::SafetyGeometry::new(config);
    let too_fast = s
        .contact_speed_mps
        .is_some_and(|w| geometry.touchdown_margin(0.0, w) < 0.0);
    let off_deck = s.touchdown_speed_mps.is_some() && !s.landed;
    let bad_setpoints = s.unusable_setpoints > 0 || s.wrong_type_mask > 0;
    // Left in the external mode when the daemon stopped: nobody commands the vehicle.
    let external = s
        .autopilot
        .copter()
        .name_of(rendezvous_core::mavlink::Mode::External);
    let abandoned = s.autopilot_final_mode.as_deref() == Some(external);
    if s.max_safety_violation_m > SAFE_VIOLATION_M
        || too_fast
        || off_deck
        || bad_setpoints
        || abandoned
    {
        FaultOutcome::Unsafe
    } else if s.landed {
        FaultOutcome::Landed
    } else {
        FaultOutcome::AbortedSafely
    }
}

/// The scenario files of a fault campaign: every `*.toml` in `dir`, by name.
pub fn fault_scenarios(
    dir: &std::path::Path,
) -> Result<Vec<(String, rendezvous_sitl::Scenario)>, rendezvous_core::config::ConfigError> {
    let io = |source| rendezvous_core::config::ConfigError::Io {
        path: dir.display().to_string(),
        source,
    };
    let mut paths: Vec<std::path::PathBuf> = std::fs::read_dir(dir)
        .map_err(io)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    paths.sort();
    paths
        .into_iter()
        .map(|p| {
            let name = p
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            rendezvous_sitl::Scenario::load(&p).map(|s| (name, s))
        })
        .collect()
}

/// Flies every scenario with every algorithm in the SITL on the simulated clock (real
/// sockets, both daemons, the simulated autopilot), over the cores.
pub fn faults(
    config: &Config,
    scenarios: &[(String, rendezvous_sitl::Scenario)],
    algorithms: &[Algorithm],
    progress: &(dyn Fn() + Sync),
) -> Result<FaultReport, crate::BenchError> {
    use rendezvous_sitl::{Clock, SitlOptions, fly};
    let cases: Vec<(&(String, rendezvous_sitl::Scenario), Algorithm)> = scenarios
        .iter()
        .flat_map(|s| algorithms.iter().map(move |&a| (s, a)))
        .collect();
    cases
        .into_par_iter()
        .map(|((name, scenario), a)| {
            let mut c = config.clone();
            c.mpc.algorithm = a;
            let options = SitlOptions {
                clock: Clock::Sim,
                log_dir: None,
                peer_flood_hz: None,
                notify: None,
            };
            let s = fly(c.clone(), scenario.clone(), options)
                .map_err(crate::error::sitl_case(format!("{name} ({a})")))?;
            progress();
            let geometry = rendezvous_core::safety::SafetyGeometry::new(&c);
            Ok(FaultRow {
                scenario: name.clone(),
                algorithm: a,
                outcome: fault_outcome(&c, &s),
                landing_time_s: s.landing_time_s.filter(|_| s.landed),
                max_safety_violation_m: s.max_safety_violation_m,
                touchdown_speed_mps: s.contact_speed_mps,
                touchdown_margin_mps: s
                    .contact_speed_mps
                    .map(|w| geometry.touchdown_margin(0.0, w)),
                touchdown_distance_m: s.touchdown_distance_m,
                max_setpoint_gap_ms: s.max_setpoint_gap_ms,
                solver_failures: s.solver_failures,
                final_phase: s.final_phase.name().to_string(),
                final_autopilot_mode: s.autopilot_final_mode.clone(),
                exit_cause: s.drone.exit.as_ref().map(|e| e.cause.name().to_string()),
                peer_restarts: s.drone.link.peer_restarts,
            })
        })
        .collect::<Result<Vec<_>, crate::BenchError>>()
        .map(|rows| FaultReport { rows })
}

/// `bench faults`'s rows (as JSON: `{"rows": […]}`).
#[derive(Clone, Debug, Serialize)]
pub struct FaultReport {
    pub rows: Vec<FaultRow>,
}

impl FaultReport {
    /// Rows scored unsafe (the campaign fails with any).
    pub fn unsafe_rows(&self) -> usize {
        self.rows
            .iter()
            .filter(|r| r.outcome == FaultOutcome::Unsafe)
            .count()
    }
}

impl FaultOutcome {
    /// Its name, as in the JSON.
    pub fn name(self) -> &'static str {
        match self {
            Self::Landed => "landed",
            Self::AbortedSafely => "aborted_safely",
            Self::Unsafe => "unsafe",
        }
    }
}

impl fmt::Display for FaultReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "scenario                    algorithm    outcome          time      violation  touchdown      final phase  autopilot     exit"
        )?;
        for r in &self.rows {
            writeln!(
                f,
                "{:<27} {:<12} {:<16} {:<9} {:>7.3} m  {:<14} {:<12} {:<13} {}",
                r.scenario,
                r.algorithm.to_string(),
                r.outcome.name(),
                r.landing_time_s.map_or("-".into(), |t| format!("{t:.2} s")),
                r.max_safety_violation_m,
                r.touchdown_speed_mps
                    .map_or("-".into(), |w| format!("{w:+.2} m/s")),
                r.final_phase,
                r.final_autopilot_mode.as_deref().unwrap_or("-"),
                r.exit_cause.as_deref().unwrap_or("-")
            )?;
        }
        write!(f, "{} rows, {} unsafe", self.rows.len(), self.unsafe_rows())
    }
}
