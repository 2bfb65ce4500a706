//! The real ArduPilot SITL (ArduCopter, ArduRover) as child processes, for `rendezvous sitl
//! --ardupilot DIR`: finding the binaries, giving each vehicle its own instance, a relay that
//! watches the setpoint stream on its way to the autopilot, and a second MAVLink link per
//! vehicle that reads the simulator's truth (SIM_STATE) for scoring.
//!
//! Nothing here shares a table with the daemons: the autopilot is ArduPilot's own code, its
//! parameters ArduPilot's SITL defaults plus the few a scenario maps to (wind).

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU16, Ordering};

use mavlink::dialects::ardupilotmega::{MavMessage, MavModeFlag};
use thiserror::Error;
use tokio::net::UdpSocket;
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;
use tracing::warn;

pub use crate::summary::{StatusText, Vehicle};
use crate::vehicle::autopilot::StreamStats;
use rendezvous_core::mavlink::{self as mav, Autopilot, GeoOrigin, Mode};
use rendezvous_daemon::mavio::{Inbound, MavIo, UnixClock};

/// The SITL's TCP ports are 5760 + 10·INSTANCE onwards; SERIAL1 (our truth link) is +2.
const TCP_BASE_PORT: u16 = 5760;
/// The SITL's UDP simulator-input port is 5501 + 10·INSTANCE.
const SIM_INPUT_BASE_PORT: u16 = 5501;
/// Instances handed out in this process start here (0 is the one users start by hand).
const FIRST_INSTANCE: u16 = 1;
/// Instances tried before giving up.
const INSTANCES: u16 = 60;
/// The truth link's identity: a ground station (not 255, the user's own GCS).
pub const TRUTH_SYSTEM_ID: u8 = 250;
const TRUTH_COMPONENT_ID: u8 = 190;
/// SIM_STATE rate asked on the truth link [Hz].
const TRUTH_RATE_HZ: f64 = 50.0;

/// Errors starting or talking to a real SITL vehicle.
#[derive(Debug, Error)]
pub enum ArdupilotError {
    /// The folder has no such vehicle binary.
    #[error(
        "{dir}: no ArduPilot SITL binary {binary} (expected bin/arducopter and bin/ardurover, as in ../shared/ardupilot/ or an ArduPilot build/sitl)"
    )]
    Missing { dir: String, binary: String },
    /// No parameter defaults for the vehicle were found.
    #[error(
        "{dir}: no parameter defaults {file} (expected params/ beside bin/, or ArduPilot's Tools/autotest/default_params/)"
    )]
    NoDefaults { dir: String, file: String },
    /// No free instance (all their ports taken).
    #[error("no free ArduPilot SITL instance among {FIRST_INSTANCE}..{}: their TCP ports 5760+10·I are taken", FIRST_INSTANCE + INSTANCES)]
    NoInstance,
    /// The process could not be started or its run folder made.
    #[error("cannot start {binary}")]
    Spawn {
        binary: String,
        source: std::io::Error,
    },
    /// The truth link never connected.
    #[error("cannot reach the SITL's SERIAL1 on TCP {port}: {message}")]
    TruthLink { port: u16, message: String },
}

impl Vehicle {
    fn binary(self) -> &'static str {
        match self {
            Self::Copter => "arducopter",
            Self::Rover => "ardurover",
        }
    }
    fn model(self) -> &'static str {
        match self {
            Self::Copter => "+",
            Self::Rover => "rover",
        }
    }
    fn defaults(self) -> &'static str {
        match self {
            Self::Copter => "copter.parm",
            Self::Rover => "rover.parm",
        }
    }
}

/// A folder with ArduPilot SITL binaries: `bin/arducopter`, `bin/ardurover` and their
/// parameter defaults in `params/` (the layout of `../shared/ardupilot/`), or an ArduPilot
/// checkout's `build/sitl` (defaults from `Tools/autotest/default_params/`).
#[derive(Clone, Debug)]
pub struct ArdupilotDir {
    root: PathBuf,
}

impl ArdupilotDir {
    /// `root` made absolute (the vehicles run in their own folders).
    pub fn new(root: &Path) -> Self {
        Self {
            root: std::fs::canonicalize(root).unwrap_or_else(|_| root.to_path_buf()),
        }
    }

