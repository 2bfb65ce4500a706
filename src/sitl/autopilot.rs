//! A simulated autopilot on a real UDP socket: it flies [`plant::DroneState`] and behaves
//! toward the companion daemon like ArduCopter or PX4 do — HEARTBEAT with mode and armed
//! flag, LOCAL_POSITION_NED, ATTITUDE and EXTENDED_SYS_STATE at the rates asked for by
//! MAV_CMD_SET_MESSAGE_INTERVAL, mode changes, arming, COMMAND_ACK, SET_ATTITUDE_TARGET with
//! the profile's thrust semantics, and the profile's loss-of-setpoint behaviour.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use mavlink::dialects::ardupilotmega::{
    ATTITUDE_DATA, COMMAND_ACK_DATA, EXTENDED_SYS_STATE_DATA, HEARTBEAT_DATA,
    LOCAL_POSITION_NED_DATA, MavAutopilot, MavCmd, MavLandedState, MavMessage, MavModeFlag,
    MavResult, MavState, MavType, MavVtolState,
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

use super::plant::{DroneCommand, DroneParams, DroneState, Surface, ThrustCommand};
use crate::mav::{Autopilot, Mode, ThrustProfile, euler_of};

/// How the simulated autopilot is set up.
#[derive(Clone, Debug)]
pub struct AutopilotSetup {
    pub autopilot: Autopilot,
    pub system_id: u8,
    pub params: DroneParams,
    pub start: DroneState,
    pub start_mode: Mode,
    pub armed: bool,
    pub thrust: ThrustProfile,
    /// Steady wind NED [m/s] and the std of its gusts [m/s].
    pub wind_ned: Vector3<f64>,
    pub gust_std_mps: f64,
    /// Measurement noise std: position [m], velocity [m/s].
    pub position_noise_m: f64,
    pub velocity_noise_mps: f64,
    pub seed: u64,
    /// The local frame's geodetic origin (GPS_GLOBAL_ORIGIN, on MAV_CMD_REQUEST_MESSAGE).
    pub origin: crate::mav::GeoOrigin,
    /// Injected faults (none by default).
    pub faults: AutopilotFaults,
    /// MAVLink 2 signing, as ArduPilot does with a key installed: everything sent is
    /// signed and, if required, unsigned input is refused.
    pub signing: Option<crate::signing::LinkSigning>,
    /// Shape the climb demand like ArduCopter (`plant::ArducopterClimb`) before the plant.
    pub arducopter_climb: bool,
    /// The autopilot's parameters, answered to PARAM_REQUEST_READ and obeyed where the
    /// simulation has the behaviour (`default_params`, laid over by the scenario's
    /// `[autopilot_params]`). `thrust` must be made from them ([`thrust_of`]).
    pub autopilot_params: std::collections::BTreeMap<String, f32>,
}

/// This simulated autopilot's own parameter values (ArduCopter 4.6's and PX4's defaults),
/// kept apart from the daemon's assumptions in `mav::ThrustProfile::new` so that a mismatch
/// between the two can fail a test.
pub fn default_params(a: Autopilot) -> std::collections::BTreeMap<String, f32> {
    let table: &[(&str, f32)] = match a {
        Autopilot::Ardupilot => &[
            ("WPNAV_SPEED_UP", 250.0),
            ("WPNAV_SPEED_DN", 150.0),
            ("WPNAV_ACCEL_Z", 100.0),
            ("PSC_JERK_Z", 5.0),
            ("GUID_OPTIONS", 0.0),
            ("GUID_TIMEOUT", 3.0),
        ],
        Autopilot::Px4 => &[("MPC_THR_HOVER", 0.5), ("COM_OF_LOSS_T", 1.0)],
    };
    table.iter().map(|(k, v)| (k.to_string(), *v)).collect()
}

