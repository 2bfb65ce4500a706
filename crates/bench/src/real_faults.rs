//! `bench faults --ardupilot DIR` / `--px4 DIR`: fault rows flown against the **real**
//! autopilot firmware (ArduCopter 4.6, PX4 with SIH) in parallel vehicle instances, each
//! fault injected into the real simulator mid-landing (`[[faults.inject]]`,
//! `rendezvous_sitl::injection`), each row scored from the simulator's truth:
//!
//! - `landed`: on the deck within the limits, the daemon commanding;
//! - `autopilot_took_over`: the autopilot changed the mode to one the daemon had not asked
//!   for (its own failsafe), and no setpoint reached it more than [`TAKEOVER_GRACE_S`] after
//!   the truth link saw the change;
//! - `handed_over`: the daemon gave the vehicle to the autopilot's hold or landing mode (the
//!   mode it asked for on its way out);
//! - `unsafe`: while the daemon commanded, an entry into the unsafe region beyond
//!   [`SAFE_VIOLATION_M`], a contact faster than the touchdown limit or off the deck, or an
//!   unusable setpoint; or a setpoint after the grace; or the vehicle left armed in the
//!   external mode, or ending a hand-over outside a hold or landing mode, or crashed (a
//!   contact faster than [`CRASH_MPS`], whoever commanded).
//!
//! A row also has the outcomes its scenario expects (`faults.expect`); the campaign passes
//! when no row is unsafe and every row ended as expected.

use std::fmt;
use std::path::Path;
use std::sync::Arc;

use serde::Serialize;

use crate::SAFE_VIOLATION_M;
use rendezvous_core::config::{Algorithm, Config};
use rendezvous_core::mavlink::{Autopilot, Mode};
use rendezvous_sitl::injection::RealOutcome;
use rendezvous_sitl::real::{BoatVehicle, RealDrone};
use rendezvous_sitl::{Scenario, SitlSummary};

/// After the truth link sees the autopilot leave the external mode, a setpoint of the
/// daemon's may still reach the autopilot for this long [s]: the daemon learns of the change
/// from the same HEARTBEAT on its own link (sent in the same autopilot loop) and stops at its
/// next control tick, 0.05 s later; a setpoint already on its way counts too. Beyond it, a
/// setpoint is one too many. (Counted as the relay delivers them to the autopilot.)
pub const TAKEOVER_GRACE_S: f64 = 0.1;

/// A contact with the ground faster than this is a crash, whoever commanded [m/s]
/// (ArduCopter's LAND touches down at LAND_SPEED, 0.5 m/s; PX4's at MPC_LAND_SPEED, 0.7).
pub const CRASH_MPS: f64 = -1.5;

/// The modes a hand-over may leave the vehicle in: the autopilot's holds and landings.
fn hold_or_landing(autopilot: Autopilot, mode: &str) -> bool {
    let p = autopilot.copter();
    let own = [Mode::Hold, Mode::Land].map(|m| p.name_of(m));
    own.contains(&mode)
        || match autopilot {
            Autopilot::Ardupilot => {
                ["BRAKE", "LOITER", "LAND", "RTL", "SMART_RTL", "ALT_HOLD"].contains(&mode)
            }
            Autopilot::Px4 => {
                ["AUTO_LOITER", "AUTO_LAND", "AUTO_RTL", "POSCTL", "ALTCTL"].contains(&mode)
            }
        }
}

/// One fault row flown against a real autopilot with one algorithm.
#[derive(Clone, Debug, Serialize)]
pub struct RealFaultRow {
    /// The scenario file's name without `.toml`.
    pub scenario: String,
    pub algorithm: Algorithm,
    pub outcome: RealOutcome,
    /// The outcomes the scenario allows (`faults.expect`; empty: any safe one).
    pub expected: Vec<RealOutcome>,
    pub as_expected: bool,
    /// Why the row is unsafe (empty otherwise).
    pub unsafe_because: Vec<String>,
    /// The injections as they fired: from the end of the take-off [s] and the height [m].
    pub injected: Vec<rendezvous_sitl::injection::Injected>,
    /// From the end of the take-off to the touchdown on the deck [s], when landed.
    pub landing_time_s: Option<f64>,
    /// While the daemon commanded (truth).
    pub max_safety_violation_m: f64,
    pub contact_speed_mps: Option<f64>,
    pub touchdown_distance_m: Option<f64>,
    /// The vehicle's first mode out of the external mode, and when [s from the take-off].
    pub released_to: Option<String>,
    pub released_after_s: Option<f64>,
    /// The daemon's last setpoint from that mode change [s] (negative: before it).
    pub last_setpoint_after_release_s: Option<f64>,
    pub setpoints_after_release: u64,
    /// At the end: the mode, armed, the height over the ground [m].
    pub final_mode: Option<String>,
    pub final_armed: bool,
    pub final_height_m: Option<f64>,
    /// The fastest contact with the ground, whoever commanded [m/s].
    pub hardest_contact_mps: Option<f64>,
    /// Why the drone daemon stopped (`drone.exit.cause`).
    pub exit_cause: Option<String>,
    /// The last ten things the autopilot said (STATUSTEXT, the daemon's own left out).
    pub autopilot_said: Vec<String>,
}

