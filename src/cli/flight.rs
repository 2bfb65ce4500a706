//! `rendezvous simulate` and `rendezvous sitl`: one landing, on the linear models or in the
//! built-in SITL.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};

use rendezvous_core::config::Algorithm;
use rendezvous_sitl::local::{self as sim, SimOptions, SimSummary, TraceRow};

use super::*;

#[derive(clap::Args, Debug)]
pub struct SitlArgs {
    /// Scenario file: initial states, wind, noise, autopilot profile [default: sitl/thesis.toml, built in].
    #[arg(long, value_name = "F")]
    scenario: Option<PathBuf>,
    #[command(flatten)]
    control: ControlArgs,
    /// Autopilot profile, overriding the scenario's: px4 or ardupilot.
    #[arg(long, value_name = "P")]
    autopilot: Option<rendezvous_core::mavlink::Autopilot>,
    /// wall: real time. sim: one simulated clock for every task, as fast as the CPU allows
    /// (solves then take no simulated time and have no wall-time limit).
    #[arg(long, value_name = "C", default_value = "wall", value_parser = one_of::<rendezvous_sitl::Clock>(&["wall", "sim"]))]
    clock: rendezvous_sitl::Clock,
    /// Fly the real ArduCopter SITL in DIR (bin/arducopter, bin/ardurover, params/ — as in
    /// ../shared/ardupilot/, or an ArduPilot build/sitl) instead of the built-in autopilot:
    /// it starts on the ground and the drone daemon takes off itself. Real time only.
    #[arg(long, value_name = "DIR")]
    ardupilot: Option<PathBuf>,
    /// Fly the real PX4 SITL with its SIH quadrotor in DIR (bin/px4 and etc/ — as in
    /// ../shared/px4/, or a PX4 build/px4_sitl_default) instead of the built-in autopilot,
    /// with the PX4 profile: it starts on the ground and the drone daemon takes off itself.
    /// The boat is the simulated hull; SIH has no wind. Real time only.
    #[arg(long, value_name = "DIR", conflicts_with = "ardupilot")]
    px4: Option<PathBuf>,
    /// With --ardupilot: what flies as the boat: hull (the boat daemon's simulated hull),
    /// ardurover (the real ArduRover SITL, commanded over MAVLink) or ship (ArduPilot's own
    /// SIM_SHIP, a vessel that does not cooperate: the boat daemon tracks its reports, and
    /// ArduPilot carries the landed copter; one ship flight at a time, its TCP port 5762 is
    /// fixed) [default: the scenario's boat.autopilot, else hull].
    #[arg(long, value_name = "B", requires = "ardupilot", value_parser = one_of::<rendezvous_sitl::real::BoatVehicle>(&["hull", "ardurover", "ship"]))]
    boat: Option<rendezvous_sitl::real::BoatVehicle>,
    #[command(flatten)]
    log: LogArgs,
    /// Print exactly one JSON object on stdout instead of the summary.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args, Debug)]
pub struct SimulateArgs {
    #[command(flatten)]
    control: ControlArgs,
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
    /// A link outage: every datagram sent in steps [FROM, TO) is lost (the thesis author's test: 80,130).
    #[arg(long, value_name = "FROM,TO", value_parser = parse_pair::<usize>)]
    dropout: Option<(usize, usize)>,
    /// Cascading: the thesis's inner law u = C(x_plan − x), without plan feedforward.
    #[arg(long)]
    no_feedforward: bool,
    /// Apply the solvers' wall-time limits (off by default: the simulated clock does not wait).
    #[arg(long)]
    solver_time_limit: bool,
    /// Hand the controllers' messages over exactly instead of through the wire's coding
    /// (quantised tracks, docs/wire.md): for comparison.
    #[arg(long)]
    ideal_link: bool,
    /// Each end of the wire estimates the other's clock from its probes, as two daemons on
    /// two computers do (a delay longer one way biases the offset by half the difference);
    /// by default they share the simulation's clock.
    #[arg(long, conflicts_with = "ideal_link")]
    estimated_clock: bool,
    /// Write one CSV row per step: both vehicles' states and inputs, d, b, plan age, solve times,
    /// and whether the descent guard acted (columns: docs/cli.md).
    #[arg(long, value_name = "FILE.csv")]
    trace: Option<PathBuf>,
    /// Print exactly one JSON object on stdout instead of the human summary.
    #[arg(long)]
    json: bool,
}

pub fn simulate(args: SimulateArgs) -> Result<ExitCode> {
    let mut config = args.control.config()?;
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
    options.wire = !args.ideal_link;
    options.estimated_clock = args.estimated_clock;
    if let Some((from, to)) = args.dropout {
        if from >= to {
            anyhow::bail!("--dropout {from},{to}: FROM must be less than TO");
        }
        options.dropout_steps = Some((from, to));
    }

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

    // How far from the fastest landing possible (`bench bound`: the disc, no plan margin).
    let bound =
        rendezvous_bench::bound::bound(&config, rendezvous_bench::bound::DistanceRule::Disc, false)
            .ok()
            .map(|b| b.time_optimal_s);
    let ratio = summary.landing_time_s.zip(bound).map(|(t, b)| t / b);
    if args.json {
        let mut v = serde_json::to_value(&summary)?;
        v["time_optimal_s"] = serde_json::json!(bound);
        v["landing_time_ratio"] = serde_json::json!(ratio);
        println!("{v}");
    } else {
        print_summary(&summary, config.cascading.feedforward);
        if let (Some(b), Some(r)) = (bound, ratio) {
            println!(
                "the fastest landing possible from this start: {b:.2} s (bench bound); this one {r:.3}× it"
            );
        }
    }
    let safe = summary.passes();
    Ok(if safe {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(3)
    })
}

pub fn sitl(args: SitlArgs) -> Result<ExitCode> {
    use rendezvous_sitl as sitl_run;
    let config = args.control.config()?;
    config.validate().context("invalid command-line override")?;
    let mut scenario = scenario_or_thesis(&args.scenario)?;
    let real = match (&args.ardupilot, &args.px4) {
        (Some(dir), _) => Some(rendezvous_sitl::real::RealDrone::Ardupilot(dir)),
        (None, Some(dir)) => Some(rendezvous_sitl::real::RealDrone::Px4(dir)),
        (None, None) => None,
    };
    // A real autopilot sets the profile; an explicit --autopilot that contradicts it is refused
    // by the runner, by name.
    if let Some(r) = real {
        scenario.autopilot = r.autopilot();
    }
    if let Some(a) = args.autopilot {
        scenario.autopilot = a;
    }
    let options = sitl_run::SitlOptions {
        clock: args.clock,
        log_dir: args.log.root(),
        peer_flood_hz: None,
        notify: None,
    };
    let touchdown_limit_mps = config.uav.wmin_land_mps;
    if real.is_some() && args.clock != sitl_run::Clock::Wall {
        anyhow::bail!(
            "--ardupilot and --px4 run the real autopilot in real time: they need --clock wall"
        );
    }
    let ts_s = config.ts();
    let summary = sitl_run::runtime(args.clock)?.block_on(async {
        let flight = async {
            match real {
                Some(drone) => {
                    let boat = args.boat.unwrap_or_default();
                    rendezvous_sitl::real::run(config, scenario, options, drone, boat).await
                }
                None => sitl_run::run(config, scenario, options).await,
            }
        };
        tokio::select! {
            r = flight => r.map_err(anyhow::Error::from),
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
                "landed on the deck {t:.2} s after taking control: {:.2} m/s at the landed height, {:.2} m from the deck centre; deck contact at {:.2} m/s (limit {:.2})",
                summary.touchdown_speed_mps.unwrap_or(f64::NAN),
                summary.touchdown_distance_m.unwrap_or(f64::NAN),
                summary.contact_speed_mps.unwrap_or(f64::NAN),
                touchdown_limit_mps
            ),
            _ => println!(
                "did not land on the deck (final phase {:?})",
                summary.final_phase
            ),
        }
        if let Some(why) = &summary.drone.refused {
            println!("the drone daemon refused to take control: {why}");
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
        if let Some(dir) = &summary.flight_dir {
            println!(
                "logs: {} (rendezvous review {} --plot {})",
                dir.display(),
                dir.display(),
                dir.join("plots").display()
            );
        }
    }
    let ok = summary.passes(ts_s);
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
        "solver failures {}, fallback steps {}, lost-link steps {}, datagrams {} sent / {} lost",
        s.solver_failures, s.fallback_steps, s.peer_lost_steps, s.datagrams_sent, s.datagrams_lost
    );
}
