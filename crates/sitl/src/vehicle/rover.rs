//! A simulated boat autopilot (ArduRover) on a real UDP socket, for `usv --mavlink`.
//!
//! Toward the boat daemon it behaves like ArduRover does: HEARTBEAT (MAV_TYPE_SURFACE_BOAT,
//! mode, armed flag), LOCAL_POSITION_NED at the rate MAV_CMD_SET_MESSAGE_INTERVAL asks,
//! GPS_GLOBAL_ORIGIN on MAV_CMD_REQUEST_MESSAGE, mode changes (GUIDED 15, HOLD 4), arming,
//! and SET_POSITION_TARGET_LOCAL_NED velocity targets in GUIDED. A target that does not mask
//! out acceleration, or is not in MAV_FRAME_LOCAL_NED, is refused (counted), as Rover does;
//! with no target for 3 s in GUIDED the boat stops (Rover's guided timeout). With
//! [`RoverSetup::signing`] it signs what it sends and refuses frames that are unsigned,
//! wrongly signed or replayed, as Rover does with a signing key installed.
//!
//! Physics: [`HullState`] (heading dynamics, thrust along the heading) driven by a velocity
//! loop `a = (v_target − v)/τ` limited to the hull's acceleration. The hull lives in the
//! rover's own local frame, whose origin may differ from the drone autopilot's; the deck
//! published for the drone's simulator is in the drone autopilot's frame.

use std::net::SocketAddr;
use std::time::Duration;

use mavlink::MessageData;
use mavlink::dialects::ardupilotmega::{
    COMMAND_ACK_DATA, COMMAND_LONG_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA, MavAutopilot,
    MavCmd, MavFrame, MavMessage, MavModeFlag, MavResult, MavState, MavType,
    PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use nalgebra::Vector3;
use serde::Serialize;
use tokio::net::UdpSocket;
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;
use tracing::{debug, info};

use super::autopilot::{origin_message, read_checked, send};
use super::plant::{HullParams, HullState, Surface};
use crate::scenario::{SITL_ORIGIN, Scenario};
use rendezvous_core::config::Config;
use rendezvous_core::mavlink::{GeoOrigin, enu_to_ned, yaw_ned_enu};

/// ArduRover's GUIDED and HOLD as the firmware numbers them (`Rover/mode.h`): the simulated
/// rover's own numbers, not the daemon's table.
const ROVER_GUIDED: u32 = 15;
const ROVER_HOLD: u32 = 4;

/// ArduRover's guided-mode command timeout [s].
pub const GUIDED_TIMEOUT_S: f64 = 3.0;

/// How the simulated boat autopilot is set up.
#[derive(Clone, Debug)]
pub struct RoverSetup {
    pub system_id: u8,
    pub hull: HullParams,
    /// Start state in the rover's local NED frame.
    pub start: HullState,
    pub armed: bool,
    /// The rover's frame origin, and where it lies in the drone autopilot's frame (NED [m]).
    pub origin: GeoOrigin,
    pub origin_in_drone_ned: Vector3<f64>,
    pub deck_height_m: f64,
    pub deck_radius_m: f64,
    /// Velocity-loop time constant [s].
    pub velocity_tau_s: f64,
    /// Fault injection: the pilot switches to HOLD this long [s] after GUIDED was entered.
    pub pilot_hold_after_s: Option<f64>,
    /// MAVLink 2 signing of the boat autopilot link; `None`: unsigned.
    pub signing: Option<rendezvous_core::mavlink::signing::LinkSigning>,
}

impl RoverSetup {
    /// The simulated boat autopilot for a scenario with `boat.autopilot`: it starts where the
    /// scenario puts the boat (shared frame), in its own frame whose origin is
    /// `boat.origin_offset_m` from the drone autopilot's.
    pub fn for_scenario(config: &Config, scenario: &Scenario) -> Self {
        let [oe, on] = scenario.boat.origin_offset_m;
        let local = enu_to_ned([
            scenario.boat.position_m[0] - oe,
            scenario.boat.position_m[1] - on,
            0.0,
        ]);
        let vel = enu_to_ned([
            scenario.boat.velocity_mps[0],
            scenario.boat.velocity_mps[1],
            0.0,
        ]);
        Self {
            system_id: 2,
            hull: HullParams::new(config),
            start: HullState {
                pos: Vector3::from(local),
                vel: Vector3::from(vel),
                heading: yaw_ned_enu(scenario.boat.heading_deg.to_radians()),
                heading_rate: 0.0,
            },
            armed: false,
            origin: SITL_ORIGIN.offset_by([oe, on, 0.0]),
            origin_in_drone_ned: Vector3::from(enu_to_ned([oe, on, 0.0])),
            deck_height_m: scenario.deck_height_m,
            deck_radius_m: scenario.deck_radius_m,
            velocity_tau_s: config.boat_autopilot.velocity_tau_s,
            pilot_hold_after_s: scenario.boat.pilot_hold_after_s,
            signing: None,
        }
    }
}

/// What the boat autopilot saw of its velocity targets.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct RoverStats {
    /// Targets taken (in GUIDED).
    pub targets: u64,
    /// Well-formed targets that came outside GUIDED, ignored as Rover does (the boat daemon's
    /// stop targets after HOLD was entered, before its HEARTBEAT showed it).
    pub targets_outside_guided: u64,
    /// Targets refused: acceleration not masked, wrong frame, non-finite.
    pub refused_targets: u64,
    /// Largest gap between accepted targets while in GUIDED [ms].
    pub max_target_gap_ms: f64,
    pub parse_errors: u64,
    /// With signing: what the rover signed, accepted and refused.
    pub signing: Option<rendezvous_core::mavlink::signing::SigningStats>,
    /// Every mode change, by request or the pilot's (`t_s` since start, `unix_s` on the
    /// machine's clock, so that another process can time it), and the mode at the end.
    pub mode_changes: Vec<RoverModeChange>,
    pub final_mode: String,
}

