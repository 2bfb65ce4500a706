//! The `rendezvous` command line.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

use rendezvous::config::{Algorithm, Config};
use rendezvous::sim::{self, SimOptions, SimSummary, TraceRow};

/// Lands an autonomous drone on a moving autonomous boat by model predictive control.
#[derive(Parser, Debug)]
#[command(name = "rendezvous", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Fly one landing in the thesis's local setup: both vehicles on their linear models in
    /// one process, a simulated link between them.
    ///
    /// Exit status: 0 when the drone landed with no safety violation over 0.05 m and no
    /// solver failure, 3 when the run finished otherwise, 1 on an error (bad config, trace
    /// file), 2 on a usage error.
    Simulate(SimulateArgs),
    /// Fly one landing in the built-in SITL: a simulated autopilot (MAVLink over UDP), the
    /// boat daemon and the drone daemon, talking over real loopback sockets in real time.
    ///
    /// Exit status: 0 when the drone landed on the deck with no safety violation over
    /// 0.05 m, a setpoint stream of 20 ± 1 Hz without a gap over 100 ms and no solver
    /// failure; 3 otherwise; 1 on an error.
    Sitl(SitlArgs),
}

#[derive(clap::Args, Debug)]
struct SitlArgs {
    /// Scenario file: initial states, wind, noise, autopilot profile [default: sitl/thesis.toml, built in].
    #[arg(long, value_name = "F")]
    scenario: Option<PathBuf>,
    /// Configuration file laid over the built-in defaults.
    #[arg(long, value_name = "F")]
    config: Option<PathBuf>,
    /// Landing algorithm [default: from the config, centralised].
    #[arg(long, value_name = "A", value_parser = parse_algorithm)]
    algorithm: Option<Algorithm>,
    /// Prediction horizon [steps] of the chosen algorithm.
    #[arg(long, value_name = "N")]
    horizon: Option<usize>,
    /// Autopilot profile, overriding the scenario's: px4 or ardupilot.
    #[arg(long, value_name = "P")]
    autopilot: Option<rendezvous::mav::Autopilot>,
    /// Print exactly one JSON object on stdout instead of the summary.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args, Debug)]
struct SimulateArgs {
    /// Configuration file laid over the built-in defaults (see config/default.toml).
    #[arg(long, value_name = "F")]
    config: Option<PathBuf>,
    /// Landing algorithm [default: from the config, centralised].
    #[arg(long, value_name = "A", value_parser = parse_algorithm)]
    algorithm: Option<Algorithm>,
    /// Prediction horizon in steps [default: the algorithm's horizon in the config: 68, 79, 260].
    #[arg(long, value_name = "N")]
    horizon: Option<usize>,
    /// Give up after S steps [default: scenario.max_steps, 1000].
    #[arg(long, value_name = "S")]
    steps: Option<usize>,
    /// Extra one-way link delay in steps, both directions [default: 0].
    #[arg(long, value_name = "L")]
    delay_steps: Option<usize>,
    /// Probability that a datagram is lost, in [0, 1) [default: 0].
    #[arg(long, value_name = "P")]
    loss: Option<f64>,
    /// Standard deviation of a random acceleration disturbance on both vehicles [m/s²].
    #[arg(long, value_name = "SIGMA")]
    noise: Option<f64>,
    /// Seed of every random draw (loss, disturbance) [default: 0].
    #[arg(long, value_name = "X")]
    seed: Option<u64>,
    /// Cascading: the thesis's inner law u = C(x_plan − x), without plan feedforward.
    #[arg(long)]
    no_feedforward: bool,
    /// Apply the solvers' wall-time limits (off by default: the simulated clock does not wait).
    #[arg(long)]
    solver_time_limit: bool,
    /// Write one CSV row per step: both vehicles' states and inputs, d, b, plan age, solve times.
    #[arg(long, value_name = "FILE.csv")]
    trace: Option<PathBuf>,
    /// Print exactly one JSON object on stdout instead of the human summary.
    #[arg(long)]
    json: bool,
}

fn parse_algorithm(s: &str) -> Result<Algorithm, String> {
    s.parse()
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let result = match cli.command {
        Command::Simulate(args) => simulate(args),
        Command::Sitl(args) => sitl(args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("rendezvous: {e:#}");
            ExitCode::from(1)
        }
    }
}

/// Largest safety violation [m] that still counts as a safe landing (issue acceptance bound).
const SAFE_VIOLATION_M: f64 = 0.05;

fn simulate(args: SimulateArgs) -> Result<ExitCode> {
    let mut config = match &args.config {
        Some(path) => Config::load(path)?,
        None => Config::default(),
    };
    if let Some(a) = args.algorithm {
        config.mpc.algorithm = a;
    }
    let algorithm = config.mpc.algorithm;
    if let Some(n) = args.horizon {
        config.mpc.horizon.set(algorithm, n);
    }
    let s = &mut config.scenario;
    if let Some(v) = args.steps {
        s.max_steps = v;
    }
    if let Some(v) = args.delay_steps {
        s.delay_steps = v;
    }
    if let Some(v) = args.loss {
        s.loss = v;
    }
    if let Some(v) = args.noise {
        s.accel_noise_mps2 = v;
    }
    if let Some(v) = args.seed {
        s.seed = v;
    }
    if args.no_feedforward {
        config.cascading.feedforward = false;
    }
    // Flags can break invariants a file could: check them the same way.
    config.validate().context("invalid command-line override")?;

    let mut options = SimOptions::from_config(&config);
    options.solver_time_limit = args.solver_time_limit;

    let mut trace = match &args.trace {
        Some(path) => {
            let f = File::create(path)
                .with_context(|| format!("cannot create trace file {}", path.display()))?;
            let mut w = BufWriter::new(f);
            writeln!(w, "{}", TraceRow::COLUMNS.join(","))?;
            Some(w)
        }
        None => None,
    };
    let mut trace_error: Option<std::io::Error> = None;
    let summary = sim::run(&config, &options, |row| {
        if let (Some(w), None) = (trace.as_mut(), trace_error.as_ref())
            && let Err(e) = writeln!(w, "{}", row.csv_fields().join(","))
        {
            trace_error = Some(e);
        }
    })?;
    if let Some(mut w) = trace {
        w.flush()?;
    }
    if let Some(e) = trace_error {
        return Err(e).context("writing the trace");
    }

    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print_summary(&summary, config.cascading.feedforward);
    }
    let safe = summary.landed
        && summary.max_safety_violation_m <= SAFE_VIOLATION_M
        && summary.solver_failures == 0;
    Ok(if safe {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(3)
    })
}

