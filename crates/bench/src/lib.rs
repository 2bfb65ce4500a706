//! `rendezvous bench`: the thesis's experiments, measured on this machine, in the local
//! simulation ([`rendezvous_sitl::local`]: both vehicles on their linear models, a simulated link).
//!
//! - [`horizon`]: the thesis's §5.2 method — the longest N at which both the mean and the
//!   median control-step time stay under the step budget (Ts; cascading: the outer solve
//!   under c·Ts) — found by doubling then bisection instead of counting down.
//! - [`step`]: median, p99 and max of the drone's whole control step at one N (and the
//!   boat's, and the cascading outer solve's).
//! - [`landing`]: landing time, success and worst violation per algorithm, in the thesis
//!   scenario and in seeded randomised scenarios around it (Table 5.2's setting).
//! - [`delay`]: landing and safety against link delay, loss and a dropout.
//! - [`faults`]: every fault scenario in the SITL, each algorithm, scored safe or not.
//! - [`flood::flood`]: the setpoint stream's latency with junk flooding the peer port.
//! - [`soak::soak`]: an hour of real-time SITL landings with memory and descriptors sampled.
//!
//! Timing is wall time of the real code on this machine; runs of a campaign are spread over
//! the cores with rayon, except where timing is measured (one run at a time there, so that
//! runs do not compete for a core).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;

pub mod flood;
pub mod soak;

use rendezvous_core::config::{Algorithm, Config, Exchange};
use rendezvous_sitl::local::{self as sim, SimError, SimOptions, SimSummary};

/// Table 5.1: the longest horizon at 20 Hz (thesis, Python + CVXPY + OSQP on an Intel NUC).
pub fn thesis_max_horizon(a: Algorithm) -> usize {
    match a {
        Algorithm::Centralised => 68,
        Algorithm::Distributed => 79,
        Algorithm::Cascading => 260,
    }
}

/// Table 5.2: mean landing time [s], local setup, 100 runs.
pub fn thesis_landing_time_s(a: Algorithm) -> f64 {
    match a {
        Algorithm::Centralised => 15.64,
        Algorithm::Distributed => 15.41,
        Algorithm::Cascading => 36.43,
    }
}

/// Percentile summary [ms].
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Timing {
    pub mean_ms: f64,
    pub median_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
    pub samples: usize,
}

impl Timing {
    /// Nearest-rank percentiles (as `review` computes them) and the mean of the finite
    /// samples.
    pub fn of(v: &[f64]) -> Self {
        let finite: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
        if finite.is_empty() {
            return Self::default();
        }
        let p = rendezvous_review::Percentiles::of(&finite);
        Self {
            mean_ms: finite.iter().sum::<f64>() / finite.len() as f64,
            median_ms: p.p50,
            p99_ms: p.p99,
            max_ms: p.max,
            samples: finite.len(),
        }
    }
}

/// What one algorithm's steps cost at one horizon.
#[derive(Clone, Debug, Serialize)]
pub struct StepResult {
    pub algorithm: Algorithm,
    pub horizon: usize,
    pub runs: usize,
    pub steps: usize,
    /// The drone's whole control step (for cascading: the inner step; see `outer`).
    pub median_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
    pub mean_ms: f64,
    pub drone: Timing,
    /// The boat's step (distributed and cascading solve there too).
    pub boat: Timing,
    /// Cascading: the outer solves (drone and boat), each due within c·Ts.
    pub outer: Option<Timing>,
}