/// How this autopilot reads the thrust field, from its parameters.
pub fn thrust_of(
    a: Autopilot,
    params: &std::collections::BTreeMap<String, f32>,
    g: f64,
) -> ThrustProfile {
    let get = |n: &str, default: f64| params.get(n).map_or(default, |v| f64::from(*v));
    ThrustProfile {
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

impl AutopilotSetup {
    /// ArduPilot GUID_TIMEOUT 3 s; PX4 COM_OF_LOSS_T 1 s.
    pub fn setpoint_timeout_s(&self) -> f64 {
        match self.autopilot {
            Autopilot::Ardupilot => 3.0,
            Autopilot::Px4 => 1.0,
        }
    }
}

/// What the autopilot knows, shared with the orchestrator for scoring.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Truth {
    pub t_s: f64,
    pub drone: DroneState,
    pub mode: Mode,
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
    pub signing: Option<crate::signing::SigningStats>,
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
        if sp.type_mask != crate::mav::setpoint_type_mask() {
            self.wrong_type_mask += 1;
        }
        let usable = sp.q.iter().all(|v| v.is_finite()) && sp.thrust.is_finite() && norm >= 0.5;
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

struct Rates {
    position_interval_s: f64,
    attitude_interval_s: f64,
    next_position: f64,
    next_attitude: f64,
    next_heartbeat: f64,
    next_ext: f64,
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
    let mut state = setup.start;
    let mut mode = setup.start_mode;
    let mut armed = setup.armed;
    let mut peer: Option<SocketAddr> = None;
    let mut last_setpoint: Option<(f64, DroneCommand)> = None;
    // The shaping limits from this autopilot's own table (cm/s² and m/s³, as ArduCopter).
    let table = |n: &str, default: f64| {
        setup
            .autopilot_params
            .get(n)
            .map_or(default, |v| f64::from(*v))
    };
    let mut climb_shaper = super::plant::ArducopterClimb::with_limits(
        -setup.start.vel.z,
        table("WPNAV_ACCEL_Z", 100.0) / 100.0,
        table("PSC_JERK_Z", super::plant::ArducopterClimb::JERK_MAX_MPS3),
    );
    let mut stats = StreamStats {
        min_thrust: f32::MAX,
        max_thrust: f32::MIN,
        started: Some(start.into_std()),
        ..Default::default()
    };
    let mut seq: u8 = 0;
    let mut second_seq: u8 = 0;
    let mut rng = ChaCha8Rng::seed_from_u64(setup.seed);
    let mut gust = Vector3::zeros();
    let mut on_surface_since: Option<f64> = None;
    let mut rates = Rates {
        position_interval_s: 0.25,
        attitude_interval_s: 0.25,
        next_position: 0.0,
        next_attitude: 0.0,
        next_heartbeat: 0.0,
        next_ext: 0.0,
    };
    let mut signer = setup.signing.as_ref().map(|s| s.signer());
    let mut buf = vec![0u8; 2048];
    let mut tick = tokio::time::interval(Duration::from_millis(2));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut sim_t = 0.0;
    let timeout = setup.setpoint_timeout_s();
    let home_yaw = setup.start.angles.z;
    let faults = setup.faults.clone();
    let (mut pilot_done, mut reboot_done) = (false, false);
    // time_boot_ms counts from here (moves on a reboot).
    let mut boot_t = 0.0;

    loop {
        tokio::select! {
            biased;
            _ = shutdown.cancelled() => break,
            _ = tick.tick() => {
                let t = now_s();
                if let Some(at) = faults.pilot_hold_at_s.filter(|at| !pilot_done && t >= *at) {
                    warn!(at, "SITL fault: the pilot switches to position hold");
                    mode = Mode::Hold;
                    pilot_done = true;
                }
                if let Some(at) = faults.reboot_at_s.filter(|at| !reboot_done && t >= *at) {
                    warn!(at, "SITL fault: autopilot MAVLink restart");
                    seq = 0;
                    boot_t = t;
                    rates = Rates {
                        position_interval_s: 0.25,
                        attitude_interval_s: 0.25,
                        next_position: t,
                        next_attitude: t,
                        next_heartbeat: t,
                        next_ext: t,
                    };
                    reboot_done = true;
                }
                // Loss of setpoints while in the external mode: the profile's failsafe.
                let fresh = last_setpoint.filter(|(ts, _)| t - ts <= timeout);
                if mode == Mode::External && fresh.is_none() && last_setpoint.is_some() {
                    match setup.autopilot {
                        Autopilot::Px4 => {
                            warn!("SITL(PX4): offboard setpoints lost for {timeout} s, switching to Hold");
                            mode = Mode::Hold;
                        }
                        Autopilot::Ardupilot => {}
                    }
                }
                let deck_now = *deck.borrow();
                while sim_t + 1e-3 <= t {
                    let mut cmd = command_for(mode, armed, fresh.map(|f| f.1), &state, home_yaw, &setup);
                    // ArduCopter's position controller between the climb demand and the
                    // vehicle, when the scenario asks for it.
                    if let (true, ThrustCommand::ClimbRate(w)) = (setup.arducopter_climb, cmd.thrust) {
                        cmd.thrust = ThrustCommand::ClimbRate(climb_shaper.step(w, 1e-3));
                    }
                    let w = wind(&setup, &mut gust, &mut rng);
                    state.step(&setup.params, &cmd, w, &deck_now, 1e-3);
                    sim_t += 1e-3;
                }
                if state.on_surface {
                    let since = *on_surface_since.get_or_insert(t);
                    if armed && mode == Mode::Land && t - since > 1.0 {
                        info!("SITL: landed, disarming");
                        armed = false;
                    }
                } else {
                    on_surface_since = None;
                }
                truth.send_replace(Truth { t_s: t, drone: state, mode, armed });
                if let Some(to) = peer {
                    let spoofing = within(faults.spoofed_position_s, t);
                    let second = within(faults.second_vehicle_s, t);
                    for msg in telemetry(t, boot_t, &mut rates, &state, mode, armed, &setup, &mut rng) {
                        send(&socket, to, setup.system_id, &mut seq, &msg, signer.as_mut()).await;
                        if second {
                            let other = match &msg {
                                MavMessage::HEARTBEAT(h) => Some(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                                    custom_mode: Mode::Hold.custom_mode(setup.autopilot),
                                    base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                    ..*h
                                })),
                                MavMessage::LOCAL_POSITION_NED(p) => Some(MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                                    y: p.y + 10.0,
                                    vx: 0.0,
                                    vy: 0.0,
                                    vz: 0.0,
                                    ..*p
                                })),
                                MavMessage::ATTITUDE(a) => Some(MavMessage::ATTITUDE(ATTITUDE_DATA { yaw: a.yaw + 1.0, ..*a })),
                                _ => None,
                            };
                            if let Some(other) = other {
                                send(&socket, to, SECOND_VEHICLE_SYSTEM_ID, &mut second_seq, &other, None).await;
                                stats.second_vehicle_frames += 1;
                            }
                        }
                        if let (true, MavMessage::LOCAL_POSITION_NED(p)) = (spoofing, &msg) {
                            let spoof = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                                x: p.x + 3.0,
                                ..*p
                            });
                            send(&socket, to, setup.system_id, &mut seq, &spoof, None).await;
                            stats.spoofed_frames += 1;
                        }
                    }
                }
            }
            r = socket.recv_from(&mut buf) => {
                let (n, from) = r?;
                peer = Some(from);
                let mut reader = mavlink::MavlinkReader::new(&buf[..n]);
                loop {
                    let parsed = read_checked(&mut reader, signer.as_mut());
                    match parsed {
                        Ok(None) => {}
                        Ok(Some(msg)) => {
                            let reply = handle(
                                msg,
                                &setup,
                                now_s(),
                                &mut mode,
                                &mut armed,
                                &mut last_setpoint,
                                &mut rates,
                                &mut stats,
                            );
                            if let Some(reply) = reply {
                                send(&socket, from, setup.system_id, &mut seq, &reply, signer.as_mut()).await;
                            }
                        }
                        Err(mavlink::error::MessageReadError::Io(_)) => break,
                        Err(e) => {
                            stats.parse_errors += 1;
                            debug!(error = %e, "unparsable MAVLink input");
                            break;
                        }
                    }
                }
            }
        }
    }
    stats.signing = signer.map(|s| s.stats());
    Ok(stats)
}

