//! A simulated autopilot on a real UDP socket: it flies [`plant::DroneState`] and behaves
//! toward the companion daemon like ArduCopter or PX4 do — HEARTBEAT with mode and armed
//! flag, LOCAL_POSITION_NED, ATTITUDE and EXTENDED_SYS_STATE at the rates asked for by
//! MAV_CMD_SET_MESSAGE_INTERVAL, mode changes, arming, COMMAND_ACK, SET_ATTITUDE_TARGET with
//! the profile's thrust semantics, and the profile's loss-of-setpoint behaviour.

// Ground stations still send the superseded REQUEST_DATA_STREAM, SET_MODE and
// MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, and the real autopilots still answer them.
#![allow(deprecated)]

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use mavlink::dialects::ardupilotmega::{
    ATTITUDE_DATA, ATTITUDE_QUATERNION_DATA, AUTOPILOT_VERSION_DATA, AttitudeTargetTypemask,
    BATTERY_STATUS_DATA, COMMAND_ACK_DATA, EXTENDED_SYS_STATE_DATA, FILE_TRANSFER_PROTOCOL_DATA,
    GLOBAL_POSITION_INT_DATA, GPS_RAW_INT_DATA, GpsFixType, HEARTBEAT_DATA, HOME_POSITION_DATA,
    LOCAL_POSITION_NED_DATA, MESSAGE_INTERVAL_DATA, MavAutopilot, MavBatteryChargeState,
    MavBatteryFunction, MavBatteryType, MavCmd, MavDataStream, MavFrame, MavLandedState,
    MavMessage, MavModeFlag, MavParamType, MavProtocolCapability, MavResult, MavSeverity, MavState,
    MavSysStatusSensor, MavType, MavVtolState, PARAM_VALUE_DATA, PROTOCOL_VERSION_DATA,
    SYS_STATUS_DATA, SYSTEM_TIME_DATA, VFR_HUD_DATA,
};
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tokio::net::UdpSocket;
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;
use tracing::{debug, info, warn};

use super::clients;
use super::flight::{FlightMode, Guidance, Limits, ModeRefusal};
use super::plant::{DroneCommand, DroneParams, DroneState, Surface, ThrustCommand};
use rendezvous_core::mavlink::{Autopilot, ThrustMapping, euler_of};

/// How the simulated autopilot is set up.
#[derive(Clone, Debug)]
pub struct AutopilotSetup {
    pub autopilot: Autopilot,
    pub system_id: u8,
    pub params: DroneParams,
    pub start: DroneState,
    pub start_mode: FlightMode,
    pub armed: bool,
    pub thrust: ThrustMapping,
    /// Steady wind NED [m/s] and the std of its gusts [m/s].
    pub wind_ned: Vector3<f64>,
    pub gust_std_mps: f64,
    /// Measurement noise std: position [m], velocity [m/s].
    pub position_noise_m: f64,
    pub velocity_noise_mps: f64,
    pub seed: u64,
    /// The local frame's geodetic origin (GPS_GLOBAL_ORIGIN, on MAV_CMD_REQUEST_MESSAGE).
    pub origin: rendezvous_core::mavlink::GeoOrigin,
    /// Injected faults (none by default).
    pub faults: AutopilotFaults,
    /// MAVLink 2 signing, as ArduPilot does with a key installed: everything sent is
    /// signed and, if required, unsigned input is refused.
    pub signing: Option<rendezvous_core::mavlink::signing::LinkSigning>,
    /// Shape the climb demand like ArduCopter (`plant::ArducopterClimb`) before the plant.
    pub arducopter_climb: bool,
    /// The autopilot's parameters, answered to PARAM_REQUEST_READ and obeyed where the
    /// simulation has the behaviour (`default_params`, laid over by the scenario's
    /// `[autopilot_params]`). `thrust` must be made from them ([`thrust_of`]).
    pub autopilot_params: std::collections::BTreeMap<String, f32>,
    /// Fixed outputs (`rendezvous autopilot --out`): sent to from the start, as
    /// `sim_vehicle.py --out` and PX4's ground-station link do, beside every address that
    /// speaks to the socket.
    pub outputs: Vec<SocketAddr>,
}

/// This simulated autopilot's own parameter values (ArduCopter 4.6's and PX4's defaults),
/// kept apart from the daemon's assumptions in `mav::ThrustMapping::new` so that a mismatch
/// between the two can fail a test.
pub fn default_params(a: Autopilot) -> std::collections::BTreeMap<String, f32> {
    param_table(a)
        .iter()
        .map(|(k, v, _)| (k.to_string(), *v))
        .collect()
}

/// Name, default and MAVLink type of each parameter: those the profile's simulated
/// behaviour obeys (thrust semantics, setpoint timeouts, climb shaping, take-off, return and
/// landing speeds and heights), with the real autopilots' defaults and types.
fn param_table(a: Autopilot) -> &'static [(&'static str, f32, MavParamType)] {
    const R: MavParamType = MavParamType::MAV_PARAM_TYPE_REAL32;
    const I32: MavParamType = MavParamType::MAV_PARAM_TYPE_INT32;
    const I16: MavParamType = MavParamType::MAV_PARAM_TYPE_INT16;
    match a {
        Autopilot::Ardupilot => &[
            ("WPNAV_SPEED_UP", 250.0, R),
            ("WPNAV_SPEED_DN", 150.0, R),
            ("WPNAV_ACCEL_Z", 100.0, R),
            ("WPNAV_SPEED", 1000.0, R),
            ("PSC_JERK_Z", 5.0, R),
            ("GUID_OPTIONS", 0.0, I32),
            ("GUID_TIMEOUT", 3.0, R),
            ("RTL_ALT", 1500.0, I32),
            ("LAND_SPEED", 50.0, I16),
        ],
        Autopilot::Px4 => &[
            ("MPC_THR_HOVER", 0.5, R),
            ("COM_OF_LOSS_T", 1.0, R),
            ("COM_DISARM_LAND", 2.0, R),
            ("MIS_TAKEOFF_ALT", 2.5, R),
            ("MPC_TKO_SPEED", 1.5, R),
            ("MPC_LAND_SPEED", 0.7, R),
            ("MPC_XY_CRUISE", 5.0, R),
            ("MPC_Z_VEL_MAX_UP", 3.0, R),
            ("MPC_Z_VEL_MAX_DN", 1.5, R),
            ("RTL_RETURN_ALT", 60.0, R),
        ],
    }
}

/// The MAVLink types of `a`'s parameters.
fn param_types(a: Autopilot) -> Vec<(&'static str, MavParamType)> {
    param_table(a).iter().map(|(k, _, t)| (*k, *t)).collect()
}

/// How this autopilot reads the thrust field, from its parameters.
pub fn thrust_of(
    a: Autopilot,
    params: &std::collections::BTreeMap<String, f32>,
    g: f64,
) -> ThrustMapping {
    let get = |n: &str, default: f64| params.get(n).map_or(default, |v| f64::from(*v));
    ThrustMapping {
        autopilot: a,
        speed_up_mps: get("WPNAV_SPEED_UP", 250.0) / 100.0,
        speed_dn_mps: get("WPNAV_SPEED_DN", 150.0) / 100.0,
        hover_thrust: get("MPC_THR_HOVER", 0.5),
        g,
    }
}

/// Faults the simulated autopilot can inject, each at a time [s] since it started (scenario
/// table `[faults]`). Every field is optional.
#[derive(Clone, Debug, Default, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AutopilotFaults {
    /// No LOCAL_POSITION_NED or ATTITUDE in [from, to) (heartbeats go on).
    pub telemetry_stall_s: Option<[f64; 2]>,
    /// Telemetry no faster than this, whatever SET_MESSAGE_INTERVAL asked [Hz].
    pub telemetry_rate_hz: Option<f64>,
    /// The pilot switches to position hold at this time.
    pub pilot_hold_at_s: Option<f64>,
    /// LOCAL_POSITION_NED and ATTITUDE carry NaN in [from, to).
    pub nan_telemetry_s: Option<[f64; 2]>,
    /// LOCAL_POSITION_NED claims a position 10 km away in [from, to).
    pub absurd_telemetry_s: Option<[f64; 2]>,
    /// The autopilot's MAVLink side restarts at this time: sequence numbers and
    /// time_boot_ms start again from 0 and the message intervals fall back to their
    /// defaults (the vehicle flies on in its mode).
    pub reboot_at_s: Option<f64>,
    /// An intruder on the link in [from, to): beside each LOCAL_POSITION_NED, an unsigned
    /// one 3 m further north, from the same system and component. Only signing (scenario
    /// `mavlink_signing = true`) tells the two apart.
    pub spoofed_position_s: Option<[f64; 2]>,
    /// A second vehicle on the link in [from, to): system [`SECOND_VEHICLE_SYSTEM_ID`], an
    /// ArduCopter/PX4 quadrotor of the same profile, disarmed in its position hold, sends
    /// HEARTBEAT, LOCAL_POSITION_NED (10 m east of the drone) and ATTITUDE beside the
    /// autopilot's own, as on a shared router. Only the daemon's vehicle lock tells them
    /// apart.
    pub second_vehicle_s: Option<[f64; 2]>,
    /// Not the autopilot's: every solve of the drone daemon fails in [from, to) (as
    /// MaxIterations), as a solver bug or a corrupt problem would.
    pub solver_failure_s: Option<[f64; 2]>,
    /// Not the autopilot's: every solve of the drone daemon runs out of time in [from, to)
    /// (as MaxTime), as on an overloaded computer.
    pub solver_timeout_s: Option<[f64; 2]>,
    /// Not the autopilot's: the drone daemon is told to stop at this time, as by SIGTERM or
    /// Ctrl-C (its exit hand-over is what is under test).
    pub daemon_stop_at_s: Option<f64>,
    /// Not the autopilot's: the boat daemon restarts its link and controller at this time,
    /// as after a restart of the boat's companion computer (a new link session, a fresh
    /// controller; the simulated hull keeps its state). The drone must see a new session and
    /// count the interval as a lost link.
    pub boat_restart_at_s: Option<f64>,
    /// The daemon reaches the autopilot over TCP (a SITL/router endpoint, `sitl::tcp`) and
    /// the endpoint hangs up at this time, taking the next connection as the first.
    pub mavlink_closed_at_s: Option<f64>,
}

