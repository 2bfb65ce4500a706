//! `rendezvous bench`: the measurements (horizon, step times, campaigns, faults, soak).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Subcommand;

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
    use rendezvous_bench as bench;
    let config = load_config(&args.config)?;
    let all = match args.algorithm {
        Some(a) => vec![a],
        None => Algorithm::ALL.to_vec(),
    };
    match args.what {
        BenchWhat::Flood { rate, scenario } => {
            let scenario = scenario_or_thesis(&scenario)?;
            let a = args.algorithm.unwrap_or(Algorithm::Centralised);
            let r = bench::flood::flood(&config, &scenario, a, rate)?;
            if args.json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                println!("{a}: setpoint latency, control tick to MAVLink socket");
                for (name, run) in [("quiet", &r.quiet), ("flooded", &r.flooded)] {
                    let l = &run.setpoint_latency_ms;
                    println!(
                        "{name:<8} {:>8.0} junk/s  p50 {:.3} ms  p99 {:.3} ms  max {:.3} ms  gap {:.1} ms  missed {}  landed {}  peer ok {} / rejected {}",
                        run.achieved_hz,
                        l.p50,
                        l.p99,
                        l.max,
                        run.max_setpoint_gap_ms,
                        run.missed_setpoints,
                        run.landed,
                        run.peer_received,
                        run.peer_rejected
                    );
                }
                println!(
                    "flood adds {:+.3} ms at p99, {:+.3} ms at max (limit {} ms): {}",
                    r.delay_p99_ms,
                    r.delay_max_ms,
                    bench::flood::MAX_DELAY_MS,
                    if r.passed { "passed" } else { "FAILED" }
                );
            }
            if !r.passed {
                return Ok(ExitCode::from(3));
            }
        }
        BenchWhat::Soak {
            duration_s,
            warmup_s,
            sample_s,
            scenario,
            keep_logs,
        } => {
            let scenario = scenario_or_thesis(&scenario)?;
            let options = bench::soak::SoakOptions {
                duration_s,
                warmup_s,
                sample_s,
                algorithms: all.clone(),
                keep_logs,
            };
            let bar = indicatif::ProgressBar::new_spinner();
            let r = bench::soak::soak(&config, &scenario, &options, &|l| {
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
            if args.json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                println!(
                    "{:.0} s, {} landings: {} landed, {} unsafe, {} missed setpoints, largest gap {:.1} ms, largest tick-to-socket latency {:.1} ms, {} solver failures",
                    r.duration_s,
                    r.landings,
                    r.landed,
                    r.unsafe_landings,
                    r.missed_setpoints,
                    r.max_setpoint_gap_ms,
                    r.max_setpoint_latency_ms,
                    r.solver_failures
                );
                println!(
                    "memory after warm-up ({:.0} s): {} KiB, growth {} KiB (limit {}), end {} KiB, peak {} KiB",
                    r.warmup_s,
                    r.rss_warm_kb,
                    r.rss_growth_kb,
                    bench::soak::MAX_RSS_GROWTH_KB,
                    r.rss_end_kb,
                    r.rss_peak_kb
                );
                println!(
                    "descriptors after warm-up: {}, max {}, growth {}",
                    r.fds_warm, r.fds_max, r.fds_growth
                );
                println!(
                    "machine: {} probe stalls over {:.0} ms (longest {:.1} ms), steal {}; missed setpoints during a probe stall {}, without {}",
                    r.probe_stalls,
                    bench::soak::PROBE_STALL_MS,
                    r.max_probe_stall_ms,
                    r.steal_ms
                        .map_or("unknown".into(), |s| format!("{s:.0} ms")),
                    r.missed_setpoints_during_probe_stalls,
                    r.missed_setpoints_without_probe_stall
                );
                println!("{}", if r.passed { "passed" } else { "FAILED" });
            }
            if !r.passed {
                return Ok(ExitCode::from(3));
            }
        }
        BenchWhat::Horizon { runs, steps, max } => {
            let mut results = Vec::new();
            for &a in &all {
                let bar = indicatif::ProgressBar::new_spinner();
                bar.set_message(format!("{a}: searching"));
                let r = bench::horizon(&config, a, runs, steps, max, |n, ok| {
                    bar.set_message(format!(
                        "{a}: N = {n} {}",
                        if ok { "fits" } else { "too slow" }
                    ));
                    bar.tick();
                })?;
                bar.finish_and_clear();
                results.push(r);
            }
            if args.json {
                let v = if results.len() == 1 {
                    serde_json::to_value(&results[0])?
                } else {
                    serde_json::json!({ "results": results })
                };
                println!("{v}");
            } else {
                println!(
                    "algorithm    longest N  thesis N  budget   mean     median   (runs x steps)"
                );
                for r in &results {
                    println!(
                        "{:<12} {:>9}{} {:>8}  {:>5.0} ms {:>6.2} ms {:>6.2} ms ({} x {})",
                        r.algorithm.to_string(),
                        r.max_horizon,
                        if r.capped { "+" } else { " " },
                        r.thesis_max_horizon,
                        r.budget_ms,
                        r.mean_ms,
                        r.median_ms,
                        r.runs,
                        r.steps
                    );
                }
            }
        }
        BenchWhat::Step {
            horizon,
            runs,
            steps,
        } => {
            let a = args.algorithm.unwrap_or(Algorithm::Centralised);
            let r = bench::step(&config, a, horizon, runs, steps)?;
            if args.json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                println!(
                    "{a}, N = {horizon}, {} runs, {} steps timed",
                    r.runs, r.drone.samples
                );
                println!(
                    "drone step: median {:.3} ms, p99 {:.3} ms, max {:.3} ms (mean {:.3})",
                    r.median_ms, r.p99_ms, r.max_ms, r.mean_ms
                );
                println!(
                    "boat step:  median {:.3} ms, p99 {:.3} ms, max {:.3} ms",
                    r.boat.median_ms, r.boat.p99_ms, r.boat.max_ms
                );
                if let Some(o) = &r.outer {
                    println!(
                        "outer solve: median {:.3} ms, p99 {:.3} ms, max {:.3} ms ({} solves)",
                        o.median_ms, o.p99_ms, o.max_ms, o.samples
                    );
                }
            }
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
            let rows = bench::landing(&config, &all, runs, seed, &|| bar.inc(1))?;
            bar.finish_and_clear();
            if args.json {
                println!("{}", serde_json::json!({ "rows": rows }));
            } else {
                println!(
                    "algorithm    scenario    runs  success  mean     median   max      worst violation  touchdown: farthest  speeds             margin   thesis mean"
                );
                let t = |v: Option<f64>| v.map_or("    -  ".into(), |v| format!("{v:6.2} s"));
                for r in &rows {
                    println!(
                        "{:<12} {:<10} {:>5}  {:>6.1} %  {} {} {}  {:>8.3} m      {:<19} {:<18} {:>+6.3}   {:.2} s",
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
                        r.thesis_mean_landing_time_s
                    );
                }
            }
        }
        BenchWhat::Delay => {
            let variants = all.len() + usize::from(all.contains(&Algorithm::Distributed));
            let n = variants * bench::delay_conditions().len();
            let bar = progress_bar(n as u64, "link conditions");
            let rows = bench::delay(&config, &all, &|| bar.inc(1))?;
            bar.finish_and_clear();
            if args.json {
                println!("{}", serde_json::json!({ "rows": rows }));
            } else {
                println!(
                    "algorithm    exchange    delay   direction  loss   dropout   landed  time      violation  touchdown  margin     lost-link steps"
                );
                for r in &rows {
                    let exchange = r.exchange.map_or("-", |e| e.name());
                    println!(
                        "{:<12} {:<11} {:>4.2} s {:<10} {:>4.0} %  {:<9} {:<7} {:<9} {:>7.3} m  {:<10} {:>+6.3}     {}",
                        r.algorithm.to_string(),
                        exchange,
                        r.delay_s,
                        r.direction.name(),
                        100.0 * r.loss,
                        r.dropout.map_or("-".into(), |(a, b)| format!("{a}-{b}")),
                        r.landed,
                        r.landing_time_s.map_or("-".into(), |t| format!("{t:.2} s")),
                        r.max_safety_violation_m,
                        r.touchdown_speed_mps
                            .map_or("-".into(), |w| format!("{w:+.2} m/s")),
                        r.min_touchdown_speed_margin_mps,
                        r.peer_lost_steps
                    );
                }
            }
        }
        BenchWhat::Heave {
            phases,
            amplitude_m,
            period_s,
            delay_s,
            scenario,
            omega_error,
        } => {
            if !(omega_error.is_finite() && omega_error.abs() <= 0.5) {
                anyhow::bail!("--omega-error {omega_error}: must be between -0.5 and 0.5");
            }
            if omega_error != 0.0 && scenario.is_some() {
                anyhow::bail!("--omega-error: local simulation only, not with --scenario");
            }
            if phases == 0 {
                anyhow::bail!("--phases 0: at least one heave phase");
            }
            if let Some(a) = amplitude_m
                && !(a.is_finite() && (0.0..=5.0).contains(&a))
            {
                anyhow::bail!("--amplitude-m {a}: must be between 0 and 5 m");
            }
            if let Some(t) = period_s
                && !(t.is_finite() && t > 0.0)
            {
                anyhow::bail!("--period-s {t}: must be positive");
            }
            if let Some(d) = delay_s
                && !(d.is_finite() && (0.0..=5.0).contains(&d))
            {
                anyhow::bail!("--delay-s {d}: must be between 0 and 5 s");
            }
            let bar = progress_bar((2 * phases * all.len()) as u64, "heave landings");
            let (rows, delay) = match &scenario {
                None => {
                    let mut config = config.clone();
                    let d = delay_s.unwrap_or(0.0);
                    config.scenario.delay_steps = (d / config.ts()).round() as usize;
                    let (a, t) = (amplitude_m.unwrap_or(0.5), period_s.unwrap_or(8.0));
                    (
                        bench::heave(&config, &all, phases, a, t, omega_error, &|| bar.inc(1))?,
                        d,
                    )
                }
                Some(path) => {
                    let mut sc = rendezvous_sitl::Scenario::load(path)?;
                    if let Some(a) = amplitude_m {
                        sc.boat.heave_amplitude_m = a;
                    }
                    if let Some(t) = period_s {
                        sc.boat.heave_period_s = t;
                    }
                    if let Some(d) = delay_s {
                        sc.link.delay_ms = 1e3 * d;
                    }
                    if sc.boat.heave_amplitude_m <= 0.0 || sc.boat.autopilot {
                        anyhow::bail!(
                            "{}: the scenario's deck does not heave (set [boat] heave_amplitude_m, built-in hull), or pass --amplitude-m",
                            path.display()
                        );
                    }
                    let d = 1e-3 * sc.link.delay_ms;
                    (
                        bench::heave_sitl(&config, &sc, &all, phases, &|| bar.inc(1))?,
                        d,
                    )
                }
            };
            bar.finish_and_clear();
            let delay_s = delay;
            let failing = rows
                .iter()
                .filter(|r| r.design == bench::DeckDesign::HeaveAware && !r.within_limits)
                .count();
            if args.json {
                println!(
                    "{}",
                    serde_json::json!({ "delay_s": delay_s, "omega_error": omega_error, "rows": rows })
                );
            } else {
                println!(
                    "algorithm    design       phase     landed  time      violation  at 0.1 m    contact     within"
                );
                let w = |v: Option<f64>| v.map_or("-".into(), |w| format!("{w:+.3} m/s"));
                for r in &rows {
                    println!(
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
                    );
                }
                println!(
                    "{} rows; heave-aware rows outside the limits: {failing}",
                    rows.len()
                );
            }
            if failing > 0 {
                return Ok(ExitCode::from(3));
            }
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
            let rows = bench::course(&config, &all, &weights, [vx, vy], &|| bar.inc(1))?;
            bar.finish_and_clear();
            if args.json {
                println!("{}", serde_json::json!({ "rows": rows }));
            } else {
                println!(
                    "algorithm    weight   landed  time      violation  touchdown  boat speed error (rms)  off its course"
                );
                for r in &rows {
                    println!(
                        "{:<12} {:>6.2}   {:<7} {:<9} {:>7.3} m  {:<10} {:>6.3} m/s              {:>6.2} m",
                        r.algorithm.to_string(),
                        r.course_weight,
                        r.landed,
                        r.landing_time_s.map_or("-".into(), |t| format!("{t:.2} s")),
                        r.max_safety_violation_m,
                        r.touchdown_distance_m
                            .map_or("-".into(), |d| format!("{d:.3} m")),
                        r.course_speed_error_rms_mps,
                        r.course_position_error_m
                    );
                }
            }
        }
        BenchWhat::Faults { dir } => {
            let scenarios = bench::fault_scenarios(&dir)?;
            if scenarios.is_empty() {
                anyhow::bail!("no scenario files (*.toml) in {}", dir.display());
            }
            let bar = progress_bar((scenarios.len() * all.len()) as u64, "fault scenarios");
            let rows = bench::faults(&config, &scenarios, &all, &|| bar.inc(1))?;
            bar.finish_and_clear();
            let unsafe_rows = rows
                .iter()
                .filter(|r| r.outcome == bench::FaultOutcome::Unsafe)
                .count();
            if args.json {
                println!("{}", serde_json::json!({ "rows": rows }));
            } else {
                println!(
                    "scenario                    algorithm    outcome          time      violation  touchdown      final phase  autopilot     exit"
                );
                for r in &rows {
                    println!(
                        "{:<27} {:<12} {:<16} {:<9} {:>7.3} m  {:<14} {:<12} {:<13} {}",
                        r.scenario,
                        r.algorithm.to_string(),
                        serde_json::to_value(r.outcome)?.as_str().unwrap_or("?"),
                        r.landing_time_s.map_or("-".into(), |t| format!("{t:.2} s")),
                        r.max_safety_violation_m,
                        r.touchdown_speed_mps
                            .map_or("-".into(), |w| format!("{w:+.2} m/s")),
                        r.final_phase,
                        r.final_autopilot_mode.as_deref().unwrap_or("-"),
                        r.exit_cause.as_deref().unwrap_or("-")
                    );
                }
                println!("{} rows, {unsafe_rows} unsafe", rows.len());
            }
            if unsafe_rows > 0 {
                return Ok(ExitCode::from(3));
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
