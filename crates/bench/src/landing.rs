//! `bench landing`: landing time, success and worst violation per algorithm, in the thesis
//! scenario and in seeded randomised scenarios around it (thesis Table 5.2's setting), over
//! the cores.

use std::fmt;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;

use crate::thesis_landing_time_s;
use rendezvous_core::config::{Algorithm, Config};
use rendezvous_sitl::local::{self as sim, SimError, SimOptions, SimSummary};

/// One algorithm's landings in one kind of scenario.
#[derive(Clone, Debug, Serialize)]
pub struct LandingRow {
    pub algorithm: Algorithm,
    /// `thesis` (the scenario of PARAMETERS.md) or `randomised` (seeded, around it).
    pub scenario: String,
    pub runs: usize,
    pub success_rate: f64,
    pub mean_landing_time_s: Option<f64>,
    pub median_landing_time_s: Option<f64>,
    pub max_landing_time_s: Option<f64>,
    pub max_safety_violation_m: f64,
    /// The one-way link delay flown [s] (both ways; `bench landing --delay-s`).
    pub delay_s: f64,
    /// Farthest touchdown from the deck centre [m], and the slowest and fastest touchdown
    /// climb rates [m/s] (negative: descending), over the landings.
    pub max_touchdown_distance_m: Option<f64>,
    pub touchdown_speed_range_mps: Option<[f64; 2]>,
    /// Smallest margin [m/s] of the climb rate over the touchdown limits (≥ 0: within).
    pub min_touchdown_speed_margin_mps: f64,
    /// Table 5.2's mean, for comparison.
    pub thesis_mean_landing_time_s: f64,
    /// The time-optimal landing (`bench bound`, the disc, no margin) from the row's start, and
    /// the landing time over it: for the randomised row, the means over its runs.
    pub time_optimal_s: Option<f64>,
    pub landing_time_ratio: Option<f64>,
}

/// A landing counts as a success when it lands with no violation over this (the library's
/// one bound, `safety::SAFE_VIOLATION_M`).
pub use rendezvous_core::safety::SAFE_VIOLATION_M;

fn landing_row(
    algorithm: Algorithm,
    scenario: &str,
    results: &[SimSummary],
    ts: f64,
) -> LandingRow {
    let ok: Vec<&SimSummary> = results
        .iter()
        .filter(|s| s.landed && s.max_safety_violation_m <= SAFE_VIOLATION_M)
        .collect();
    let mut times: Vec<f64> = results.iter().filter_map(|s| s.landing_time_s).collect();
    times.sort_by(f64::total_cmp);
    LandingRow {
        algorithm,
        scenario: scenario.into(),
        runs: results.len(),
        success_rate: ok.len() as f64 / results.len().max(1) as f64,
        mean_landing_time_s: (!times.is_empty())
            .then(|| times.iter().sum::<f64>() / times.len() as f64),
        median_landing_time_s: times.get(times.len() / 2).copied(),
        max_landing_time_s: times.last().copied(),
        max_safety_violation_m: results
            .iter()
            .map(|s| s.max_safety_violation_m)
            .fold(0.0, f64::max),
        delay_s: results.first().map_or(0.0, |s| s.delay_steps as f64 * ts),
        max_touchdown_distance_m: results
            .iter()
            .filter_map(|s| s.touchdown_distance_m)
            .reduce(f64::max),
        touchdown_speed_range_mps: results
            .iter()
            .filter_map(|s| s.touchdown_speed_mps)
            .fold(None, |r: Option<[f64; 2]>, w| {
                Some(r.map_or([w, w], |[lo, hi]| [lo.min(w), hi.max(w)]))
            }),
        min_touchdown_speed_margin_mps: results
            .iter()
            .map(|s| s.min_touchdown_speed_margin_mps)
            .fold(f64::INFINITY, f64::min),
        thesis_mean_landing_time_s: thesis_landing_time_s(algorithm),
        time_optimal_s: None,
        landing_time_ratio: None,
    }
}

/// The bound for `c`'s start (`None` if no landing is possible within the search).
fn bound_s(c: &Config) -> Option<f64> {
    crate::bound::bound(c, crate::bound::DistanceRule::Disc, false)
        .ok()
        .map(|b| b.time_optimal_s)
}

/// Fills `row`'s bound and ratio from each run's landing time and bound.
fn with_ratio(mut row: LandingRow, results: &[SimSummary], bounds: &[Option<f64>]) -> LandingRow {
    let pairs: Vec<(f64, f64)> = results
        .iter()
        .zip(bounds)
        .filter_map(|(s, b)| Some((s.landing_time_s?, (*b)?)))
        .collect();
    if !pairs.is_empty() {
        let n = pairs.len() as f64;
        row.time_optimal_s = Some(pairs.iter().map(|p| p.1).sum::<f64>() / n);
        row.landing_time_ratio = Some(pairs.iter().map(|p| p.0 / p.1).sum::<f64>() / n);
    }
    row
}