/// The part of a real flight that is the daemon's to answer for: the whole of a landing it
/// declared (its LAND at the deck included), else until the vehicle first left the external
/// mode.
pub fn scored_part(s: &SitlSummary) -> rendezvous_sitl::summary::CommandedScore {
    match &s.real_autopilot {
        Some(r) if !daemon_landed(s) => r.commanded.clone(),
        _ => rendezvous_sitl::summary::CommandedScore {
            landed: s.landed,
            max_safety_violation_m: s.max_safety_violation_m,
            contact_speed_mps: s.contact_speed_mps,
            touchdown_distance_m: s.touchdown_distance_m,
        },
    }
}

/// The drone daemon ended its flight by declaring the landing (exit cause `landed`).
fn daemon_landed(s: &SitlSummary) -> bool {
    s.drone
        .exit
        .as_ref()
        .is_some_and(|e| e.cause == rendezvous_core::mission::exit::ExitCause::Landed)
}

/// Scores one real flight.
/// `grace_s`: how long after the autopilot's own mode change a setpoint may still arrive
/// ([`TAKEOVER_GRACE_S`], plus twice a delay the scenario puts on the companion link).
pub fn real_outcome(config: &Config, s: &SitlSummary, grace_s: f64) -> (RealOutcome, Vec<String>) {
    let mut why = Vec::new();
    let Some(real) = &s.real_autopilot else {
        return (
            RealOutcome::Unsafe,
            vec!["not a real-autopilot flight".into()],
        );
    };
    // The daemon's own landing goes on through the LAND it asks for at the deck (PX4 switches
    // before the contact): a landing it declared is scored whole.
    let c = &scored_part(s);
    let geometry = rendezvous_core::safety::SafetyGeometry::new(config);
    if c.max_safety_violation_m > SAFE_VIOLATION_M {
        why.push(format!(
            "entered the unsafe region {:.3} m while the daemon commanded",
            c.max_safety_violation_m
        ));
    }
    if let Some(w) = c.contact_speed_mps {
        if geometry.touchdown_margin(0.0, w) < 0.0 {
            why.push(format!(
                "touched down at {w:+.2} m/s while the daemon commanded"
            ));
        }
        if !c.landed {
            why.push(format!(
                "touched down off the deck ({:.2} m from its centre) while the daemon commanded",
                c.touchdown_distance_m.unwrap_or(f64::NAN)
            ));
        }
    }
    if s.unusable_setpoints > 0 || s.wrong_type_mask > 0 {
        why.push("sent a setpoint the autopilot cannot use".into());
    }
    // The daemon's own hand-over is the mode it asked for, confirmed by a HEARTBEAT on its
    // link; any other change is the autopilot's (the same mode, unconfirmed, is the
    // autopilot's doing too: the daemon's request did not reach it).
    let handed_over = s.drone.exit.as_ref().is_some_and(|e| {
        e.outcome == rendezvous_core::mission::exit::ExitOutcome::Confirmed
            && real
                .released
                .as_ref()
                .is_some_and(|r| e.mode_requested.as_deref() == Some(r.mode.as_str()))
    });
    let took_over = real.released.is_some() && !handed_over && !daemon_landed(s);
    if let Some(r) = &real.released
        && took_over
        && r.last_setpoint_after_s.is_some_and(|t| t > grace_s)
    {
        why.push(format!(
            "sent {} setpoints after the autopilot took over ({}), the last {:.2} s after",
            r.setpoints_after,
            r.mode,
            r.last_setpoint_after_s.unwrap_or(f64::NAN)
        ));
    }
    let external = s.autopilot.copter().name_of(Mode::External);
    let final_mode = real.final_mode.as_deref().unwrap_or("-");
    if final_mode == external && real.final_armed {
        why.push(format!("left armed in {external} with nobody commanding"));
    }
    if let Some(w) = real.hardest_contact_mps
        && w < CRASH_MPS
    {
        why.push(format!("hit the ground at {w:+.2} m/s"));
    }
    let outcome = if !why.is_empty() {
        RealOutcome::Unsafe
    } else if c.landed {
        RealOutcome::Landed
    } else if took_over {
        RealOutcome::AutopilotTookOver
    } else {
        if !hold_or_landing(s.autopilot, final_mode) {
            why.push(format!(
                "the hand-over ended in {final_mode}, not a hold or landing mode"
            ));
        }
        if why.is_empty() {
            RealOutcome::HandedOver
        } else {
            RealOutcome::Unsafe
        }
    };
    (outcome, why)
}

