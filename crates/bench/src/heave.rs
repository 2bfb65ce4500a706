//! `bench heave`: landing on a heaving deck — each algorithm from several heave phases, with
//! the heave-aware design and with the thesis's flat-deck design for comparison, in the local
//! simulation ([`heave`]) or the built-in SITL ([`heave_sitl`]).

use std::fmt;

use rayon::prelude::*;
use serde::Serialize;

use rendezvous_core::config::{Algorithm, Config};
use rendezvous_sitl::local::{self as sim, SimError, SimOptions};

/// Which vertical design a heave row flies.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DeckDesign {
    /// The boat sends its deck estimate and the drone plans against the predicted deck.
    HeaveAware,
    /// The thesis's design: the drone plans for a flat deck at nominal height.
    FlatDeck,
}

impl DeckDesign {
    pub fn name(self) -> &'static str {
        match self {
            Self::HeaveAware => "heave-aware",
            Self::FlatDeck => "flat deck",
        }
    }
}

/// One landing on a heaving deck.
#[derive(Clone, Debug, Serialize)]
pub struct HeaveRow {
    pub algorithm: Algorithm,
    pub design: DeckDesign,
    /// The heave's phase at t = 0 [rad], amplitude [m] and period [s].
    pub phase_rad: f64,
    pub amplitude_m: f64,
    pub period_s: f64,
    pub landed: bool,
    pub landing_time_s: Option<f64>,
    pub max_safety_violation_m: f64,
    /// Climb rate relative to the deck [m/s] at the landed height and at contact.
    pub touchdown_speed_mps: Option<f64>,
    pub contact_speed_mps: Option<f64>,
    pub touchdown_distance_m: Option<f64>,
    /// Landed, no violation over `safety::SAFE_VIOLATION_M`, and met the deck at a relative
    /// speed in [`uav.wmin_land_mps`, 0].
    pub within_limits: bool,
}

/// Every algorithm with both designs from `phases` heave phases spread evenly over a period:
/// (algorithm, design, phase [rad]).
fn heave_cases(algorithms: &[Algorithm], phases: usize) -> Vec<(Algorithm, DeckDesign, f64)> {
    algorithms
        .iter()
        .flat_map(|&a| {
            [DeckDesign::HeaveAware, DeckDesign::FlatDeck]
                .into_iter()
                .flat_map(move |d| {
                    (0..phases)
                        .map(move |i| (a, d, std::f64::consts::TAU * i as f64 / phases as f64))
                })
        })
        .collect()
}

/// What a heave landing's summary says, local or SITL.
struct HeaveOutcome {
    landed: bool,
    landing_time_s: Option<f64>,
    max_safety_violation_m: f64,
    touchdown_speed_mps: Option<f64>,
    contact_speed_mps: Option<f64>,
    touchdown_distance_m: Option<f64>,
}

impl HeaveRow {
    /// The row of one case; within the limits when landed, no violation over
    /// `safety::SAFE_VIOLATION_M` and the contact speed in [`wmin_land`, 0].
    fn of(
        (algorithm, design, phase_rad): (Algorithm, DeckDesign, f64),
        (amplitude_m, period_s): (f64, f64),
        o: HeaveOutcome,
        wmin_land: f64,
    ) -> Self {
        let within_limits = o.landed
            && o.max_safety_violation_m <= rendezvous_core::safety::SAFE_VIOLATION_M
            && o.contact_speed_mps
                .is_some_and(|w| (wmin_land..=0.0).contains(&w));
        Self {
            algorithm,
            design,
            phase_rad,
            amplitude_m,
            period_s,
            landed: o.landed,
            landing_time_s: o.landing_time_s,
            max_safety_violation_m: o.max_safety_violation_m,
            touchdown_speed_mps: o.touchdown_speed_mps,
            contact_speed_mps: o.contact_speed_mps,
            touchdown_distance_m: o.touchdown_distance_m,
            within_limits,
        }
    }
}