/// The system id of the fault `second_vehicle_s`'s vehicle.
pub const SECOND_VEHICLE_SYSTEM_ID: u8 = 2;

fn within(window: Option<[f64; 2]>, t: f64) -> bool {
    window.is_some_and(|[a, b]| t >= a && t < b)
}

/// What the autopilot knows, shared with the orchestrator for scoring.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Truth {
    pub t_s: f64,
    pub drone: DroneState,
    /// The simulated autopilot's own mode (its own table, not the daemon's).
    pub mode: FlightMode,
    pub armed: bool,
}

/// The setpoint stream as the autopilot received it.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct StreamStats {
    pub setpoints: u64,
    /// Arrival times [s] since start of every SET_ATTITUDE_TARGET.
    #[serde(skip)]
    pub arrivals: Vec<f64>,
    /// When the autopilot started (the zero of `arrivals`), on the wall clock.
    #[serde(skip)]
    pub started: Option<std::time::Instant>,
    pub max_quaternion_norm_error: f64,
    pub min_thrust: f32,
    pub max_thrust: f32,
    pub wrong_type_mask: u64,
    /// Setpoints with a non-finite quaternion or thrust, or a quaternion far from unit
    /// norm: ignored, as an autopilot would.
    pub unusable_setpoints: u64,
    pub parse_errors: u64,
    /// Unsigned LOCAL_POSITION_NED frames the intruder fault sent.
    pub spoofed_frames: u64,
    /// Frames the second vehicle (fault `second_vehicle_s`) sent.
    pub second_vehicle_frames: u64,
    /// STATUSTEXT the companion sent, as the autopilot would show them (the first 200).
    pub statustext: Vec<String>,
    /// With signing: what the autopilot signed, accepted and refused.
    pub signing: Option<rendezvous_core::mavlink::signing::SigningStats>,
    /// Every command received, by name (REQUEST_MESSAGE and SET_MESSAGE_INTERVAL with the
    /// message id, e.g. `MAV_CMD_REQUEST_MESSAGE(148)`): how often a client asked.
    pub commands: std::collections::BTreeMap<String, u64>,
    /// MAVLink 1 frames taken.
    pub mavlink1_frames: u64,
}

impl StreamStats {
    /// Counts one SET_ATTITUDE_TARGET that arrived at `t` [s]; whether an autopilot could use
    /// it (finite, quaternion near unit norm).
    pub fn record_setpoint(
        &mut self,
        t: f64,
        sp: &mavlink::dialects::ardupilotmega::SET_ATTITUDE_TARGET_DATA,
    ) -> bool {
        self.setpoints += 1;
        self.arrivals.push(t);
        let norm =
            sp.q.iter()
                .map(|v| f64::from(*v).powi(2))
                .sum::<f64>()
                .sqrt();
        self.max_quaternion_norm_error = self.max_quaternion_norm_error.max((norm - 1.0).abs());
        self.min_thrust = self.min_thrust.min(sp.thrust);
        self.max_thrust = self.max_thrust.max(sp.thrust);
        if sp.type_mask != rendezvous_core::mavlink::setpoint_type_mask() {
            self.wrong_type_mask += 1;
        }
        let mask = sp.type_mask;
        let attitude_ok = mask
            .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
            || (sp.q.iter().all(|v| v.is_finite()) && norm >= 0.5);
        let thrust_ok = mask
            .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
            || sp.thrust.is_finite();
        let rates_ok = [sp.body_roll_rate, sp.body_pitch_rate, sp.body_yaw_rate]
            .iter()
            .all(|r| r.is_finite());
        let usable = attitude_ok && thrust_ok && rates_ok;
        if !usable {
            self.unusable_setpoints += 1;
        }
        usable
    }

    /// Mean rate [Hz] and largest gap [ms] between setpoints.
    pub fn rate_and_gap(&self) -> (f64, f64) {
        let a = &self.arrivals;
        if a.len() < 2 {
            return (0.0, 0.0);
        }
        let span = a[a.len() - 1] - a[0];
        let gap = a.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
        ((a.len() - 1) as f64 / span, gap * 1e3)
    }

    /// Control steps whose setpoint never arrived, from the first setpoint to the last: a
    /// gap of more than 1.5 periods counts as `round(gap / period) − 1` missed steps.
    pub fn missed_setpoints(&self, period_s: f64) -> u64 {
        self.gaps(period_s).iter().map(|g| g.missed).sum()
    }

    /// Every gap of more than 1.5 periods between setpoints, in order.
    pub fn gaps(&self, period_s: f64) -> Vec<SetpointGap> {
        self.arrivals
            .windows(2)
            .filter(|w| w[1] - w[0] > 1.5 * period_s)
            .map(|w| SetpointGap {
                at_s: w[1],
                gap_ms: (w[1] - w[0]) * 1e3,
                missed: (((w[1] - w[0]) / period_s).round() as u64).saturating_sub(1),
            })
            .collect()
    }
}

/// A gap in the setpoint stream as the autopilot received it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SetpointGap {
    /// Arrival of the setpoint that ended the gap [s since the autopilot started].
    pub at_s: f64,
    pub gap_ms: f64,
    /// Control steps without a setpoint in it (`round(gap / Ts) − 1`).
    pub missed: u64,
}

/// Where a reply goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Dest {
    /// The client whose frame it answers.
    Sender,
    /// Every client (a parameter changed, a STATUSTEXT, home moved).
    All,
}

/// What SET_ATTITUDE_TARGET asks for, after its type_mask.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Setpoint {
    /// Roll, pitch, yaw [rad], unless the mask ignores the attitude.
    attitude: Option<(f64, f64, f64)>,
    /// Body rates [rad/s] the mask does not ignore.
    rates: [Option<f64>; 3],
    /// Unless the mask ignores the thrust.
    thrust: Option<ThrustCommand>,
}

/// The attitude the autopilot is holding for the external setpoints: the last attitude given,
/// moved on by the body rates given (small angles: body rates as Euler rates).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Held {
    angles: Vector3<f64>,
    thrust: ThrustCommand,
}

/// A command as COMMAND_LONG or COMMAND_INT carry it.
#[derive(Clone, Copy, Debug)]
struct Command {
    command: MavCmd,
    /// param1..param7 (COMMAND_INT: x and y as integers in [`Command::xy_e7`], z as param7).
    p: [f32; 7],
    /// COMMAND_INT's x and y [degE7].
    xy_e7: Option<(i32, i32)>,
    frame: Option<MavFrame>,
}

impl Command {
    /// Latitude and longitude [degE7] of params 5 and 6, unless NaN (COMMAND_LONG) or
    /// INT32_MAX (COMMAND_INT: "not set").
    fn lat_lon_e7(&self) -> Option<(i32, i32)> {
        match self.xy_e7 {
            Some((x, y)) if x != i32::MAX && y != i32::MAX && !(x == 0 && y == 0) => Some((x, y)),
            Some(_) => None,
            None if self.p[4].is_finite() && self.p[5].is_finite() => Some((
                (f64::from(self.p[4]) * 1e7).round() as i32,
                (f64::from(self.p[5]) * 1e7).round() as i32,
            )),
            None => None,
        }
    }
}

/// MAVFTP's NAK opcode and its "unknown command" error.
const FTP_NAK: u8 = 129;
const FTP_ERR_UNKNOWN_COMMAND: u8 = 7;

/// ArduPilot's DISARM magic: disarm even in flight.
const FORCE_DISARM: f32 = 21196.0;
/// The battery: 4S LiPo, 5.2 Ah.
const BATTERY_MAH: f64 = 5200.0;

/// The simulated autopilot's whole state.
struct Sim {
    setup: AutopilotSetup,
    params: clients::Params,
    thrust: ThrustMapping,
    climb_shaper: super::plant::ArducopterClimb,
    state: DroneState,
    guidance: Guidance,
    armed: bool,
    /// Home, NED [m] in the autopilot's frame.
    home: Vector3<f64>,
    last_setpoint: Option<(f64, Setpoint)>,
    held: Option<Held>,
    clients: clients::Clients,
    stats: StreamStats,
    seq: u8,
    second_seq: u8,
    rng: ChaCha8Rng,
    gust: Vector3<f64>,
    /// The position/velocity error of the estimate, drawn with every LOCAL_POSITION_NED
    /// and held between (so that every message of a tick tells the same estimate).
    noise: [f64; 6],
    on_surface_since: Option<f64>,
    battery_used_mah: f64,
    /// time_boot_ms counts from here (moves on a reboot).
    boot_t: f64,
}