    /// The binary and defaults file of `vehicle`, both checked to exist.
    pub fn files(&self, vehicle: Vehicle) -> Result<(PathBuf, PathBuf), ArdupilotError> {
        let binary = self.root.join("bin").join(vehicle.binary());
        if !binary.is_file() {
            return Err(ArdupilotError::Missing {
                dir: self.root.display().to_string(),
                binary: vehicle.binary().into(),
            });
        }
        let candidates = [
            self.root.join("params").join(vehicle.defaults()),
            self.root
                .join("../../Tools/autotest/default_params")
                .join(vehicle.defaults()),
        ];
        let defaults =
            candidates
                .iter()
                .find(|p| p.is_file())
                .cloned()
                .ok_or(ArdupilotError::NoDefaults {
                    dir: self.root.display().to_string(),
                    file: vehicle.defaults().into(),
                })?;
        Ok((binary, defaults))
    }
}

/// How to start one vehicle.
#[derive(Clone, Debug)]
pub struct Launch {
    pub vehicle: Vehicle,
    /// Where the vehicle starts: latitude, longitude [1e-7 deg], altitude [mm].
    pub home: GeoOrigin,
    /// Heading at the start, NED [deg from north].
    pub heading_deg: f64,
    /// Parameters laid over the defaults (name, value).
    pub params: Vec<(String, f64)>,
    /// The run folder (eeprom, logs, the vehicle's console output).
    pub rundir: PathBuf,
    /// A UART for SERIAL2 (`--serial2 uart:PATH:BAUD`, MAVLink 2 at BAUD): the path and rate.
    pub serial2: Option<(PathBuf, u32)>,
}

/// A running vehicle; killed when dropped.
pub struct VehicleProcess {
    child: tokio::process::Child,
    /// Held while the vehicle runs (see `free_instance`).
    _instance_lock: std::fs::File,
    pub instance: u16,
    /// The UDP port SERIAL0 sends to (someone must listen there).
    pub serial0_port: u16,
    pub vehicle: Vehicle,
}

impl VehicleProcess {
    /// The TCP port of SERIAL1 (the truth link).
    pub fn serial1_port(&self) -> u16 {
        TCP_BASE_PORT + 10 * self.instance + 2
    }

    /// Stops the vehicle and waits for it.
    pub async fn stop(mut self) {
        let _ = self.child.start_kill();
        let _ = self.child.wait().await;
    }
}

/// Instances handed out by this process, so parallel flights never share one.
static NEXT_INSTANCE: AtomicU16 = AtomicU16::new(FIRST_INSTANCE);

/// The next instance whose ports are all free now (`ports_free`), with its lock: a file in
/// the temporary folder locked for as long as the vehicle runs, so that flights in other
/// processes (parallel tests, two `rendezvous sitl` at once) never take the same instance.
/// `kind` names the lock files (`rendezvous-KIND-instance-I.lock`); `next` is the caller's
/// own counter, so one process hands out its instances in turn.
pub(crate) fn claim_instance(
    kind: &str,
    instances: std::ops::RangeInclusive<u16>,
    next: &AtomicU16,
    mut ports_free: impl FnMut(u16) -> bool,
) -> Option<(u16, std::fs::File)> {
    let (first, count) = (*instances.start(), instances.len() as u16);
    for _ in 0..count {
        let i = first + next.fetch_add(1, Ordering::Relaxed).wrapping_sub(first) % count;
        let path = std::env::temp_dir().join(format!("rendezvous-{kind}-instance-{i}.lock"));
        let Ok(lock) = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
        else {
            continue;
        };
        if lock.try_lock().is_err() {
            continue;
        }
        if ports_free(i) {
            return Some((i, lock));
        }
    }
    None
}

/// An ArduPilot instance whose TCP ports 5760+10·I.. and simulator port are free.
fn free_instance() -> Result<(u16, std::fs::File), ArdupilotError> {
    claim_instance(
        "ardupilot",
        FIRST_INSTANCE..=FIRST_INSTANCE + INSTANCES - 1,
        &NEXT_INSTANCE,
        |i| {
            let tcp_free = (0..4).all(|k| {
                std::net::TcpListener::bind(("127.0.0.1", TCP_BASE_PORT + 10 * i + k)).is_ok()
            });
            tcp_free
                && std::net::UdpSocket::bind(("127.0.0.1", SIM_INPUT_BASE_PORT + 10 * i)).is_ok()
        },
    )
    .ok_or(ArdupilotError::NoInstance)
}