/// Times `runs` landings of at most `steps` steps each at horizon `n`, one after another.
pub fn step(
    config: &Config,
    algorithm: Algorithm,
    n: usize,
    runs: usize,
    steps: usize,
) -> Result<StepResult, SimError> {
    let mut config = config.clone();
    config.mpc.algorithm = algorithm;
    config.mpc.horizon.set(algorithm, n);
    config.scenario.max_steps = steps;
    let options = SimOptions::from_config(&config);
    let (mut drone, mut boat, mut outer) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..runs.max(1) {
        sim::run(&config, &options, |row| {
            drone.push(row.uav_step_ms);
            boat.push(row.usv_step_ms);
            if algorithm == Algorithm::Cascading {
                for v in [row.uav_solve_ms, row.usv_solve_ms] {
                    if v > 0.0 {
                        outer.push(v);
                    }
                }
            }
        })?;
    }
    let d = Timing::of(&drone);
    Ok(StepResult {
        algorithm,
        horizon: n,
        runs: runs.max(1),
        steps,
        median_ms: d.median_ms,
        p99_ms: d.p99_ms,
        max_ms: d.max_ms,
        mean_ms: d.mean_ms,
        drone: d,
        boat: Timing::of(&boat),
        outer: (algorithm == Algorithm::Cascading).then(|| Timing::of(&outer)),
    })
}

/// The longest horizon at the configured rate.
#[derive(Clone, Debug, Serialize)]
pub struct HorizonResult {
    pub algorithm: Algorithm,
    pub max_horizon: usize,
    pub runs: usize,
    pub steps: usize,
    /// The budget the mean and median had to stay under [ms]: Ts, or c·Ts for cascading.
    pub budget_ms: f64,
    /// The measured figure at `max_horizon` (mean and median of what is judged).
    pub mean_ms: f64,
    pub median_ms: f64,
    /// Every horizon tried, in order, with whether it passed.
    pub tried: Vec<(usize, bool)>,
    /// Table 5.1's value, for comparison.
    pub thesis_max_horizon: usize,
    /// The search stopped at the cap without failing.
    pub capped: bool,
}

/// What the thesis judged: the drone's and the boat's steps (both must pass); for
/// cascading, the outer solves against c·Ts.
fn passes(r: &StepResult, budget_ms: f64) -> (bool, f64, f64) {
    match &r.outer {
        Some(o) => (
            o.mean_ms < budget_ms && o.median_ms < budget_ms,
            o.mean_ms,
            o.median_ms,
        ),
        None => {
            let worst_mean = r.drone.mean_ms.max(r.boat.mean_ms);
            let worst_median = r.drone.median_ms.max(r.boat.median_ms);
            (
                worst_mean < budget_ms && worst_median < budget_ms,
                worst_mean,
                worst_median,
            )
        }
    }
}

/// The largest N ≤ `cap` for which `fits` holds, assuming it holds below some threshold
/// and not above: doubling from 64, then bisection to within 2 % (or one step). Returns
/// (N, capped) where `capped` says that `cap` itself fitted. 0 when even N = 1 does not fit.
pub fn search(cap: usize, mut fits: impl FnMut(usize) -> bool) -> (usize, bool) {
    let cap = cap.max(1);
    let mut lo = 0usize;
    let mut n = 64usize.min(cap);
    let mut hi = loop {
        if !fits(n) {
            break n;
        }
        lo = n;
        if n >= cap {
            return (lo, true);
        }
        n = (n * 2).min(cap);
    };
    // Invariant: lo fits (or is 0), hi does not.
    while hi - lo > 1 && (hi - lo) as f64 > 0.02 * lo as f64 {
        let mid = lo + (hi - lo) / 2;
        if fits(mid.max(1)) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    (lo, false)
}

/// [`search`] over measured step times. `progress` is told each horizon tried.
pub fn horizon(
    config: &Config,
    algorithm: Algorithm,
    runs: usize,
    steps: usize,
    cap: usize,
    mut progress: impl FnMut(usize, bool),
) -> Result<HorizonResult, SimError> {
    let ts_ms = config.ts() * 1e3;
    let budget_ms = match algorithm {
        Algorithm::Cascading => ts_ms * config.cascading.c as f64,
        _ => ts_ms,
    };
    let mut tried = Vec::new();
    let mut at = |n: usize, tried: &mut Vec<(usize, bool)>| -> Result<(bool, f64, f64), SimError> {
        let r = step(config, algorithm, n, runs, steps)?;
        let out = passes(&r, budget_ms);
        tried.push((n, out.0));
        progress(n, out.0);
        Ok(out)
    };
    let mut last = (0.0, 0.0);
    let mut err = None;
    let (max_horizon, capped) = search(cap, |n| {
        if err.is_some() {
            return false;
        }
        match at(n, &mut tried) {
            Ok((ok, mean, median)) => {
                if ok {
                    last = (mean, median);
                }
                ok
            }
            Err(e) => {
                err = Some(e);
                false
            }
        }
    });
    if let Some(e) = err {
        return Err(e);
    }
    let lo = (max_horizon, last.0, last.1);
    Ok(HorizonResult {
        algorithm,
        max_horizon: lo.0,
        runs,
        steps,
        budget_ms,
        mean_ms: lo.1,
        median_ms: lo.2,
        tried,
        thesis_max_horizon: thesis_max_horizon(algorithm),
        capped,
    })
}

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
    }
}

