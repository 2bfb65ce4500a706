//! The MAVLink edge: frame conversion (NED/FRD ↔ ENU/FLU, the only place it happens),
//! telemetry → measurement, attitude command → SET_ATTITUDE_TARGET per autopilot profile,
//! and the modes and commands each profile understands.
//!
//! Pure: builds and reads `mavlink` message values, never a connection.

use mavlink::dialects::ardupilotmega::{
    ATTITUDE_DATA, AttitudeTargetTypemask, COMMAND_LONG_DATA, HEARTBEAT_DATA,
    LOCAL_POSITION_NED_DATA, MavAutopilot, MavCmd, MavFrame, MavMessage, MavModeFlag, MavState,
    MavType, PositionTargetTypemask, SET_ATTITUDE_TARGET_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use nalgebra::UnitQuaternion;
use serde::{Deserialize, Serialize};

use crate::attitude::AttitudeCommand;
use crate::control::uav::UavMeasurement;
use crate::plan::{PlanarState, VerticalState};

/// Our component id: MAV_COMP_ID_ONBOARD_COMPUTER.
pub const ONBOARD_COMPUTER_COMPONENT: u8 = 191;
/// The autopilot's component id: MAV_COMP_ID_AUTOPILOT1.
pub const AUTOPILOT_COMPONENT: u8 = 1;

/// Which autopilot the daemon talks to; decides thrust semantics and mode numbers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Autopilot {
    /// ArduCopter: GUIDED_NOGPS, thrust read as a climb rate around 0.5.
    Ardupilot,
    /// PX4: OFFBOARD, thrust read as normalised collective thrust.
    Px4,
}

impl std::str::FromStr for Autopilot {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "ardupilot" => Ok(Self::Ardupilot),
            "px4" => Ok(Self::Px4),
            other => Err(format!(
                "unknown autopilot `{other}` (expected px4 or ardupilot)"
            )),
        }
    }
}

/// Profile constants the thrust mapping needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ThrustProfile {
    pub autopilot: Autopilot,
    /// ArduPilot WPNAV_SPEED_UP and WPNAV_SPEED_DN [m/s]: thrust 1 and 0 mean these climb rates.
    pub speed_up_mps: f64,
    pub speed_dn_mps: f64,
    /// PX4 MPC_THR_HOVER: normalised thrust that holds altitude level.
    pub hover_thrust: f64,
    pub g: f64,
}

impl ThrustProfile {
    /// Defaults of each autopilot (ArduCopter 2.5 / 1.5 m/s; PX4 hover thrust 0.5).
    pub fn new(autopilot: Autopilot, g: f64) -> Self {
        Self {
            autopilot,
            speed_up_mps: 2.5,
            speed_dn_mps: 1.5,
            hover_thrust: 0.5,
            g,
        }
    }

    /// The SET_ATTITUDE_TARGET thrust field for a command.
    pub fn thrust(&self, c: &AttitudeCommand) -> f32 {
        let t = match self.autopilot {
            Autopilot::Ardupilot => {
                let w = c.climb_rate_mps;
                let scale = if w >= 0.0 {
                    self.speed_up_mps
                } else {
                    self.speed_dn_mps
                };
                0.5 + 0.5 * w / scale
            }
            Autopilot::Px4 => {
                let tilt = (c.roll_rad.cos() * c.pitch_rad.cos()).max(0.5);
                self.hover_thrust * c.specific_thrust_mps2 / (self.g * tilt)
            }
        };
        if t.is_finite() {
            t.clamp(0.0, 1.0) as f32
        } else {
            0.5
        }
    }

    /// The climb rate [m/s] an ArduPilot-profile thrust value asks for (SITL side).
    pub fn climb_rate_of(&self, thrust: f32) -> f64 {
        let t = f64::from(thrust).clamp(0.0, 1.0);
        if t >= 0.5 {
            (t - 0.5) * 2.0 * self.speed_up_mps
        } else {
            (t - 0.5) * 2.0 * self.speed_dn_mps
        }
    }
}