/// Runs the autopilot until `shutdown`. `deck` gives the boat deck's state for contact.
pub async fn run(
    socket: UdpSocket,
    setup: AutopilotSetup,
    deck: watch::Receiver<Surface>,
    truth: watch::Sender<Truth>,
    shutdown: CancellationToken,
) -> std::io::Result<StreamStats> {
    let socket = Arc::new(socket);
    let start = tokio::time::Instant::now();
    let now_s = || start.elapsed().as_secs_f64();
    let mut sim = Sim::new(setup, start.into_std());
    let mut signer = sim
        .setup
        .signing
        .as_ref()
        .map(super::signing::ClockedSigner::new);
    let mut buf = vec![0u8; 2048];
    let mut tick = tokio::time::interval(Duration::from_millis(2));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut sim_t = 0.0;
    let faults = sim.setup.faults.clone();
    let (mut pilot_done, mut reboot_done) = (false, false);

    loop {
        tokio::select! {
            biased;
            _ = shutdown.cancelled() => break,
            _ = tick.tick() => {
                let t = now_s();
                let mut out: Vec<(SocketAddr, MavMessage)> = Vec::new();
                if let Some(at) = faults.pilot_hold_at_s.filter(|at| !pilot_done && t >= *at) {
                    warn!(at, "SITL fault: the pilot switches to position hold");
                    sim.guidance = Guidance::enter(FlightMode::Hold, &sim.state);
                    pilot_done = true;
                }
                if let Some(at) = faults.reboot_at_s.filter(|at| !reboot_done && t >= *at) {
                    warn!(at, "SITL fault: autopilot MAVLink restart");
                    sim.seq = 0;
                    sim.boot_t = t;
                    sim.clients.reset(sim.setup.autopilot, t);
                    reboot_done = true;
                }
                let deck_now = *deck.borrow();
                let texts = sim.fly(t, &mut sim_t, &deck_now);
                for text in texts {
                    for c in &sim.clients.list {
                        out.push((c.addr, text.clone()));
                    }
                }
                truth.send_replace(Truth {
                    t_s: t,
                    drone: sim.state,
                    mode: sim.guidance.mode,
                    armed: sim.armed,
                });
                for (to, msg, from_second) in sim.telemetry(t) {
                    if from_second {
                        send(&socket, to, SECOND_VEHICLE_SYSTEM_ID, &mut sim.second_seq, &msg, None).await;
                        sim.stats.second_vehicle_frames += 1;
                    } else {
                        out.push((to, msg));
                    }
                }
                for (to, msg) in out {
                    let spoof = matches!(msg, MavMessage::LOCAL_POSITION_NED(_)) && within(faults.spoofed_position_s, t);
                    send(&socket, to, sim.setup.system_id, &mut sim.seq, &msg, signer.as_mut()).await;
                    if let (true, MavMessage::LOCAL_POSITION_NED(p)) = (spoof, &msg) {
                        let spoofed = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA { x: p.x + 3.0, ..*p });
                        send(&socket, to, sim.setup.system_id, &mut sim.seq, &spoofed, None).await;
                        sim.stats.spoofed_frames += 1;
                    }
                }
            }
            r = socket.recv_from(&mut buf) => {
                let (n, from) = r?;
                let t = now_s();
                let mut reader = mavlink::MavlinkReader::new(&buf[..n]);
                let mut replies = Vec::new();
                loop {
                    match read_frame(&mut reader, signer.as_mut()) {
                        Ok(None) => {}
                        Ok(Some(Frame::Message(header, msg, version))) => {
                            sim.clients.heard(sim.setup.autopilot, from, t);
                            if version == MavlinkVersion::V1 {
                                sim.stats.mavlink1_frames += 1;
                            }
                            for (dest, reply) in sim.handle(header, msg, from, t) {
                                match dest {
                                    Dest::Sender => replies.push((from, reply)),
                                    Dest::All => replies.extend(sim.clients.list.iter().map(|c| (c.addr, reply.clone()))),
                                }
                            }
                        }
                        Ok(Some(Frame::UnknownCommand { header, command, target_system, target_component })) => {
                            sim.clients.heard(sim.setup.autopilot, from, t);
                            *sim.stats.commands.entry(format!("unknown({command})")).or_default() += 1;
                            let ours = (target_system == sim.setup.system_id || target_system == 0) && component_ours(target_component);
                            if ours && signer.is_none() {
                                let me = MavHeader { system_id: sim.setup.system_id.into(), component_id: 1, sequence: sim.seq };
                                sim.seq = sim.seq.wrapping_add(1);
                                let raw = unknown_command_ack(command, header, me);
                                if let Err(e) = socket.send_to(raw.raw_bytes(), from).await {
                                    debug!(error = %e, "SITL: send failed");
                                }
                            }
                        }
                        Err(mavlink::error::MessageReadError::Io(_)) => break,
                        Err(e) => {
                            sim.stats.parse_errors += 1;
                            debug!(error = %e, "unparsable MAVLink input");
                            break;
                        }
                    }
                }
                for (to, reply) in replies {
                    send(&socket, to, sim.setup.system_id, &mut sim.seq, &reply, signer.as_mut()).await;
                }
            }
        }
    }
    sim.stats.signing = signer.map(|s| s.stats());
    Ok(sim.stats)
}

impl Sim {
    fn new(setup: AutopilotSetup, started: std::time::Instant) -> Self {
        let a = setup.autopilot;
        let params = clients::Params::new(a, &setup.autopilot_params, &param_types(a));
        let get = |n: &str, d: f64| params.get(n).unwrap_or(d);
        let climb_shaper = super::plant::ArducopterClimb::with_limits(
            -setup.start.vel.z,
            get("WPNAV_ACCEL_Z", 100.0) / 100.0,
            get("PSC_JERK_Z", super::plant::ArducopterClimb::JERK_MAX_MPS3),
        );
        let mode = setup.start_mode;
        Self {
            thrust: setup.thrust,
            climb_shaper,
            state: setup.start,
            guidance: Guidance::start(mode, &setup.start),
            armed: setup.armed,
            home: setup.start.pos,
            last_setpoint: None,
            held: None,
            clients: clients::Clients::new(a, &setup.outputs, 0.0),
            stats: StreamStats {
                min_thrust: f32::MAX,
                max_thrust: f32::MIN,
                started: Some(started),
                ..Default::default()
            },
            seq: 0,
            second_seq: 0,
            rng: ChaCha8Rng::seed_from_u64(setup.seed),
            gust: Vector3::zeros(),
            noise: [0.0; 6],
            on_surface_since: None,
            battery_used_mah: 0.0,
            boot_t: 0.0,
            params,
            setup,
        }
    }

    fn param(&self, name: &str, default: f64) -> f64 {
        self.params.get(name).unwrap_or(default)
    }

    /// How long without an attitude target before the profile's failsafe [s]: ArduPilot
    /// GUID_TIMEOUT, PX4 COM_OF_LOSS_T.
    fn setpoint_timeout_s(&self) -> f64 {
        match self.setup.autopilot {
            Autopilot::Ardupilot => self.param("GUID_TIMEOUT", 3.0),
            Autopilot::Px4 => self.param("COM_OF_LOSS_T", 1.0),
        }
    }

    fn limits(&self) -> Limits {
        match self.setup.autopilot {
            Autopilot::Ardupilot => Limits {
                speed_xy_mps: self.param("WPNAV_SPEED", 1000.0) / 100.0,
                speed_up_mps: self.param("WPNAV_SPEED_UP", 250.0) / 100.0,
                speed_dn_mps: self.param("WPNAV_SPEED_DN", 150.0) / 100.0,
                land_mps: self.param("LAND_SPEED", 50.0) / 100.0,
                takeoff_mps: self.param("WPNAV_SPEED_UP", 250.0) / 100.0,
                rtl_alt_m: self.param("RTL_ALT", 1500.0) / 100.0,
            },
            Autopilot::Px4 => Limits {
                speed_xy_mps: self.param("MPC_XY_CRUISE", 5.0),
                speed_up_mps: self.param("MPC_Z_VEL_MAX_UP", 3.0),
                speed_dn_mps: self.param("MPC_Z_VEL_MAX_DN", 1.5),
                land_mps: self.param("MPC_LAND_SPEED", 0.7),
                takeoff_mps: self.param("MPC_TKO_SPEED", 1.5),
                rtl_alt_m: self.param("RTL_RETURN_ALT", 60.0),
            },
        }
    }

    /// Flies the physics up to `t` (1 ms steps from `sim_t`); STATUSTEXTs of what happened.
    fn fly(&mut self, t: f64, sim_t: &mut f64, deck: &Surface) -> Vec<MavMessage> {
        let mut texts = Vec::new();
        let a = self.setup.autopilot;
        let timeout = self.setpoint_timeout_s();
        let fresh = self.last_setpoint.filter(|(ts, _)| t - ts <= timeout);
        // Loss of setpoints while in the external mode: the profile's failsafe.
        if self.guidance.mode == FlightMode::Attitude
            && fresh.is_none()
            && self.last_setpoint.is_some()
            && a == Autopilot::Px4
        {
            warn!("SITL(PX4): offboard setpoints lost for {timeout} s, switching to Hold");
            self.guidance = Guidance::enter(FlightMode::Hold, &self.state);
            texts.push(text(
                MavSeverity::MAV_SEVERITY_WARNING,
                "Failsafe: offboard lost, Hold",
            ));
        }
        let limits = self.limits();
        while *sim_t + 1e-3 <= t {
            let mut cmd = self.command(fresh.is_some(), &limits);
            // ArduCopter's position controller between the climb demand and the vehicle,
            // when the scenario asks for it.
            if let (true, ThrustCommand::ClimbRate(w)) = (self.setup.arducopter_climb, cmd.thrust) {
                cmd.thrust = ThrustCommand::ClimbRate(self.climb_shaper.step(w, 1e-3));
            }
            let w = wind(&self.setup, &mut self.gust, &mut self.rng);
            self.state.step(&self.setup.params, &cmd, w, deck, 1e-3);
            *sim_t += 1e-3;
            self.battery_used_mah += self.current_a() * 1e3 / 3600.0 * 1e-3;
        }
        if self.state.on_surface {
            let since = *self.on_surface_since.get_or_insert(t);
            let delay = match a {
                Autopilot::Ardupilot => 1.0,
                Autopilot::Px4 => self.param("COM_DISARM_LAND", 2.0),
            };
            if self.armed && self.guidance.landing() && t - since > delay {
                info!("SITL: landed, disarming");
                self.armed = false;
                texts.push(text(MavSeverity::MAV_SEVERITY_INFO, "Landed, disarmed"));
            }
        } else {
            self.on_surface_since = None;
        }
        texts
    }