/// The randomised scenario `k` around the thesis one: drone and boat start up to 5 m away
/// from their thesis positions, the drone 6–8 m up, the boat drifting at up to 0.5 m/s,
/// an acceleration disturbance of 0.05 m/s² on both. Beside a vessel that does not
/// cooperate (`usv.cooperative = false`) the vessel is under way instead: up to
/// [`VESSEL_MAX_SPEED_MPS`] on any course, turning at up to [`VESSEL_MAX_TURN_DEG_S`] either
/// way (drawn after the rest, so the other draws are the cooperative scenario's).
pub fn randomised(config: &Config, seed: u64, k: usize) -> Config {
    let mut c = config.clone();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let s = &mut c.scenario;
    for v in s
        .uav_position_m
        .iter_mut()
        .chain(s.usv_position_m.iter_mut())
    {
        *v += rng.random_range(-5.0..5.0);
    }
    s.uav_height_m = rng.random_range(6.0..8.0);
    s.usv_velocity_mps = [rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5)];
    s.accel_noise_mps2 = 0.05;
    s.seed = seed.wrapping_add(k as u64);
    if !c.usv.cooperative {
        let speed = rng.random_range(0.0..VESSEL_MAX_SPEED_MPS);
        let course = rng.random_range(0.0..std::f64::consts::TAU);
        s.usv_velocity_mps = [speed * course.cos(), speed * course.sin()];
        s.vessel_turn_rate_deg_s = rng.random_range(-VESSEL_MAX_TURN_DEG_S..VESSEL_MAX_TURN_DEG_S);
        // A vessel running away at 5 m/s takes the drone longer to reach than 50 s allow.
        s.max_steps = s
            .max_steps
            .max((VESSEL_MAX_FLIGHT_S / c.timing.ts_s).round() as usize);
    }
    c
}

/// The randomised vessel's fastest speed [m/s] and turn rate [°/s] (`bench landing` beside a
/// vessel that does not cooperate), and the longest flight allowed [s].
pub const VESSEL_MAX_SPEED_MPS: f64 = 5.0;
pub const VESSEL_MAX_TURN_DEG_S: f64 = 2.0;
pub const VESSEL_MAX_FLIGHT_S: f64 = 100.0;

/// `runs` randomised landings and the thesis one, per algorithm, over the cores.
/// `progress` is told each finished landing.
pub fn landing(
    config: &Config,
    algorithms: &[Algorithm],
    runs: usize,
    seed: u64,
    progress: &(dyn Fn() + Sync),
) -> Result<LandingReport, SimError> {
    let mut rows = Vec::new();
    // The bounds do not depend on the algorithm: one per start, shared.
    let thesis_bound = bound_s(config);
    let bounds: Vec<Option<f64>> = (0..runs)
        .into_par_iter()
        .map(|k| bound_s(&randomised(config, seed, k)))
        .collect();
    for &a in algorithms {
        let mut base = config.clone();
        base.mpc.algorithm = a;
        let fly = |c: &Config| {
            let mut o = SimOptions::from_config(c);
            o.solver_time_limit = false;
            let r = sim::run(c, &o, |_| {});
            progress();
            r
        };
        let thesis = fly(&base)?;
        let random: Result<Vec<SimSummary>, SimError> = (0..runs)
            .into_par_iter()
            .map(|k| fly(&randomised(&base, seed, k)))
            .collect();
        let random = random?;
        rows.push(with_ratio(
            landing_row(a, "thesis", std::slice::from_ref(&thesis), config.ts()),
            &[thesis],
            &[thesis_bound],
        ));
        rows.push(with_ratio(
            landing_row(a, "randomised", &random, config.ts()),
            &random,
            &bounds,
        ));
    }
    Ok(LandingReport { rows })
}

/// `bench landing`'s rows (as JSON: `{"rows": […]}`).
#[derive(Clone, Debug, Serialize)]
pub struct LandingReport {
    pub rows: Vec<LandingRow>,
}

impl fmt::Display for LandingReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "algorithm    scenario    runs  success  mean     median   max      worst violation  touchdown: farthest  speeds             margin   thesis mean  bound    ratio"
        )?;
        let t = |v: Option<f64>| v.map_or("    -  ".into(), |v| format!("{v:6.2} s"));
        for r in &self.rows {
            write!(
                f,
                "\n{:<12} {:<10} {:>5}  {:>6.1} %  {} {} {}  {:>8.3} m      {:<19} {:<18} {:>+6.3}   {:.2} s      {} {}",
                r.algorithm.to_string(),
                r.scenario,
                r.runs,
                100.0 * r.success_rate,
                t(r.mean_landing_time_s),
                t(r.median_landing_time_s),
                t(r.max_landing_time_s),
                r.max_safety_violation_m,
                r.max_touchdown_distance_m
                    .map_or("-".into(), |d| format!("{d:.3} m")),
                r.touchdown_speed_range_mps
                    .map_or("-".into(), |[a, b]| format!("{a:+.2}…{b:+.2} m/s")),
                r.min_touchdown_speed_margin_mps,
                r.thesis_mean_landing_time_s,
                t(r.time_optimal_s),
                r.landing_time_ratio
                    .map_or("-".into(), |x| format!("{x:.3}×"))
            )?;
        }
        Ok(())
    }
}