/// NED vector → ENU.
pub fn ned_to_enu(v: [f64; 3]) -> [f64; 3] {
    [v[1], v[0], -v[2]]
}

/// ENU vector → NED (the same swap; it is its own inverse).
pub fn enu_to_ned(v: [f64; 3]) -> [f64; 3] {
    [v[1], v[0], -v[2]]
}

/// NED yaw (from north, clockwise) ↔ ENU yaw (from east, counter-clockwise), in (−π, π].
pub fn yaw_ned_enu(yaw: f64) -> f64 {
    wrap_pi(std::f64::consts::FRAC_PI_2 - yaw)
}

fn wrap_pi(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let r = a.rem_euclid(t);
    if r > std::f64::consts::PI { r - t } else { r }
}

/// Unit quaternion `[w, x, y, z]` rotating body FRD into local NED, from aerospace angles.
pub fn quaternion_ned_frd(roll: f64, pitch: f64, yaw_ned: f64) -> [f32; 4] {
    let q = UnitQuaternion::from_euler_angles(roll, pitch, yaw_ned);
    [q.w as f32, q.i as f32, q.j as f32, q.k as f32]
}

/// Aerospace angles (roll, pitch, yaw NED) of a `[w, x, y, z]` quaternion.
pub fn euler_of(q: [f32; 4]) -> (f64, f64, f64) {
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        f64::from(q[0]),
        f64::from(q[1]),
        f64::from(q[2]),
        f64::from(q[3]),
    ));
    q.euler_angles()
}

/// Where the drone's local NED origin sits in the shared frame, and the deck's height.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Frames {
    /// The autopilot's EKF origin in the shared ENU frame [m].
    pub origin_enu_m: [f64; 3],
    /// Deck height above the shared frame's zero [m].
    pub deck_height_m: f64,
}

/// Telemetry → the controller's measurement (ENU, height above the deck). Both messages are
/// needed: without ATTITUDE the heading is unknown (not 0), and the measurement is none.
pub fn measurement(
    pos: &LOCAL_POSITION_NED_DATA,
    att: &ATTITUDE_DATA,
    frames: &Frames,
) -> Option<UavMeasurement> {
    let p = ned_to_enu([pos.x.into(), pos.y.into(), pos.z.into()]);
    let v = ned_to_enu([pos.vx.into(), pos.vy.into(), pos.vz.into()]);
    let heading = yaw_ned_enu(att.yaw.into());
    let m = UavMeasurement {
        planar: PlanarState::new(
            p[0] + frames.origin_enu_m[0],
            p[1] + frames.origin_enu_m[1],
            v[0],
            v[1],
        ),
        vertical: VerticalState {
            h: p[2] + frames.origin_enu_m[2] - frames.deck_height_m,
            w: v[2],
        },
        heading_enu_rad: heading,
    };
    (m.planar.is_finite() && m.vertical.is_finite() && heading.is_finite()).then_some(m)
}

/// SET_ATTITUDE_TARGET for a command: body rates ignored, attitude and thrust used.
pub fn attitude_target(
    c: &AttitudeCommand,
    profile: &ThrustProfile,
    target_system: u8,
    time_boot_ms: u32,
) -> MavMessage {
    let yaw_ned = yaw_ned_enu(c.heading_enu_rad);
    MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        time_boot_ms,
        q: quaternion_ned_frd(c.roll_rad, c.pitch_rad, yaw_ned),
        body_roll_rate: 0.0,
        body_pitch_rate: 0.0,
        body_yaw_rate: 0.0,
        thrust: profile.thrust(c),
        target_system,
        target_component: AUTOPILOT_COMPONENT,
        type_mask: setpoint_type_mask(),
        thrust_body: [0.0; 3],
    })
}

/// The type_mask we send: ignore the three body rates.
pub fn setpoint_type_mask() -> AttitudeTargetTypemask {
    AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
        | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
        | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
}

