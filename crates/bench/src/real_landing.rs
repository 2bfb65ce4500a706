//! `bench landing --ardupilot DIR` / `--px4 DIR`: a Monte Carlo of landings against the real
//! firmware. Run `k` of a campaign with seed `S` is drawn from its own generator (seed
//! `S`, index `k`: the same run is the same flight setting on any machine, in any shard):
//!
//! - the drone's start: 6–9 m up, the boat 20–40 m away on any bearing;
//! - the boat (the boat daemon's simulated hull): at rest or under way at up to 1 m/s on any
//!   heading;
//! - on ArduPilot the wind: up to 4 m/s steady from anywhere, with up to 1 m/s of gusts (PX4's
//!   SIH flies no wind);
//! - the algorithm, in turn (unless one is given).
//!
//! Each run is scored as a real fault row is ([`crate::real_faults::real_outcome`]): landed
//! (`landed_safely`), `autopilot_took_over`, `handed_over`, `unsafe`; one JSON line per run
//! ([`RealRun`]). `--shard I/N` flies the runs with `k % N == I`, so N machines (a Slurm job
//! array, a Kubernetes Indexed Job) fly one campaign between them; `--out FILE` appends each
//! run's line as it ends and skips the runs already in it (resumable); `bench merge FILES…`
//! builds the table ([`MonteCarloReport`]) from the lines of all shards.

use std::fmt;
use std::io::Write;
use std::path::Path;
use std::sync::{Arc, Mutex};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use rendezvous_core::config::{Algorithm, Config};
use rendezvous_sitl::injection::RealOutcome;
use rendezvous_sitl::real::RealDrone;
use rendezvous_sitl::{Scenario, SitlSummary};

/// One landing of the Monte Carlo: its setting and how it ended (one JSON line).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RealRun {
    /// The run's index in the campaign, and the campaign's seed: `--seed SEED --runs K+1
    /// --shard K/K+1` flies it again alone.
    pub run: usize,
    pub seed: u64,
    pub autopilot: String,
    pub algorithm: Algorithm,
    /// `landed_safely`, `autopilot_took_over`, `handed_over` or `unsafe` (and `not_flown` when
    /// the vehicles could not be started, twice).
    pub outcome: String,
    pub unsafe_because: Vec<String>,
    pub landing_time_s: Option<f64>,
    /// While the daemon commanded: the climb rate at contact, the touchdown's distance from
    /// the deck centre, the deepest entry into the unsafe region.
    pub contact_speed_mps: Option<f64>,
    pub touchdown_distance_m: Option<f64>,
    pub max_safety_violation_m: Option<f64>,
    pub exit_cause: Option<String>,
    pub final_mode: Option<String>,
    /// The setting: the drone's height, the boat's start relative to the drone (east,
    /// north) and velocity, the wind toward (east, north) and its gusts.
    pub height_m: f64,
    pub boat_offset_m: [f64; 2],
    pub boat_velocity_mps: [f64; 2],
    pub wind_mps: [f64; 2],
    pub gust_std_mps: f64,
}

/// The setting of run `k` of campaign `seed`, on `base` (the thesis scenario), for
/// `autopilot`: the scenario, and the algorithm when none is fixed.
pub fn draw(base: &Scenario, seed: u64, k: usize, wind: bool) -> (Scenario, Algorithm) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let mut s = base.clone();
    s.drone.position_m = [0.0, 0.0];
    s.drone.height_m = rng.random_range(6.0..9.0);
    let (range, bearing) = (
        rng.random_range(20.0..40.0),
        rng.random_range(0.0..std::f64::consts::TAU),
    );
    s.boat.position_m = [range * bearing.cos(), range * bearing.sin()];
    let (speed, course) = (
        if rng.random_bool(0.3) {
            0.0
        } else {
            rng.random_range(0.0..1.0)
        },
        rng.random_range(0.0..std::f64::consts::TAU),
    );
    s.boat.velocity_mps = [speed * course.cos(), speed * course.sin()];
    s.boat.heading_deg = course.to_degrees();
    let (w, from) = (
        rng.random_range(0.0..4.0),
        rng.random_range(0.0..std::f64::consts::TAU),
    );
    let gust = rng.random_range(0.0..1.0);
    if wind {
        s.wind.steady_mps = [w * from.cos(), w * from.sin()];
        s.wind.gust_std_mps = gust;
    } else {
        s.wind.steady_mps = [0.0, 0.0];
        s.wind.gust_std_mps = 0.0;
    }
    s.seed = seed.wrapping_add(k as u64);
    (s, Algorithm::ALL[k % Algorithm::ALL.len()])
}

