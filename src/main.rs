//! The `rendezvous` command line: the commands and their dispatch ([`cli`] has one module
//! per command).

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod cli;

use cli::autopilot::{AutopilotArgs, autopilot};
use cli::bench::{BenchArgs, bench};
use cli::daemons::{UavArgs, UsvArgs, uav, usv};
use cli::flight::{SimulateArgs, SitlArgs, simulate, sitl};
use cli::review::{IdentifyArgs, ReviewArgs, identify, review};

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
    /// 0.05 m and a setpoint stream at the control rate 1/Ts ± 1 Hz (20 ± 1 Hz by default)
    /// without a gap over 100 ms; 3 otherwise;
    /// 1 on an error. (Solver failures are reported: each is handled by the fallback.)
    Sitl(SitlArgs),
    /// The drone's companion daemon: MAVLink to the autopilot, UDP to the boat daemon.
    ///
    /// It never arms by itself unless --allow-arm is given; it streams setpoints before it
    /// asks for the external mode (GUIDED_NOGPS / OFFBOARD) and stops commanding the moment
    /// the pilot leaves that mode. Exit status: 0 landed, 3 finished without landing, 1 error.
    Uav(UavArgs),
    /// The boat daemon: the boat's half of the landing control over UDP, on a simulated hull
    /// or (--mavlink) a boat autopilot in GUIDED. Exit status: 0 when the drone reported
    /// its landing, 3 otherwise, 1 on an error.
    Usv(UsvArgs),
    /// Measure the thesis's experiments on this machine (local simulation): the longest
    /// horizon at 20 Hz, step times at one horizon, landing campaigns, link delay and loss.
    /// A progress bar on stderr when it is a terminal; `--json` prints one object.
    Bench(BenchArgs),
    /// Review a flight's logs: a .tlog (ours, pymavlink's, MAVProxy's, an autopilot's) or a
    /// flight folder (.tlog, decision logs, summary.json). Prints the setpoint stream,
    /// telemetry, landing and failsafe figures and ends with a verdict line.
    ///
    /// Exit status: 0 when the verdict is "landed safely", 3 for "landed with violations"
    /// or "did not land", 1 when nothing could be read.
    Review(ReviewArgs),
    /// Fit the autopilot's responses from a flight's .tlog (or a flight folder's drone.tlog):
    /// the climb rate to the climb-rate demand and roll/pitch to their commands, each a
    /// first-order lag with a delay, with the fit's residual; prints the config keys to use.
    ///
    /// Exit status: 0 when at least one response was fitted, 3 when none could be, 1 when
    /// the log could not be read.
    Identify(IdentifyArgs),
    /// Only the built-in simulated autopilot, on a UDP address, for other MAVLink peers
    /// (a ground station, pymavlink, a daemon started by hand). Runs until the timeout.
    Autopilot(AutopilotArgs),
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
        Command::Uav(args) => uav(args),
        Command::Usv(args) => usv(args),
        Command::Autopilot(args) => autopilot(args),
        Command::Review(args) => review(args),
        Command::Bench(args) => bench(args),
        Command::Identify(args) => identify(args),
    };
    match result {
        Ok(code) => code,
        Err(e) if e.downcast_ref::<cli::daemons::UsageError>().is_some() => {
            eprintln!("error: {e}\n\nFor more information, try '--help'.");
            ExitCode::from(2)
        }
        Err(e) => {
            eprintln!("rendezvous: {e:#}");
            ExitCode::from(1)
        }
    }
}
