//! `rendezvous bench`: the measurements (horizon, step times, campaigns, faults, soak).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Subcommand;

use rendezvous_bench as bench;
use rendezvous_core::config::Algorithm;

use super::*;

#[derive(clap::Args, Debug)]
pub struct BenchArgs {
    #[command(subcommand)]
    what: BenchWhat,
    /// Configuration file laid over the built-in defaults.
    #[arg(long, value_name = "F", global = true)]
    config: Option<PathBuf>,
    /// Only this algorithm [default: all three; `step`: centralised].
    #[arg(long, value_name = "A", value_parser = parse_algorithm, global = true)]
    algorithm: Option<Algorithm>,
    /// Print exactly one JSON object on stdout instead of the table.
    #[arg(long, global = true)]
    json: bool,
}

#[derive(Subcommand, Debug)]
enum BenchWhat {
    /// The longest N whose mean and median step time stay under Ts (cascading: the outer
    /// solve under c·Ts), by doubling then bisection (to 2 %), as in thesis Table 5.1.
    Horizon {
        /// Landings timed at each N.
        #[arg(long, value_name = "R", default_value_t = 2)]
        runs: usize,
        /// Steps timed per landing (from the thesis start, the costliest part).
        #[arg(long, value_name = "S", default_value_t = 60)]
        steps: usize,
        /// Stop searching at this N.
        #[arg(long, value_name = "N", default_value_t = 65_536)]
        max: usize,
    },
    /// Median, p99 and max of the drone's whole control step at one N (and the boat's,
    /// and cascading's outer solve).
    Step {
        /// Prediction horizon [steps] of the chosen algorithm.
        #[arg(long, value_name = "N")]
        horizon: usize,
        /// Landings timed, one after another on one core.
        #[arg(long, value_name = "R", default_value_t = 3)]
        runs: usize,
        /// At most this many steps per landing (a landing ends when the drone is down).
        #[arg(long, value_name = "S", default_value_t = 1000)]
        steps: usize,
    },
    /// Landing time, success rate and worst violation per algorithm: the thesis scenario
    /// and R seeded randomised scenarios around it (thesis Table 5.2), over the cores.
    Landing {
        /// Randomised scenarios per algorithm (the thesis scenario is flown besides).
        #[arg(long, value_name = "R", default_value_t = 100)]
        runs: usize,
        /// Seed of the randomised scenarios.
        #[arg(long, value_name = "X", default_value_t = 0)]
        seed: u64,
        /// One-way link delay [s], both ways, for every landing (rounded to whole steps): the
        /// algorithms compared on the same seeds through the same link.
        #[arg(long, value_name = "D", default_value_t = 0.0)]
        delay_s: f64,
        /// A Monte Carlo of R real-time landings against the real ArduCopter SITL in DIR
        /// (start, boat, wind and algorithm drawn per run from --seed): the table (--json: with
        /// every run's line in `flown`); exit 0 when none is unsafe and all were flown.
        #[arg(long, value_name = "DIR")]
        ardupilot: Option<PathBuf>,
        /// The same against the real PX4 SITL (SIH, no wind) in DIR.
        #[arg(long, value_name = "DIR", conflicts_with = "ardupilot")]
        px4: Option<PathBuf>,
        /// With --ardupilot/--px4: fly only the runs k with k % N == I (a job array's index I
        /// of N jobs).
        #[arg(long, value_name = "I/N", value_parser = parse_shard, default_value = "0/1")]
        shard: (usize, usize),
        /// With --ardupilot/--px4: append each run's JSON line to FILE as it ends, and skip
        /// the runs of this seed already in it (a campaign resumed).
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
        /// With --ardupilot/--px4: flights at once.
        #[arg(long, value_name = "N", default_value_t = 5)]
        parallel: usize,
        /// With --ardupilot/--px4: keep each run's flight folder under DIR/run-K.
        #[arg(long, value_name = "DIR")]
        log_dir: Option<PathBuf>,
    },
    /// The table of a real-firmware Monte Carlo from the JSON lines of its shards
    /// (`bench landing --ardupilot … --out FILE` on each machine): share landed, outcomes,
    /// contact speed, touchdown distance and landing time percentiles, the worst run. Exit 0
    /// when no run is unsafe and every one was flown, 3 otherwise.
    Merge {
        /// The shards' files of JSON lines.
        #[arg(value_name = "FILE", required = true)]
        files: Vec<PathBuf>,
    },
    /// Landing and safety against link delay (0–1 s), loss (0–50 %) and a dropout from
    /// step 80 to 130, for each algorithm.
    Delay,
    /// Landing on a heaving deck: each algorithm from P heave phases, with the heave-aware
    /// design and with the flat-deck design for comparison. Exit status 0 when every
    /// heave-aware row lands within the limits (contact speed relative to the deck in
    /// [uav.wmin_land_mps, 0], violation ≤ 0.05 m), 3 otherwise.
    Heave {
        /// Heave phases, spread evenly over a period.
        #[arg(long, value_name = "P", default_value_t = 8)]
        phases: usize,
        /// Heave amplitude [m] (default 0.5, or the scenario's).
        #[arg(long, value_name = "A")]
        amplitude_m: Option<f64>,
        /// Heave period [s] (default 8, or the scenario's).
        #[arg(long, value_name = "T")]
        period_s: Option<f64>,
        /// One-way link delay [s], both ways (local: rounded to whole steps; with
        /// `--scenario`: replaces its `[link] delay_ms`).
        #[arg(long, value_name = "D")]
        delay_s: Option<f64>,
        /// Fly this SITL scenario (built-in SITL, simulated clock) instead of the local
        /// simulation: its heave phase is varied (`[boat] heave_phase_rad`).
        #[arg(long, value_name = "F")]
        scenario: Option<PathBuf>,
        /// Local only: the drone receives the boat's heave frequency off by this fraction
        /// (0.05: 5 % too high, −0.05: too low), to show how a wrong ω costs the contact.
        #[arg(
            long,
            value_name = "F",
            default_value_t = 0.0,
            allow_hyphen_values = true
        )]
        omega_error: f64,
    },
    /// The boat's own objective against the landing: each algorithm with the boat under way
    /// at --course-mps from the start, weighting its course (`[usv] course_weight`) by each
    /// of --weights; landing time against the boat's deviation from its course.
    Course {
        /// Course weights [s²/m²] to fly (0: the thesis's boat, which only helps the landing).
        #[arg(
            long,
            value_name = "W,…",
            value_delimiter = ',',
            default_value = "0,10,100,1000"
        )]
        weights: Vec<f64>,
        /// The boat's course velocity, east,north [m/s].
        #[arg(
            long,
            value_name = "VX,VY",
            value_delimiter = ',',
            default_value = "1,0"
        )]
        course_mps: Vec<f64>,
    },
    /// The time-optimal landing from the configuration's [scenario] start: the fewest steps in
    /// which any controller could land under the same models, boxes, safety rule and
    /// touchdown cone (a feasibility SOCP per step count, by bisection). By default the safety
    /// rule's disc and no plan margin.
    Bound {
        /// The distance rule as per-axis boxes (the square inscribed in the disc).
        #[arg(long)]
        boxes: bool,
        /// With the vertical plan's margin on the safe region (`safety.plan_margin_m`).
        #[arg(long)]
        margin: bool,
        /// Write a landing in the bound's time, one CSV row per step (drone, boat, distance).
        #[arg(long, value_name = "FILE.csv")]
        trace: Option<PathBuf>,
    },
    /// Every fault scenario (link, autopilot, environment) flown in the SITL on the
    /// simulated clock with each algorithm: landed / aborted_safely / unsafe per row.
    /// Exit status 0 when no row is unsafe, 3 otherwise. With --ardupilot or --px4: the
    /// fault rows flown against the real firmware in real time, each fault injected into
    /// its simulator mid-landing ([[faults.inject]]), each row landed /
    /// autopilot_took_over / handed_over / unsafe from the simulator's truth; exit 0 when
    /// no row is unsafe and each ended as its scenario expects (faults.expect), 3 otherwise.
    Faults {
        /// Folder of scenario files (every *.toml in it) [default: sitl/faults; with
        /// --ardupilot sitl/ardupilot/faults, with --px4 sitl/px4/faults].
        #[arg(long, value_name = "DIR")]
        dir: Option<PathBuf>,
        /// Fly the rows against the real ArduCopter SITL in DIR (as ../shared/ardupilot/).
        #[arg(long, value_name = "DIR")]
        ardupilot: Option<PathBuf>,
        /// Fly the rows against the real PX4 SITL (SIH) in DIR (as ../shared/px4/).
        #[arg(long, value_name = "DIR", conflicts_with = "ardupilot")]
        px4: Option<PathBuf>,
        /// With --ardupilot/--px4: flights at once (each vehicle takes ~10 % of a core).
        #[arg(long, value_name = "N", default_value_t = 5)]
        parallel: usize,
        /// With --ardupilot/--px4: keep each flight's folder (the daemons' logs, the
        /// autopilot's own .BIN / .ulg) under DIR.
        #[arg(long, value_name = "DIR")]
        log_dir: Option<PathBuf>,
    },
    /// Two real-time SITL landings, quiet and with junk datagrams flooding the drone
    /// daemon's peer port: the setpoint latency (tick to socket) of each and the difference.
    /// Exit 0 when both land, nothing is missed and the flood adds at most 5 ms (p99 and
    /// max); 3 otherwise.
    Flood {
        /// Junk datagrams per second.
        #[arg(long, value_name = "HZ", default_value_t = 100_000.0)]
        rate: f64,
        /// Scenario flown [default: the built-in thesis scenario].
        #[arg(long, value_name = "F")]
        scenario: Option<PathBuf>,
    },
    /// Real-time SITL landings one after another in this process for an hour, with its
    /// resident memory and open descriptors sampled: passes (exit 0) when every landing
    /// landed, no setpoint was missed, memory grew at most 1 MB and no descriptor leaked
    /// after the warm-up; exit 3 otherwise. Algorithms take turns unless --algorithm.
    Soak {
        /// How long to keep flying [s].
        #[arg(long, value_name = "S", default_value_t = 3600.0)]
        duration_s: f64,
        /// Growth is measured from the first landing that ends after this [s].
        #[arg(long, value_name = "S", default_value_t = 300.0)]
        warmup_s: f64,
        /// Period of the background memory sampler [s].
        #[arg(long, value_name = "S", default_value_t = 5.0)]
        sample_s: f64,
        /// Scenario flown [default: the built-in thesis scenario]; its seed moves by one
        /// per landing.
        #[arg(long, value_name = "F")]
        scenario: Option<PathBuf>,
        /// Keep every landing's flight folder under DIR (default: a scratch folder, emptied
        /// after each landing).
        #[arg(long, value_name = "DIR")]
        keep_logs: Option<PathBuf>,
    },
}

