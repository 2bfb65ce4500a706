//! `rendezvous uav` and `rendezvous usv`: the two flight daemons.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;

use super::*;
use rendezvous_daemon::files::{DaemonRole, DaemonSection, load_daemon_config};

/// Settings a daemon's `--config` file may give in its `[daemon]` table; the flag of the same
/// name wins over the key (docs/deploy.md).
const FROM_FILE: &str = "Each option may instead come from the [daemon] table of the --config file (the key of the same name, with _ for -: key_file, log_limit_mib, …); a flag given overrides the key. The other tables of that file are the controller's configuration, laid over the built-in defaults.";

#[derive(clap::Args, Debug)]
#[command(after_help = FROM_FILE)]
pub struct UavArgs {
    /// MAVLink connection: serial:/dev/ttyACM0:921600, udpin:0.0.0.0:14540, udpout:HOST:PORT, tcpout:HOST:PORT [required here or as daemon.mavlink].
    #[arg(long, value_name = "ADDR")]
    mavlink: Option<String>,
    /// The boat daemon's UDP address [required here or as daemon.peer].
    #[arg(long, value_name = "ADDR")]
    peer: Option<std::net::SocketAddr>,
    /// Our UDP address for the boat link [required here or as daemon.listen].
    #[arg(long, value_name = "ADDR")]
    listen: Option<std::net::SocketAddr>,
    /// Autopilot profile: px4 or ardupilot [default: ardupilot].
    #[arg(long, value_name = "P")]
    autopilot: Option<rendezvous_core::mavlink::Autopilot>,
    /// Configuration file: its [daemon] table for these options, the rest laid over the
    /// built-in defaults (see config/default.toml).
    #[arg(long, value_name = "F")]
    config: Option<PathBuf>,
    /// File holding the link's pre-shared key (at least 16 bytes; must not be readable by others) [required here or as daemon.key_file].
    #[arg(long, value_name = "F")]
    key_file: Option<PathBuf>,
    /// Allow the daemon to arm the vehicle and take control without a pilot; from the ground
    /// it then takes off itself (external mode, arm, level climb to --takeoff-height).
    #[arg(long)]
    allow_arm: bool,
    /// Height above the deck [m] of the daemon's own take-off [default: safety.hs_m].
    #[arg(long, value_name = "M", value_parser = parse_height)]
    takeoff_height: Option<f64>,
    /// Deck height above the shared frame's zero [m] [default: 0].
    #[arg(long, value_name = "M")]
    deck_height: Option<f64>,
    /// Give up after this long [s] [default: 300].
    #[arg(long, value_name = "S")]
    timeout: Option<f64>,
    /// Where the landing record goes: a daemon started into a landing it crashed in twice
    /// hands over instead of resuming [default: $STATE_DIRECTORY, else
    /// $XDG_STATE_HOME/rendezvous, else ~/.local/state/rendezvous].
    #[arg(long, value_name = "DIR")]
    state_dir: Option<PathBuf>,
    /// The boat is a vessel that does not cooperate (as `[usv] cooperative = false`; the boat
    /// daemon must say so too, or the handshake refuses the other's model): land on the
    /// course the boat daemon predicts for it.
    #[arg(long)]
    vessel: bool,
    #[command(flatten)]
    signing: DaemonSigningArgs,
    #[command(flatten)]
    log: DaemonLogArgs,
    /// Print the final report as one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args, Debug)]
#[command(after_help = FROM_FILE)]
pub struct UsvArgs {
    /// The drone daemon's UDP address [required here or as daemon.peer].
    #[arg(long, value_name = "ADDR")]
    peer: Option<std::net::SocketAddr>,
    /// Our UDP address [required here or as daemon.listen].
    #[arg(long, value_name = "ADDR")]
    listen: Option<std::net::SocketAddr>,
    /// Configuration file: its [daemon] table for these options, the rest laid over the
    /// built-in defaults.
    #[arg(long, value_name = "F")]
    config: Option<PathBuf>,
    /// File holding the link's pre-shared key [required here or as daemon.key_file].
    #[arg(long, value_name = "F")]
    key_file: Option<PathBuf>,
    /// With --simulated-hull: the hull's start, east,north [m] [default: 30,15].
    #[arg(long, value_name = "E,N", value_parser = parse_pair::<f64>)]
    position: Option<(f64, f64)>,
    /// Command the boat's autopilot (ArduRover GUIDED, velocity targets) over this MAVLink
    /// connection: serial:…, udpin:…, udpout:…, tcpout:…. One of --mavlink or
    /// --simulated-hull is required (here or in the file).
    #[arg(long, value_name = "ADDR", conflicts_with = "simulated_hull")]
    mavlink: Option<String>,
    /// Fly a simulated hull instead of a boat (tests, demonstrations): the drone would land on
    /// a virtual deck, so it is never the default.
    #[arg(long)]
    simulated_hull: bool,
    /// With --mavlink: arm the boat and switch it to GUIDED without a pilot.
    #[arg(long)]
    allow_arm: bool,
    /// Give up after this long [s] [default: 300].
    #[arg(long, value_name = "S")]
    timeout: Option<f64>,
    /// The boat is a vessel that does not cooperate (as `[usv] cooperative = false`; the
    /// drone daemon must say so too): command nothing, track the vessel and send the drone
    /// its estimated motion. Its reports: the simulated hull's (which then keeps its own
    /// course), --vessel-sysid's, or else the --mavlink autopilot's own telemetry.
    #[arg(long)]
    vessel: bool,
    /// With --mavlink: the vessel's MAVLink system id, whose GLOBAL_POSITION_INT are its
    /// reports (ArduPilot's SIM_SHIP: 17); every other system on the link is ignored.
    /// Implies --vessel [or daemon.vessel_sysid].
    #[arg(long, value_name = "ID")]
    vessel_sysid: Option<u8>,
    #[command(flatten)]
    signing: DaemonSigningArgs,
    #[command(flatten)]
    log: DaemonLogArgs,
    /// Print the final report as one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// The autopilot link's signing, as the daemons take it (flag or `[daemon]` key).
#[derive(clap::Args, Debug)]
struct DaemonSigningArgs {
    /// Sign the MAVLink link with this key (64 hex digits or 32 raw bytes; the file must
    /// not be readable by others) and refuse unsigned input. The key the autopilot holds
    /// (e.g. MAVProxy `signing setup PASS`: the key is sha256 of PASS). Never logged.
    #[arg(long, value_name = "F")]
    mavlink_key: Option<PathBuf>,
    /// With --mavlink-key: still accept unsigned input (counted), e.g. while an autopilot
    /// is being moved to signing. Frames with a wrong signature are refused regardless.
    #[arg(long)]
    mavlink_accept_unsigned: bool,
}

/// Where a daemon's flight logs go, and how much of them it keeps.
#[derive(clap::Args, Debug)]
struct DaemonLogArgs {
    /// Folder under which each flight gets its own folder (YYYYMMDD-HHMMSS-ROLE, UTC) with
    /// the .tlog and the decision log [default: logs].
    #[arg(long, value_name = "DIR")]
    log_dir: Option<PathBuf>,
    /// Write no logs.
    #[arg(long)]
    no_log: bool,
    /// Keep the flight folders under --log-dir at most this large together [MiB]: the
    /// oldest whole flights are deleted first, never the current one [default: 2048].
    #[arg(long, value_name = "MIB")]
    log_limit_mib: Option<f64>,
}

/// Flags and `[daemon]` keys that do not add up (a required one missing, two that exclude
/// each other): exit status 2, as clap's own usage errors.
#[derive(Debug)]
pub struct UsageError(pub String);

impl std::fmt::Display for UsageError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UsageError {}

/// What a daemon's flags and its `[daemon]` table settle between them.
struct Settled {
    config: Config,
    file: DaemonSection,
}

impl Settled {
    fn load(path: &Option<PathBuf>, role: DaemonRole) -> Result<Self> {
        let (config, file) = match path {
            Some(p) => load_daemon_config(p, role)?,
            None => (Config::default(), DaemonSection::default()),
        };
        Ok(Self { config, file })
    }
}

/// `flag`, else the file's `key`, else an error naming both.
fn required<T: Clone>(flag: Option<T>, key: &Option<T>, name: &str) -> Result<T> {
    flag.or_else(|| key.clone()).ok_or_else(|| {
        UsageError(format!(
            "--{} is required (or `daemon.{}` in the --config file)",
            name,
            name.replace('-', "_")
        ))
        .into()
    })
}

impl DaemonSigningArgs {
    fn load(
        &self,
        file: &DaemonSection,
    ) -> Result<Option<rendezvous_core::mavlink::signing::LinkSigning>> {
        let Some(path) = self.mavlink_key.as_ref().or(file.mavlink_key.as_ref()) else {
            if self.mavlink_accept_unsigned {
                anyhow::bail!(
                    "--mavlink-accept-unsigned needs --mavlink-key (or daemon.mavlink_key)"
                );
            }
            return Ok(None);
        };
        let accept_unsigned =
            self.mavlink_accept_unsigned || file.mavlink_accept_unsigned.unwrap_or(false);
        link_signing(Some(path), accept_unsigned)
    }
}

impl DaemonLogArgs {
    /// Where the flight folders go and how much of them to keep; `None` when logging is off.
    fn plan(&self, file: &DaemonSection) -> Result<Option<LogPlan>> {
        if self.no_log || file.no_log.unwrap_or(false) {
            return Ok(None);
        }
        let root = self
            .log_dir
            .clone()
            .or_else(|| file.log_dir.clone())
            .unwrap_or_else(|| PathBuf::from("logs"));
        let limit_mib = self
            .log_limit_mib
            .or(file.log_limit_mib)
            .unwrap_or(rendezvous_daemon::logs::retention::DEFAULT_LIMIT_MIB);
        if !(limit_mib.is_finite() && limit_mib > 0.0) {
            anyhow::bail!("--log-limit-mib {limit_mib}: must be greater than 0");
        }
        Ok(Some(LogPlan {
            root,
            limit_bytes: (limit_mib * 1_048_576.0) as u64,
        }))
    }
}

/// A daemon's flight logs: the root of the flight folders and their limit together.
struct LogPlan {
    root: PathBuf,
    limit_bytes: u64,
}

impl LogPlan {
    /// A fresh flight folder for `role` (announced on stderr); the older flights are pruned
    /// to the limit now and every `retention::PRUNE_PERIOD` until `stop` (within a runtime).
    fn start(&self, role: &str, stop: &tokio_util::sync::CancellationToken) -> Result<PathBuf> {
        let dir =
            rendezvous_daemon::logs::create_flight_dir(&self.root, role).with_context(|| {
                format!(
                    "cannot create a flight folder under {}",
                    self.root.display()
                )
            })?;
        eprintln!("logging to {}", dir.display());
        rendezvous_daemon::logs::retention::spawn_pruner(
            self.root.clone(),
            self.limit_bytes,
            Some(dir.clone()),
            stop.child_token(),
        );
        Ok(dir)
    }