/// One mode change of the simulated boat autopilot.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct RoverModeChange {
    pub t_s: f64,
    pub unix_s: f64,
    pub mode: String,
}

/// ArduRover's name of a mode number (the ones this autopilot knows).
pub fn rover_mode_name(mode: u32) -> String {
    match mode {
        0 => "MANUAL".into(),
        ROVER_HOLD => "HOLD".into(),
        ROVER_GUIDED => "GUIDED".into(),
        m => format!("MODE_{m}"),
    }
}

fn record_mode(stats: &mut RoverStats, t_s: f64, mode: u32) {
    stats.mode_changes.push(RoverModeChange {
        t_s,
        unix_s: rendezvous_daemon::logs::tlog::unix_now_us() as f64 * 1e-6,
        mode: rover_mode_name(mode),
    });
}

/// Runs the boat autopilot until `shutdown`, publishing the deck on `deck`.
pub async fn run(
    socket: UdpSocket,
    setup: RoverSetup,
    deck: watch::Sender<Surface>,
    shutdown: CancellationToken,
) -> std::io::Result<RoverStats> {
    let start = tokio::time::Instant::now();
    let now_s = || start.elapsed().as_secs_f64();
    let mut rover = Rover::new(&setup);
    let mut peer: Option<SocketAddr> = None;
    let mut seq = 0u8;
    let mut signer = setup
        .signing
        .as_ref()
        .map(super::signing::ClockedSigner::new);
    let mut buf = vec![0u8; 2048];
    let mut tick = tokio::time::interval(Duration::from_millis(2));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let publish = |hull: &HullState| {
        let p = hull.pos + setup.origin_in_drone_ned;
        deck.send_replace(Surface {
            deck_ned: Vector3::new(p.x, p.y, -setup.deck_height_m),
            deck_vel: hull.vel,
            radius_m: setup.deck_radius_m,
        });
    };
    publish(&rover.hull);
    loop {
        tokio::select! {
            biased;
            _ = shutdown.cancelled() => break,
            _ = tick.tick() => {
                let t = now_s();
                rover.advance(t);
                publish(&rover.hull);
                let Some(to) = peer else { continue };
                for m in rover.telemetry(t) {
                    send(&socket, to, setup.system_id, &mut seq, &m, signer.as_mut()).await;
                }
            }
            r = socket.recv_from(&mut buf) => {
                let (n, from) = r?;
                peer = Some(from);
                let mut reader = mavlink::MavlinkReader::new(&buf[..n]);
                loop {
                    let msg = match read_checked(&mut reader, signer.as_mut()) {
                        Ok(Some(m)) => m,
                        Ok(None) => continue,
                        Err(mavlink::error::MessageReadError::Io(_)) => break,
                        Err(e) => {
                            rover.stats.parse_errors += 1;
                            debug!(error = %e, "SITL rover: unparsable MAVLink input");
                            break;
                        }
                    };
                    for reply in rover.take(now_s(), msg) {
                        send(&socket, from, setup.system_id, &mut seq, &reply, signer.as_mut()).await;
                    }
                }
            }
        }
    }
    let mut stats = rover.stats;
    stats.signing = signer.map(|s| s.stats());
    stats.final_mode = rover_mode_name(rover.mode);
    Ok(stats)
}