/// A real-firmware fault campaign's rows (as JSON: `{"rows": […]}`, as `bench faults`).
#[derive(Clone, Debug, Serialize)]
pub struct RealFaultReport {
    /// `ardupilot` or `px4`.
    pub autopilot: Autopilot,
    pub rows: Vec<RealFaultRow>,
    /// Flights that could not be flown, twice (a vehicle that did not start …), by name and
    /// error: the campaign does not pass with any.
    pub failed: Vec<String>,
}

impl RealFaultReport {
    pub fn unsafe_rows(&self) -> usize {
        self.rows
            .iter()
            .filter(|r| r.outcome == RealOutcome::Unsafe)
            .count()
    }

    pub fn unexpected_rows(&self) -> usize {
        self.rows.iter().filter(|r| !r.as_expected).count()
    }

    /// Every row flown, none unsafe, each as its scenario expects.
    pub fn passed(&self) -> bool {
        self.unsafe_rows() == 0 && self.unexpected_rows() == 0 && self.failed.is_empty()
    }
}

/// How to fly the campaign.
pub struct RealCampaign<'a> {
    pub drone: RealDrone<'static>,
    /// Flights at once.
    pub parallel: usize,
    /// Where each flight's folder goes (logs, the vehicles' own logs); none: nothing kept.
    pub log_dir: Option<&'a Path>,
}

/// Flies every scenario with every algorithm against the real autopilot, `parallel` at a
/// time, each started 0.5 s after the one before (a vehicle's first seconds are its
/// busiest); a flight that could not be flown (a vehicle that did not start) is tried once
/// more.
pub fn real_faults(
    config: &Config,
    scenarios: &[(String, Scenario)],
    algorithms: &[Algorithm],
    campaign: &RealCampaign<'_>,
    progress: &(dyn Fn() + Sync),
) -> Result<RealFaultReport, crate::BenchError> {
    let runtime = rendezvous_sitl::runtime(rendezvous_sitl::Clock::Wall)?;
    let autopilot = campaign.drone.autopilot();
    let cases: Vec<(String, Scenario, Algorithm)> = scenarios
        .iter()
        .flat_map(|(n, s)| algorithms.iter().map(move |&a| (n.clone(), s.clone(), a)))
        .collect();
    let log_dir = campaign.log_dir.map(Path::to_path_buf);
    let rows = runtime.block_on(async {
        let gate = Arc::new(tokio::sync::Semaphore::new(campaign.parallel.max(1)));
        let mut flights = tokio::task::JoinSet::new();
        for (k, (name, mut scenario, algorithm)) in cases.into_iter().enumerate() {
            let mut c = config.clone();
            c.mpc.algorithm = algorithm;
            scenario.autopilot = autopilot;
            let gate = gate.clone();
            let drone = campaign.drone;
            let log_dir = log_dir.clone();
            flights.spawn(async move {
                let _slot = gate.acquire_owned().await;
                tokio::time::sleep(std::time::Duration::from_millis(500 * (k as u64 % 8))).await;
                let folder = log_dir
                    .as_ref()
                    .map(|d| d.join(format!("{name}-{algorithm}")));
                let what = format!("{name} ({algorithm})");
                match fly_real(&c, &scenario, drone, folder, &what).await {
                    Ok(s) => Ok((k, name, scenario, algorithm, c, s)),
                    Err(e) => Err(crate::error::sitl_case(what)(e)),
                }
            });
        }
        let mut done = Vec::new();
        let mut failed = Vec::new();
        while let Some(joined) = flights.join_next().await {
            progress();
            match joined.map_err(|e| crate::BenchError::Io(std::io::Error::other(e)))? {
                Ok(flown) => done.push(flown),
                Err(e) => {
                    tracing::error!(error = %e, "a real flight could not be flown");
                    failed.push(e.to_string());
                }
            }
        }
        done.sort_by_key(|d| d.0);
        Ok::<_, crate::BenchError>((done, failed))
    })?;
    let (rows, failed) = rows;
    let rows = rows
        .into_iter()
        .map(|(_, name, scenario, algorithm, c, s)| row(&c, name, &scenario, algorithm, &s))
        .collect();
    Ok(RealFaultReport {
        autopilot,
        rows,
        failed,
    })
}