/// Our 1 Hz heartbeat: an onboard controller, not an autopilot.
pub fn onboard_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// MAV_CMD_SET_MESSAGE_INTERVAL for `message_id` at `rate_hz`.
pub fn set_message_interval(target_system: u8, message_id: u32, rate_hz: f64) -> MavMessage {
    command(
        target_system,
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [
            message_id as f32,
            (1e6 / rate_hz) as f32,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        ],
    )
}

/// A COMMAND_LONG to the autopilot.
pub fn command(target_system: u8, cmd: MavCmd, p: [f32; 7]) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command: cmd,
        target_system,
        target_component: AUTOPILOT_COMPONENT,
        confirmation: 0,
    })
}

/// Flight modes the daemon asks for or recognises, per profile.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// The external-attitude mode: ArduCopter GUIDED_NOGPS (20), PX4 OFFBOARD.
    External,
    /// The autopilot's own landing: ArduCopter LAND (9), PX4 AUTO.LAND.
    Land,
    /// Position hold: ArduCopter LOITER (5), PX4 AUTO.LOITER.
    Hold,
    /// Anything else (the pilot's choice).
    Other(u32),
}

const PX4_MAIN_OFFBOARD: u32 = 6;
const PX4_MAIN_AUTO: u32 = 4;
const PX4_SUB_AUTO_LOITER: u32 = 3;
const PX4_SUB_AUTO_LAND: u32 = 6;

impl Mode {
    /// The HEARTBEAT custom_mode of this mode.
    pub fn custom_mode(self, a: Autopilot) -> u32 {
        match (a, self) {
            (Autopilot::Ardupilot, Mode::External) => 20,
            (Autopilot::Ardupilot, Mode::Land) => 9,
            (Autopilot::Ardupilot, Mode::Hold) => 5,
            (Autopilot::Px4, Mode::External) => PX4_MAIN_OFFBOARD << 16,
            (Autopilot::Px4, Mode::Land) => (PX4_MAIN_AUTO << 16) | (PX4_SUB_AUTO_LAND << 24),
            (Autopilot::Px4, Mode::Hold) => (PX4_MAIN_AUTO << 16) | (PX4_SUB_AUTO_LOITER << 24),
            (_, Mode::Other(m)) => m,
        }
    }

    /// Recognises a HEARTBEAT custom_mode.
    pub fn of(a: Autopilot, custom_mode: u32) -> Mode {
        [Mode::External, Mode::Land, Mode::Hold]
            .into_iter()
            .find(|m| m.custom_mode(a) == custom_mode)
            .unwrap_or(Mode::Other(custom_mode))
    }