/// The simulated boat autopilot's state: its hull, mode, arming and velocity target.
struct Rover<'a> {
    setup: &'a RoverSetup,
    hull: HullState,
    mode: u32,
    armed: bool,
    /// The last velocity target taken, and when [s].
    target: Option<(f64, [f64; 2])>,
    stats: RoverStats,
    position_interval_s: f64,
    next_position_s: f64,
    next_heartbeat_s: f64,
    /// The hull's own time [s], in 1 ms steps.
    sim_t: f64,
    guided_since: Option<f64>,
}

impl<'a> Rover<'a> {
    fn new(setup: &'a RoverSetup) -> Self {
        Self {
            setup,
            hull: setup.start,
            mode: ROVER_HOLD,
            armed: setup.armed,
            target: None,
            stats: RoverStats::default(),
            position_interval_s: 0.25,
            next_position_s: 0.0,
            next_heartbeat_s: 0.0,
            sim_t: 0.0,
            guided_since: None,
        }
    }

    /// The hull up to `t`, under the velocity target (while GUIDED, armed and the target
    /// fresh) through Rover's velocity loop; the scenario's pilot taking HOLD.
    fn advance(&mut self, t: f64) {
        let setup = self.setup;
        if self.mode == ROVER_GUIDED {
            let since = *self.guided_since.get_or_insert(t);
            if setup
                .pilot_hold_after_s
                .is_some_and(|after| t - since >= after)
            {
                info!("SITL rover: the pilot switches to HOLD");
                self.mode = ROVER_HOLD;
                record_mode(&mut self.stats, t, self.mode);
            }
        }
        let (armed, mode) = (self.armed, self.mode);
        let velocity = self
            .target
            .filter(|(at, _)| armed && mode == ROVER_GUIDED && t - at <= GUIDED_TIMEOUT_S)
            .map_or([0.0, 0.0], |(_, v)| v);
        while self.sim_t + 1e-3 <= t {
            let vel = self.hull.vel;
            let mut a = [
                (velocity[0] - vel.x) / setup.velocity_tau_s,
                (velocity[1] - vel.y) / setup.velocity_tau_s,
            ];
            let norm = a[0].hypot(a[1]);
            if norm > setup.hull.max_accel {
                a = a.map(|x| x * setup.hull.max_accel / norm);
            }
            if !armed {
                a = [0.0, 0.0];
            }
            self.hull.step(&setup.hull, a, 1e-3);
            self.sim_t += 1e-3;
        }
    }