/// Starts a vehicle whose SERIAL0 sends MAVLink 2 to 127.0.0.1:`serial0_port`.
pub fn spawn(
    dir: &ArdupilotDir,
    launch: &Launch,
    serial0_port: u16,
) -> Result<VehicleProcess, ArdupilotError> {
    let (binary, defaults) = dir.files(launch.vehicle)?;
    let spawn_err = |source| ArdupilotError::Spawn {
        binary: binary.display().to_string(),
        source,
    };
    std::fs::create_dir_all(&launch.rundir).map_err(spawn_err)?;
    let mut defaults_arg = defaults.display().to_string();
    if !launch.params.is_empty() {
        let extra = launch.rundir.join("rendezvous.parm");
        let text: String = launch
            .params
            .iter()
            .map(|(k, v)| format!("{k} {v}\n"))
            .collect();
        std::fs::write(&extra, text).map_err(spawn_err)?;
        defaults_arg = format!("{defaults_arg},{}", extra.display());
    }
    let (instance, instance_lock) = free_instance()?;
    let home = format!(
        "{:.7},{:.7},{:.3},{:.1}",
        f64::from(launch.home.lat_e7) * 1e-7,
        f64::from(launch.home.lon_e7) * 1e-7,
        f64::from(launch.home.alt_mm) * 1e-3,
        launch.heading_deg.rem_euclid(360.0)
    );
    let mut command = tokio::process::Command::new(&binary);
    command
        .current_dir(&launch.rundir)
        .args(["--model", launch.vehicle.model(), "--speedup", "1"])
        .arg(format!("-I{instance}"))
        .args(["--home", &home, "--wipe", "--defaults", &defaults_arg])
        .args(["--serial0", &format!("udpclient:127.0.0.1:{serial0_port}")]);
    if let Some((path, baud)) = &launch.serial2 {
        command.args(["--serial2", &format!("uart:{}:{baud}", path.display())]);
    }
    let child = spawn_logged(command, &launch.rundir).map_err(spawn_err)?;
    Ok(VehicleProcess {
        child,
        _instance_lock: instance_lock,
        instance,
        serial0_port,
        vehicle: launch.vehicle,
    })
}

/// Starts a simulated vehicle's process: no input, its output and errors into
/// `rundir/console.txt`, killed when its handle is dropped.
pub(crate) fn spawn_logged(
    mut command: tokio::process::Command,
    rundir: &Path,
) -> std::io::Result<tokio::process::Child> {
    let console = std::fs::File::create(rundir.join("console.txt"))?;
    let console_err = console.try_clone()?;
    command
        .stdin(std::process::Stdio::null())
        .stdout(console)
        .stderr(console_err)
        .kill_on_drop(true)
        .spawn()
}