/// The thesis scenario for `autopilot` with the autopilot parameters docs/deploy.md asks
/// for (as the fault rows fly them): the base every run is drawn on.
pub fn deployed_thesis(autopilot: rendezvous_core::mavlink::Autopilot) -> Scenario {
    use rendezvous_core::mavlink::Autopilot;
    let mut s = Scenario::thesis();
    s.autopilot = autopilot;
    s.drone.climb_response = Default::default();
    let params: &[(&str, f32)] = match autopilot {
        Autopilot::Ardupilot => &[
            ("GUID_TIMEOUT", 0.3),
            ("SYSID_MYGCS", 1.0),
            ("FS_GCS_ENABLE", 1.0),
            ("FS_GCS_TIMEOUT", 2.0),
            ("FS_OPTIONS", 24.0),
        ],
        Autopilot::Px4 => &[("COM_OF_LOSS_T", 0.3), ("COM_OBL_RC_ACT", 5.0)],
    };
    s.autopilot_params = params.iter().map(|(k, v)| (k.to_string(), *v)).collect();
    s
}

/// How to fly the Monte Carlo.
pub struct MonteCarlo<'a> {
    pub drone: RealDrone<'static>,
    pub runs: usize,
    pub seed: u64,
    /// `(I, N)`: only the runs with `k % N == I`.
    pub shard: (usize, usize),
    pub parallel: usize,
    /// The lines of runs already flown are read from here and each new one appended.
    pub out: Option<&'a Path>,
    pub log_dir: Option<&'a Path>,
}

/// Flies the campaign's runs (those of the shard, not yet in `out`), `parallel` at a time;
/// each run's line is appended to `out` as it ends. Returns every run of the shard, the ones
/// read from `out` included.
pub fn real_landing(
    config: &Config,
    algorithm: Option<Algorithm>,
    mc: &MonteCarlo<'_>,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<RealRun>, crate::BenchError> {
    let mut done: Vec<RealRun> = match mc.out {
        Some(p) if p.exists() => read_runs(p)?
            .into_iter()
            .filter(|r| r.seed == mc.seed)
            .collect(),
        _ => Vec::new(),
    };
    let flown: std::collections::BTreeSet<usize> = done.iter().map(|r| r.run).collect();
    let (shard, shards) = mc.shard;
    let todo: Vec<usize> = (0..mc.runs)
        .filter(|k| k % shards.max(1) == shard && !flown.contains(k))
        .collect();
    let autopilot = mc.drone.autopilot();
    let wind = matches!(mc.drone, RealDrone::Ardupilot(_));
    let base = deployed_thesis(autopilot);
    let sink = match mc.out {
        Some(p) => Some(Arc::new(Mutex::new(
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(p)
                .map_err(|error| crate::BenchError::RunFile {
                    path: p.display().to_string(),
                    error,
                })?,
        ))),
        None => None,
    };
    let runtime = rendezvous_sitl::runtime(rendezvous_sitl::Clock::Wall)?;
    let log_dir = mc.log_dir.map(Path::to_path_buf);
    let new = runtime.block_on(async {
        let gate = Arc::new(tokio::sync::Semaphore::new(mc.parallel.max(1)));
        let mut flights = tokio::task::JoinSet::new();
        for (i, k) in todo.into_iter().enumerate() {
            let (scenario, drawn) = draw(&base, mc.seed, k, wind);
            let mut c = config.clone();
            c.mpc.algorithm = algorithm.unwrap_or(drawn);
            let (gate, drone, log_dir, seed) = (gate.clone(), mc.drone, log_dir.clone(), mc.seed);
            flights.spawn(async move {
                let _slot = gate.acquire_owned().await;
                tokio::time::sleep(std::time::Duration::from_millis(500 * (i as u64 % 8))).await;
                let folder = log_dir.as_ref().map(|d| d.join(format!("run-{k}")));
                let what = format!("run {k}");
                match crate::real_faults::fly_real(&c, &scenario, drone, folder, &what).await {
                    Ok(s) => run_line(&c, seed, k, &scenario, Some(&s), None),
                    Err(e) => run_line(&c, seed, k, &scenario, None, Some(e.to_string())),
                }
            });
        }
        let mut new = Vec::new();
        while let Some(joined) = flights.join_next().await {
            let line = joined.map_err(|e| crate::BenchError::Io(std::io::Error::other(e)))?;
            if let Some(sink) = &sink {
                let mut f = sink.lock().map_err(|_| std::io::Error::other("poisoned"))?;
                writeln!(
                    f,
                    "{}",
                    serde_json::to_string(&line).map_err(std::io::Error::other)?
                )?;
                f.flush()?;
            }
            progress();
            new.push(line);
        }
        Ok::<_, crate::BenchError>(new)
    })?;
    done.extend(new);
    done.sort_by_key(|r| r.run);
    Ok(done)
}