/// The randomised scenario `k` around the thesis one: drone and boat start up to 5 m away
/// from their thesis positions, the drone 6–8 m up, the boat drifting at up to 0.5 m/s,
/// an acceleration disturbance of 0.05 m/s² on both.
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
    c
}

/// `runs` randomised landings and the thesis one, per algorithm, over the cores.
/// `progress` is told each finished landing.
pub fn landing(
    config: &Config,
    algorithms: &[Algorithm],
    runs: usize,
    seed: u64,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<LandingRow>, SimError> {
    let mut rows = Vec::new();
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
        rows.push(landing_row(a, "thesis", &[thesis], config.ts()));
        rows.push(landing_row(a, "randomised", &random?, config.ts()));
    }
    Ok(rows)
}

/// One link condition's landing.
#[derive(Clone, Debug, Serialize)]
pub struct DelayRow {
    pub algorithm: Algorithm,
    /// Distributed: how the vehicles take turns (`token` or `every_step`); `null` otherwise.
    pub exchange: Option<Exchange>,
    /// One-way delay [s]; `direction` says which way.
    pub delay_s: f64,
    /// `both`, `to_boat` (drone → boat only) or `to_drone` (boat → drone only).
    pub direction: Direction,
    pub loss: f64,
    /// Steps [from, to) of a total outage, if any.
    pub dropout: Option<(usize, usize)>,
    pub landed: bool,
    pub landing_time_s: Option<f64>,
    pub max_safety_violation_m: f64,
    /// Smallest margin [m/s] of the climb rate over the touchdown limits (≥ 0: within).
    pub min_touchdown_speed_margin_mps: f64,
    pub touchdown_speed_mps: Option<f64>,
    pub touchdown_distance_m: Option<f64>,
    pub peer_lost_steps: u64,
    pub fallback_steps: u64,
}

/// Which way a delay applies.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    Both,
    ToBoat,
    ToDrone,
}

impl Direction {
    pub fn name(self) -> &'static str {
        match self {
            Self::Both => "both",
            Self::ToBoat => "to boat",
            Self::ToDrone => "to drone",
        }
    }
}

/// One link condition: one-way delay [s] and its direction, loss probability, outage steps
/// [from, to).
pub type LinkCondition = (f64, Direction, f64, Option<(usize, usize)>);

/// The link conditions of `rendezvous bench delay`.
pub fn delay_conditions() -> Vec<LinkCondition> {
    let mut v: Vec<_> = [0.0, 0.05, 0.1, 0.2, 0.5, 0.75, 1.0]
        .into_iter()
        .map(|d| (d, Direction::Both, 0.0, None))
        .collect();
    for d in [0.5, 0.75, 1.0] {
        v.push((d, Direction::ToBoat, 0.0, None));
        v.push((d, Direction::ToDrone, 0.0, None));
    }
    v.extend(
        [0.1, 0.25, 0.5]
            .into_iter()
            .map(|l| (0.0, Direction::Both, l, None)),
    );
    v.push((0.2, Direction::Both, 0.1, None));
    v.push((0.0, Direction::Both, 0.0, Some((80, 130))));
    v
}