    /// MAV_CMD_DO_SET_MODE asking for this mode.
    pub fn request(self, a: Autopilot, target_system: u8) -> MavMessage {
        let custom = self.custom_mode(a);
        let (p2, p3) = match a {
            Autopilot::Ardupilot => (custom as f32, 0.0),
            Autopilot::Px4 => (
                ((custom >> 16) & 0xff) as f32,
                ((custom >> 24) & 0xff) as f32,
            ),
        };
        command(
            target_system,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [
                MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
                p2,
                p3,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
        )
    }
}

/// ArduRover GUIDED (custom_mode 15): the mode that takes SET_POSITION_TARGET_LOCAL_NED.
pub const ROVER_GUIDED: u32 = 15;
/// ArduRover HOLD (custom_mode 4): stop and hold.
pub const ROVER_HOLD: u32 = 4;

/// MAV_CMD_DO_SET_MODE asking an ArduPilot vehicle for `custom_mode`.
pub fn ardupilot_mode_request(target_system: u8, custom_mode: u32) -> MavMessage {
    command(
        target_system,
        MavCmd::MAV_CMD_DO_SET_MODE,
        [
            MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
            custom_mode as f32,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        ],
    )
}

/// MAV_CMD_REQUEST_MESSAGE: ask for one `message_id` now.
pub fn request_message(target_system: u8, message_id: u32) -> MavMessage {
    command(
        target_system,
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [message_id as f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

/// GPS_GLOBAL_ORIGIN's message id.
pub const GPS_GLOBAL_ORIGIN_ID: u32 = 49;
/// EXTENDED_SYS_STATE (the landed state).
pub const EXTENDED_SYS_STATE_ID: u32 = 245;

/// The type_mask of a velocity-only SET_POSITION_TARGET_LOCAL_NED: position, acceleration
/// (ArduRover refuses a target that sets it), yaw and yaw rate ignored.
pub fn velocity_type_mask() -> PositionTargetTypemask {
    PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
}

/// A horizontal velocity setpoint [m/s, ENU] for a boat autopilot in GUIDED, in its local
/// NED frame (vertical velocity 0).
pub fn velocity_target(velocity_enu: [f64; 2], target_system: u8, time_boot_ms: u32) -> MavMessage {
    let v = enu_to_ned([velocity_enu[0], velocity_enu[1], 0.0]);
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms,
        target_system,
        target_component: AUTOPILOT_COMPONENT,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        type_mask: velocity_type_mask(),
        vx: v[0] as f32,
        vy: v[1] as f32,
        vz: 0.0,
        ..Default::default()
    })
}

/// A vehicle's local-frame origin (its EKF origin, GPS_GLOBAL_ORIGIN).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GeoOrigin {
    /// Latitude and longitude [degE7], altitude [mm], as in GPS_GLOBAL_ORIGIN.
    pub lat_e7: i32,
    pub lon_e7: i32,
    pub alt_mm: i32,
}

/// Mean Earth radius [m] (the local tangent plane approximation needs no more).
const EARTH_RADIUS_M: f64 = 6_371_000.0;

impl GeoOrigin {
    /// Where `other` lies from `self`: ENU [m] on the tangent plane at `self` (equirectangular;
    /// under 1 cm error per km of separation at mid latitudes).
    pub fn enu_of(&self, other: &GeoOrigin) -> [f64; 3] {
        let lat0 = f64::from(self.lat_e7) * 1e-7;
        let dlat = f64::from(other.lat_e7 - self.lat_e7) * 1e-7;
        let mut dlon = f64::from(other.lon_e7) * 1e-7 - f64::from(self.lon_e7) * 1e-7;
        if dlon > 180.0 {
            dlon -= 360.0;
        } else if dlon < -180.0 {
            dlon += 360.0;
        }
        let mid = (lat0 + 0.5 * dlat).to_radians();
        [
            dlon.to_radians() * EARTH_RADIUS_M * mid.cos(),
            dlat.to_radians() * EARTH_RADIUS_M,
            f64::from(other.alt_mm - self.alt_mm) * 1e-3,
        ]
    }

    /// The origin `enu` metres from `self` (inverse of [`Self::enu_of`]).
    pub fn offset_by(&self, enu: [f64; 3]) -> GeoOrigin {
        let lat0 = f64::from(self.lat_e7) * 1e-7;
        let dlat = (enu[1] / EARTH_RADIUS_M).to_degrees();
        let mid = (lat0 + 0.5 * dlat).to_radians();
        let dlon = (enu[0] / (EARTH_RADIUS_M * mid.cos())).to_degrees();
        GeoOrigin {
            lat_e7: self.lat_e7 + (dlat * 1e7).round() as i32,
            lon_e7: self.lon_e7 + (dlon * 1e7).round() as i32,
            alt_mm: self.alt_mm + (enu[2] * 1e3).round() as i32,
        }
    }