#[allow(clippy::too_many_arguments)]
fn handle(
    msg: MavMessage,
    setup: &AutopilotSetup,
    t: f64,
    mode: &mut Mode,
    armed: &mut bool,
    last_setpoint: &mut Option<(f64, DroneCommand)>,
    rates: &mut Rates,
    stats: &mut StreamStats,
) -> Option<MavMessage> {
    match msg {
        MavMessage::STATUSTEXT(st) => {
            if stats.statustext.len() < 200 {
                stats.statustext.push(crate::mav::statustext_text(&st));
            }
            None
        }
        MavMessage::SET_ATTITUDE_TARGET(sp) => {
            if sp.target_system != setup.system_id {
                return None;
            }
            if !stats.record_setpoint(t, &sp) {
                return None;
            }
            let (roll, pitch, yaw) = euler_of(sp.q);
            let raw_thrust = setup
                .autopilot_params
                .get("GUID_OPTIONS")
                .is_some_and(|v| (*v as u32) & crate::mav::GUID_OPTIONS_RAW_THRUST != 0);
            let thrust = match setup.autopilot {
                // GUID_OPTIONS bit 3: the thrust field is thrust (hover at 0.5).
                Autopilot::Ardupilot if raw_thrust => ThrustCommand::Normalised {
                    thrust: f64::from(sp.thrust),
                    hover: 0.5,
                },
                Autopilot::Ardupilot => {
                    ThrustCommand::ClimbRate(setup.thrust.climb_rate_of(sp.thrust))
                }
                Autopilot::Px4 => ThrustCommand::Normalised {
                    thrust: f64::from(sp.thrust),
                    hover: setup.thrust.hover_thrust,
                },
            };
            *last_setpoint = Some((
                t,
                DroneCommand {
                    roll,
                    pitch,
                    yaw,
                    thrust,
                },
            ));
            None
        }
        MavMessage::PARAM_REQUEST_READ(r) => {
            if r.target_system != setup.system_id {
                return None;
            }
            let name = crate::mav::param_name(&r.param_id.to_vec());
            let index = setup.autopilot_params.keys().position(|k| *k == name)?;
            Some(MavMessage::PARAM_VALUE(
                mavlink::dialects::ardupilotmega::PARAM_VALUE_DATA {
                    param_value: setup.autopilot_params[&name],
                    param_count: setup.autopilot_params.len() as u16,
                    param_index: index as u16,
                    param_id: name.as_str().into(),
                    param_type:
                        mavlink::dialects::ardupilotmega::MavParamType::MAV_PARAM_TYPE_REAL32,
                },
            ))
        }
        MavMessage::COMMAND_LONG(c) => {
            if c.target_system != setup.system_id {
                return None;
            }
            let result = match c.command {
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                    let interval_s = f64::from(c.param2) * 1e-6;
                    let id = c.param1 as u32;
                    if interval_s > 0.0 {
                        match id {
                            32 => rates.position_interval_s = interval_s,
                            30 => rates.attitude_interval_s = interval_s,
                            _ => {}
                        }
                    }
                    MavResult::MAV_RESULT_ACCEPTED
                }
                MavCmd::MAV_CMD_DO_SET_MODE => {
                    let custom = match setup.autopilot {
                        Autopilot::Ardupilot => c.param2 as u32,
                        Autopilot::Px4 => ((c.param2 as u32) << 16) | ((c.param3 as u32) << 24),
                    };
                    let requested = Mode::of(setup.autopilot, custom);
                    // PX4 refuses OFFBOARD without a setpoint stream.
                    let streaming = last_setpoint.is_some_and(|(ts, _)| t - ts < 0.5);
                    if requested == Mode::External
                        && setup.autopilot == Autopilot::Px4
                        && !streaming
                    {
                        MavResult::MAV_RESULT_DENIED
                    } else {
                        info!(?requested, "SITL: mode change");
                        *mode = requested;
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                }
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                    *armed = c.param1 > 0.5;
                    MavResult::MAV_RESULT_ACCEPTED
                }
                MavCmd::MAV_CMD_REQUEST_MESSAGE
                    if c.param1 as u32 == crate::mav::GPS_GLOBAL_ORIGIN_ID =>
                {
                    return Some(origin_message(&setup.origin, t));
                }
                _ => MavResult::MAV_RESULT_UNSUPPORTED,
            };
            Some(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: c.command,
                result,
                ..Default::default()
            }))
        }
        _ => None,
    }
}