/// Every algorithm under every condition, over the cores (3 seeds where loss is random:
/// the worst is kept). Distributed is flown with both exchanges.
pub fn delay(
    config: &Config,
    algorithms: &[Algorithm],
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<DelayRow>, SimError> {
    let ts = config.ts();
    let variants: Vec<(Algorithm, Option<Exchange>)> = algorithms
        .iter()
        .flat_map(|&a| match a {
            Algorithm::Distributed => {
                vec![(a, Some(Exchange::Token)), (a, Some(Exchange::EveryStep))]
            }
            _ => vec![(a, None)],
        })
        .collect();
    let cases: Vec<((Algorithm, Option<Exchange>), LinkCondition)> = variants
        .iter()
        .flat_map(|&v| delay_conditions().into_iter().map(move |c| (v, c)))
        .collect();
    cases
        .into_par_iter()
        .map(|((a, exchange), (delay_s, direction, loss, dropout))| {
            let seeds: &[u64] = if loss > 0.0 { &[0, 1, 2] } else { &[0] };
            let mut worst: Option<SimSummary> = None;
            let steps = (delay_s / ts).round() as usize;
            for &seed in seeds {
                let mut c = config.clone();
                c.mpc.algorithm = a;
                if let Some(e) = exchange {
                    c.distributed.exchange = e;
                }
                c.scenario.delay_steps = if direction == Direction::Both {
                    steps
                } else {
                    0
                };
                c.scenario.loss = loss;
                c.scenario.seed = seed;
                let mut o = SimOptions::from_config(&c);
                match direction {
                    Direction::Both => {}
                    Direction::ToBoat => o.delay_to_boat_steps = Some(steps),
                    Direction::ToDrone => o.delay_to_drone_steps = Some(steps),
                }
                o.dropout_steps = dropout;
                o.solver_time_limit = false;
                let s = sim::run(&c, &o, |_| {})?;
                let worse = worst.as_ref().is_none_or(|w| {
                    (!s.landed && w.landed)
                        || s.max_safety_violation_m > w.max_safety_violation_m
                        || s.landing_time_s.unwrap_or(f64::INFINITY)
                            > w.landing_time_s.unwrap_or(f64::INFINITY)
                });
                if worse {
                    worst = Some(s);
                }
            }
            progress();
            let s = worst.expect("at least one seed");
            Ok(DelayRow {
                algorithm: a,
                exchange,
                delay_s,
                direction,
                loss,
                dropout,
                landed: s.landed,
                landing_time_s: s.landing_time_s,
                max_safety_violation_m: s.max_safety_violation_m,
                min_touchdown_speed_margin_mps: s.min_touchdown_speed_margin_mps,
                touchdown_speed_mps: s.touchdown_speed_mps,
                touchdown_distance_m: s.touchdown_distance_m,
                peer_lost_steps: s.peer_lost_steps,
                fallback_steps: s.fallback_steps,
            })
        })
        .collect()
}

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
) -> anyhow::Result<Vec<HeaveRow>> {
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
            };
            let s = fly(c, sc, options)
                .map_err(|e| anyhow::anyhow!("phase {phase_rad:.2} rad ({a}): {e}"))?;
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

/// One landing with the boat keeping its own course (`[usv] course_*`).
#[derive(Clone, Debug, Serialize)]
pub struct CourseRow {
    pub algorithm: Algorithm,
    pub course_weight: f64,
    pub course_mps: [f64; 2],
    pub landed: bool,
    pub landing_time_s: Option<f64>,
    pub max_safety_violation_m: f64,
    pub touchdown_distance_m: Option<f64>,
    /// RMS of the boat's velocity error from its course over the flight [m/s].
    pub course_speed_error_rms_mps: f64,
    /// How far the boat is, when the flight ends, from where keeping its course from the
    /// start would have put it [m].
    pub course_position_error_m: f64,
}

