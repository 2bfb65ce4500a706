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

#[derive(clap::Args, Debug)]
struct BenchArgs {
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
    },
    /// Landing and safety against link delay (0–1 s), loss (0–50 %) and a dropout from
    /// step 80 to 130, for each algorithm.
    Delay,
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

#[derive(clap::Args, Debug)]
struct ReviewArgs {
    /// A .tlog file or a flight folder.
    #[arg(value_name = "PATH")]
    path: PathBuf,
    /// Write the figures (PNG and SVG) into this folder.
    #[arg(long, value_name = "DIR")]
    plot: Option<PathBuf>,
    /// Configuration the flight used, for its limits (tilt, touchdown, safety geometry)
    /// [default: built-in defaults].
    #[arg(long, value_name = "F")]
    config: Option<PathBuf>,
    /// Print exactly one JSON object on stdout instead of the report.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args, Debug)]
struct AutopilotArgs {
    /// UDP address to listen on; replies go to whoever spoke last.
    #[arg(long, value_name = "ADDR", default_value = "127.0.0.1:14550")]
    listen: std::net::SocketAddr,
    /// Scenario file for the drone's start, wind and noise [default: built-in thesis scenario].
    #[arg(long, value_name = "F")]
    scenario: Option<PathBuf>,
    /// Autopilot profile, overriding the scenario's.
    #[arg(long, value_name = "P")]
    autopilot: Option<rendezvous::mav::Autopilot>,
    /// Stop after this long [s].
    #[arg(long, value_name = "S", default_value_t = 600.0)]
    timeout: f64,
    /// Which autopilot to be: `copter` (ArduCopter or PX4, per --autopilot) for `uav`, or
    /// `boat` (ArduRover, at the scenario's boat start) for `usv --mavlink`.
    #[arg(long, value_name = "V", default_value = "copter")]
    vehicle: SimulatedVehicle,
    /// Print one JSON object on stdout at the end: what the autopilot saw (setpoints or
    /// targets, signing; for the boat, every mode change with its time).
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    signing: SigningArgs,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum SimulatedVehicle {
    Copter,
    Boat,
}

#[derive(clap::Args, Debug)]
struct UavArgs {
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
    autopilot: rendezvous::mav::Autopilot,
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
struct IdentifyArgs {
    /// .tlog files or flight folders holding drone.tlog; several are fitted together.
    #[arg(value_name = "FLIGHT_DIR|TLOG", required = true)]
    paths: Vec<PathBuf>,
    /// Autopilot profile the log was flown with: ardupilot or px4 [default: ardupilot].
    #[arg(long, value_name = "P", default_value = "ardupilot")]
    autopilot: rendezvous::mav::Autopilot,
    /// Print one JSON object on stdout instead of the text report.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args, Debug)]
#[command(group(clap::ArgGroup::new("boat").required(true).args(["mavlink", "simulated_hull"])))]
struct UsvArgs {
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

/// MAVLink 2 signing of the autopilot link; shared by `uav`, `usv` and `autopilot`.
#[derive(clap::Args, Debug)]
struct SigningArgs {
    /// Sign the MAVLink link with this key (64 hex digits or 32 raw bytes; the file must
    /// not be readable by others) and refuse unsigned input. The key the autopilot holds
    /// (e.g. MAVProxy `signing setup PASS`: the key is sha256 of PASS). Never logged.
    #[arg(long, value_name = "F")]
    mavlink_key: Option<PathBuf>,
    /// With --mavlink-key: still accept unsigned input (counted), e.g. while an autopilot
    /// is being moved to signing. Frames with a wrong signature are refused regardless.
    #[arg(long, requires = "mavlink_key")]
    mavlink_accept_unsigned: bool,
}

impl SigningArgs {
    fn load(&self) -> Result<Option<rendezvous::signing::LinkSigning>> {
        let Some(path) = &self.mavlink_key else {
            return Ok(None);
        };
        Ok(Some(rendezvous::signing::LinkSigning {
            key: rendezvous::signing::SigningKey::load(path)?,
            link_id: 0,
            require: !self.mavlink_accept_unsigned,
        }))
    }
}

/// Where flight logs go; shared by `uav`, `usv` and `sitl`.
#[derive(clap::Args, Debug)]
struct LogArgs {
    /// Folder under which each flight gets its own folder (YYYYMMDD-HHMMSS-ROLE, UTC) with
    /// the .tlog, the decision log(s) and, for sitl, summary.json.
    #[arg(long, value_name = "DIR", default_value = "logs")]
    log_dir: PathBuf,
    /// Write no logs.
    #[arg(long)]
    no_log: bool,
}

impl LogArgs {
    /// The log root, unless logging is off.
    fn root(&self) -> Option<PathBuf> {
        (!self.no_log).then(|| self.log_dir.clone())
    }