pub fn bench(args: BenchArgs) -> Result<ExitCode> {
    let config = load_config(&args.config)?;
    let all = match args.algorithm {
        Some(a) => vec![a],
        None => Algorithm::ALL.to_vec(),
    };
    let out = Output { json: args.json };
    let one = args.algorithm.unwrap_or(Algorithm::Centralised);
    match args.what {
        BenchWhat::Flood { rate, scenario } => {
            let r = bench::flood::flood(&config, &scenario_or_thesis(&scenario)?, one, rate)?;
            out.print(&r)?;
            Ok(passed(r.passed))
        }
        BenchWhat::Soak {
            duration_s,
            warmup_s,
            sample_s,
            scenario,
            keep_logs,
        } => {
            let options = bench::soak::SoakOptions {
                duration_s,
                warmup_s,
                sample_s,
                algorithms: all,
                keep_logs,
            };
            let r = soak(&config, &scenario_or_thesis(&scenario)?, &options)?;
            out.print(&r)?;
            Ok(passed(r.passed))
        }
        BenchWhat::Horizon { runs, steps, max } => {
            out.print(&horizon(&config, &all, runs, steps, max)?)?;
            Ok(ExitCode::SUCCESS)
        }
        BenchWhat::Step {
            horizon,
            runs,
            steps,
        } => {
            out.print(&bench::step(&config, one, horizon, runs, steps)?)?;
            Ok(ExitCode::SUCCESS)
        }
        BenchWhat::Landing {
            runs,
            seed,
            delay_s,
            ardupilot,
            px4,
            shard,
            out: out_file,
            parallel,
            log_dir,
        } => {
            let real = real_drone(ardupilot, px4).map(|drone| bench::real_landing::MonteCarlo {
                drone,
                runs,
                seed,
                shard,
                parallel,
                out: out_file.as_deref(),
                log_dir: log_dir.as_deref(),
            });
            landing(
                &config,
                (&all, args.algorithm),
                (runs, seed, delay_s),
                real,
                &out,
            )
        }
        BenchWhat::Merge { files } => merge(&files, &out),
        BenchWhat::Delay => {
            let variants = all.len() + usize::from(all.contains(&Algorithm::Distributed));
            let n = variants * bench::delay_conditions().len();
            let bar = progress_bar(n as u64, "link conditions");
            let r = bench::delay(&config, &all, &|| bar.inc(1))?;
            bar.finish_and_clear();
            out.print(&r)?;
            Ok(ExitCode::SUCCESS)
        }
        BenchWhat::Heave {
            phases,
            amplitude_m,
            period_s,
            delay_s,
            scenario,
            omega_error,
        } => {
            let heave = HeaveArgs {
                phases,
                amplitude_m,
                period_s,
                delay_s,
                scenario,
                omega_error,
            };
            let r = heave.run(&config, &all)?;
            out.print(&r)?;
            Ok(passed(r.failing() == 0))
        }
        BenchWhat::Course {
            weights,
            course_mps,
        } => {
            let [vx, vy] = course_mps[..] else {
                anyhow::bail!("--course-mps takes two numbers, east,north");
            };
            if weights.is_empty() || weights.iter().any(|w| !(w.is_finite() && *w >= 0.0)) {
                anyhow::bail!("--weights {weights:?}: finite numbers >= 0");
            }
            let mut probe = config.clone();
            probe.usv.course_mps = [vx, vy];
            probe.validate()?;
            let bar = progress_bar((weights.len() * all.len()) as u64, "course landings");
            let r = bench::course(&config, &all, &weights, [vx, vy], &|| bar.inc(1))?;
            bar.finish_and_clear();
            out.print(&r)?;
            Ok(ExitCode::SUCCESS)
        }
        BenchWhat::Bound {
            boxes,
            margin,
            trace,
        } => bound(&config, boxes, margin, trace.as_deref(), &out),
        BenchWhat::Faults {
            dir,
            ardupilot,
            px4,
            parallel,
            log_dir,
        } => faults(
            &config,
            &all,
            dir,
            real_drone(ardupilot, px4),
            parallel,
            log_dir,
            &out,
        ),
    }
}