/// Every algorithm, with both designs, on a deck heaving at `amplitude_m` and `period_s`
/// from `phases` phases spread evenly over a period, over the cores; the drone receives the
/// boat's heave frequency off by the fraction `omega_error` (0: as estimated).
pub fn heave(
    config: &Config,
    algorithms: &[Algorithm],
    phases: usize,
    amplitude_m: f64,
    period_s: f64,
    omega_error: f64,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<HeaveRow>, SimError> {
    let wmin_land = config.uav.wmin_land_mps;
    heave_cases(algorithms, phases)
        .into_par_iter()
        .map(|case| {
            let (a, design, phase_rad) = case;
            let mut c = config.clone();
            c.mpc.algorithm = a;
            c.scenario.heave_amplitude_m = amplitude_m;
            c.scenario.heave_period_s = period_s;
            c.scenario.heave_phase_rad = phase_rad;
            c.scenario.heave_estimate = design == DeckDesign::HeaveAware;
            let mut o = SimOptions::from_config(&c);
            o.deck_omega_error = omega_error;
            let s = sim::run(&c, &o, |_| {})?;
            progress();
            let outcome = HeaveOutcome {
                landed: s.landed,
                landing_time_s: s.landing_time_s,
                max_safety_violation_m: s.max_safety_violation_m,
                touchdown_speed_mps: s.touchdown_speed_mps,
                contact_speed_mps: s.contact_speed_mps,
                touchdown_distance_m: s.touchdown_distance_m,
            };
            Ok(HeaveRow::of(
                case,
                (amplitude_m, period_s),
                outcome,
                wmin_land,
            ))
        })
        .collect()
}

/// [`heave`] in the built-in SITL (real sockets, simulated clock): `scenario` flown from
/// `phases` heave phases with each algorithm and both designs. The scenario's heave must be
/// on (`[boat] heave_amplitude_m` > 0).
pub fn heave_sitl(
    config: &Config,
    scenario: &rendezvous_sitl::Scenario,
    algorithms: &[Algorithm],
    phases: usize,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<HeaveRow>, crate::BenchError> {
    use rendezvous_sitl::{Clock, SitlOptions, fly};
    let wmin_land = config.uav.wmin_land_mps;
    let heave = (
        scenario.boat.heave_amplitude_m,
        scenario.boat.heave_period_s,
    );
    heave_cases(algorithms, phases)
        .into_par_iter()
        .map(|case| {
            let (a, design, phase_rad) = case;
            let mut c = config.clone();
            c.mpc.algorithm = a;
            let mut sc = scenario.clone();
            sc.boat.heave_phase_rad = phase_rad;
            sc.boat.heave_estimate = design == DeckDesign::HeaveAware;
            let options = SitlOptions {
                clock: Clock::Sim,
                log_dir: None,
                peer_flood_hz: None,
                notify: None,
            };
            let s = fly(c, sc, options).map_err(crate::error::sitl_case(format!(
                "phase {phase_rad:.2} rad ({a})"
            )))?;
            progress();
            let outcome = HeaveOutcome {
                landed: s.landed,
                landing_time_s: s.landing_time_s.filter(|_| s.landed),
                max_safety_violation_m: s.max_safety_violation_m,
                touchdown_speed_mps: s.touchdown_speed_mps,
                contact_speed_mps: s.contact_speed_mps,
                touchdown_distance_m: s.touchdown_distance_m,
            };
            Ok(HeaveRow::of(case, heave, outcome, wmin_land))
        })
        .collect()
}

/// `bench heave`'s rows, with the link delay and frequency error they were flown with.
#[derive(Clone, Debug, Serialize)]
pub struct HeaveReport {
    pub delay_s: f64,
    pub omega_error: f64,
    pub rows: Vec<HeaveRow>,
}

impl HeaveReport {
    /// Heave-aware rows outside the limits (the campaign fails with any).
    pub fn failing(&self) -> usize {
        self.rows
            .iter()
            .filter(|r| r.design == DeckDesign::HeaveAware && !r.within_limits)
            .count()
    }
}

impl fmt::Display for HeaveReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "algorithm    design       phase     landed  time      violation  at 0.1 m    contact     within"
        )?;
        let w = |v: Option<f64>| v.map_or("-".into(), |w| format!("{w:+.3} m/s"));
        for r in &self.rows {
            writeln!(
                f,
                "{:<12} {:<12} {:>4.2} rad  {:<7} {:<9} {:>7.3} m  {:<11} {:<11} {}",
                r.algorithm.to_string(),
                r.design.name(),
                r.phase_rad,
                r.landed,
                r.landing_time_s.map_or("-".into(), |t| format!("{t:.2} s")),
                r.max_safety_violation_m,
                w(r.touchdown_speed_mps),
                w(r.contact_speed_mps),
                r.within_limits
            )?;
        }
        write!(
            f,
            "{} rows; heave-aware rows outside the limits: {}",
            self.rows.len(),
            self.failing()
        )
    }
}