    /// The autopilot's own flying for its mode, this 1 ms step.
    fn command(&mut self, fresh: bool, limits: &Limits) -> DroneCommand {
        let s = self.state;
        if !self.armed {
            return DroneCommand {
                roll: 0.0,
                pitch: 0.0,
                yaw: s.angles.z,
                thrust: ThrustCommand::Normalised {
                    thrust: 0.0,
                    hover: 0.5,
                },
            };
        }
        let a = self.setup.autopilot;
        let external = self.guidance.mode.takes_attitude(a)
            && (self.guidance.mode == FlightMode::Attitude || self.guidance.guided_angle);
        if external {
            return match (fresh, self.last_setpoint, self.held.as_mut()) {
                (true, Some((_, sp)), Some(held)) => {
                    for (i, r) in sp.rates.iter().enumerate() {
                        // Rates move an axis the attitude does not give (the yaw, when the
                        // yaw rate is given beside an attitude).
                        let given = sp.attitude.is_some() && i < 2;
                        if let (Some(r), false) = (r, given) {
                            held.angles[i] += r * 1e-3;
                        }
                    }
                    DroneCommand {
                        roll: held.angles.x,
                        pitch: held.angles.y,
                        yaw: held.angles.z,
                        thrust: held.thrust,
                    }
                }
                // ArduPilot after GUID_TIMEOUT (PX4 has left for Hold): level, hold altitude.
                _ => DroneCommand {
                    roll: 0.0,
                    pitch: 0.0,
                    yaw: s.angles.z,
                    thrust: ThrustCommand::ClimbRate(0.0),
                },
            };
        }
        let (cmd, next) = self
            .guidance
            .command(&s, self.home, limits, self.setup.params.g);
        if let Some(m) = next {
            self.guidance = Guidance::enter(m, &s);
        }
        cmd
    }

    /// Arms or disarms; `Err` with the profile's result when refused.
    fn arm(&mut self, arm: bool, force: bool) -> Result<Vec<(Dest, MavMessage)>, MavResult> {
        let a = self.setup.autopilot;
        if arm == self.armed {
            return Ok(Vec::new());
        }
        if arm {
            if matches!(self.guidance.mode, FlightMode::Land | FlightMode::Rtl) && !force {
                return Err(refused(a));
            }
            self.armed = true;
            self.home = self.state.pos;
            info!("SITL: armed");
            return Ok(vec![
                (Dest::All, text(MavSeverity::MAV_SEVERITY_INFO, "Armed")),
                (Dest::All, self.home_position()),
            ]);
        }
        if !self.state.on_surface && !force {
            return Err(refused(a));
        }
        self.armed = false;
        info!("SITL: disarmed");
        Ok(vec![(
            Dest::All,
            text(MavSeverity::MAV_SEVERITY_INFO, "Disarmed"),
        )])
    }

    /// Enters `mode`, or says why not.
    fn set_mode(&mut self, mode: FlightMode, t: f64) -> Result<(), MavResult> {
        let a = self.setup.autopilot;
        let streaming = self.last_setpoint.is_some_and(|(ts, _)| t - ts < 0.5);
        // PX4 refuses OFFBOARD without a setpoint stream.
        if mode == FlightMode::Attitude && a == Autopilot::Px4 && !streaming {
            return Err(MavResult::MAV_RESULT_DENIED);
        }
        if mode == self.guidance.mode {
            return Ok(());
        }
        info!(mode = mode.name(a), "SITL: mode change");
        self.guidance = Guidance::enter(mode, &self.state);
        if mode == FlightMode::Takeoff {
            self.guidance.target.z = self.state.pos.z - self.param("MIS_TAKEOFF_ALT", 2.5);
        }
        Ok(())
    }

    fn handle(
        &mut self,
        header: MavHeader,
        msg: MavMessage,
        from: SocketAddr,
        t: f64,
    ) -> Vec<(Dest, MavMessage)> {
        let ours = |target: u8| target == self.setup.system_id || target == 0;
        let a = self.setup.autopilot;
        match msg {
            MavMessage::STATUSTEXT(st) => {
                if self.stats.statustext.len() < 200 {
                    self.stats
                        .statustext
                        .push(rendezvous_core::mavlink::statustext_text(&st));
                }
                Vec::new()
            }
            MavMessage::SET_ATTITUDE_TARGET(sp) if ours(sp.target_system) => {
                self.take_setpoint(t, &sp);
                Vec::new()
            }
            MavMessage::PARAM_REQUEST_READ(r) if ours(r.target_system) => {
                let name = if r.param_index >= 0 {
                    self.params.name_at(r.param_index).map(str::to_string)
                } else {
                    Some(rendezvous_core::mavlink::param_name(&r.param_id.to_vec()))
                };
                name.and_then(|n| self.param_value(&n))
                    .map(|m| vec![(Dest::Sender, m)])
                    .unwrap_or_default()
            }
            MavMessage::PARAM_REQUEST_LIST(r) if ours(r.target_system) => {
                let names: Vec<String> = self.params.table.keys().cloned().collect();
                names
                    .iter()
                    .filter_map(|n| self.param_value(n))
                    .map(|m| (Dest::Sender, m))
                    .collect()
            }
            MavMessage::PARAM_SET(p) if ours(p.target_system) => {
                let name = rendezvous_core::mavlink::param_name(&p.param_id.to_vec());
                match self.params.set(&name, p.param_value, p.param_type) {
                    clients::ParamSet::Unknown => Vec::new(),
                    clients::ParamSet::Set => {
                        info!(%name, value = ?self.params.get(&name), "SITL: parameter set");
                        self.params_changed();
                        self.param_value(&name)
                            .map(|m| vec![(Dest::All, m)])
                            .unwrap_or_default()
                    }
                }
            }
            MavMessage::REQUEST_DATA_STREAM(r) if ours(r.target_system) => {
                // ArduPilot's stream groups; PX4 ignores the (deprecated) message.
                if a == Autopilot::Ardupilot
                    && let Some(c) = self.clients.get_mut(from)
                {
                    let interval_us = if r.start_stop == 0 || r.req_message_rate == 0 {
                        -1.0
                    } else {
                        1e6 / f32::from(r.req_message_rate)
                    };
                    for id in stream_group(r.req_stream_id) {
                        c.streams.set(*id, interval_us, t);
                    }
                }
                Vec::new()
            }
            MavMessage::FILE_TRANSFER_PROTOCOL(f) if ours(f.target_system) => {
                // No MAVFTP here: every request gets a NAK (UnknownCommand), so that a ground
                // station falls back to the parameter protocol at once instead of timing out.
                let req = &f.payload;
                let mut payload = [0u8; 251];
                let seq = u16::from_le_bytes([req[0], req[1]]).wrapping_add(1);
                payload[0..2].copy_from_slice(&seq.to_le_bytes());
                payload[2] = req[2]; // session
                payload[3] = FTP_NAK;
                payload[4] = 1; // size: the error code
                payload[5] = req[3]; // the request's opcode
                payload[12] = FTP_ERR_UNKNOWN_COMMAND;
                vec![(
                    Dest::Sender,
                    MavMessage::FILE_TRANSFER_PROTOCOL(FILE_TRANSFER_PROTOCOL_DATA {
                        target_network: 0,
                        target_system: u8::try_from(header.system_id).unwrap_or(0),
                        target_component: header.component_id,
                        payload,
                    }),
                )]
            }
            MavMessage::SET_MODE(m) if ours(m.target_system) => {
                let (p2, p3) = match a {
                    Autopilot::Ardupilot => (m.custom_mode as f32, 0.0),
                    Autopilot::Px4 => (
                        ((m.custom_mode >> 16) & 0xff) as f32,
                        ((m.custom_mode >> 24) & 0xff) as f32,
                    ),
                };
                let result = self.mode_command(p2, p3, t);
                vec![(
                    Dest::Sender,
                    ack(MavCmd::MAV_CMD_DO_SET_MODE, result, header),
                )]
            }
            MavMessage::COMMAND_LONG(c)
                if ours(c.target_system) && component_ours(c.target_component) =>
            {
                let cmd = Command {
                    command: c.command,
                    p: [
                        c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                    ],
                    xy_e7: None,
                    frame: None,
                };
                self.command_reply(cmd, header, from, t)
            }
            MavMessage::COMMAND_INT(c)
                if ours(c.target_system) && component_ours(c.target_component) =>
            {
                let cmd = Command {
                    command: c.command,
                    p: [
                        c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                    ],
                    xy_e7: Some((c.x, c.y)),
                    frame: Some(c.frame),
                };
                self.command_reply(cmd, header, from, t)
            }
            _ => Vec::new(),
        }
    }