    /// Whether this is a plausible position on Earth.
    pub fn is_valid(&self) -> bool {
        self.lat_e7.abs() <= 900_000_000 && self.lon_e7.abs() <= 1_800_000_000
    }
}

/// A STATUSTEXT's text as a string (NUL padding dropped).
pub fn statustext_text(s: &mavlink::dialects::ardupilotmega::STATUSTEXT_DATA) -> String {
    String::from_utf8_lossy(&s.text.to_vec())
        .trim_end_matches('\0')
        .to_string()
}

/// STATUSTEXT: one chunk (id 0), `text` at most 50 bytes (see `mission::status::framed`).
pub fn statustext(
    severity: mavlink::dialects::ardupilotmega::MavSeverity,
    text: &str,
) -> MavMessage {
    MavMessage::STATUSTEXT(mavlink::dialects::ardupilotmega::STATUSTEXT_DATA {
        severity,
        text: text.into(),
        id: 0,
        chunk_seq: 0,
    })
}

/// MAV_CMD_COMPONENT_ARM_DISARM.
pub fn arm(target_system: u8, arm: bool) -> MavMessage {
    command(
        target_system,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [if arm { 1.0 } else { 0.0 }, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

/// The autopilot parameters the thrust mapping and the failsafes depend on, per profile:
/// read at start (PARAM_REQUEST_READ), used, logged, and checked before taking control.
pub fn required_params(a: Autopilot) -> &'static [&'static str] {
    match a {
        Autopilot::Ardupilot => &[
            "WPNAV_SPEED_UP",
            "WPNAV_SPEED_DN",
            "WPNAV_ACCEL_Z",
            "PSC_JERK_Z",
            "GUID_OPTIONS",
            "GUID_TIMEOUT",
        ],
        Autopilot::Px4 => &["MPC_THR_HOVER", "COM_OF_LOSS_T"],
    }
}

/// PARAM_REQUEST_READ of `name` from the autopilot.
pub fn param_request_read(target_system: u8, name: &str) -> MavMessage {
    MavMessage::PARAM_REQUEST_READ(mavlink::dialects::ardupilotmega::PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system,
        target_component: AUTOPILOT_COMPONENT,
        param_id: name.into(),
    })
}

/// A parameter name as MAVLink carries it (NUL-padded, at most 16 bytes).
pub fn param_name(id: &[u8]) -> String {
    let end = id.iter().position(|b| *b == 0).unwrap_or(id.len());
    String::from_utf8_lossy(&id[..end]).into_owned()
}

/// What the daemon read of the autopilot's parameters.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct AutopilotParams {
    pub values: std::collections::BTreeMap<String, f32>,
}

impl AutopilotParams {
    /// The required parameters of `a` not read yet.
    pub fn missing(&self, a: Autopilot) -> Vec<&'static str> {
        required_params(a)
            .iter()
            .copied()
            .filter(|n| !self.values.contains_key(*n))
            .collect()
    }

    /// Records a PARAM_VALUE (only finite values; any name).
    pub fn record(&mut self, name: String, value: f32) {
        if value.is_finite() {
            self.values.insert(name, value);
        }
    }

    /// `profile` with what was read in place of the defaults (ArduPilot's speeds are in
    /// cm/s; values that cannot be right — zero, negative — are left at the default).
    pub fn apply(&self, profile: &mut ThrustProfile) {
        let get = |n: &str| self.values.get(n).map(|v| f64::from(*v));
        match profile.autopilot {
            Autopilot::Ardupilot => {
                if let Some(v) = get("WPNAV_SPEED_UP").filter(|v| *v > 0.0) {
                    profile.speed_up_mps = v / 100.0;
                }
                if let Some(v) = get("WPNAV_SPEED_DN").filter(|v| *v > 0.0) {
                    profile.speed_dn_mps = v / 100.0;
                }
            }
            Autopilot::Px4 => {
                if let Some(v) = get("MPC_THR_HOVER").filter(|v| *v > 0.0 && *v < 1.0) {
                    profile.hover_thrust = v;
                }
            }
        }
    }

