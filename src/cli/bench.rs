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
    /// Exit status 0 when no row is unsafe, 3 otherwise.
    Faults {
        /// Folder of scenario files (every *.toml in it).
        #[arg(long, value_name = "DIR", default_value = "sitl/faults")]
        dir: PathBuf,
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
        } => {
            if !(delay_s.is_finite() && (0.0..=5.0).contains(&delay_s)) {
                anyhow::bail!("--delay-s {delay_s}: must be between 0 and 5 s");
            }
            let mut config = config.clone();
            config.scenario.delay_steps = (delay_s / config.ts()).round() as usize;
            let bar = progress_bar((all.len() * (runs + 1)) as u64, "landings");
            let r = bench::landing(&config, &all, runs, seed, &|| bar.inc(1))?;
            bar.finish_and_clear();
            out.print(&r)?;
            Ok(ExitCode::SUCCESS)
        }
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
        } => {
            let rule = if boxes {
                bench::bound::DistanceRule::Boxes
            } else {
                bench::bound::DistanceRule::Disc
            };
            let b = bench::bound::bound(&config, rule, margin)?;
            if let Some(path) = &trace {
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
        BenchWhat::Faults { dir } => {
            let scenarios = bench::fault_scenarios(&dir)?;
            if scenarios.is_empty() {
                anyhow::bail!("no scenario files (*.toml) in {}", dir.display());
            }
            let bar = progress_bar((scenarios.len() * all.len()) as u64, "fault scenarios");
            let r = bench::faults(&config, &scenarios, &all, &|| bar.inc(1))?;
            bar.finish_and_clear();
            out.print(&r)?;
            Ok(passed(r.unsafe_rows() == 0))
        }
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