/// Where a report goes: one JSON object on stdout, or its table.
struct Output {
    json: bool,
}

impl Output {
    fn print<R: serde::Serialize + std::fmt::Display>(&self, report: &R) -> Result<()> {
        if self.json {
            println!("{}", serde_json::to_string(report)?);
        } else {
            println!("{report}");
        }
        Ok(())
    }
}

/// Exit status 0 for a campaign that passed, 3 for one that did not.
fn passed(ok: bool) -> ExitCode {
    if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(3)
    }
}

/// The soak, with a spinner saying where it is.
fn soak(
    config: &rendezvous_core::config::Config,
    scenario: &rendezvous_sitl::Scenario,
    options: &bench::soak::SoakOptions,
) -> Result<bench::soak::SoakReport> {
    let bar = indicatif::ProgressBar::new_spinner();
    let r = bench::soak::soak(config, scenario, options, &|l| {
        bar.set_message(format!(
            "landing {} ({}) {:?} at {:.0} s: RSS {} KiB, {} fds",
            l.index + 1,
            l.algorithm,
            l.outcome,
            l.end_t_s,
            l.rss_kb,
            l.fds
        ));
        bar.tick();
    })?;
    bar.finish_and_clear();
    Ok(r)
}

/// The horizon search for each algorithm, with a spinner saying which N it tries.
fn horizon(
    config: &rendezvous_core::config::Config,
    all: &[Algorithm],
    runs: usize,
    steps: usize,
    max: usize,
) -> Result<bench::HorizonReport> {
    let mut results = Vec::new();
    for &a in all {
        let bar = indicatif::ProgressBar::new_spinner();
        bar.set_message(format!("{a}: searching"));
        let r = bench::horizon(config, a, runs, steps, max, |n, ok| {
            bar.set_message(format!(
                "{a}: N = {n} {}",
                if ok { "fits" } else { "too slow" }
            ));
            bar.tick();
        })?;
        bar.finish_and_clear();
        results.push(r);
    }
    Ok(bench::HorizonReport { results })
}