/// Run `k`'s line, from its summary (or the error that kept it from flying).
fn run_line(
    config: &Config,
    seed: u64,
    k: usize,
    scenario: &Scenario,
    s: Option<&SitlSummary>,
    error: Option<String>,
) -> RealRun {
    let (outcome, why) = match s {
        Some(s) => {
            let (o, why) =
                crate::real_faults::real_outcome(config, s, crate::real_faults::TAKEOVER_GRACE_S);
            let name = match o {
                RealOutcome::Landed => "landed_safely",
                other => other.name(),
            };
            (name.to_string(), why)
        }
        None => ("not_flown".to_string(), error.into_iter().collect()),
    };
    let real = s.and_then(|s| s.real_autopilot.as_ref());
    let scored = s.map(crate::real_faults::scored_part);
    RealRun {
        run: k,
        seed,
        autopilot: format!("{:?}", scenario.autopilot).to_lowercase(),
        algorithm: config.mpc.algorithm,
        landing_time_s: s
            .and_then(|s| s.landing_time_s)
            .filter(|_| outcome == "landed_safely"),
        outcome,
        unsafe_because: why,
        contact_speed_mps: scored.as_ref().and_then(|c| c.contact_speed_mps),
        touchdown_distance_m: scored.as_ref().and_then(|c| c.touchdown_distance_m),
        max_safety_violation_m: scored.as_ref().map(|c| c.max_safety_violation_m),
        exit_cause: s.and_then(|s| s.drone.exit.as_ref().map(|e| e.cause.name().to_string())),
        final_mode: real.and_then(|r| r.final_mode.clone()),
        height_m: scenario.drone.height_m,
        boat_offset_m: scenario.boat.position_m,
        boat_velocity_mps: scenario.boat.velocity_mps,
        wind_mps: scenario.wind.steady_mps,
        gust_std_mps: scenario.wind.gust_std_mps,
    }
}

/// Every run line in `path` (one JSON object a line; blank lines skipped).
pub fn read_runs(path: &Path) -> Result<Vec<RealRun>, crate::BenchError> {
    let text = std::fs::read_to_string(path).map_err(|error| crate::BenchError::RunFile {
        path: path.display().to_string(),
        error,
    })?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).map_err(|e| crate::BenchError::RunLine {
                path: path.display().to_string(),
                line: i + 1,
                message: e.to_string(),
            })
        })
        .collect()
}

/// Nearest-rank percentiles of one figure.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Spread {
    pub p50: f64,
    pub p95: f64,
    pub max: f64,
    pub samples: usize,
}

impl Spread {
    /// Of `values` (by magnitude when `abs`: the fastest contact is the most negative).
    fn of(mut values: Vec<f64>, abs: bool) -> Option<Self> {
        if values.is_empty() {
            return None;
        }
        if abs {
            values.iter_mut().for_each(|v| *v = v.abs());
        }
        values.sort_by(f64::total_cmp);
        let rank =
            |q: f64| values[((q * values.len() as f64).ceil() as usize).clamp(1, values.len()) - 1];
        Some(Self {
            p50: rank(0.5),
            p95: rank(0.95),
            max: values[values.len() - 1],
            samples: values.len(),
        })
    }
}