    /// The last pruning, once the flight's logs are closed (they have their final size).
    fn finish(&self, dir: &std::path::Path) {
        rendezvous_daemon::logs::retention::prune_logged(&self.root, self.limit_bytes, Some(dir));
    }
}

pub fn uav(args: UavArgs) -> Result<ExitCode> {
    use rendezvous_daemon::drone;
    let Settled { mut config, file } = Settled::load(&args.config, DaemonRole::Drone)?;
    if args.vessel {
        config.usv.cooperative = false;
    }
    let key_file = required(args.key_file, &file.key_file, "key-file")?;
    let key = read_key(&key_file)?;
    let listen = required(args.listen, &file.listen, "listen")?;
    let logs = args.log.plan(&file)?;
    let timeout_s = positive(args.timeout.or(file.timeout_s), 300.0, "timeout")?;
    let rt = runtime()?;
    let shutdown = tokio_util::sync::CancellationToken::new();
    let mavlink = required(args.mavlink, &file.mavlink, "mavlink")?;
    let peer = required(args.peer, &file.peer, "peer")?;
    let takeoff_height_m = args
        .takeoff_height
        .or(file.takeoff_height_m)
        .map(|h| check_height(h).map_err(anyhow::Error::msg))
        .transpose()?;
    let deck_height_m = finite(args.deck_height.or(file.deck_height_m), 0.0, "deck-height")?;
    let signing = args.signing.load(&file)?;
    let notify = rendezvous_daemon::notify::Notifier::from_env()?;
    let log_dir = match &logs {
        Some(plan) => Some(rt.block_on(async { plan.start("drone", &shutdown) })?),
        None => None,
    };
    // From here on only a crash leaves the landing record behind.
    let state = rendezvous_daemon::state::state_dir(
        args.state_dir.as_deref().or(file.state_dir.as_deref()),
    );
    let guard = rendezvous_daemon::state::Guard::enter_now(&state, timeout_s)
        .with_context(|| format!("cannot keep the landing record in {}", state.display()))?;
    let opts = drone::DroneOptions {
        mavlink,
        peer,
        autopilot: args
            .autopilot
            .or(file.autopilot)
            .unwrap_or(rendezvous_core::mavlink::Autopilot::Ardupilot),
        config,
        key,
        allow_arm: args.allow_arm || file.allow_arm.unwrap_or(false),
        takeoff_height_m,
        frames: rendezvous_core::mavlink::Frames {
            origin_enu_m: [0.0; 3],
            deck_height_m,
        },
        timeout_s,
        solver_time_limit: true,
        inline_solves: false,
        log_dir: log_dir.clone(),
        signing,
        notify,
        crash_loop: guard.crash_loop(),
    };
    let result = rt.block_on(async {
        let socket = tokio::net::UdpSocket::bind(listen).await?;
        anyhow::Ok(
            until_signal(shutdown.clone(), drone::run(opts, socket, shutdown.clone())).await?,
        )
    });
    // The daemon ended by a way of its own, an error included (only a crash leaves the
    // record): the landing is not under way any more.
    guard.finish();
    let report = result?;
    shutdown.cancel();
    if let (Some(plan), Some(dir)) = (&logs, &log_dir) {
        plan.finish(dir);
    }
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
    let Settled { mut config, file } = Settled::load(&args.config, DaemonRole::Boat)?;
    let vessel_system = args.vessel_sysid.or(file.vessel_sysid);
    if args.vessel || vessel_system.is_some() {
        config.usv.cooperative = false;
    }
    if vessel_system.is_some() && args.mavlink.is_none() && file.mavlink.is_none() {
        anyhow::bail!(
            "--vessel-sysid (daemon.vessel_sysid) names the vessel on the MAVLink link: it needs --mavlink"
        );
    }
    let key_file = required(args.key_file, &file.key_file, "key-file")?;
    let key = read_key(&key_file)?;
    let listen = required(args.listen, &file.listen, "listen")?;
    let simulated_hull = args.simulated_hull || file.simulated_hull.unwrap_or(false);
    let mavlink = args.mavlink.or_else(|| file.mavlink.clone());
    match (&mavlink, simulated_hull) {
        (None, false) => Err(UsageError(
            "one of --mavlink (or daemon.mavlink) and --simulated-hull (or daemon.simulated_hull) is required".into(),
        ))?,
        (Some(_), true) => Err(UsageError(
            "--mavlink and --simulated-hull are two boats: give one (flags or the [daemon] table)".into(),
        ))?,
        _ => {}
    }
    let position = args.position.map(|(e, n)| [e, n]).or(file.position_m);
    if position.is_some() && !simulated_hull {
        anyhow::bail!(
            "--position (daemon.position_m) places the simulated hull: it needs --simulated-hull"
        );
    }
    let signing = args.signing.load(&file)?;
    if signing.is_some() && mavlink.is_none() {
        anyhow::bail!(
            "--mavlink-key signs the boat autopilot link: it needs --mavlink (the simulated hull has no MAVLink link)"
        );
    }
    let logs = args.log.plan(&file)?;
    let rt = runtime()?;
    let shutdown = tokio_util::sync::CancellationToken::new();
    let opts = boat::BoatOptions {
        peer: required(args.peer, &file.peer, "peer")?,
        config,
        key,
        timeout_s: positive(args.timeout.or(file.timeout_s), 300.0, "timeout")?,
        solver_time_limit: true,
        inline_solves: false,
        log_dir: match &logs {
            Some(plan) => Some(rt.block_on(async { plan.start("boat", &shutdown) })?),
            None => None,
        },
        signing,
        mavlink,
        allow_arm: args.allow_arm || file.allow_arm.unwrap_or(false),
        notify: rendezvous_daemon::notify::Notifier::from_env()?,
        vessel_system,
    };
    let log_dir = opts.log_dir.clone();
    // Without a boat autopilot, the simulated hull (which `--simulated-hull` asked for).
    let hull = opts.mavlink.is_none().then(|| {
        use rendezvous_sitl::vehicle::hull::{Hull, HullStart};
        let start = HullStart::resting_at(position.unwrap_or([30.0, 15.0]));
        Box::new(Hull::new(&opts.config, start, None)) as Box<dyn boat::SimulatedHull>
    });
    let report = rt.block_on(async {
        let socket = tokio::net::UdpSocket::bind(listen).await?;
        anyhow::Ok(
            until_signal(
                shutdown.clone(),
                boat::run(opts, socket, hull, shutdown.clone()),
            )
            .await?,
        )
    })?;
    shutdown.cancel();
    if let (Some(plan), Some(dir)) = (&logs, &log_dir) {
        plan.finish(dir);
    }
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

/// `value` (a flag or a `[daemon]` key), else `default`; it must be finite.
fn finite(value: Option<f64>, default: f64, name: &str) -> Result<f64> {
    match value.unwrap_or(default) {
        v if v.is_finite() => Ok(v),
        v => anyhow::bail!("--{name} {v}: must be a finite number"),
    }
}

/// `value` (a flag or a `[daemon]` key), else `default`; it must be finite and positive.
fn positive(value: Option<f64>, default: f64, name: &str) -> Result<f64> {
    match value.unwrap_or(default) {
        v if v.is_finite() && v > 0.0 => Ok(v),
        v => anyhow::bail!("--{name} {v}: must be greater than 0"),
    }
}