/// `bench heave`'s flags.
struct HeaveArgs {
    phases: usize,
    amplitude_m: Option<f64>,
    period_s: Option<f64>,
    delay_s: Option<f64>,
    scenario: Option<PathBuf>,
    omega_error: f64,
}

impl HeaveArgs {
    /// Each flag within its range, naming the one that is not.
    fn check(&self) -> Result<()> {
        let omega_error = self.omega_error;
        if !(omega_error.is_finite() && omega_error.abs() <= 0.5) {
            anyhow::bail!("--omega-error {omega_error}: must be between -0.5 and 0.5");
        }
        if omega_error != 0.0 && self.scenario.is_some() {
            anyhow::bail!("--omega-error: local simulation only, not with --scenario");
        }
        if self.phases == 0 {
            anyhow::bail!("--phases 0: at least one heave phase");
        }
        if let Some(a) = self.amplitude_m
            && !(a.is_finite() && (0.0..=5.0).contains(&a))
        {
            anyhow::bail!("--amplitude-m {a}: must be between 0 and 5 m");
        }
        if let Some(t) = self.period_s
            && !(t.is_finite() && t > 0.0)
        {
            anyhow::bail!("--period-s {t}: must be positive");
        }
        if let Some(d) = self.delay_s
            && !(d.is_finite() && (0.0..=5.0).contains(&d))
        {
            anyhow::bail!("--delay-s {d}: must be between 0 and 5 s");
        }
        Ok(())
    }