fn sitl(args: SitlArgs) -> Result<ExitCode> {
    use rendezvous::runtime::sitl::{self as sitl_run, Scenario};
    let mut config = match &args.config {
        Some(path) => Config::load(path)?,
        None => Config::default(),
    };
    if let Some(a) = args.algorithm {
        config.mpc.algorithm = a;
    }
    if let Some(n) = args.horizon {
        config.mpc.horizon.set(config.mpc.algorithm, n);
    }
    config.validate().context("invalid command-line override")?;
    let mut scenario = match &args.scenario {
        Some(path) => Scenario::load(path)?,
        None => Scenario::thesis(),
    };
    if let Some(a) = args.autopilot {
        scenario.autopilot = a;
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let summary = runtime.block_on(async {
        tokio::select! {
            r = sitl_run::run(config, scenario) => r,
            _ = tokio::signal::ctrl_c() => Err(anyhow::anyhow!("interrupted")),
        }
    })?;
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        println!(
            "SITL ({:?} profile), algorithm {}, horizon N = {}",
            summary.autopilot, summary.algorithm, summary.horizon
        );
        match summary.landing_time_s {
            Some(t) if summary.landed => println!(
                "landed on the deck {t:.2} s after taking control: touchdown at {:.2} m/s, {:.2} m from the deck centre",
                summary.touchdown_speed_mps.unwrap_or(f64::NAN),
                summary.touchdown_distance_m.unwrap_or(f64::NAN)
            ),
            _ => println!(
                "did not land on the deck (final phase {:?})",
                summary.final_phase
            ),
        }
        println!(
            "safety: deepest entry into the unsafe region {:.3} m",
            summary.max_safety_violation_m
        );
        println!(
            "setpoints: {} sent, {:.2} Hz at the autopilot, longest gap {:.1} ms, quaternion norm error {:.1e}, thrust {:.3}..{:.3}",
            summary.setpoints_sent,
            summary.setpoint_rate_hz,
            summary.max_setpoint_gap_ms,
            summary.max_quaternion_norm_error,
            summary.min_thrust,
            summary.max_thrust
        );
        println!(
            "solver failures {}, peer datagrams rejected {} (drone) / {} (boat)",
            summary.solver_failures,
            summary.drone.link.rejected(),
            summary.boat.link.rejected()
        );
    }
    let ok = summary.landed
        && summary.max_safety_violation_m <= SAFE_VIOLATION_M
        && (summary.setpoint_rate_hz - 20.0).abs() <= 1.0
        && summary.max_setpoint_gap_ms <= 100.0
        && summary.solver_failures == 0;
    Ok(if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(3)
    })
}

fn print_summary(s: &SimSummary, feedforward: bool) {
    let variant = match (s.algorithm, feedforward) {
        (Algorithm::Cascading, false) => " (thesis inner law, no feedforward)",
        _ => "",
    };
    println!(
        "algorithm {}{variant}, horizon N = {}, link delay {} steps, seed {}",
        s.algorithm, s.horizon, s.delay_steps, s.seed
    );
    match s.landing_time_s {
        Some(t) => println!(
            "landed after {t:.2} s ({} steps): touchdown at {:.2} m/s, {:.2} m from the deck centre",
            s.steps,
            s.touchdown_speed_mps.unwrap_or(f64::NAN),
            s.touchdown_distance_m.unwrap_or(f64::NAN)
        ),
        None => println!("did not land within {} steps", s.steps),
    }
    println!(
        "safety: deepest entry into the unsafe region {:.3} m; smallest touchdown-speed margin {:.3} m/s",
        s.max_safety_violation_m, s.min_touchdown_speed_margin_mps
    );
    println!(
        "drone step: median {:.2} ms, max {:.2} ms; boat step: median {:.2} ms, max {:.2} ms",
        s.median_step_ms, s.max_step_ms, s.usv_median_step_ms, s.usv_max_step_ms
    );
    if let (Some(outer), Some(budget)) = (s.max_outer_solve_ms, s.outer_budget_ms) {
        println!("outer solve: max {outer:.2} ms of a {budget:.0} ms budget");
    }
    println!(
        "solver failures {}, fallback steps {}, datagrams {} sent / {} lost",
        s.solver_failures, s.fallback_steps, s.datagrams_sent, s.datagrams_lost
    );
}