    fn take_setpoint(
        &mut self,
        t: f64,
        sp: &mavlink::dialects::ardupilotmega::SET_ATTITUDE_TARGET_DATA,
    ) {
        if !self.stats.record_setpoint(t, sp) {
            return;
        }
        let mask = sp.type_mask;
        let attitude = (!mask
            .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE))
        .then(|| euler_of(sp.q));
        let rate_bits = [
            (
                AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE,
                sp.body_roll_rate,
            ),
            (
                AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
                sp.body_pitch_rate,
            ),
            (
                AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
                sp.body_yaw_rate,
            ),
        ];
        let rates = rate_bits.map(|(bit, r)| (!mask.contains(bit)).then_some(f64::from(r)));
        let raw_thrust = self
            .params
            .get("GUID_OPTIONS")
            .is_some_and(|v| (v as u32) & rendezvous_core::mavlink::GUID_OPTIONS_RAW_THRUST != 0);
        let thrust = (!mask
            .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE))
        .then(|| match self.setup.autopilot {
            // GUID_OPTIONS bit 3: the thrust field is thrust (hover at 0.5).
            Autopilot::Ardupilot if raw_thrust => ThrustCommand::Normalised {
                thrust: f64::from(sp.thrust),
                hover: 0.5,
            },
            Autopilot::Ardupilot => ThrustCommand::ClimbRate(self.thrust.climb_rate_of(sp.thrust)),
            Autopilot::Px4 => ThrustCommand::Normalised {
                thrust: f64::from(sp.thrust),
                hover: self.thrust.hover_thrust,
            },
        });
        let setpoint = Setpoint {
            attitude,
            rates,
            thrust,
        };
        let fresh = self
            .last_setpoint
            .is_some_and(|(ts, _)| t - ts <= self.setpoint_timeout_s());
        let mut held = match (self.held, fresh) {
            (Some(h), true) => h,
            _ => Held {
                angles: self.state.angles,
                thrust: ThrustCommand::ClimbRate(0.0),
            },
        };
        if let Some((r, p, y)) = attitude {
            held.angles.x = r;
            held.angles.y = p;
            if rates[2].is_none() {
                held.angles.z = y;
            }
        }
        if let Some(th) = thrust {
            held.thrust = th;
        }
        self.held = Some(held);
        self.last_setpoint = Some((t, setpoint));
        if self.guidance.mode == FlightMode::Guided {
            self.guidance.guided_angle = true;
        }
    }

    /// A DO_SET_MODE's answer.
    fn mode_command(&mut self, p2: f32, p3: f32, t: f64) -> MavResult {
        let a = self.setup.autopilot;
        match FlightMode::requested(a, p2, p3) {
            Ok(mode) => match self.set_mode(mode, t) {
                Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
                Err(r) => r,
            },
            Err(ModeRefusal::NotSimulated) => MavResult::MAV_RESULT_UNSUPPORTED,
            // What the real ones answered (tests/data/command_results.json): ArduCopter
            // FAILED; PX4 accepts an unknown main mode and stays where it is — here refused,
            // as PX4 refuses a mode it cannot enter.
            Err(ModeRefusal::Unknown) => match a {
                Autopilot::Ardupilot => MavResult::MAV_RESULT_FAILED,
                Autopilot::Px4 => MavResult::MAV_RESULT_DENIED,
            },
        }
    }

    /// COMMAND_ACK (and whatever the command asks for) for a command to this autopilot.
    fn command_reply(
        &mut self,
        c: Command,
        header: MavHeader,
        from: SocketAddr,
        t: f64,
    ) -> Vec<(Dest, MavMessage)> {
        let a = self.setup.autopilot;
        let name = match c.command {
            MavCmd::MAV_CMD_REQUEST_MESSAGE | MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                format!("{:?}({})", c.command, c.p[0] as u32)
            }
            other => format!("{other:?}"),
        };
        *self.stats.commands.entry(name).or_default() += 1;
        let mut out = Vec::new();
        let result = match c.command {
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = c.p[0] as u32;
                let ok = self
                    .clients
                    .get_mut(from)
                    .is_some_and(|cl| cl.streams.set(id, c.p[1], t));
                match (ok, a) {
                    (true, _) => MavResult::MAV_RESULT_ACCEPTED,
                    (false, Autopilot::Ardupilot) => MavResult::MAV_RESULT_DENIED,
                    (false, Autopilot::Px4) => MavResult::MAV_RESULT_FAILED,
                }
            }
            MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL => {
                let id = c.p[0] as u32;
                let interval_us = self
                    .clients
                    .get_mut(from)
                    .map_or(0, |cl| cl.streams.interval_us(id));
                out.push((
                    Dest::Sender,
                    MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
                        interval_us,
                        message_id: id as u16,
                    }),
                ));
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => match self.message(c.p[0] as u32, t) {
                Some(m) => {
                    out.push((Dest::Sender, m));
                    MavResult::MAV_RESULT_ACCEPTED
                }
                None => match a {
                    Autopilot::Ardupilot => MavResult::MAV_RESULT_FAILED,
                    Autopilot::Px4 => MavResult::MAV_RESULT_DENIED,
                },
            },
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                out.push((Dest::Sender, self.autopilot_version()));
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_REQUEST_PROTOCOL_VERSION => {
                out.push((Dest::Sender, protocol_version()));
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_DO_SET_MODE => self.mode_command(c.p[1], c.p[2], t),
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                match self.arm(c.p[0] > 0.5, c.p[1] == FORCE_DISARM) {
                    Ok(msgs) => {
                        out.extend(msgs);
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    Err(r) => {
                        let what = if c.p[0] > 0.5 { "Arming" } else { "Disarming" };
                        out.push((
                            Dest::Sender,
                            text(
                                MavSeverity::MAV_SEVERITY_CRITICAL,
                                &format!("{what} refused"),
                            ),
                        ));
                        r
                    }
                }
            }
            MavCmd::MAV_CMD_NAV_TAKEOFF => self.takeoff(c.p[6], &mut out),
            MavCmd::MAV_CMD_NAV_LAND => match self.set_mode(FlightMode::Land, t) {
                Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
                Err(r) => r,
            },
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => {
                if !self.armed || self.state.on_surface {
                    refused(a)
                } else {
                    match self.set_mode(FlightMode::Rtl, t) {
                        Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
                        Err(r) => r,
                    }
                }
            }
            MavCmd::MAV_CMD_DO_REPOSITION => self.reposition(&c, t),
            MavCmd::MAV_CMD_DO_SET_HOME => {
                if c.p[0] >= 0.5 {
                    self.home = self.state.pos;
                } else if let Some((lat, lon)) = c.lat_lon_e7() {
                    let alt = if c.p[6].is_finite() {
                        f64::from(c.p[6])
                    } else {
                        self.origin_alt_m() - self.home.z
                    };
                    self.home = self.local_of(lat, lon, alt);
                } else {
                    return vec![(
                        Dest::Sender,
                        ack(c.command, MavResult::MAV_RESULT_DENIED, header),
                    )];
                }
                out.push((Dest::All, self.home_position()));
                MavResult::MAV_RESULT_ACCEPTED
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        };
        // The ACK first, then what was asked for (as ArduPilot orders them).
        let mut replies = vec![(Dest::Sender, ack(c.command, result, header))];
        replies.extend(out);
        replies
    }

    /// MAV_CMD_NAV_TAKEOFF to `alt` [m] (ArduCopter: above home; PX4: AMSL, or NaN for
    /// MIS_TAKEOFF_ALT above home).
    fn takeoff(&mut self, alt: f32, out: &mut Vec<(Dest, MavMessage)>) -> MavResult {
        let a = self.setup.autopilot;
        match a {
            Autopilot::Ardupilot => {
                if !self.armed || self.guidance.mode != FlightMode::Guided || !self.state.on_surface
                {
                    return MavResult::MAV_RESULT_FAILED;
                }
                let alt = f64::from(alt);
                if !(alt.is_finite() && alt > 0.0) {
                    return MavResult::MAV_RESULT_FAILED;
                }
                self.guidance.guided_angle = false;
                self.guidance.target =
                    Vector3::new(self.state.pos.x, self.state.pos.y, self.home.z - alt);
            }
            Autopilot::Px4 => {
                // PX4 takes the command disarmed too: it waits in TAKEOFF for the arming.
                let above_home = if alt.is_finite() {
                    f64::from(alt) - (self.origin_alt_m() - self.home.z)
                } else {
                    self.param("MIS_TAKEOFF_ALT", 2.5)
                };
                self.guidance = Guidance::enter(FlightMode::Takeoff, &self.state);
                self.guidance.target.z = self.home.z - above_home.max(1.0);
            }
        }
        out.push((
            Dest::All,
            text(
                MavSeverity::MAV_SEVERITY_INFO,
                &format!("Takeoff to {:.1} m", self.home.z - self.guidance.target.z),
            ),
        ));
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// MAV_CMD_DO_REPOSITION: fly to a place and hold there (PX4: in Hold; ArduCopter: in
    /// GUIDED, switching to it if param2's bit 0 says so).
    fn reposition(&mut self, c: &Command, t: f64) -> MavResult {
        let a = self.setup.autopilot;
        if !self.armed || self.state.on_surface {
            return refused(a);
        }
        let mode = match a {
            Autopilot::Ardupilot if self.guidance.mode == FlightMode::Guided => FlightMode::Guided,
            Autopilot::Ardupilot if (c.p[1] as u32) & 1 != 0 => FlightMode::Guided,
            Autopilot::Ardupilot => return MavResult::MAV_RESULT_FAILED,
            Autopilot::Px4 => FlightMode::Hold,
        };
        if let Err(r) = self.set_mode(mode, t) {
            return r;
        }
        let mut target = self.state.pos;
        if let Some((lat, lon)) = c.lat_lon_e7() {
            let p = self.local_of(lat, lon, 0.0);
            target.x = p.x;
            target.y = p.y;
        }
        if c.p[6].is_finite() {
            let relative = matches!(
                c.frame,
                Some(
                    MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
                        | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
                )
            );
            target.z = if relative {
                self.home.z - f64::from(c.p[6])
            } else {
                self.origin_alt_m() - f64::from(c.p[6])
            };
        }
        self.guidance.guided_angle = false;
        self.guidance.target = target;
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// Parameters changed: what depends on them.
    fn params_changed(&mut self) {
        self.setup.autopilot_params = self.params.values();
        self.thrust = thrust_of(
            self.setup.autopilot,
            &self.setup.autopilot_params,
            self.setup.params.g,
        );
        self.climb_shaper.set_limits(
            self.param("WPNAV_ACCEL_Z", 100.0) / 100.0,
            self.param("PSC_JERK_Z", super::plant::ArducopterClimb::JERK_MAX_MPS3),
        );
    }

    fn param_value(&self, name: &str) -> Option<MavMessage> {
        let p = self.params.table.get(name)?;
        Some(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: self.params.encode(p),
            param_count: self.params.table.len() as u16,
            param_index: self.params.index_of(name)?,
            param_id: name.into(),
            param_type: p.kind,
        }))
    }

    fn origin_alt_m(&self) -> f64 {
        f64::from(self.setup.origin.alt_mm) * 1e-3
    }

    /// A geodetic position [degE7, m AMSL] in the autopilot's NED frame.
    fn local_of(&self, lat_e7: i32, lon_e7: i32, alt_m: f64) -> Vector3<f64> {
        let o = &self.setup.origin;
        let lat0 = (f64::from(o.lat_e7) * 1e-7).to_radians();
        let r = 6_371_000.0;
        let n = (f64::from(lat_e7 - o.lat_e7) * 1e-7).to_radians() * r;
        let e = (f64::from(lon_e7 - o.lon_e7) * 1e-7).to_radians() * r * lat0.cos();
        Vector3::new(n, e, self.origin_alt_m() - alt_m)
    }

    /// A NED position of the autopilot's frame as latitude, longitude [degE7] and altitude [mm].
    fn geo_of(&self, ned: Vector3<f64>) -> rendezvous_core::mavlink::GeoOrigin {
        self.setup.origin.offset_by([ned.y, ned.x, -ned.z])
    }

    fn home_position(&self) -> MavMessage {
        let h = self.geo_of(self.home);
        MavMessage::HOME_POSITION(HOME_POSITION_DATA {
            latitude: h.lat_e7,
            longitude: h.lon_e7,
            altitude: h.alt_mm,
            x: self.home.x as f32,
            y: self.home.y as f32,
            z: self.home.z as f32,
            q: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        })
    }

    fn autopilot_version(&self) -> MavMessage {
        let (version, encoding) = match self.setup.autopilot {
            // ArduCopter 4.6.0-dev; PX4 1.16.0-dev (FIRMWARE_VERSION_TYPE_DEV = 0).
            Autopilot::Ardupilot => (
                (4 << 24) | (6 << 16),
                MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
            ),
            Autopilot::Px4 => (
                (1 << 24) | (16 << 16),
                MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
            ),
        };
        #[allow(deprecated)]
        let capabilities = MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | encoding;
        MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
            capabilities,
            uid: 0x5244_5653_0000_0000 | u64::from(self.setup.system_id),
            flight_sw_version: version,
            flight_custom_version: *b"rdvsitl\0",
            ..Default::default()
        })
    }

    /// The message `id` now, for MAV_CMD_REQUEST_MESSAGE and the streams; `None` for one
    /// this autopilot does not have.
    fn message(&mut self, id: u32, t: f64) -> Option<MavMessage> {
        let s = self.state;
        let a = self.setup.autopilot;
        let ms = ((t - self.boot_t).max(0.0) * 1e3) as u32;
        let f = &self.setup.faults;
        let nan = within(f.nan_telemetry_s, t);
        let absurd = within(f.absurd_telemetry_s, t);
        let est_pos = s.pos + Vector3::new(self.noise[0], self.noise[1], self.noise[2]);
        let est_vel = s.vel + Vector3::new(self.noise[3], self.noise[4], self.noise[5]);
        let geo = self.geo_of(est_pos);
        let yaw_cd = (s.angles.z.to_degrees().rem_euclid(360.0) * 100.0) as u16;
        Some(match id {
            clients::HEARTBEAT => {
                let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
                if self.armed {
                    base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
                }
                MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: self.guidance.mode.custom_mode(a),
                    mavtype: MavType::MAV_TYPE_QUADROTOR,
                    autopilot: match a {
                        Autopilot::Ardupilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                        Autopilot::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
                    },
                    base_mode: base,
                    system_status: if self.armed {
                        MavState::MAV_STATE_ACTIVE
                    } else {
                        MavState::MAV_STATE_STANDBY
                    },
                    mavlink_version: 3,
                })
            }
            clients::EXTENDED_SYS_STATE => {
                MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                    vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                    landed_state: if s.on_surface {
                        MavLandedState::MAV_LANDED_STATE_ON_GROUND
                    } else if self.guidance.mode == FlightMode::Takeoff {
                        MavLandedState::MAV_LANDED_STATE_TAKEOFF
                    } else if self.guidance.landing() {
                        MavLandedState::MAV_LANDED_STATE_LANDING
                    } else {
                        MavLandedState::MAV_LANDED_STATE_IN_AIR
                    },
                })
            }
            clients::LOCAL_POSITION_NED => {
                // A fresh estimate error with every LOCAL_POSITION_NED (the draws in the
                // order the simulation has always drawn them).
                let pn = self.setup.position_noise_m;
                let vn = self.setup.velocity_noise_mps;
                let rng = &mut self.rng;
                let x = if nan {
                    f32::NAN
                } else if absurd {
                    (s.pos.x + 10_000.0) as f32
                } else {
                    self.noise[0] = pn * crate::local::gaussian(rng);
                    (s.pos.x + self.noise[0]) as f32
                };
                self.noise[1] = pn * crate::local::gaussian(rng);
                self.noise[2] = pn * crate::local::gaussian(rng);
                self.noise[3] = vn * crate::local::gaussian(rng);
                self.noise[4] = vn * crate::local::gaussian(rng);
                self.noise[5] = vn * crate::local::gaussian(rng);
                MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                    time_boot_ms: ms,
                    x,
                    y: (s.pos.y + self.noise[1]) as f32,
                    z: (s.pos.z + self.noise[2]) as f32,
                    vx: (s.vel.x + self.noise[3]) as f32,
                    vy: (s.vel.y + self.noise[4]) as f32,
                    vz: (s.vel.z + self.noise[5]) as f32,
                })
            }
            clients::ATTITUDE => MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: ms,
                roll: if nan { f32::NAN } else { s.angles.x as f32 },
                pitch: s.angles.y as f32,
                yaw: s.angles.z as f32,
                rollspeed: s.rates.x as f32,
                pitchspeed: s.rates.y as f32,
                yawspeed: s.rates.z as f32,
            }),
            clients::ATTITUDE_QUATERNION => {
                let q =
                    nalgebra::UnitQuaternion::from_euler_angles(s.angles.x, s.angles.y, s.angles.z);
                MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                    time_boot_ms: ms,
                    q1: q.w as f32,
                    q2: q.i as f32,
                    q3: q.j as f32,
                    q4: q.k as f32,
                    rollspeed: s.rates.x as f32,
                    pitchspeed: s.rates.y as f32,
                    yawspeed: s.rates.z as f32,
                    repr_offset_q: [0.0; 4],
                })
            }
            clients::GLOBAL_POSITION_INT => {
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: ms,
                    lat: geo.lat_e7,
                    lon: geo.lon_e7,
                    alt: geo.alt_mm,
                    relative_alt: ((self.home.z - est_pos.z) * 1e3) as i32,
                    vx: (est_vel.x * 100.0) as i16,
                    vy: (est_vel.y * 100.0) as i16,
                    vz: (est_vel.z * 100.0) as i16,
                    hdg: yaw_cd,
                })
            }
            clients::GPS_RAW_INT => {
                let ground = est_vel.xy().norm();
                MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                    time_usec: ((t - self.boot_t).max(0.0) * 1e6) as u64,
                    lat: geo.lat_e7,
                    lon: geo.lon_e7,
                    alt: geo.alt_mm,
                    eph: 80,
                    epv: 120,
                    vel: (ground * 100.0) as u16,
                    cog: (est_vel.y.atan2(est_vel.x).to_degrees().rem_euclid(360.0) * 100.0) as u16,
                    fix_type: GpsFixType::GPS_FIX_TYPE_3D_FIX,
                    satellites_visible: 12,
                    alt_ellipsoid: geo.alt_mm,
                    h_acc: 300,
                    v_acc: 500,
                    ..Default::default()
                })
            }
            clients::VFR_HUD => MavMessage::VFR_HUD(VFR_HUD_DATA {
                airspeed: (est_vel - self.setup.wind_ned).xy().norm() as f32,
                groundspeed: est_vel.xy().norm() as f32,
                alt: (f64::from(geo.alt_mm) * 1e-3) as f32,
                climb: -est_vel.z as f32,
                heading: (yaw_cd / 100) as i16,
                throttle: if self.armed { 50 } else { 0 },
            }),
            clients::SYS_STATUS => {
                let (volts, amps, remaining) = self.battery();
                let sensors = sensors();
                MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                    onboard_control_sensors_present: sensors,
                    onboard_control_sensors_enabled: sensors,
                    onboard_control_sensors_health: sensors,
                    load: 200,
                    voltage_battery: (volts * 1e3) as u16,
                    current_battery: (amps * 100.0) as i16,
                    battery_remaining: remaining,
                    ..Default::default()
                })
            }
            clients::BATTERY_STATUS => {
                let (volts, amps, remaining) = self.battery();
                let mut voltages = [u16::MAX; 10];
                for v in voltages.iter_mut().take(4) {
                    *v = (volts / 4.0 * 1e3) as u16;
                }
                MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
                    current_consumed: self.battery_used_mah as i32,
                    energy_consumed: -1,
                    temperature: i16::MAX,
                    voltages,
                    current_battery: (amps * 100.0) as i16,
                    id: 0,
                    battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
                    mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
                    battery_remaining: remaining,
                    time_remaining: 0,
                    charge_state: MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK,
                    ..Default::default()
                })
            }
            clients::SYSTEM_TIME => MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                time_unix_usec: std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_micros() as u64),
                time_boot_ms: ms,
            }),
            clients::HOME_POSITION => self.home_position(),
            clients::GPS_GLOBAL_ORIGIN => origin_message(&self.setup.origin, t),
            clients::AUTOPILOT_VERSION => self.autopilot_version(),
            clients::PROTOCOL_VERSION => protocol_version(),
            _ => return None,
        })
    }

    /// The battery current [A]: idle disarmed, motors at idle on the ground, hover aloft.
    fn current_a(&self) -> f64 {
        match (self.armed, self.state.on_surface) {
            (false, _) => 0.5,
            (true, true) => 3.0,
            (true, false) => 18.0,
        }
    }

    /// Voltage [V], current [A] and charge left [%].
    fn battery(&self) -> (f64, f64, i8) {
        let left = (1.0 - self.battery_used_mah / BATTERY_MAH).clamp(0.0, 1.0);
        let amps = self.current_a();
        (
            14.0 + 2.8 * left - 0.01 * amps,
            amps,
            (left * 100.0).round() as i8,
        )
    }

    /// The telemetry due now for every client: (to, message, from the fault's second vehicle).
    fn telemetry(&mut self, t: f64) -> Vec<(SocketAddr, MavMessage, bool)> {
        let f = &self.setup.faults;
        let stalled = within(f.telemetry_stall_s, t);
        let second = within(f.second_vehicle_s, t);
        let min_interval = f.telemetry_rate_hz.map_or(0.0, |hz| 1.0 / hz);
        let state_message = |id: u32| {
            matches!(
                id,
                clients::LOCAL_POSITION_NED
                    | clients::ATTITUDE
                    | clients::GLOBAL_POSITION_INT
                    | clients::ATTITUDE_QUATERNION
            )
        };
        let floor = |id: u32| if state_message(id) { min_interval } else { 0.0 };
        let mut out = Vec::new();
        // Built once a tick, whoever asks: one estimate, one noise draw.
        let mut built: Vec<(u32, MavMessage)> = Vec::new();
        for i in 0..self.clients.list.len() {
            let due = self.clients.list[i]
                .streams
                .due(t, floor, |id| stalled && state_message(id));
            let to = self.clients.list[i].addr;
            for id in due {
                let msg = match built.iter().find(|(b, _)| *b == id) {
                    Some((_, m)) => m.clone(),
                    None => {
                        let Some(m) = self.message(id, t) else {
                            continue;
                        };
                        built.push((id, m.clone()));
                        m
                    }
                };
                if second && let Some(other) = second_vehicle(&msg, self.setup.autopilot) {
                    out.push((to, msg.clone(), false));
                    out.push((to, other, true));
                    continue;
                }
                out.push((to, msg, false));
            }
        }
        out
    }
}