    /// Why the daemon must not take control with these values, if it must not: a thrust
    /// mapping that cannot work with the profile, or a loss-of-setpoint timeout (GUID_TIMEOUT,
    /// COM_OF_LOSS_T) shorter than [`MIN_SETPOINT_TIMEOUT_PERIODS`] setpoint periods of `ts_s`,
    /// which one late step would trip.
    pub fn refusal(&self, a: Autopilot, ts_s: f64) -> Option<String> {
        let get = |n: &str| self.values.get(n).copied();
        let timeout = match a {
            Autopilot::Ardupilot => "GUID_TIMEOUT",
            Autopilot::Px4 => "COM_OF_LOSS_T",
        };
        let shortest = MIN_SETPOINT_TIMEOUT_PERIODS * ts_s;
        if let Some(v) = get(timeout).filter(|v| f64::from(*v) < shortest) {
            return Some(format!(
                "{timeout} = {v} s: the autopilot would drop the external mode after less than {MIN_SETPOINT_TIMEOUT_PERIODS} setpoint periods ({shortest:.2} s) without one; set it to at least {shortest:.2} s (ArduPilot's default 3 s, PX4's 1 s)"
            ));
        }
        match a {
            Autopilot::Ardupilot => {
                if let Some(v) = get("GUID_OPTIONS")
                    && (v as u32) & GUID_OPTIONS_RAW_THRUST != 0
                {
                    return Some(format!(
                        "GUID_OPTIONS = {v}: bit 3 (SetAttitudeTarget_ThrustAsThrust) makes the thrust field a raw thrust, but the ardupilot profile sends a climb-rate demand; clear bit 3 on the autopilot"
                    ));
                }
                for n in ["WPNAV_SPEED_UP", "WPNAV_SPEED_DN"] {
                    if let Some(v) = get(n).filter(|v| *v <= 0.0) {
                        return Some(format!(
                            "{n} = {v}: the climb-rate demand is scaled by it and must be positive"
                        ));
                    }
                }
                None
            }
            Autopilot::Px4 => get("MPC_THR_HOVER")
                .filter(|v| !(*v > 0.0 && *v < 1.0))
                .map(|v| format!("MPC_THR_HOVER = {v}: the hover thrust must be in (0, 1)")),
        }
    }

    /// What the controller's climb model cannot know from these values: ArduCopter shapes
    /// the climb demand with WPNAV_ACCEL_Z and PSC_JERK_Z, and `[profile.ardupilot]`'s
    /// identified response (tau_w_s, climb_delay_s) holds for the values it was identified
    /// at ([`IDENTIFIED_ARDUCOPTER_SHAPING`]). One line per parameter that differs by more
    /// than 1 %, naming it; the daemon logs them, reports them and flies on.
    pub fn model_warnings(&self, a: Autopilot) -> Vec<String> {
        if a != Autopilot::Ardupilot {
            return Vec::new();
        }
        IDENTIFIED_ARDUCOPTER_SHAPING
            .iter()
            .filter_map(|&(name, identified, unit)| {
                let v = f64::from(*self.values.get(name)?);
                ((v - identified).abs() > 0.01 * identified).then(|| {
                    format!(
                        "{name} = {v} {unit}: [profile.ardupilot]'s climb model was identified at {identified} {unit}; a different climb-demand shaping changes the response the controller predicts: fly `rendezvous identify` on a flight of this vehicle and set tau_w_s and climb_delay_s"
                    )
                })
            })
            .collect()
    }
}

/// The loss-of-setpoint timeout the daemon needs, in setpoint periods: shorter, one late
/// step (a slow solve, a scheduling hiccup) drops the autopilot out of the external mode.
pub const MIN_SETPOINT_TIMEOUT_PERIODS: f64 = 4.0;

/// ArduCopter's climb-shaping parameters at which `[profile.ardupilot]`'s response was
/// identified (ArduCopter 4.6's defaults, docs/autopilots.md): name, value, unit.
pub const IDENTIFIED_ARDUCOPTER_SHAPING: [(&str, f64, &str); 2] = [
    ("WPNAV_ACCEL_Z", 100.0, "cm/s²"),
    ("PSC_JERK_Z", 5.0, "m/s³"),
];

/// GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET thrust is thrust, not a climb rate.
pub const GUID_OPTIONS_RAW_THRUST: u32 = 1 << 3;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parameters_read_replace_the_defaults_and_a_raw_thrust_option_is_refused() {
        let mut p = AutopilotParams::default();
        assert_eq!(p.missing(Autopilot::Ardupilot).len(), 6);
        p.record("WPNAV_SPEED_UP".into(), 500.0);
        p.record("WPNAV_SPEED_DN".into(), 100.0);
        p.record("GUID_OPTIONS".into(), 0.0);
        p.record("GUID_TIMEOUT".into(), f32::NAN);
        assert_eq!(
            p.missing(Autopilot::Ardupilot),
            vec!["WPNAV_ACCEL_Z", "PSC_JERK_Z", "GUID_TIMEOUT"]
        );
        let mut profile = ThrustProfile::new(Autopilot::Ardupilot, 9.8);
        p.apply(&mut profile);
        assert_eq!((profile.speed_up_mps, profile.speed_dn_mps), (5.0, 1.0));
        assert_eq!(p.refusal(Autopilot::Ardupilot, 0.05), None);
        p.record("GUID_OPTIONS".into(), 8.0);
        let why = p.refusal(Autopilot::Ardupilot, 0.05).unwrap();
        assert!(
            why.contains("GUID_OPTIONS = 8") && why.contains("bit 3"),
            "{why}"
        );
        let mut px4 = AutopilotParams::default();
        px4.record("MPC_THR_HOVER".into(), 0.62);
        let mut profile = ThrustProfile::new(Autopilot::Px4, 9.8);
        px4.apply(&mut profile);
        assert!((profile.hover_thrust - 0.62).abs() < 1e-6);
        px4.record("MPC_THR_HOVER".into(), 1.5);
        assert!(
            px4.refusal(Autopilot::Px4, 0.05)
                .unwrap()
                .contains("MPC_THR_HOVER = 1.5")
        );
        assert_eq!(param_name(b"GUID_OPTIONS\0\0\0\0"), "GUID_OPTIONS");
    }

    #[test]
    fn a_setpoint_timeout_shorter_than_four_periods_is_refused() {
        for (a, name) in [
            (Autopilot::Ardupilot, "GUID_TIMEOUT"),
            (Autopilot::Px4, "COM_OF_LOSS_T"),
        ] {
            let mut p = AutopilotParams::default();
            p.record(name.into(), 0.2);
            assert_eq!(p.refusal(a, 0.05), None, "{name} 0.2 s at 20 Hz");
            p.record(name.into(), 0.15);
            let why = p.refusal(a, 0.05).unwrap();
            assert!(why.contains(&format!("{name} = 0.15")), "{why}");
            // The limit follows the sampling time.
            p.record(name.into(), 1.0);
            assert_eq!(p.refusal(a, 0.2), None);
            assert!(p.refusal(a, 0.3).is_some());
        }
    }

    #[test]
    fn climb_shaping_other_than_identified_is_named() {
        let mut p = AutopilotParams::default();
        p.record("WPNAV_ACCEL_Z".into(), 100.0);
        p.record("PSC_JERK_Z".into(), 5.0);
        assert!(p.model_warnings(Autopilot::Ardupilot).is_empty());
        p.record("WPNAV_ACCEL_Z".into(), 250.0);
        let w = p.model_warnings(Autopilot::Ardupilot);
        assert_eq!(w.len(), 1);
        assert!(w[0].starts_with("WPNAV_ACCEL_Z = 250 cm/s²"), "{}", w[0]);
        assert!(w[0].contains("rendezvous identify"), "{}", w[0]);
        p.record("PSC_JERK_Z".into(), 2.0);
        assert_eq!(p.model_warnings(Autopilot::Ardupilot).len(), 2);
        assert!(p.model_warnings(Autopilot::Px4).is_empty());
    }

    #[test]
    fn ned_enu_round_trip_and_axes() {
        let ned = [1.0, 2.0, -3.0]; // 1 m north, 2 m east, 3 m up
        assert_eq!(ned_to_enu(ned), [2.0, 1.0, 3.0]);
        assert_eq!(enu_to_ned(ned_to_enu(ned)), ned);
    }

    #[test]
    fn yaw_conversion_both_ways() {
        use std::f64::consts::FRAC_PI_2;
        assert!(
            (yaw_ned_enu(0.0) - FRAC_PI_2).abs() < 1e-12,
            "facing north is ENU 90°"
        );
        assert!(
            yaw_ned_enu(FRAC_PI_2).abs() < 1e-12,
            "facing east is ENU 0°"
        );
        for y in [-3.0, -1.0, 0.3, 2.9] {
            assert!((yaw_ned_enu(yaw_ned_enu(y)) - y).abs() < 1e-12);
        }
    }

    #[test]
    fn quaternion_round_trip() {
        let q = quaternion_ned_frd(0.1, -0.2, 1.0);
        let n: f32 = q.iter().map(|v| v * v).sum::<f32>().sqrt();
        assert!((n - 1.0).abs() < 1e-6);
        let (r, p, y) = euler_of(q);
        assert!((r - 0.1).abs() < 1e-6 && (p + 0.2).abs() < 1e-6 && (y - 1.0).abs() < 1e-6);
    }

    #[test]
    fn modes_round_trip_per_profile() {
        for a in [Autopilot::Ardupilot, Autopilot::Px4] {
            for m in [Mode::External, Mode::Land, Mode::Hold] {
                assert_eq!(Mode::of(a, m.custom_mode(a)), m);
            }
        }
        assert_eq!(Mode::of(Autopilot::Ardupilot, 3), Mode::Other(3));
    }

    #[test]
    fn geodetic_offsets_round_trip() {
        let a = GeoOrigin {
            lat_e7: 593_293_000,
            lon_e7: 180_686_000,
            alt_mm: 10_000,
        };
        let b = a.offset_by([120.0, -45.0, 2.0]);
        let e = a.enu_of(&b);
        assert!(
            (e[0] - 120.0).abs() < 0.02 && (e[1] + 45.0).abs() < 0.02,
            "{e:?}"
        );
        assert!((e[2] - 2.0).abs() < 1e-9);
        let back = b.enu_of(&a);
        assert!(
            (back[0] + 120.0).abs() < 0.05 && (back[1] - 45.0).abs() < 0.02,
            "{back:?}"
        );
    }

    #[test]
    fn velocity_target_is_ned_with_acceleration_masked() {
        let MavMessage::SET_POSITION_TARGET_LOCAL_NED(t) = velocity_target([1.0, 2.0], 2, 0) else {
            panic!("wrong message");
        };
        assert_eq!((t.vx, t.vy, t.vz), (2.0, 1.0, 0.0), "north 2, east 1");
        assert!(
            t.type_mask
                .contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE)
        );
        assert!(
            !t.type_mask
                .contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE)
        );
        assert_eq!(t.type_mask.bits(), 3527);
    }

    #[test]
    fn ardupilot_thrust_is_a_climb_rate_around_half() {
        let p = ThrustProfile::new(Autopilot::Ardupilot, 9.8);
        let mut c = AttitudeCommand::default();
        assert_eq!(p.thrust(&c), 0.5);
        c.climb_rate_mps = -1.5;
        assert_eq!(p.thrust(&c), 0.0);
        c.climb_rate_mps = 1.0;
        assert!((p.thrust(&c) - 0.7).abs() < 1e-6);
        assert!((p.climb_rate_of(0.7) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn px4_thrust_is_hover_scaled_and_tilt_compensated() {
        let p = ThrustProfile::new(Autopilot::Px4, 9.8);
        let mut c = AttitudeCommand {
            specific_thrust_mps2: 9.8,
            ..Default::default()
        };
        assert!((p.thrust(&c) - 0.5).abs() < 1e-6);
        c.roll_rad = 0.3;
        assert!(p.thrust(&c) > 0.5);
    }
}