/// GPS_GLOBAL_ORIGIN for `origin`.
pub(crate) fn origin_message(origin: &crate::mav::GeoOrigin, t: f64) -> MavMessage {
    MavMessage::GPS_GLOBAL_ORIGIN(mavlink::dialects::ardupilotmega::GPS_GLOBAL_ORIGIN_DATA {
        latitude: origin.lat_e7,
        longitude: origin.lon_e7,
        altitude: origin.alt_mm,
        time_usec: (t * 1e6) as u64,
    })
}

/// The autopilot's own flying for each mode.
fn command_for(
    mode: Mode,
    armed: bool,
    setpoint: Option<DroneCommand>,
    s: &DroneState,
    home_yaw: f64,
    setup: &AutopilotSetup,
) -> DroneCommand {
    let g = setup.params.g;
    if !armed {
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
    let brake = |climb: f64| {
        // Brake horizontal velocity with a 1 s time constant, level otherwise.
        let a_n = -s.vel.x;
        let a_e = -s.vel.y;
        let (sy, cy) = home_yaw.sin_cos();
        let fwd = cy * a_n + sy * a_e;
        let right = -sy * a_n + cy * a_e;
        DroneCommand {
            roll: (right / g).atan().clamp(-0.3, 0.3),
            pitch: (-fwd / g).atan().clamp(-0.3, 0.3),
            yaw: home_yaw,
            thrust: ThrustCommand::ClimbRate(climb),
        }
    };
    match (mode, setpoint) {
        (Mode::External, Some(c)) => c,
        // ArduPilot GUIDED_NOGPS after GUID_TIMEOUT: level, hold altitude.
        (Mode::External, None) => DroneCommand {
            roll: 0.0,
            pitch: 0.0,
            yaw: s.angles.z,
            thrust: ThrustCommand::ClimbRate(0.0),
        },
        (Mode::Land, _) => brake(-0.5),
        _ => brake(0.0),
    }
}

fn wind(setup: &AutopilotSetup, gust: &mut Vector3<f64>, rng: &mut ChaCha8Rng) -> Vector3<f64> {
    if setup.gust_std_mps > 0.0 {
        // First-order Gauss–Markov gusts, 2 s correlation, at the 1 ms physics step.
        let (tau, dt): (f64, f64) = (2.0, 1e-3);
        let k = (2.0 * dt / tau).sqrt() * setup.gust_std_mps;
        for i in 0..2 {
            gust[i] += -gust[i] * dt / tau + k * crate::sim::gaussian(rng);
        }
    }
    setup.wind_ned + *gust
}

#[allow(clippy::too_many_arguments)]
fn telemetry(
    t: f64,
    boot_t: f64,
    r: &mut Rates,
    s: &DroneState,
    mode: Mode,
    armed: bool,
    setup: &AutopilotSetup,
    rng: &mut ChaCha8Rng,
) -> Vec<MavMessage> {
    let mut out = Vec::new();
    let ms = ((t - boot_t).max(0.0) * 1e3) as u32;
    let f = &setup.faults;
    let stalled = within(f.telemetry_stall_s, t);
    let nan = within(f.nan_telemetry_s, t);
    let absurd = within(f.absurd_telemetry_s, t);
    let min_interval = f.telemetry_rate_hz.map_or(0.0, |hz| 1.0 / hz);
    if t >= r.next_heartbeat {
        r.next_heartbeat = t + 1.0;
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        out.push(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: mode.custom_mode(setup.autopilot),
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: match setup.autopilot {
                Autopilot::Ardupilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                Autopilot::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
            },
            base_mode: base,
            system_status: if armed {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        }));
    }
    if t >= r.next_ext {
        r.next_ext = t + 1.0;
        out.push(MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
            vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
            landed_state: if s.on_surface {
                MavLandedState::MAV_LANDED_STATE_ON_GROUND
            } else {
                MavLandedState::MAV_LANDED_STATE_IN_AIR
            },
        }));
    }
    if t >= r.next_position && !stalled {
        r.next_position = (r.next_position + r.position_interval_s.max(min_interval)).max(t);
        let pn = |rng: &mut ChaCha8Rng| setup.position_noise_m * crate::sim::gaussian(rng);
        let vn = |rng: &mut ChaCha8Rng| setup.velocity_noise_mps * crate::sim::gaussian(rng);
        out.push(MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: ms,
            x: if nan {
                f32::NAN
            } else if absurd {
                (s.pos.x + 10_000.0) as f32
            } else {
                (s.pos.x + pn(rng)) as f32
            },
            y: (s.pos.y + pn(rng)) as f32,
            z: (s.pos.z + pn(rng)) as f32,
            vx: (s.vel.x + vn(rng)) as f32,
            vy: (s.vel.y + vn(rng)) as f32,
            vz: (s.vel.z + vn(rng)) as f32,
        }));
    }
    if t >= r.next_attitude && !stalled {
        r.next_attitude = (r.next_attitude + r.attitude_interval_s.max(min_interval)).max(t);
        out.push(MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: ms,
            roll: if nan { f32::NAN } else { s.angles.x as f32 },
            pitch: s.angles.y as f32,
            yaw: s.angles.z as f32,
            rollspeed: s.rates.x as f32,
            pitchspeed: s.rates.y as f32,
            yawspeed: s.rates.z as f32,
        }));
    }
    out
}

/// Reads the next MAVLink 2 frame of a datagram and parses it, unless `signer` refuses it
/// (`Ok(None)`, logged): how the simulated autopilots take their input.
pub(crate) fn read_checked(
    reader: &mut mavlink::MavlinkReader<&[u8]>,
    signer: Option<&mut crate::signing::Signer>,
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

/// Sends `msg` from the autopilot component of `system_id` to `to`, signed by `signer`
/// if given.
pub(crate) async fn send(
    socket: &UdpSocket,
    to: SocketAddr,
    system_id: u8,
    seq: &mut u8,
    msg: &MavMessage,
    signer: Option<&mut crate::signing::Signer>,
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