/// A UDP port free now on loopback (for a SITL to send to and a daemon to listen on).
pub fn free_udp_port() -> std::io::Result<u16> {
    Ok(std::net::UdpSocket::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// A fault on the companion link (the relay below), switched at run time
/// (`injection::Injection::companion_delay_s`, `companion_cut`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CompanionFault {
    /// Every datagram held this long, each way.
    pub delay: std::time::Duration,
    /// Nothing passes either way.
    pub cut: bool,
}

/// Datagrams held by the relay for a delayed link, in arrival order.
#[derive(Default)]
struct Held {
    queue: std::collections::VecDeque<(tokio::time::Instant, bool, Vec<u8>)>,
}

impl Held {
    /// When the oldest is due (far away when none is held).
    fn due(&self) -> tokio::time::Instant {
        self.queue.front().map_or_else(
            || tokio::time::Instant::now() + std::time::Duration::from_secs(3600),
            |(at, _, _)| *at,
        )
    }
}

/// Forwards datagrams between a SITL's SERIAL0 (which sends to `listen`) and a daemon
/// listening at `daemon`, recording every SET_ATTITUDE_TARGET as it is delivered to the
/// autopilot (as the built-in SITL's autopilot does), until `shutdown`;
/// `fault` delays or cuts the link both ways (a datagram's fate is the fault's when it
/// arrives).
pub async fn relay(
    listen: UdpSocket,
    daemon: SocketAddr,
    fault: watch::Receiver<CompanionFault>,
    shutdown: CancellationToken,
) -> std::io::Result<StreamStats> {
    let to_daemon = UdpSocket::bind("127.0.0.1:0").await?;
    let start = tokio::time::Instant::now();
    let mut stats = StreamStats {
        started: Some(std::time::Instant::now()),
        min_thrust: f32::INFINITY,
        max_thrust: f32::NEG_INFINITY,
        ..StreamStats::default()
    };
    let mut autopilot: Option<SocketAddr> = None;
    let (mut a, mut b) = (vec![0u8; 65_536], vec![0u8; 65_536]);
    let mut held = Held::default();
    loop {
        // `true`: toward the daemon.
        let mut arrived: Option<(bool, usize)> = None;
        tokio::select! {
            _ = shutdown.cancelled() => break,
            r = listen.recv_from(&mut a) => {
                let Ok((n, from)) = r else { continue };
                autopilot = Some(from);
                arrived = Some((true, n));
            }
            r = to_daemon.recv_from(&mut b) => {
                let Ok((n, _)) = r else { continue };
                arrived = Some((false, n));
            }
            _ = tokio::time::sleep_until(held.due()), if !held.queue.is_empty() => {}
        }
        let now = tokio::time::Instant::now();
        let f = *fault.borrow();
        if let Some((to_daemon_side, n)) = arrived
            && !f.cut
        {
            let bytes = if to_daemon_side { &a[..n] } else { &b[..n] };
            held.queue
                .push_back((now + f.delay, to_daemon_side, bytes.to_vec()));
        }
        while held.queue.front().is_some_and(|(at, _, _)| *at <= now) {
            let Some((_, to_daemon_side, bytes)) = held.queue.pop_front() else {
                break;
            };
            if to_daemon_side {
                let _ = to_daemon.send_to(&bytes, daemon).await;
            } else if let Some(to) = autopilot {
                record_setpoints(&bytes, start.elapsed().as_secs_f64(), &mut stats);
                let _ = listen.send_to(&bytes, to).await;
            }
        }
    }
    if stats.setpoints == 0 {
        stats.min_thrust = 0.0;
        stats.max_thrust = 0.0;
    }
    Ok(stats)
}

/// Every SET_ATTITUDE_TARGET in one datagram into `stats`.
fn record_setpoints(datagram: &[u8], t: f64, stats: &mut StreamStats) {
    use mavlink::Message;
    let mut reader = mavlink::MavlinkReader::new(datagram);
    loop {
        let parsed = reader
            .read_any_raw_message::<MavMessage>()
            .map(|raw| MavMessage::parse(raw.version(), raw.message_id(), raw.payload()));
        match parsed {
            Ok(Ok(MavMessage::SET_ATTITUDE_TARGET(sp))) => {
                stats.record_setpoint(t, &sp);
            }
            Ok(Ok(_)) => {}
            Err(mavlink::error::MessageReadError::Io(_)) => break,
            Ok(Err(_)) | Err(_) => stats.parse_errors += 1,
        }
    }
}

/// What the simulator says the vehicle is doing (SIM_STATE), and its autopilot's state.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct VehicleTruth {
    /// Time of the sample [s since the truth link started].
    pub t_s: f64,
    /// Latitude, longitude [1e-7 deg] and altitude [mm] of the simulated vehicle.
    pub position: Option<GeoOrigin>,
    /// Velocity, NED [m/s].
    pub velocity_ned_mps: [f64; 3],
    pub custom_mode: Option<u32>,
    pub armed: bool,
    /// The autopilot's EKF origin (GPS_GLOBAL_ORIGIN), once it has one.
    pub origin: Option<GeoOrigin>,
}