    /// The campaign, locally or (`--scenario`) in the built-in SITL.
    fn run(
        &self,
        config: &rendezvous_core::config::Config,
        all: &[Algorithm],
    ) -> Result<bench::HeaveReport> {
        self.check()?;
        let bar = progress_bar((2 * self.phases * all.len()) as u64, "heave landings");
        let progress = || bar.inc(1);
        let (rows, delay_s) = match &self.scenario {
            None => {
                let mut config = config.clone();
                let d = self.delay_s.unwrap_or(0.0);
                config.scenario.delay_steps = (d / config.ts()).round() as usize;
                let (a, t) = (
                    self.amplitude_m.unwrap_or(0.5),
                    self.period_s.unwrap_or(8.0),
                );
                let rows =
                    bench::heave(&config, all, self.phases, a, t, self.omega_error, &progress)?;
                (rows, d)
            }
            Some(path) => {
                let sc = self.sea(path)?;
                let d = 1e-3 * sc.link.delay_ms;
                (
                    bench::heave_sitl(config, &sc, all, self.phases, &progress)?,
                    d,
                )
            }
        };
        bar.finish_and_clear();
        Ok(bench::HeaveReport {
            delay_s,
            omega_error: self.omega_error,
            rows,
        })
    }

    /// The scenario at `path` with the flags laid over it; its deck must heave.
    fn sea(&self, path: &std::path::Path) -> Result<rendezvous_sitl::Scenario> {
        let mut sc = rendezvous_sitl::Scenario::load(path)?;
        if let Some(a) = self.amplitude_m {
            sc.boat.heave_amplitude_m = a;
        }
        if let Some(t) = self.period_s {
            sc.boat.heave_period_s = t;
        }
        if let Some(d) = self.delay_s {
            sc.link.delay_ms = 1e3 * d;
        }
        if sc.boat.heave_amplitude_m <= 0.0 || sc.boat.autopilot {
            anyhow::bail!(
                "{}: the scenario's deck does not heave (set [boat] heave_amplitude_m, built-in hull), or pass --amplitude-m",
                path.display()
            );
        }
        Ok(sc)
    }
}

