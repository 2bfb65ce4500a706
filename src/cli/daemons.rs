//! `rendezvous uav` and `rendezvous usv`: the two flight daemons.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;

use super::*;

#[derive(clap::Args, Debug)]
pub struct UavArgs {
    /// MAVLink connection: serial:/dev/ttyACM0:921600, udpin:0.0.0.0:14540, udpout:HOST:PORT, tcpout:HOST:PORT.
    #[arg(long, value_name = "ADDR")]
    mavlink: String,
    /// The boat daemon's UDP address.
    #[arg(long, value_name = "ADDR")]
    peer: std::net::SocketAddr,
    /// Our UDP address for the boat link.
    #[arg(long, value_name = "ADDR")]
    listen: std::net::SocketAddr,
    /// Autopilot profile: px4 or ardupilot [default: ardupilot].
    #[arg(long, value_name = "P", default_value = "ardupilot")]
    autopilot: rendezvous_core::mavlink::Autopilot,
    /// Configuration file laid over the built-in defaults.
    #[arg(long, value_name = "F")]
    config: Option<PathBuf>,
    /// File holding the link's pre-shared key (at least 16 bytes; must not be readable by others).
    #[arg(long, value_name = "F")]
    key_file: PathBuf,
    /// Allow the daemon to arm the vehicle and take control without a pilot; from the ground
    /// it then takes off itself (external mode, arm, level climb to --takeoff-height).
    #[arg(long)]
    allow_arm: bool,
    /// Height above the deck [m] of the daemon's own take-off [default: safety.hs_m].
    #[arg(long, value_name = "M", value_parser = parse_height)]
    takeoff_height: Option<f64>,
    /// Deck height above the shared frame's zero [m].
    #[arg(long, value_name = "M", default_value_t = 0.0)]
    deck_height: f64,
    /// Give up after this long [s].
    #[arg(long, value_name = "S", default_value_t = 300.0)]
    timeout: f64,
    #[command(flatten)]
    signing: SigningArgs,
    #[command(flatten)]
    log: LogArgs,
    /// Print the final report as one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args, Debug)]
#[command(group(clap::ArgGroup::new("boat").required(true).args(["mavlink", "simulated_hull"])))]
pub struct UsvArgs {
    /// The drone daemon's UDP address.
    #[arg(long, value_name = "ADDR")]
    peer: std::net::SocketAddr,
    /// Our UDP address.
    #[arg(long, value_name = "ADDR")]
    listen: std::net::SocketAddr,
    /// Configuration file laid over the built-in defaults.
    #[arg(long, value_name = "F")]
    config: Option<PathBuf>,
    /// File holding the link's pre-shared key.
    #[arg(long, value_name = "F")]
    key_file: PathBuf,
    /// With --simulated-hull: the hull's start, east,north [m].
    #[arg(long, value_name = "E,N", value_parser = parse_pair::<f64>, default_value = "30,15", requires = "simulated_hull")]
    position: (f64, f64),
    /// Command the boat's autopilot (ArduRover GUIDED, velocity targets) over this MAVLink
    /// connection: serial:…, udpin:…, udpout:…, tcpout:…. One of --mavlink or
    /// --simulated-hull is required.
    #[arg(long, value_name = "ADDR")]
    mavlink: Option<String>,
    /// Fly a simulated hull instead of a boat (tests, demonstrations): the drone would land on
    /// a virtual deck, so it is never the default.
    #[arg(long)]
    simulated_hull: bool,
    /// With --mavlink: arm the boat and switch it to GUIDED without a pilot.
    #[arg(long)]
    allow_arm: bool,
    /// Give up after this long [s].
    #[arg(long, value_name = "S", default_value_t = 300.0)]
    timeout: f64,
    #[command(flatten)]
    signing: SigningArgs,
    #[command(flatten)]
    log: LogArgs,
    /// Print the final report as one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

pub fn uav(args: UavArgs) -> Result<ExitCode> {
    use rendezvous_daemon::drone;
    let config = load_config(&args.config)?;
    let key = read_key(&args.key_file)?;
    let opts = drone::DroneOptions {
        mavlink: args.mavlink,
        peer: args.peer,
        autopilot: args.autopilot,
        config,
        key,
        allow_arm: args.allow_arm,
        takeoff_height_m: args.takeoff_height,
        frames: rendezvous_core::mavlink::Frames {
            origin_enu_m: [0.0; 3],
            deck_height_m: args.deck_height,
        },
        timeout_s: args.timeout,
        solver_time_limit: true,
        inline_solves: false,
        log_dir: args.log.flight_dir("drone")?,
        signing: args.signing.load()?,
        notify: rendezvous_daemon::notify::Notifier::from_env()?,
    };
    let rt = runtime()?;
    let report = rt.block_on(async {
        let socket = tokio::net::UdpSocket::bind(args.listen).await?;
        let shutdown = tokio_util::sync::CancellationToken::new();
        anyhow::Ok(until_signal(shutdown.clone(), drone::run(opts, socket, shutdown)).await?)
    })?;
    if let Some(why) = &report.refused {
        eprintln!("rendezvous uav: refused to take control: {why}");
    }
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "phase {:?}, landed {}, {} setpoints sent, {} solver failures, {} stale-telemetry steps",
            report.phase,
            report.landed,
            report.setpoints_sent,
            report.solver_failures,
            report.stale_telemetry_steps
        );
    }
    Ok(if report.landed {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(3)
    })
}

pub fn usv(args: UsvArgs) -> Result<ExitCode> {
    use rendezvous_daemon::boat;
    let config = load_config(&args.config)?;
    let key = read_key(&args.key_file)?;
    let opts = boat::BoatOptions {
        peer: args.peer,
        config,
        key,
        timeout_s: args.timeout,
        solver_time_limit: true,
        inline_solves: false,
        log_dir: args.log.flight_dir("boat")?,
        signing: match (&args.mavlink, &args.signing.mavlink_key) {
            (Some(_), _) => args.signing.load()?,
            (None, Some(_)) => anyhow::bail!(
                "--mavlink-key signs the boat autopilot link: it needs --mavlink (the simulated hull has no MAVLink link)"
            ),
            (None, None) => None,
        },
        mavlink: args.mavlink,
        allow_arm: args.allow_arm,
        notify: rendezvous_daemon::notify::Notifier::from_env()?,
    };
    // Without a boat autopilot, the simulated hull (which `--simulated-hull` asked for).
    let hull = opts.mavlink.is_none().then(|| {
        use rendezvous_sitl::vehicle::hull::{Hull, HullStart};
        let start = HullStart::resting_at([args.position.0, args.position.1]);
        Box::new(Hull::new(&opts.config, start, None)) as Box<dyn boat::SimulatedHull>
    });
    let rt = runtime()?;
    let report = rt.block_on(async {
        let socket = tokio::net::UdpSocket::bind(args.listen).await?;
        let shutdown = tokio_util::sync::CancellationToken::new();
        anyhow::Ok(until_signal(shutdown.clone(), boat::run(opts, socket, hull, shutdown)).await?)
    })?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "finished {}, {} steps, {} solver failures",
            report.finished, report.steps, report.solver_failures
        );
    }
    Ok(if report.finished {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(3)
    })
}