/// The second vehicle's version of one of the autopilot's frames (fault `second_vehicle_s`).
fn second_vehicle(msg: &MavMessage, a: Autopilot) -> Option<MavMessage> {
    match msg {
        MavMessage::HEARTBEAT(h) => Some(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: FlightMode::Hold.custom_mode(a),
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            ..*h
        })),
        MavMessage::LOCAL_POSITION_NED(p) => {
            Some(MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                y: p.y + 10.0,
                vx: 0.0,
                vy: 0.0,
                vz: 0.0,
                ..*p
            }))
        }
        MavMessage::ATTITUDE(at) => Some(MavMessage::ATTITUDE(ATTITUDE_DATA {
            yaw: at.yaw + 1.0,
            ..*at
        })),
        _ => None,
    }
}

/// What both profiles answer to an arm, disarm or command refused for the vehicle's state
/// (tests/data/command_results.json: ArduCopter FAILED, PX4 TEMPORARILY_REJECTED).
fn refused(a: Autopilot) -> MavResult {
    match a {
        Autopilot::Ardupilot => MavResult::MAV_RESULT_FAILED,
        Autopilot::Px4 => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
    }
}

/// Commands for component 0 (all) or 1 (the autopilot) are ours.
fn component_ours(c: u8) -> bool {
    c == 0 || c == 1
}

