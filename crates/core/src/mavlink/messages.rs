//! The MAVLink messages the daemons send, built from the core's values, and the ids they
//! name. Pure: builds and reads `mavlink` message values, never a connection.

use mavlink::MessageData;
use mavlink::dialects::ardupilotmega::{
    AttitudeTargetTypemask, COMMAND_LONG_DATA, EXTENDED_SYS_STATE_DATA, GPS_GLOBAL_ORIGIN_DATA,
    HEARTBEAT_DATA, MavAutopilot, MavCmd, MavFrame, MavMessage, MavModeFlag, MavSeverity, MavState,
    MavType, PARAM_REQUEST_READ_DATA, PositionTargetTypemask, SET_ATTITUDE_TARGET_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA, STATUSTEXT_DATA,
};

use super::frames::{enu_to_ned, quaternion_ned_frd, yaw_ned_enu};
use super::thrust::ThrustMapping;
use crate::attitude::AttitudeCommand;

/// Our component id: MAV_COMP_ID_ONBOARD_COMPUTER.
pub const ONBOARD_COMPUTER_COMPONENT: u8 = 191;
/// The autopilot's component id: MAV_COMP_ID_AUTOPILOT1.
pub const AUTOPILOT_COMPONENT: u8 = 1;

/// HEARTBEAT's message id.
pub const HEARTBEAT_ID: u32 = mavlink::dialects::ardupilotmega::HEARTBEAT_DATA::ID;
/// GPS_GLOBAL_ORIGIN's message id.
pub const GPS_GLOBAL_ORIGIN_ID: u32 = GPS_GLOBAL_ORIGIN_DATA::ID;
/// EXTENDED_SYS_STATE's (the landed state).
pub const EXTENDED_SYS_STATE_ID: u32 = EXTENDED_SYS_STATE_DATA::ID;
/// LOCAL_POSITION_NED's.
pub const LOCAL_POSITION_NED_ID: u32 =
    mavlink::dialects::ardupilotmega::LOCAL_POSITION_NED_DATA::ID;
/// ATTITUDE's.
pub const ATTITUDE_ID: u32 = mavlink::dialects::ardupilotmega::ATTITUDE_DATA::ID;
/// EKF_STATUS_REPORT's (ArduPilot's estimator health: its innovation test ratios).
pub const EKF_STATUS_REPORT_ID: u32 = mavlink::dialects::ardupilotmega::EKF_STATUS_REPORT_DATA::ID;
/// ESTIMATOR_STATUS's (PX4's estimator health: its innovation test ratios).
pub const ESTIMATOR_STATUS_ID: u32 = mavlink::dialects::ardupilotmega::ESTIMATOR_STATUS_DATA::ID;

/// SET_ATTITUDE_TARGET for a command: body rates ignored, attitude and thrust used.
pub fn attitude_target(
    c: &AttitudeCommand,
    profile: &ThrustMapping,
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

/// MAV_CMD_REQUEST_MESSAGE: ask for one `message_id` now.
pub fn request_message(target_system: u8, message_id: u32) -> MavMessage {
    command(
        target_system,
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [message_id as f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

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

/// A STATUSTEXT's text as a string (NUL padding dropped).
pub fn statustext_text(s: &STATUSTEXT_DATA) -> String {
    String::from_utf8_lossy(&s.text.to_vec())
        .trim_end_matches('\0')
        .to_string()
}

/// STATUSTEXT: one chunk (id 0), `text` at most 50 bytes (see `mission::status::framed`).
pub fn statustext(severity: MavSeverity, text: &str) -> MavMessage {
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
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

/// PARAM_REQUEST_READ of `name` from the autopilot.
pub fn param_request_read(target_system: u8, name: &str) -> MavMessage {
    MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