/// The truth link: a ground-station connection to the vehicle that asks for the
/// simulator's state at 50 Hz (ArduPilot: SIM_STATE on SERIAL1, TCP; PX4: SIH's
/// HIL_STATE_QUATERNION on its ground-station UDP port) and follows HEARTBEAT,
/// GPS_GLOBAL_ORIGIN and STATUSTEXT; `modes` are mode changes to send (the pilot's, in
/// fault scenarios).
pub struct TruthLink {
    pub truth: watch::Receiver<VehicleTruth>,
    pub modes: tokio::sync::mpsc::Sender<Mode>,
    /// Parameters to set and commands to send at run time (SIM_SHIP_ENABLE when the
    /// landing starts, a fault's injection).
    pub params: tokio::sync::mpsc::Sender<TruthCommand>,
    task: tokio::task::JoinHandle<Vec<StatusText>>,
}

impl TruthLink {
    /// Connects to ArduPilot's SERIAL1 on TCP `port` (retrying while the SITL starts), or
    /// to PX4's ground-station UDP `port`, and starts the reader.
    pub async fn connect(
        autopilot: Autopilot,
        port: u16,
        shutdown: CancellationToken,
    ) -> Result<Self, ArdupilotError> {
        let address = match autopilot {
            Autopilot::Ardupilot => format!("tcpout:127.0.0.1:{port}"),
            Autopilot::Px4 => format!("udpout:127.0.0.1:{port}"),
        };
        let mut last = String::new();
        let mut conn = None;
        for _ in 0..100 {
            match MavIo::connect(
                &address,
                TRUTH_SYSTEM_ID,
                TRUTH_COMPONENT_ID,
                None,
                UnixClock::new(),
                None,
            )
            .await
            {
                Ok(c) => {
                    conn = Some(c);
                    break;
                }
                Err(e) => last = e.to_string(),
            }
            tokio::time::sleep(std::time::Duration::from_millis(100)).await;
        }
        let conn = conn.ok_or(ArdupilotError::TruthLink {
            port,
            message: last,
        })?;
        let (tx, rx) = watch::channel(VehicleTruth::default());
        let (modes_tx, modes_rx) = tokio::sync::mpsc::channel(4);
        let (params_tx, params_rx) = tokio::sync::mpsc::channel(4);
        let task = tokio::spawn(truth_loop(
            autopilot, conn, tx, modes_rx, params_rx, shutdown,
        ));
        Ok(Self {
            truth: rx,
            modes: modes_tx,
            params: params_tx,
            task,
        })
    }

    /// Waits for the reader to end (after `shutdown`); the STATUSTEXTs it saw.
    pub async fn finish(self) -> Vec<StatusText> {
        self.task.await.unwrap_or_default()
    }
}