/// COMMAND_ACK addressed to the sender of `header`.
fn ack(command: MavCmd, result: MavResult, header: MavHeader) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command,
        result,
        target_system: u8::try_from(header.system_id).unwrap_or(0),
        target_component: header.component_id,
        ..Default::default()
    })
}

fn text(severity: MavSeverity, s: &str) -> MavMessage {
    rendezvous_core::mavlink::statustext(severity, s)
}

fn protocol_version() -> MavMessage {
    MavMessage::PROTOCOL_VERSION(PROTOCOL_VERSION_DATA {
        version: 200,
        min_version: 100,
        max_version: 200,
        ..Default::default()
    })
}

/// SYS_STATUS's sensors: all present, enabled and healthy, pre-arm checks passing.
fn sensors() -> MavSysStatusSensor {
    MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_GYRO
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_MAG
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_YAW_POSITION
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        | MavSysStatusSensor::MAV_SYS_STATUS_AHRS
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_BATTERY
        | MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK
}

/// The messages of one of ArduPilot's REQUEST_DATA_STREAM groups (of those simulated).
fn stream_group(s: MavDataStream) -> &'static [u32] {
    match s {
        MavDataStream::MAV_DATA_STREAM_ALL => &[
            clients::SYS_STATUS,
            clients::GPS_RAW_INT,
            clients::GLOBAL_POSITION_INT,
            clients::LOCAL_POSITION_NED,
            clients::ATTITUDE,
            clients::VFR_HUD,
            clients::SYSTEM_TIME,
            clients::BATTERY_STATUS,
            clients::EXTENDED_SYS_STATE,
        ],
        MavDataStream::MAV_DATA_STREAM_EXTENDED_STATUS => &[
            clients::SYS_STATUS,
            clients::GPS_RAW_INT,
            clients::EXTENDED_SYS_STATE,
        ],
        MavDataStream::MAV_DATA_STREAM_POSITION => {
            &[clients::GLOBAL_POSITION_INT, clients::LOCAL_POSITION_NED]
        }
        MavDataStream::MAV_DATA_STREAM_EXTRA1 => &[clients::ATTITUDE],
        MavDataStream::MAV_DATA_STREAM_EXTRA2 => &[clients::VFR_HUD],
        MavDataStream::MAV_DATA_STREAM_EXTRA3 => &[clients::SYSTEM_TIME, clients::BATTERY_STATUS],
        _ => &[],
    }
}

/// GPS_GLOBAL_ORIGIN for `origin`.
pub(crate) fn origin_message(origin: &rendezvous_core::mavlink::GeoOrigin, t: f64) -> MavMessage {
    MavMessage::GPS_GLOBAL_ORIGIN(mavlink::dialects::ardupilotmega::GPS_GLOBAL_ORIGIN_DATA {
        latitude: origin.lat_e7,
        longitude: origin.lon_e7,
        altitude: origin.alt_mm,
        time_usec: (t * 1e6) as u64,
    })
}

fn wind(setup: &AutopilotSetup, gust: &mut Vector3<f64>, rng: &mut ChaCha8Rng) -> Vector3<f64> {
    if setup.gust_std_mps > 0.0 {
        // First-order Gauss–Markov gusts, 2 s correlation, at the 1 ms physics step.
        let (tau, dt): (f64, f64) = (2.0, 1e-3);
        let k = (2.0 * dt / tau).sqrt() * setup.gust_std_mps;
        for i in 0..2 {
            gust[i] += -gust[i] * dt / tau + k * crate::local::gaussian(rng);
        }
    }
    setup.wind_ned + *gust
}

/// Reads the next MAVLink 2 frame of a datagram and parses it, unless `signer` refuses it
/// (`Ok(None)`, logged): how the simulated boat autopilot takes its input.
pub(crate) fn read_checked(
    reader: &mut mavlink::MavlinkReader<&[u8]>,
    signer: Option<&mut super::signing::ClockedSigner>,
) -> Result<Option<MavMessage>, mavlink::error::MessageReadError> {
    let raw = reader.read_raw_message::<MavMessage>(MavlinkVersion::V2)?;
    if let Some(Err(reason)) = signer.map(|s| s.check(&raw)) {
        debug!(%reason, "SITL: MAVLink frame refused by signing");
        return Ok(None);
    }
    MavMessage::parse(raw.version(), raw.message_id(), raw.payload())
        .map(Some)
        .map_err(Into::into)
}

/// A frame the autopilot took.
#[allow(clippy::large_enum_variant)] // one a frame, read and dropped at once
enum Frame {
    Message(MavHeader, MavMessage, MavlinkVersion),
    /// COMMAND_LONG or COMMAND_INT with a command this dialect does not know: the real
    /// autopilots answer MAV_RESULT_UNSUPPORTED.
    UnknownCommand {
        header: MavHeader,
        command: u16,
        target_system: u8,
        target_component: u8,
    },
}

/// Reads the next MAVLink 1 or 2 frame of a datagram (both autopilots take either) with its
/// sender, unless `signer` refuses it (`Ok(None)`, logged; a MAVLink 1 frame cannot be
/// signed, so it is refused where signing is required).
fn read_frame(
    reader: &mut mavlink::MavlinkReader<&[u8]>,
    signer: Option<&mut super::signing::ClockedSigner>,
) -> Result<Option<Frame>, mavlink::error::MessageReadError> {
    let raw = reader.read_any_raw_message::<MavMessage>()?;
    if let Some(Err(reason)) = signer.map(|s| s.check(&raw)) {
        debug!(%reason, "SITL: MAVLink frame refused by signing");
        return Ok(None);
    }
    let header = MavHeader {
        system_id: raw.system_id(),
        component_id: raw.component_id(),
        sequence: raw.sequence(),
    };
    match MavMessage::parse(raw.version(), raw.message_id(), raw.payload()) {
        Ok(m) => Ok(Some(Frame::Message(header, m, raw.version()))),
        Err(e) => {
            // COMMAND_INT (75) and COMMAND_LONG (76) both carry the command at byte 28 and
            // the target at 30..32 (MAVLink 2 trims trailing zeros: pad them back).
            if matches!(raw.message_id(), 75 | 76) {
                let mut p = [0u8; 32];
                let n = raw.payload().len().min(32);
                p[..n].copy_from_slice(&raw.payload()[..n]);
                return Ok(Some(Frame::UnknownCommand {
                    header,
                    command: u16::from_le_bytes([p[28], p[29]]),
                    target_system: p[30],
                    target_component: p[31],
                }));
            }
            Err(e.into())
        }
    }
}

/// COMMAND_ACK MAV_RESULT_UNSUPPORTED for a command id the dialect has no name for (so
/// that `COMMAND_ACK_DATA` cannot carry it): a COMMAND_ACK frame with the id written in and
/// its checksum made again. Unsigned: not sent where the link is signed.
fn unknown_command_ack(command: u16, to: MavHeader, from: MavHeader) -> MAVLinkV2MessageRaw {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(
        from,
        &ack(
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            MavResult::MAV_RESULT_UNSUPPORTED,
            to,
        ),
    );
    let len = usize::from(raw.payload_length());
    let bytes = raw.as_mut_slice();
    bytes[10..12].copy_from_slice(&command.to_le_bytes());
    let crc = mavlink::calculate_crc(
        &bytes[1..10 + len],
        <COMMAND_ACK_DATA as mavlink::MessageData>::EXTRA_CRC,
    );
    bytes[10 + len..12 + len].copy_from_slice(&crc.to_le_bytes());
    raw
}