/// `I/N`: shard I of N (0 ≤ I < N).
fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let (i, n) = s
        .split_once('/')
        .ok_or_else(|| format!("{s}: a shard is I/N, e.g. 0/4"))?;
    let (i, n): (usize, usize) = (
        i.trim()
            .parse()
            .map_err(|_| format!("{s}: I is not a number"))?,
        n.trim()
            .parse()
            .map_err(|_| format!("{s}: N is not a number"))?,
    );
    if n == 0 || i >= n {
        return Err(format!("{s}: needs 0 <= I < N"));
    }
    Ok((i, n))
}

/// The real autopilot a bench flies, from its folder flag (leaked: the flights borrow it for
/// the life of the process).
fn real_drone(
    ardupilot: Option<PathBuf>,
    px4: Option<PathBuf>,
) -> Option<rendezvous_sitl::real::RealDrone<'static>> {
    match (ardupilot, px4) {
        (Some(d), _) => Some(rendezvous_sitl::real::RealDrone::Ardupilot(Box::leak(
            d.into_boxed_path(),
        ))),
        (None, Some(d)) => Some(rendezvous_sitl::real::RealDrone::Px4(Box::leak(
            d.into_boxed_path(),
        ))),
        (None, None) => None,
    }
}

/// `bench faults --ardupilot` / `--px4`.
fn real_faults(
    config: &rendezvous_core::config::Config,
    dir: &std::path::Path,
    scenarios: &[(String, rendezvous_sitl::Scenario)],
    algorithms: &[Algorithm],
    campaign: &bench::real_faults::RealCampaign<'_>,
    out: &Output,
) -> Result<ExitCode> {
    if scenarios.is_empty() {
        anyhow::bail!("no scenario files (*.toml) in {}", dir.display());
    }
    let bar = progress_bar(
        (scenarios.len() * algorithms.len()) as u64,
        "real-firmware fault rows",
    );
    let r =
        bench::real_faults::real_faults(config, scenarios, algorithms, campaign, &|| bar.inc(1))?;
    bar.finish_and_clear();
    out.print(&r)?;
    Ok(passed(r.passed()))
}

/// `bench landing --ardupilot` / `--px4`.
fn real_landing(
    config: &rendezvous_core::config::Config,
    algorithm: Option<Algorithm>,
    mc: &bench::real_landing::MonteCarlo<'_>,
    out: &Output,
) -> Result<ExitCode> {
    let mine = (0..mc.runs)
        .filter(|k| k % mc.shard.1 == mc.shard.0)
        .count();
    let bar = progress_bar(mine as u64, "real landings");
    let flown = bench::real_landing::real_landing(config, algorithm, mc, &|| bar.inc(1))?;
    bar.finish_and_clear();
    let report = bench::real_landing::MonteCarloReport::of(&flown);
    out.print(&report)?;
    Ok(passed(report.passed))
}