async fn truth_loop(
    autopilot: Autopilot,
    mut conn: MavIo,
    tx: watch::Sender<VehicleTruth>,
    mut modes: tokio::sync::mpsc::Receiver<Mode>,
    mut params: tokio::sync::mpsc::Receiver<TruthCommand>,
    shutdown: CancellationToken,
) -> Vec<StatusText> {
    let start = tokio::time::Instant::now();
    let mut texts = Vec::new();
    let mut truth = VehicleTruth::default();
    let mut system: Option<u8> = None;
    // Once the pilot has taken over ArduPilot: the sticks held centred (RC override, renewed
    // within ArduPilot's RC_OVERRIDE_TIME of 3 s), as a pilot who wants the copter to hover
    // would. Without it the SITL's throttle rests low, and LOITER descends. (PX4's Hold
    // holds its height without sticks.)
    let mut pilot = false;
    let truth_id = match autopilot {
        Autopilot::Ardupilot => SIM_STATE_ID,
        Autopilot::Px4 => HIL_STATE_QUATERNION_ID,
    };
    let mut ask = tokio::time::interval(std::time::Duration::from_secs(1));
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => break,
            _ = ask.tick() => {
                conn.send(&gcs_heartbeat()).await;
                if let (true, Some(sys)) = (pilot, system) {
                    conn.send(&centred_sticks(sys)).await;
                }
                if let Some(sys) = system {
                    conn.send(&mav::set_message_interval(sys, truth_id, TRUTH_RATE_HZ)).await;
                    if truth.origin.is_none() {
                        conn.send(&mav::request_message(sys, mav::GPS_GLOBAL_ORIGIN_ID)).await;
                    }
                }
            }
            Some(mode) = modes.recv() => {
                if let Some(sys) = system
                    && let Some(request) = autopilot.copter().mode_request(mode, sys)
                {
                    conn.send(&request).await;
                    if autopilot == Autopilot::Ardupilot {
                        pilot = true;
                        conn.send(&centred_sticks(sys)).await;
                    }
                }
            }
            Some(command) = params.recv() => {
                if let Some(sys) = system {
                    conn.send(&command.message(sys)).await;
                }
            }
            item = conn.recv() => {
                let (sys, component, msg) = match item {
                    Some(Inbound::Message { system_id, component_id, message }) => (system_id, component_id, message),
                    Some(_) => continue,
                    None => {
                        warn!("truth link closed");
                        break;
                    }
                };
                truth.t_s = start.elapsed().as_secs_f64();
                match msg {
                    MavMessage::HEARTBEAT(h) if component == mav::AUTOPILOT_COMPONENT => {
                        system = u8::try_from(sys).ok();
                        truth.custom_mode = Some(h.custom_mode);
                        truth.armed = h.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                    }
                    MavMessage::SIM_STATE(s) => {
                        truth.position = Some(GeoOrigin {
                            lat_e7: s.lat_int,
                            lon_e7: s.lon_int,
                            alt_mm: (f64::from(s.alt) * 1e3).round() as i32,
                        });
                        truth.velocity_ned_mps = [s.vn.into(), s.ve.into(), s.vd.into()];
                    }
                    MavMessage::HIL_STATE_QUATERNION(s) => {
                        truth.position = Some(GeoOrigin {
                            lat_e7: s.lat,
                            lon_e7: s.lon,
                            alt_mm: s.alt,
                        });
                        truth.velocity_ned_mps =
                            [s.vx, s.vy, s.vz].map(|v| f64::from(v) * 1e-2);
                    }
                    MavMessage::GPS_GLOBAL_ORIGIN(o) => {
                        truth.origin = Some(GeoOrigin {
                            lat_e7: o.latitude,
                            lon_e7: o.longitude,
                            alt_mm: o.altitude,
                        });
                    }
                    MavMessage::STATUSTEXT(s) => {
                        let text = rendezvous_core::mavlink::statustext_text(&s);
                        texts.push(StatusText { t_s: truth.t_s, severity: s.severity as u8, text });
                    }
                    _ => continue,
                }
                tx.send_replace(truth);
            }
        }
    }
    conn.close().await;
    texts
}

/// What the truth link can be asked to send the autopilot at run time.
#[derive(Clone, Debug, PartialEq)]
pub enum TruthCommand {
    /// PARAM_SET of a (float) parameter.
    Param(String, f32),
    /// MAV_CMD_INJECT_FAILURE (unit, type, instance), PX4's failure injection.
    InjectFailure(u8, u8, u8),
}

impl TruthCommand {
    /// The message for the autopilot of `target_system`.
    fn message(&self, target_system: u8) -> MavMessage {
        use mavlink::dialects::ardupilotmega::MavCmd;
        match self {
            Self::Param(name, value) => param_set(target_system, name, *value),
            Self::InjectFailure(unit, kind, instance) => mav::command(
                target_system,
                MavCmd::MAV_CMD_INJECT_FAILURE,
                [
                    f32::from(*unit),
                    f32::from(*kind),
                    f32::from(*instance),
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                ],
            ),
        }
    }
}

/// PARAM_SET of `name` to `value` (a float parameter, as ArduPilot's SIM_* are) on the
/// autopilot of `target_system`.
fn param_set(target_system: u8, name: &str, value: f32) -> MavMessage {
    use mavlink::dialects::ardupilotmega::{MavParamType, PARAM_SET_DATA};
    let mut param_id = [0u8; 16];
    for (d, s) in param_id.iter_mut().zip(name.bytes()) {
        *d = s;
    }
    MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: value,
        target_system,
        target_component: mav::AUTOPILOT_COMPONENT,
        param_id: param_id.into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    })
}