/// Sends `msg` from the autopilot component of `system_id` to `to`, signed by `signer`
/// if given.
pub(crate) async fn send(
    socket: &UdpSocket,
    to: SocketAddr,
    system_id: u8,
    seq: &mut u8,
    msg: &MavMessage,
    signer: Option<&mut super::signing::ClockedSigner>,
) {
    let header = MavHeader {
        system_id: system_id.into(),
        component_id: 1,
        sequence: *seq,
    };
    *seq = seq.wrapping_add(1);
    let raw = match signer {
        Some(s) => s.sign(header, msg),
        None => {
            let mut raw = MAVLinkV2MessageRaw::new();
            raw.serialize_message(header, msg);
            raw
        }
    };
    if let Err(e) = socket.send_to(raw.raw_bytes(), to).await {
        debug!(error = %e, "SITL: send failed");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sim(a: Autopilot) -> Sim {
        let mut scenario = crate::builtin::Scenario::thesis();
        scenario.autopilot = a;
        let (setup, _) =
            crate::builtin::autopilot_setup(&rendezvous_core::config::Config::default(), &scenario);
        Sim::new(setup, std::time::Instant::now())
    }

    const GCS: MavHeader = MavHeader {
        system_id: 245,
        component_id: 190,
        sequence: 0,
    };

    fn gcs() -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], 14550))
    }

    fn long(
        sim: &mut Sim,
        target: u8,
        command: MavCmd,
        p: [f32; 7],
        t: f64,
    ) -> Vec<(Dest, MavMessage)> {
        sim.clients.heard(sim.setup.autopilot, gcs(), t);
        let msg = rendezvous_core::mavlink::command(target, command, p);
        sim.handle(GCS, msg, gcs(), t)
    }

    fn result(replies: &[(Dest, MavMessage)]) -> (MavResult, u8, u8) {
        replies
            .iter()
            .find_map(|(_, m)| match m {
                MavMessage::COMMAND_ACK(a) => Some((a.result, a.target_system, a.target_component)),
                _ => None,
            })
            .expect("a COMMAND_ACK")
    }

    fn fly(sim: &mut Sim, from: f64, to: f64) {
        let deck = Surface {
            deck_ned: Vector3::new(1e6, 0.0, -1.0),
            deck_vel: Vector3::zeros(),
            radius_m: 1.0,
        };
        let mut sim_t = from;
        let mut t = from;
        while t < to {
            t += 0.002;
            sim.fly(t, &mut sim_t, &deck);
        }
    }

    fn setpoint(mask: AttitudeTargetTypemask, yaw_rate: f32, thrust: f32) -> MavMessage {
        MavMessage::SET_ATTITUDE_TARGET(
            mavlink::dialects::ardupilotmega::SET_ATTITUDE_TARGET_DATA {
                q: [1.0, 0.0, 0.0, 0.0],
                body_yaw_rate: yaw_rate,
                thrust,
                target_system: 1,
                target_component: 1,
                type_mask: mask,
                ..Default::default()
            },
        )
    }

    #[test]
    fn a_body_rate_setpoint_turns_the_drone_at_that_rate() {
        let mut sim = sim(Autopilot::Ardupilot);
        let r = long(
            &mut sim,
            1,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            0.0,
        );
        assert_eq!(result(&r).0, MavResult::MAV_RESULT_ACCEPTED);
        let yaw0 = sim.state.angles.z;
        // Attitude ignored, yaw rate 0.5 rad/s, thrust 0.5 (hold the height): 20 Hz for 2 s.
        let mut t = 0.0;
        for _ in 0..40 {
            sim.handle(
                GCS,
                setpoint(
                    AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
                    0.5,
                    0.5,
                ),
                gcs(),
                t,
            );
            fly(&mut sim, t, t + 0.05);
            t += 0.05;
        }
        let turned = (sim.state.angles.z - yaw0 + std::f64::consts::PI)
            .rem_euclid(2.0 * std::f64::consts::PI)
            - std::f64::consts::PI;
        assert!(
            (turned - 1.0).abs() < 0.25,
            "turned {turned} rad in 2 s at 0.5 rad/s"
        );
        assert!(sim.state.vel.z.abs() < 0.2, "{:?}", sim.state.vel);
    }

    #[test]
    fn guided_flies_attitude_targets_as_guided_nogps_does() {
        let mut sim = sim(Autopilot::Ardupilot);
        long(
            &mut sim,
            1,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 4.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            0.0,
        );
        assert_eq!(sim.guidance.mode, FlightMode::Guided);
        let up = AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE;
        let z0 = sim.state.pos.z;
        let mut t = 0.0;
        for _ in 0..40 {
            sim.handle(GCS, setpoint(up, 0.0, 0.6), gcs(), t);
            fly(&mut sim, t, t + 0.05);
            t += 0.05;
        }
        // Thrust 0.6 is a 0.5 m/s climb demand in ArduCopter's GUIDED.
        assert!(
            z0 - sim.state.pos.z > 0.5,
            "climbed {} m",
            z0 - sim.state.pos.z
        );
    }

    #[test]
    fn disarm_in_flight_is_refused_unless_forced_and_answered_to_the_sender() {
        for (a, refused) in [
            (Autopilot::Ardupilot, MavResult::MAV_RESULT_FAILED),
            (Autopilot::Px4, MavResult::MAV_RESULT_TEMPORARILY_REJECTED),
        ] {
            let mut sim = sim(a);
            let r = long(
                &mut sim,
                1,
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [0.0; 7],
                0.0,
            );
            assert_eq!(result(&r), (refused, 245, 190), "{a:?}");
            assert!(sim.armed);
            // Broadcast, forced.
            let r = long(
                &mut sim,
                0,
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [0.0, FORCE_DISARM, 0.0, 0.0, 0.0, 0.0, 0.0],
                0.1,
            );
            assert_eq!(result(&r).0, MavResult::MAV_RESULT_ACCEPTED, "{a:?}");
            assert!(!sim.armed);
            // For another vehicle: not ours, no answer.
            assert!(
                long(
                    &mut sim,
                    7,
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    [1.0; 7],
                    0.2
                )
                .is_empty()
            );
        }
    }

    #[test]
    fn made_up_and_unsimulated_modes_are_refused_and_nothing_changes() {
        for (a, p2, p3, want) in [
            (
                Autopilot::Ardupilot,
                99.0,
                0.0,
                MavResult::MAV_RESULT_FAILED,
            ),
            (
                Autopilot::Ardupilot,
                0.0,
                0.0,
                MavResult::MAV_RESULT_UNSUPPORTED,
            ),
            (Autopilot::Px4, 13.0, 0.0, MavResult::MAV_RESULT_DENIED),
            (Autopilot::Px4, 4.0, 4.0, MavResult::MAV_RESULT_UNSUPPORTED),
        ] {
            let mut sim = sim(a);
            let before = sim.guidance.mode;
            let r = long(
                &mut sim,
                1,
                MavCmd::MAV_CMD_DO_SET_MODE,
                [1.0, p2, p3, 0.0, 0.0, 0.0, 0.0],
                0.0,
            );
            assert_eq!(result(&r).0, want, "{a:?} {p2} {p3}");
            assert_eq!(sim.guidance.mode, before);
        }
    }

    #[test]
    fn rtl_flies_home_and_lands() {
        for a in [Autopilot::Ardupilot, Autopilot::Px4] {
            let mut sim = sim(a);
            sim.home = sim.state.pos + Vector3::new(10.0, -5.0, 0.0);
            sim.home.z = 0.0;
            let r = long(
                &mut sim,
                1,
                MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
                [0.0; 7],
                0.0,
            );
            assert_eq!(result(&r).0, MavResult::MAV_RESULT_ACCEPTED);
            fly(&mut sim, 0.0, 150.0);
            assert!(
                sim.state.on_surface && !sim.armed,
                "{a:?}: {:?}",
                sim.state.pos
            );
            assert!(
                (sim.state.pos.xy() - sim.home.xy()).norm() < 1.0,
                "{a:?}: {:?}",
                sim.state.pos
            );
        }
    }

    #[test]
    fn intervals_are_per_client_and_global_position_follows_the_estimate() {
        let mut sim = sim(Autopilot::Px4);
        let other = SocketAddr::from(([127, 0, 0, 1], 40000));
        sim.clients.heard(Autopilot::Px4, other, 0.0);
        let r = long(
            &mut sim,
            1,
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [33.0, 20_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            0.0,
        );
        assert_eq!(result(&r).0, MavResult::MAV_RESULT_ACCEPTED);
        let r = long(
            &mut sim,
            1,
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [60_000.0, 20_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            0.0,
        );
        assert_eq!(result(&r).0, MavResult::MAV_RESULT_FAILED);
        let mut counts = std::collections::BTreeMap::<u16, u32>::new();
        let mut t = 0.0;
        while t < 1.0 {
            for (to, m, _) in sim.telemetry(t) {
                if let MavMessage::GLOBAL_POSITION_INT(g) = m {
                    *counts.entry(to.port()).or_default() += 1;
                    let start = sim.geo_of(sim.setup.start.pos);
                    assert!((g.lat - start.lat_e7).abs() < 10 && (g.lon - start.lon_e7).abs() < 10);
                }
            }
            t += 0.002;
        }
        assert_eq!(counts[&14550], 50, "50 Hz asked");
        assert_eq!(counts[&40000], 4, "the other client keeps its 4 Hz");
    }

    #[test]
    fn a_mavlink1_frame_is_taken() {
        let mut bytes = Vec::new();
        let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        mavlink::write_v1_msg(&mut bytes, GCS, &msg).unwrap();
        let mut reader = mavlink::MavlinkReader::new(&bytes[..]);
        let Ok(Some(Frame::Message(h, MavMessage::HEARTBEAT(_), MavlinkVersion::V1))) =
            read_frame(&mut reader, None)
        else {
            panic!("a MAVLink 1 HEARTBEAT was not taken");
        };
        assert_eq!(h.system_id, 245);
    }

    #[test]
    fn an_unknown_commands_ack_is_a_valid_command_ack() {
        let to = MavHeader {
            system_id: 245,
            component_id: 190,
            sequence: 0,
        };
        let from = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 7,
        };
        // With a command the dialect knows, the patched frame is the ordinary one.
        let takeoff = MavCmd::MAV_CMD_NAV_TAKEOFF as u16;
        let mut ordinary = MAVLinkV2MessageRaw::new();
        ordinary.serialize_message(
            from,
            &ack(
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                MavResult::MAV_RESULT_UNSUPPORTED,
                to,
            ),
        );
        assert_eq!(
            unknown_command_ack(takeoff, to, from).raw_bytes(),
            ordinary.raw_bytes()
        );
        // An unknown one checks, and carries its id.
        let raw = unknown_command_ack(31_999, to, from);
        let mut reader = mavlink::MavlinkReader::new(raw.raw_bytes());
        let parsed = reader.read_any_raw_message::<MavMessage>().unwrap();
        assert_eq!(parsed.message_id(), 77);
        assert_eq!(&parsed.payload()[..3], &[0xff, 0x7c, 3]);
    }
}