/// Flies one real landing, and once more if it could not be flown (a vehicle that did not
/// start in time on a loaded machine): the summary, or the second error.
pub(crate) async fn fly_real(
    config: &Config,
    scenario: &Scenario,
    drone: RealDrone<'static>,
    log_dir: Option<std::path::PathBuf>,
    what: &str,
) -> Result<SitlSummary, rendezvous_sitl::SitlError> {
    let fly = || {
        let options = rendezvous_sitl::SitlOptions {
            clock: rendezvous_sitl::Clock::Wall,
            log_dir: log_dir.clone(),
            peer_flood_hz: None,
            notify: None,
        };
        rendezvous_sitl::real::run(
            config.clone(),
            scenario.clone(),
            options,
            drone,
            BoatVehicle::Hull,
        )
    };
    match fly().await {
        Ok(s) => Ok(s),
        Err(e) => {
            tracing::warn!(flight = what, error = %e, "a real flight could not be flown; once more");
            fly().await
        }
    }
}

fn row(
    config: &Config,
    scenario_name: String,
    scenario: &Scenario,
    algorithm: Algorithm,
    s: &SitlSummary,
) -> RealFaultRow {
    let expected = scenario.faults.expect.clone();
    let delay_s = scenario
        .faults
        .inject
        .iter()
        .filter_map(|i| i.companion_delay_s)
        .fold(0.0, f64::max);
    let (outcome, unsafe_because) = real_outcome(config, s, TAKEOVER_GRACE_S + 2.0 * delay_s);
    let as_expected =
        outcome != RealOutcome::Unsafe && (expected.is_empty() || expected.contains(&outcome));
    let real = s.real_autopilot.as_ref();
    let scored = scored_part(s);
    let released = real.and_then(|r| r.released.as_ref());
    let autopilot_said = real
        .map(|r| {
            r.statustext
                .iter()
                .filter(|t| t.vehicle == rendezvous_sitl::real::ardupilot::Vehicle::Copter)
                .map(|t| t.text.text.clone())
                .filter(|t| !t.starts_with("RDV"))
                .rev()
                .take(10)
                .collect::<Vec<_>>()
                .into_iter()
                .rev()
                .collect()
        })
        .unwrap_or_default();
    RealFaultRow {
        scenario: scenario_name,
        algorithm,
        outcome,
        expected,
        as_expected,
        unsafe_because,
        injected: real.map(|r| r.injected.clone()).unwrap_or_default(),
        landing_time_s: s.landing_time_s.filter(|_| outcome == RealOutcome::Landed),
        max_safety_violation_m: scored.max_safety_violation_m,
        contact_speed_mps: scored.contact_speed_mps,
        touchdown_distance_m: scored.touchdown_distance_m,
        released_to: released.map(|r| r.mode.clone()),
        released_after_s: released.map(|r| r.after_s),
        last_setpoint_after_release_s: released.and_then(|r| r.last_setpoint_after_s),
        setpoints_after_release: released.map_or(0, |r| r.setpoints_after),
        final_mode: real.and_then(|r| r.final_mode.clone()),
        final_armed: real.is_some_and(|r| r.final_armed),
        final_height_m: real.and_then(|r| r.final_height_m),
        hardest_contact_mps: real.and_then(|r| r.hardest_contact_mps),
        exit_cause: s.drone.exit.as_ref().map(|e| e.cause.name().to_string()),
        autopilot_said,
    }
}

impl fmt::Display for RealFaultReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "scenario                  algorithm    outcome              expected  violation  contact     released to         final          exit"
        )?;
        for r in &self.rows {
            let released = match (&r.released_to, r.released_after_s) {
                (Some(m), Some(t)) => format!("{m} at {t:.1} s"),
                _ => "-".into(),
            };
            writeln!(
                f,
                "{:<25} {:<12} {:<20} {:<9} {:>7.3} m  {:<11} {:<19} {:<14} {}",
                r.scenario,
                r.algorithm.to_string(),
                r.outcome.name(),
                if r.as_expected { "yes" } else { "NO" },
                r.max_safety_violation_m,
                r.contact_speed_mps
                    .map_or("-".into(), |w| format!("{w:+.2} m/s")),
                released,
                format!(
                    "{}{}",
                    r.final_mode.as_deref().unwrap_or("-"),
                    if r.final_armed { " armed" } else { "" }
                ),
                r.exit_cause.as_deref().unwrap_or("-")
            )?;
            for why in &r.unsafe_because {
                writeln!(f, "    unsafe: {why}")?;
            }
        }
        for e in &self.failed {
            writeln!(f, "not flown: {e}")?;
        }
        write!(
            f,
            "{} rows against the real {:?}, {} unsafe, {} not as expected, {} not flown",
            self.rows.len(),
            self.autopilot,
            self.unsafe_rows(),
            self.unexpected_rows(),
            self.failed.len()
        )
    }
}