/// RC_CHANNELS_OVERRIDE with roll, pitch, throttle and yaw centred (1500 µs) and every
/// other channel left alone (UINT16_MAX: ignore).
fn centred_sticks(target_system: u8) -> MavMessage {
    use mavlink::dialects::ardupilotmega::RC_CHANNELS_OVERRIDE_DATA;
    const CENTRE: u16 = 1500;
    const IGNORE: u16 = u16::MAX;
    MavMessage::RC_CHANNELS_OVERRIDE(RC_CHANNELS_OVERRIDE_DATA {
        chan1_raw: CENTRE,
        chan2_raw: CENTRE,
        chan3_raw: CENTRE,
        chan4_raw: CENTRE,
        chan5_raw: IGNORE,
        chan6_raw: IGNORE,
        chan7_raw: IGNORE,
        chan8_raw: IGNORE,
        target_system,
        target_component: mav::AUTOPILOT_COMPONENT,
        chan9_raw: IGNORE,
        chan10_raw: IGNORE,
        chan11_raw: IGNORE,
        chan12_raw: IGNORE,
        chan13_raw: IGNORE,
        chan14_raw: IGNORE,
        chan15_raw: IGNORE,
        chan16_raw: IGNORE,
        chan17_raw: IGNORE,
        chan18_raw: IGNORE,
    })
}

/// SIM_STATE's message id (ArduPilot's simulator truth).
const SIM_STATE_ID: u32 = 108;
/// HIL_STATE_QUATERNION's message id (PX4 SIH's truth).
const HIL_STATE_QUATERNION_ID: u32 = 115;

fn gcs_heartbeat() -> MavMessage {
    use mavlink::dialects::ardupilotmega::{HEARTBEAT_DATA, MavAutopilot, MavState, MavType};
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// ArduPilot's wind parameters for a steady wind toward `toward_enu_mps` and gusts of
/// `gust_std_mps`: SIM_WIND_SPD [m/s], SIM_WIND_DIR (where it blows *from*, deg from north),
/// SIM_WIND_TURB [m/s].
pub fn wind_params(toward_enu_mps: [f64; 2], gust_std_mps: f64) -> Vec<(String, f64)> {
    let [e, n] = toward_enu_mps;
    let speed = e.hypot(n);
    let toward_deg = e.atan2(n).to_degrees();
    let from_deg = (toward_deg + 180.0).rem_euclid(360.0);
    vec![
        ("SIM_WIND_SPD".into(), speed),
        (
            "SIM_WIND_DIR".into(),
            if speed > 0.0 { from_deg } else { 0.0 },
        ),
        ("SIM_WIND_TURB".into(), gust_std_mps),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wind_toward_the_east_blows_from_the_west() {
        let p = wind_params([3.0, 0.0], 0.5);
        assert_eq!(p[0], ("SIM_WIND_SPD".into(), 3.0));
        assert!((p[1].1 - 270.0).abs() < 1e-9, "{p:?}");
        assert_eq!(p[2].1, 0.5);
        let north = wind_params([0.0, 2.0], 0.0);
        assert!((north[1].1 - 180.0).abs() < 1e-9, "{north:?}");
    }

    #[test]
    fn a_folder_without_binaries_is_refused_by_name() {
        let dir = ArdupilotDir::new(Path::new("/nonexistent/ardupilot"));
        let e = dir.files(Vehicle::Copter).unwrap_err().to_string();
        assert!(
            e.contains("arducopter") && e.contains("/nonexistent"),
            "{e}"
        );
    }

    #[test]
    fn setpoints_in_a_datagram_are_counted() {
        use mavlink::MavHeader;
        let mut stats = StreamStats {
            min_thrust: f32::INFINITY,
            max_thrust: f32::NEG_INFINITY,
            ..StreamStats::default()
        };
        let c = rendezvous_core::attitude::AttitudeCommand::level_climb(0.0, 0.5, 9.8);
        let profile = mav::ThrustMapping::new(mav::Autopilot::Ardupilot, 9.8);
        let msg = mav::attitude_target(&c, &profile, 1, 0);
        let mut bytes = Vec::new();
        let header = MavHeader::default();
        mavlink::write_v2_msg(&mut bytes, header, &msg).unwrap();
        record_setpoints(&bytes, 1.0, &mut stats);
        assert_eq!(stats.setpoints, 1);
        assert!((stats.max_thrust - 0.6).abs() < 1e-6);
        assert_eq!(stats.wrong_type_mask, 0);
    }
}