    /// The HEARTBEAT (1 Hz) and LOCAL_POSITION_NED (at the requested interval) due at `t`.
    fn telemetry(&mut self, t: f64) -> Vec<MavMessage> {
        let mut out = Vec::new();
        if t >= self.next_heartbeat_s {
            self.next_heartbeat_s = t + 1.0;
            let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
            if self.armed {
                base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
            }
            out.push(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: self.mode,
                mavtype: MavType::MAV_TYPE_SURFACE_BOAT,
                autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                base_mode: base,
                system_status: if self.armed {
                    MavState::MAV_STATE_ACTIVE
                } else {
                    MavState::MAV_STATE_STANDBY
                },
                mavlink_version: 3,
            }));
        }
        if t >= self.next_position_s {
            self.next_position_s = (self.next_position_s + self.position_interval_s).max(t);
            let hull = &self.hull;
            out.push(MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: (t * 1e3) as u32,
                x: hull.pos.x as f32,
                y: hull.pos.y as f32,
                z: 0.0,
                vx: hull.vel.x as f32,
                vy: hull.vel.y as f32,
                vz: 0.0,
            }));
        }
        out
    }

    /// One frame from the boat daemon at `t`: what the rover answers, in order.
    fn take(&mut self, t: f64, msg: MavMessage) -> Vec<MavMessage> {
        let system_id = self.setup.system_id;
        match msg {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(p) if p.target_system == system_id => {
                self.take_target(t, &p);
                Vec::new()
            }
            MavMessage::COMMAND_LONG(c) if c.target_system == system_id => {
                let mut out = Vec::new();
                let result = self.command(t, &c, &mut out);
                out.push(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: c.command,
                    result,
                    ..Default::default()
                }));
                out
            }
            _ => Vec::new(),
        }
    }

    /// A velocity target: taken in GUIDED when Rover would take it (acceleration masked,
    /// the local NED frame, finite), counted otherwise.
    fn take_target(&mut self, t: f64, p: &SET_POSITION_TARGET_LOCAL_NED_DATA) {
        let accel_masked = p.type_mask.contains(
            PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE,
        );
        let ok = accel_masked
            && p.coordinate_frame == MavFrame::MAV_FRAME_LOCAL_NED
            && p.vx.is_finite()
            && p.vy.is_finite();
        if ok && self.mode == ROVER_GUIDED {
            if let Some((last, _)) = self.target {
                self.stats.max_target_gap_ms = self.stats.max_target_gap_ms.max((t - last) * 1e3);
            }
            self.stats.targets += 1;
            self.target = Some((t, [f64::from(p.vx), f64::from(p.vy)]));
        } else if !ok {
            self.stats.refused_targets += 1;
        } else {
            self.stats.targets_outside_guided += 1;
        }
    }

    /// A COMMAND_LONG's result; what it sends besides the ACK goes into `out` first.
    fn command(&mut self, t: f64, c: &COMMAND_LONG_DATA, out: &mut Vec<MavMessage>) -> MavResult {
        match c.command {
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                if c.param1 as u32 == LOCAL_POSITION_NED_DATA::ID && c.param2 > 0.0 {
                    self.position_interval_s = f64::from(c.param2) * 1e-6;
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let m = c.param2 as u32;
                if self.guided_since.is_some() && self.setup.pilot_hold_after_s.is_some() {
                    // The pilot has (or will have) the boat: requests are refused.
                    if m == self.mode {
                        MavResult::MAV_RESULT_ACCEPTED
                    } else {
                        MavResult::MAV_RESULT_DENIED
                    }
                } else {
                    if m != self.mode {
                        info!(mode = m, "SITL rover: mode change");
                        record_mode(&mut self.stats, t, m);
                    }
                    self.mode = m;
                    MavResult::MAV_RESULT_ACCEPTED
                }
            }
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                self.armed = c.param1 > 0.5;
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE
                if c.param1 as u32 == rendezvous_core::mavlink::GPS_GLOBAL_ORIGIN_ID =>
            {
                out.push(origin_message(&self.setup.origin, t));
                MavResult::MAV_RESULT_ACCEPTED
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }
}