/// The Monte Carlo's table (`bench landing --ardupilot --json`, `bench merge --json`).
#[derive(Clone, Debug, Serialize)]
pub struct MonteCarloReport {
    pub runs: usize,
    /// Runs by outcome (`landed_safely`, …).
    pub outcomes: std::collections::BTreeMap<String, usize>,
    pub landed_share: f64,
    /// Of the runs that landed: |contact speed| [m/s], touchdown distance [m], landing time [s].
    pub contact_speed_mps: Option<Spread>,
    pub touchdown_distance_m: Option<Spread>,
    pub landing_time_s: Option<Spread>,
    /// Per algorithm: runs and the share that landed.
    pub by_algorithm: Vec<(Algorithm, usize, f64)>,
    /// The run with the fastest contact (or the first unsafe one): fly it again with its
    /// seed and index.
    pub worst: Option<RealRun>,
    /// No run unsafe, every one flown.
    pub passed: bool,
    /// Every run, as its line.
    pub flown: Vec<RealRun>,
}

impl MonteCarloReport {
    pub fn of(runs: &[RealRun]) -> Self {
        let mut outcomes = std::collections::BTreeMap::new();
        for r in runs {
            *outcomes.entry(r.outcome.clone()).or_insert(0) += 1;
        }
        let landed: Vec<&RealRun> = runs
            .iter()
            .filter(|r| r.outcome == "landed_safely")
            .collect();
        let by_algorithm = Algorithm::ALL
            .iter()
            .map(|a| {
                let of: Vec<&RealRun> = runs.iter().filter(|r| r.algorithm == *a).collect();
                let ok = of.iter().filter(|r| r.outcome == "landed_safely").count();
                (*a, of.len(), ok as f64 / of.len().max(1) as f64)
            })
            .filter(|(_, n, _)| *n > 0)
            .collect();
        let worst = runs
            .iter()
            .find(|r| r.outcome == "unsafe")
            .or_else(|| {
                landed.iter().copied().min_by(|a, b| {
                    a.contact_speed_mps
                        .unwrap_or(0.0)
                        .total_cmp(&b.contact_speed_mps.unwrap_or(0.0))
                })
            })
            .cloned();
        Self {
            runs: runs.len(),
            landed_share: landed.len() as f64 / runs.len().max(1) as f64,
            contact_speed_mps: Spread::of(
                landed.iter().filter_map(|r| r.contact_speed_mps).collect(),
                true,
            ),
            touchdown_distance_m: Spread::of(
                landed
                    .iter()
                    .filter_map(|r| r.touchdown_distance_m)
                    .collect(),
                false,
            ),
            landing_time_s: Spread::of(
                landed.iter().filter_map(|r| r.landing_time_s).collect(),
                false,
            ),
            passed: !outcomes.contains_key("unsafe") && !outcomes.contains_key("not_flown"),
            outcomes,
            by_algorithm,
            worst,
            flown: runs.to_vec(),
        }
    }
}

impl fmt::Display for MonteCarloReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{} runs, {:.1} % landed safely",
            self.runs,
            100.0 * self.landed_share
        )?;
        for (o, n) in &self.outcomes {
            writeln!(f, "  {o:<20} {n}")?;
        }
        for (a, n, share) in &self.by_algorithm {
            writeln!(
                f,
                "  {:<12} {n} runs, {:.1} % landed",
                a.to_string(),
                100.0 * share
            )?;
        }
        let line = |name: &str, s: &Option<Spread>, unit: &str| match s {
            Some(s) => format!(
                "{name:<22} p50 {:.3} {unit}, p95 {:.3} {unit}, max {:.3} {unit} ({} landings)\n",
                s.p50, s.p95, s.max, s.samples
            ),
            None => format!("{name:<22} -\n"),
        };
        write!(
            f,
            "{}",
            line("|contact speed|", &self.contact_speed_mps, "m/s")
        )?;
        write!(
            f,
            "{}",
            line("touchdown distance", &self.touchdown_distance_m, "m")
        )?;
        write!(f, "{}", line("landing time", &self.landing_time_s, "s"))?;
        if let Some(w) = &self.worst {
            writeln!(
                f,
                "worst: run {} of seed {} ({}, {}): contact {:?} m/s, {:?} m from the centre",
                w.run, w.seed, w.algorithm, w.outcome, w.contact_speed_mps, w.touchdown_distance_m
            )?;
        }
        write!(f, "{}", if self.passed { "passed" } else { "FAILED" })
    }
}
