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

use mavlink::dialects::ardupilotmega::{LOCAL_POSITION_NED_DATA, MavCmd, MavFrame, MavMessage};
use mavlink::{MavHeader, MavlinkVersion};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tokio::net::UdpSocket;
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;
use tracing::{debug, warn};

use super::clients;
use super::flight::{FlightMode, Guidance, Limits};
use super::plant::{ArducopterClimb, DroneParams, DroneState, Surface, ThrustCommand};
use crate::scenario::{ClimbResponse, SITL_ORIGIN, Scenario};
use rendezvous_core::config::Config;
use rendezvous_core::mavlink::{Autopilot, enu_to_ned, yaw_ned_enu};

mod flying;
mod params;
mod protocol;
mod stats;
mod telemetry;
mod wire;

use params::param_types;
use protocol::component_ours;
use wire::{Frame, read_frame, unknown_command_ack};

pub use crate::scenario::AutopilotFaults;
pub use params::{ThrustReading, default_params, thrust_of};
pub use stats::{SetpointGap, StreamStats, Truth};
pub(crate) use telemetry::origin_message;
pub(crate) use wire::{read_checked, send};

/// How the simulated autopilot is set up.
#[derive(Clone, Debug)]
pub struct AutopilotSetup {
    pub autopilot: Autopilot,
    pub system_id: u8,
    pub params: DroneParams,
    pub start: DroneState,
    pub start_mode: FlightMode,
    pub armed: bool,
    pub thrust: ThrustReading,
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

impl AutopilotSetup {
    /// The simulated autopilot's set-up and the initial deck for a scenario.
    pub fn for_scenario(config: &Config, scenario: &Scenario) -> (Self, Surface) {
        let heading = scenario.drone.heading_deg.to_radians();
        let start_ned = enu_to_ned([
            scenario.drone.position_m[0],
            scenario.drone.position_m[1],
            scenario.drone.height_m + scenario.deck_height_m,
        ]);
        let wind = enu_to_ned([
            scenario.wind.steady_mps[0],
            scenario.wind.steady_mps[1],
            0.0,
        ]);
        let mut params = default_params(scenario.autopilot);
        params.extend(
            scenario
                .autopilot_params
                .iter()
                .map(|(k, v)| (k.clone(), *v)),
        );
        let setup = Self {
            autopilot: scenario.autopilot,
            system_id: 1,
            params: DroneParams {
                // ArduCopter's own fast velocity loop sits behind its shaping of the demand
                // (plant::ArducopterClimb); otherwise the thesis's first-order response.
                tau_w_s: match (scenario.autopilot, scenario.drone.climb_response) {
                    (Autopilot::Ardupilot, ClimbResponse::Arducopter) => {
                        ArducopterClimb::VELOCITY_LOOP_TAU_S
                    }
                    _ => config.uav.tau_w_s,
                },
                ..DroneParams::new(config)
            },
            start: DroneState::at_rest(Vector3::from(start_ned), yaw_ned_enu(heading)),
            start_mode: FlightMode::Hold,
            armed: true,
            thrust: thrust_of(scenario.autopilot, &params),
            wind_ned: Vector3::from(wind),
            gust_std_mps: scenario.wind.gust_std_mps,
            position_noise_m: scenario.noise.position_m,
            velocity_noise_mps: scenario.noise.velocity_mps,
            seed: scenario.seed,
            origin: SITL_ORIGIN,
            faults: scenario.faults.clone(),
            signing: None,
            arducopter_climb: scenario.autopilot == Autopilot::Ardupilot
                && scenario.drone.climb_response == ClimbResponse::Arducopter,
            autopilot_params: params,
            outputs: Vec::new(),
        };
        let boat = enu_to_ned([
            scenario.boat.position_m[0],
            scenario.boat.position_m[1],
            0.0,
        ]);
        let deck = Surface {
            deck_ned: Vector3::new(boat[0], boat[1], -scenario.deck_height_m),
            deck_vel: Vector3::zeros(),
            radius_m: scenario.deck_radius_m,
        };
        (setup, deck)
    }
}

/// The system id of the fault `second_vehicle_s`'s vehicle.
pub const SECOND_VEHICLE_SYSTEM_ID: u8 = 2;

fn within(window: Option<[f64; 2]>, t: f64) -> bool {
    window.is_some_and(|[a, b]| t >= a && t < b)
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
    thrust: ThrustReading,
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

    pub(super) fn param(&self, name: &str, default: f64) -> f64 {
        self.params.get(name).unwrap_or(default)
    }

    /// How long without an attitude target before the profile's failsafe [s]: ArduPilot
    /// GUID_TIMEOUT, PX4 COM_OF_LOSS_T.
    pub(super) fn setpoint_timeout_s(&self) -> f64 {
        match self.setup.autopilot {
            Autopilot::Ardupilot => self.param("GUID_TIMEOUT", 3.0),
            Autopilot::Px4 => self.param("COM_OF_LOSS_T", 1.0),
        }
    }

    pub(super) fn limits(&self) -> Limits {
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
}

#[cfg(test)]
mod tests;
