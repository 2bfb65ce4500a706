//! The simulated autopilot as a MAVLink peer: what it flies and what it answers.

use mavlink::MAVLinkV2MessageRaw;
use mavlink::dialects::ardupilotmega::{AttitudeTargetTypemask, HEARTBEAT_DATA, MavResult};

use super::protocol::ack;
use super::*;

fn sim(a: Autopilot) -> Sim {
    let mut scenario = Scenario::thesis();
    scenario.autopilot = a;
    let (setup, _) = AutopilotSetup::for_scenario(&Config::default(), &scenario);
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
    MavMessage::SET_ATTITUDE_TARGET(mavlink::dialects::ardupilotmega::SET_ATTITUDE_TARGET_DATA {
        q: [1.0, 0.0, 0.0, 0.0],
        body_yaw_rate: yaw_rate,
        thrust,
        target_system: 1,
        target_component: 1,
        type_mask: mask,
        ..Default::default()
    })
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