/// `bench landing`: the local landings, or with a real autopilot its Monte Carlo.
fn landing(
    config: &rendezvous_core::config::Config,
    (all, algorithm): (&[Algorithm], Option<Algorithm>),
    (runs, seed, delay_s): (usize, u64, f64),
    real: Option<bench::real_landing::MonteCarlo<'_>>,
    out: &Output,
) -> Result<ExitCode> {
    if let Some(mc) = real {
        if delay_s != 0.0 {
            anyhow::bail!("--delay-s is for the local landings, not --ardupilot/--px4");
        }
        return real_landing(config, algorithm, &mc, out);
    }
    if !(delay_s.is_finite() && (0.0..=5.0).contains(&delay_s)) {
        anyhow::bail!("--delay-s {delay_s}: must be between 0 and 5 s");
    }
    let mut config = config.clone();
    config.scenario.delay_steps = (delay_s / config.ts()).round() as usize;
    let bar = progress_bar((all.len() * (runs + 1)) as u64, "landings");
    let r = bench::landing(&config, all, runs, seed, &|| bar.inc(1))?;
    bar.finish_and_clear();
    out.print(&r)?;
    Ok(ExitCode::SUCCESS)
}

/// `bench merge`: the Monte Carlo's table from its shards' lines.
fn merge(files: &[PathBuf], out: &Output) -> Result<ExitCode> {
    let mut runs = Vec::new();
    for f in files {
        runs.extend(bench::real_landing::read_runs(f)?);
    }
    // A run flown twice (a resumed shard) counts once: its last line.
    let mut by_run = std::collections::BTreeMap::new();
    for r in runs {
        by_run.insert((r.seed, r.run), r);
    }
    let runs: Vec<_> = by_run.into_values().collect();
    let report = bench::real_landing::MonteCarloReport::of(&runs);
    out.print(&report)?;
    Ok(passed(report.passed))
}

/// `bench faults`: the built-in SITL's fault campaign, or the real firmware's rows.
fn faults(
    config: &rendezvous_core::config::Config,
    all: &[Algorithm],
    dir: Option<PathBuf>,
    real: Option<rendezvous_sitl::real::RealDrone<'static>>,
    parallel: usize,
    log_dir: Option<PathBuf>,
    out: &Output,
) -> Result<ExitCode> {
    let dir = dir.unwrap_or_else(|| {
        PathBuf::from(match real {
            Some(rendezvous_sitl::real::RealDrone::Ardupilot(_)) => "sitl/ardupilot/faults",
            Some(rendezvous_sitl::real::RealDrone::Px4(_)) => "sitl/px4/faults",
            None => "sitl/faults",
        })
    });
    let scenarios = bench::fault_scenarios(&dir)?;
    if let Some(drone) = real {
        let campaign = bench::real_faults::RealCampaign {
            drone,
            parallel,
            log_dir: log_dir.as_deref(),
        };
        return real_faults(config, &dir, &scenarios, all, &campaign, out);
    }
    if scenarios.is_empty() {
        anyhow::bail!("no scenario files (*.toml) in {}", dir.display());
    }
    let bar = progress_bar((scenarios.len() * all.len()) as u64, "fault scenarios");
    let r = bench::faults(config, &scenarios, all, &|| bar.inc(1))?;
    bar.finish_and_clear();
    out.print(&r)?;
    Ok(passed(r.unsafe_rows() == 0))
}

/// `bench bound`: the time-optimal landing, and its trace.
fn bound(
    config: &rendezvous_core::config::Config,
    boxes: bool,
    margin: bool,
    trace: Option<&std::path::Path>,
    out: &Output,
) -> Result<ExitCode> {
    let rule = if boxes {
        bench::bound::DistanceRule::Boxes
    } else {
        bench::bound::DistanceRule::Disc
    };
    let b = bench::bound::bound(config, rule, margin)?;
    if let Some(path) = trace {
        use std::io::Write;
        let file = std::fs::File::create(path)
            .with_context(|| format!("cannot create trace file {}", path.display()))?;
        let mut w = std::io::BufWriter::new(file);
        writeln!(w, "{}", bench::bound::BoundStage::COLUMNS)?;
        for s in &b.trajectory {
            writeln!(w, "{}", s.csv())?;
        }
        w.flush()?;
    }
    out.print(&b)?;
    Ok(ExitCode::SUCCESS)
}