/// The trade-off of the boat's own objective: each algorithm in the thesis scenario with the
/// boat under way at `course_mps` from the start and weighting its course by each of
/// `weights`, over the cores.
pub fn course(
    config: &Config,
    algorithms: &[Algorithm],
    weights: &[f64],
    course_mps: [f64; 2],
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<CourseRow>, SimError> {
    let cases: Vec<(Algorithm, f64)> = algorithms
        .iter()
        .flat_map(|&a| weights.iter().map(move |&w| (a, w)))
        .collect();
    cases
        .into_par_iter()
        .map(|(a, w)| {
            let mut c = config.clone();
            c.mpc.algorithm = a;
            c.usv.course_mps = course_mps;
            c.usv.course_weight = w;
            c.scenario.usv_velocity_mps = course_mps;
            let o = SimOptions::from_config(&c);
            let start = c.scenario.usv_position_m;
            let (mut sq, mut n, mut last) = (0.0, 0usize, None);
            let s = sim::run(&c, &o, |r| {
                sq += (r.usv_vx - course_mps[0]).powi(2) + (r.usv_vy - course_mps[1]).powi(2);
                n += 1;
                last = Some((r.t_s, r.usv_px, r.usv_py));
            })?;
            progress();
            let course_position_error_m = last.map_or(0.0, |(t, px, py)| {
                (px - (start[0] + course_mps[0] * t)).hypot(py - (start[1] + course_mps[1] * t))
            });
            Ok(CourseRow {
                algorithm: a,
                course_weight: w,
                course_mps,
                landed: s.landed,
                landing_time_s: s.landing_time_s,
                max_safety_violation_m: s.max_safety_violation_m,
                touchdown_distance_m: s.touchdown_distance_m,
                course_speed_error_rms_mps: (sq / n.max(1) as f64).sqrt(),
                course_position_error_m,
            })
        })
        .collect()
}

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
) -> anyhow::Result<Vec<FaultRow>> {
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
            };
            let s = fly(c.clone(), scenario.clone(), options)
                .map_err(|e| anyhow::anyhow!("{name} ({a}): {e}"))?;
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
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn search_finds_the_threshold_within_two_percent_and_few_tries() {
        for threshold in [1usize, 5, 63, 64, 65, 100, 1000, 5003, 20_000, 65_535] {
            let mut tries = 0;
            let (n, capped) = search(65_536, |n| {
                tries += 1;
                n <= threshold
            });
            assert!(!capped);
            assert!(n <= threshold, "{n} > {threshold}");
            assert!(
                (threshold - n) as f64 <= 0.02 * threshold as f64 + 1.0,
                "{n} too far below {threshold}"
            );
            assert!(tries <= 20, "{tries} tries for {threshold}");
        }
        assert_eq!(search(65_536, |_| true), (65_536, true));
        assert_eq!(search(100, |_| true), (100, true));
        assert_eq!(search(65_536, |_| false), (0, false));
    }

    #[test]
    fn percentiles_are_ranks_of_the_finite_samples() {
        let v: Vec<f64> = (1..=100).map(f64::from).chain([f64::NAN]).collect();
        let t = Timing::of(&v);
        assert_eq!(t.samples, 100);
        assert_eq!(t.median_ms, 50.0);
        assert_eq!(t.p99_ms, 99.0);
        assert_eq!(t.max_ms, 100.0);
        assert!((t.mean_ms - 50.5).abs() < 1e-12);
        assert_eq!(Timing::of(&[]), Timing::default());
    }

    #[test]
    fn randomised_scenarios_are_seeded_and_differ() {
        let c = Config::default();
        let a = randomised(&c, 7, 3);
        assert_eq!(
            a.scenario.uav_position_m,
            randomised(&c, 7, 3).scenario.uav_position_m
        );
        assert_ne!(
            a.scenario.uav_position_m,
            randomised(&c, 7, 4).scenario.uav_position_m
        );
        assert!((6.0..8.0).contains(&a.scenario.uav_height_m));
    }
}