    /// A fresh flight folder for `role`, announced on stderr.
    fn flight_dir(&self, role: &str) -> Result<Option<PathBuf>> {
        let Some(root) = self.root() else {
            return Ok(None);
        };
        let dir = rendezvous::runtime::flightlog::create_flight_dir(&root, role)
            .with_context(|| format!("cannot create a flight folder under {}", root.display()))?;
        eprintln!("logging to {}", dir.display());
        Ok(Some(dir))
    }
}

/// Reads the pre-shared key, refusing files others can read.
fn read_key(path: &std::path::Path) -> Result<rendezvous::wire::Key> {
    let bytes = rendezvous::signing::read_secret_file(path)?;
    let trimmed = bytes.strip_suffix(b"\n").unwrap_or(&bytes);
    rendezvous::wire::Key::new(trimmed).with_context(|| format!("key file {}", path.display()))
}

/// The scenario file at `path`, or the built-in thesis scenario.
fn scenario_or_thesis(path: &Option<PathBuf>) -> Result<rendezvous::runtime::sitl::Scenario> {
    use rendezvous::runtime::sitl::Scenario;
    Ok(match path {
        Some(p) => Scenario::load(p)?,
        None => Scenario::thesis(),
    })
}

fn load_config(path: &Option<PathBuf>) -> Result<Config> {
    Ok(match path {
        Some(p) => Config::load(p)?,
        None => Config::default(),
    })
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?)
}

/// Runs `work` until it ends or Ctrl-C/SIGTERM cancels `shutdown` (it then winds down).
async fn until_signal<T>(
    shutdown: tokio_util::sync::CancellationToken,
    work: impl std::future::Future<Output = T>,
) -> T {
    let stop = shutdown.clone();
    tokio::spawn(async move {
        let ctrl_c = tokio::signal::ctrl_c();
        #[cfg(unix)]
        {
            let mut term =
                match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                    Ok(t) => t,
                    Err(_) => {
                        let _ = ctrl_c.await;
                        stop.cancel();
                        return;
                    }
                };
            tokio::select! { _ = ctrl_c => {}, _ = term.recv() => {} }
        }
        #[cfg(not(unix))]
        let _ = ctrl_c.await;
        tracing::info!("signal received: shutting down");
        stop.cancel();
    });
    work.await
}

fn autopilot(args: AutopilotArgs) -> Result<ExitCode> {
    let mut scenario = scenario_or_thesis(&args.scenario)?;
    if let Some(a) = args.autopilot {
        scenario.autopilot = a;
    }
    let config = Config::default();
    let signing = args.signing.load()?;
    runtime()?.block_on(async {
        let socket = tokio::net::UdpSocket::bind(args.listen).await?;
        let shutdown = tokio_util::sync::CancellationToken::new();
        let stop = shutdown.clone();
        let timeout = args.timeout;
        tokio::spawn(async move {
            tokio::time::sleep(std::time::Duration::from_secs_f64(timeout)).await;
            stop.cancel();
        });
        if args.vehicle == SimulatedVehicle::Boat {
            eprintln!("simulated boat autopilot listening on {}", socket.local_addr()?);
            let mut setup = rendezvous::runtime::sitl::rover_setup(&config, &scenario);
            setup.signing = signing;
            let (deck_tx, _deck_rx) = tokio::sync::watch::channel(rendezvous::sitl::plant::Surface {
                deck_ned: nalgebra::Vector3::zeros(),
                deck_vel: nalgebra::Vector3::zeros(),
                radius_m: scenario.deck_radius_m,
            });
            let run = rendezvous::sitl::rover::run(socket, setup, deck_tx, shutdown.clone());
            let stats = until_signal(shutdown, run).await?;
            eprintln!("{} velocity targets received; final mode {}", stats.targets, stats.final_mode);
            if args.json {
                println!("{}", serde_json::to_string(&stats)?);
            }
            return anyhow::Ok(());
        }
        eprintln!("simulated autopilot listening on {}", socket.local_addr()?);
        let (mut setup, deck) = rendezvous::runtime::sitl::autopilot_setup(&config, &scenario);
        setup.signing = signing;
        let (_deck_tx, deck_rx) = tokio::sync::watch::channel(deck);
        let (truth_tx, _truth_rx) =
            tokio::sync::watch::channel(rendezvous::sitl::autopilot::Truth {
                t_s: 0.0,
                drone: setup.start,
                mode: setup.start_mode,
                armed: setup.armed,
            });
        let stats = until_signal(
            shutdown.clone(),
            rendezvous::sitl::autopilot::run(socket, setup, deck_rx, truth_tx, shutdown),
        )
        .await?;
        eprintln!(
            "{} setpoints received{}",
            stats.setpoints,
            stats.signing.map_or(String::new(), |s| format!(
                "; signing: {} signed sent, {} accepted, {} refused unsigned, {} refused bad signature, {} refused replayed",
                s.signed_sent, s.accepted_signed, s.rejected_unsigned, s.rejected_bad_signature, s.rejected_replay
            ))
        );
        if args.json {
            println!("{}", serde_json::to_string(&stats)?);
        }
        anyhow::Ok(())
    })?;
    Ok(ExitCode::SUCCESS)
}

fn parse_height(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(h) if h.is_finite() && h > 0.0 && h <= 100.0 => Ok(h),
        Ok(h) => Err(format!("{h} is not a height in (0, 100] m")),
        Err(e) => Err(format!("`{text}` is not a number: {e}")),
    }
}

fn identify(args: IdentifyArgs) -> Result<ExitCode> {
    let mut logs = Vec::new();
    for p in &args.paths {
        let path = if p.is_dir() {
            p.join(rendezvous::runtime::flightlog::DRONE_TLOG)
        } else {
            p.clone()
        };
        let log = rendezvous::tlog::read_tlog_file(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        logs.push((path, log));
    }
    let records: Vec<&[rendezvous::tlog::TlogRecord]> =
        logs.iter().map(|(_, l)| l.records.as_slice()).collect();
    let id = rendezvous::identify::identify_many(&records, args.autopilot);
    if args.json {
        println!("{}", serde_json::to_string(&id)?);
    } else {
        for (path, log) in &logs {
            println!("{}: {} records", path.display(), log.records.len());
        }
        let show = |name: &str, unit: &str, f: &Option<rendezvous::identify::Fit>| {
            if let Some(f) = f {
                println!(
                    "{name}: tau {:.3} s, delay {:.3} s, gain {:.3}; residual RMS {:.4} {unit} (signal RMS {:.4}), {} samples over {:.1} s",
                    f.tau_s, f.delay_s, f.gain, f.residual_rms, f.signal_rms, f.samples, f.span_s
                );
            }
        };
        show("vertical (climb rate to demand)", "m/s", &id.vertical);
        show("roll", "rad", &id.roll);
        show("pitch", "rad", &id.pitch);
        if args.autopilot == rendezvous::mav::Autopilot::Ardupilot {
            println!(
                "thrust read as climb rate with WPNAV_SPEED_UP {:.2} m/s, WPNAV_SPEED_DN {:.2} m/s ({})",
                id.speed_up_mps,
                id.speed_dn_mps,
                if id.speeds_from_log {
                    "from the log"
                } else {
                    "ArduCopter's defaults: not in the log"
                }
            );
        }
        for n in &id.notes {
            println!("note: {n}");
        }
        println!("\nconfig keys:\n{}", id.config_lines());
    }
    let any = id.vertical.is_some() || id.roll.is_some() || id.pitch.is_some();
    Ok(if any {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(3)
    })
}

fn uav(args: UavArgs) -> Result<ExitCode> {
    use rendezvous::runtime::drone;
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
        frames: rendezvous::mav::Frames {
            origin_enu_m: [0.0; 3],
            deck_height_m: args.deck_height,
        },
        timeout_s: args.timeout,
        solver_time_limit: true,
        inline_solves: false,
        log_dir: args.log.flight_dir("drone")?,
        signing: args.signing.load()?,
        solver_faults: Vec::new(),
    };
    let rt = runtime()?;
    let report = rt.block_on(async {
        let socket = tokio::net::UdpSocket::bind(args.listen).await?;
        let shutdown = tokio_util::sync::CancellationToken::new();
        until_signal(shutdown.clone(), drone::run(opts, socket, shutdown)).await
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

fn usv(args: UsvArgs) -> Result<ExitCode> {
    use rendezvous::runtime::boat;
    let config = load_config(&args.config)?;
    let key = read_key(&args.key_file)?;
    let opts = boat::BoatOptions {
        peer: args.peer,
        config,
        key,
        position_m: [args.position.0, args.position.1],
        velocity_mps: [0.0, 0.0],
        heading_enu_rad: 0.0,
        deck_height_m: 0.0,
        deck_radius_m: 1.0,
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
    };
    let rt = runtime()?;
    let report = rt.block_on(async {
        let socket = tokio::net::UdpSocket::bind(args.listen).await?;
        let shutdown = tokio_util::sync::CancellationToken::new();
        until_signal(shutdown.clone(), boat::run(opts, socket, None, shutdown)).await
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

/// The configuration flags `simulate` and `sitl` share.
#[derive(clap::Args, Debug)]
struct ControlArgs {
    /// Configuration file laid over the built-in defaults (see config/default.toml).
    #[arg(long, value_name = "F")]
    config: Option<PathBuf>,
    /// Landing algorithm [default: from the config, centralised].
    #[arg(long, value_name = "A", value_parser = parse_algorithm)]
    algorithm: Option<Algorithm>,
    /// Prediction horizon in steps [default: the algorithm's horizon in the config: 68, 79, 260].
    #[arg(long, value_name = "N")]
    horizon: Option<usize>,
}

impl ControlArgs {
    /// The configuration with these flags applied (not yet validated).
    fn config(&self) -> Result<Config> {
        let mut config = load_config(&self.config)?;
        if let Some(a) = self.algorithm {
            config.mpc.algorithm = a;
        }
        if let Some(n) = self.horizon {
            config.mpc.horizon.set(config.mpc.algorithm, n);
        }
        Ok(config)
    }
}

#[derive(clap::Args, Debug)]
struct SitlArgs {
    /// Scenario file: initial states, wind, noise, autopilot profile [default: sitl/thesis.toml, built in].
    #[arg(long, value_name = "F")]
    scenario: Option<PathBuf>,
    #[command(flatten)]
    control: ControlArgs,
    /// Autopilot profile, overriding the scenario's: px4 or ardupilot.
    #[arg(long, value_name = "P")]
    autopilot: Option<rendezvous::mav::Autopilot>,
    /// wall: real time. sim: one simulated clock for every task, as fast as the CPU allows
    /// (solves then take no simulated time and have no wall-time limit).
    #[arg(long, value_name = "C", value_enum, default_value_t = rendezvous::runtime::sitl::Clock::Wall)]
    clock: rendezvous::runtime::sitl::Clock,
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
    /// With --ardupilot: what flies as the boat: hull (the boat daemon's simulated hull) or
    /// ardurover (the real ArduRover SITL, commanded over MAVLink) [default: the scenario's
    /// boat.autopilot, else hull].
    #[arg(long, value_name = "B", value_enum, requires = "ardupilot")]
    boat: Option<rendezvous::runtime::ardupilot::BoatVehicle>,
    #[command(flatten)]
    log: LogArgs,
    /// Print exactly one JSON object on stdout instead of the summary.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args, Debug)]
struct SimulateArgs {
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

/// Parses "A,B" into a pair.
fn parse_pair<T: std::str::FromStr>(s: &str) -> Result<(T, T), String>
where
    T::Err: std::fmt::Display,
{
    let (a, b) = s
        .split_once(',')
        .ok_or_else(|| format!("expected two values as A,B, got `{s}`"))?;
    let one = |v: &str| v.trim().parse::<T>().map_err(|e| format!("`{v}`: {e}"));
    Ok((one(a)?, one(b)?))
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
        Err(e) => {
            eprintln!("rendezvous: {e:#}");
            ExitCode::from(1)
        }
    }
}

fn simulate(args: SimulateArgs) -> Result<ExitCode> {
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

    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print_summary(&summary, config.cascading.feedforward);
    }
    let safe = summary.passes();
    Ok(if safe {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(3)
    })
}

fn sitl(args: SitlArgs) -> Result<ExitCode> {
    use rendezvous::runtime::sitl as sitl_run;
    let config = args.control.config()?;
    config.validate().context("invalid command-line override")?;
    let mut scenario = scenario_or_thesis(&args.scenario)?;
    let real = match (&args.ardupilot, &args.px4) {
        (Some(dir), _) => Some(rendezvous::runtime::ardupilot::RealDrone::Ardupilot(dir)),
        (None, Some(dir)) => Some(rendezvous::runtime::ardupilot::RealDrone::Px4(dir)),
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
                    rendezvous::runtime::ardupilot::run(config, scenario, options, drone, boat)
                        .await
                }
                None => sitl_run::run(config, scenario, options).await,
            }
        };
        tokio::select! {
            r = flight => r,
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

fn progress_bar(len: u64, what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} {elapsed}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_message(what.to_string());
    bar
}

fn bench(args: BenchArgs) -> Result<ExitCode> {
    use rendezvous::bench;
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
        BenchWhat::Landing { runs, seed } => {
            let bar = progress_bar((all.len() * (runs + 1)) as u64, "landings");
            let rows = bench::landing(&config, &all, runs, seed, &|| bar.inc(1))?;
            bar.finish_and_clear();
            if args.json {
                println!("{}", serde_json::json!({ "rows": rows }));
            } else {
                println!(
                    "algorithm    scenario    runs  success  mean     median   max      worst violation  thesis mean"
                );
                let t = |v: Option<f64>| v.map_or("    -  ".into(), |v| format!("{v:6.2} s"));
                for r in &rows {
                    println!(
                        "{:<12} {:<10} {:>5}  {:>6.1} %  {} {} {}  {:>8.3} m      {:.2} s",
                        r.algorithm.to_string(),
                        r.scenario,
                        r.runs,
                        100.0 * r.success_rate,
                        t(r.mean_landing_time_s),
                        t(r.median_landing_time_s),
                        t(r.max_landing_time_s),
                        r.max_safety_violation_m,
                        r.thesis_mean_landing_time_s
                    );
                }
            }
        }
        BenchWhat::Delay => {
            let n = all.len() * bench::delay_conditions().len();
            let bar = progress_bar(n as u64, "link conditions");
            let rows = bench::delay(&config, &all, &|| bar.inc(1))?;
            bar.finish_and_clear();
            if args.json {
                println!("{}", serde_json::json!({ "rows": rows }));
            } else {
                println!(
                    "algorithm    delay   loss   dropout   landed  time      violation  lost-link steps"
                );
                for r in &rows {
                    println!(
                        "{:<12} {:>4.2} s {:>4.0} %  {:<9} {:<7} {:<9} {:>7.3} m  {}",
                        r.algorithm.to_string(),
                        r.delay_s,
                        100.0 * r.loss,
                        r.dropout.map_or("-".into(), |(a, b)| format!("{a}-{b}")),
                        r.landed,
                        r.landing_time_s.map_or("-".into(), |t| format!("{t:.2} s")),
                        r.max_safety_violation_m,
                        r.peer_lost_steps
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

fn review(args: ReviewArgs) -> Result<ExitCode> {
    use rendezvous::review;
    let config = load_config(&args.config)?;
    let logs = review::load(&args.path)?;
    let mut report = review::review(&args.path, &logs, &config);
    let mut plots = Vec::new();
    if let Some(dir) = &args.plot {
        let (written, failed) = review::plots::write_plots(&logs, &config, dir);
        plots = written;
        for f in failed {
            report.problems.push(format!("plot not written: {f}"));
        }
    }
    if args.json {
        let mut v = serde_json::to_value(&report)?;
        v["plots"] = serde_json::to_value(&plots)?;
        println!("{v}");
    } else {
        for p in &plots {
            eprintln!("wrote {}", p.display());
        }
        print!("{}", review::render_text(&report));
    }
    Ok(if report.verdict == review::Verdict::LandedSafely {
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
