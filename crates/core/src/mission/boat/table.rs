//! The boat supervisor, table-driven: each stage of driving a boat autopilot (waiting for
//! it, commanding it, released by its pilot) × telemetry (fresh, stale, NaN) × autopilot mode
//! (GUIDED and obeying, the pilot's MANUAL, refusing) × drone link (fresh, stale, lost) ×
//! every way out (the drone finished, shutdown, mission timeout, the link closed, a failed
//! task), on simulated time against a scripted ArduRover. Checked in every case:
//!
//! - a velocity target only with fresh telemetry, in GUIDED, armed, not released;
//! - the pilot leaving GUIDED releases the boat: no target or mode request after;
//! - every exit while driving asks for HOLD until a HEARTBEAT shows it (or the deadline,
//!   against a refusal); no HOLD request over a boat the daemon was not driving;
//! - a closed link gets nothing; nothing at all once the hand-over has ended.

use mavlink::dialects::ardupilotmega::{
    COMMAND_ACK_DATA, GPS_GLOBAL_ORIGIN_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA,
    MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavResult, MavState, MavType,
};

use super::*;

/// ArduRover's GUIDED and HOLD, as the firmware numbers them (the scripted autopilot's own,
/// not the profile's table).
const ROVER_GUIDED: u32 = 15;
const ROVER_HOLD: u32 = 4;
use crate::control::{ControlParams, DriverOptions};

const TS: f64 = 0.05;
const MANUAL: u32 = 0;
const CONDITION_S: f64 = 2.0;
const ORIGIN: GeoOrigin = GeoOrigin {
    lat_e7: 553_000_000,
    lon_e7: 130_000_000,
    alt_mm: 0,
};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Stage {
    /// The autopilot heard, not yet in GUIDED (the daemon has not commanded).
    Waiting,
    Commanding,
    /// The pilot took the boat back after the daemon had commanded it.
    Released,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Telem {
    Fresh,
    Stale,
    Nan,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Pilot {
    Guided,
    Takes,
    Refuses,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Peer {
    Fresh,
    Stale,
    Lost,
}

struct Flight {
    m: BoatMission,
    t: f64,
    k: u64,
    mode: u32,
    armed: bool,
    refuse: bool,
    link_closed: bool,
    telem: Telem,
    peer: Peer,
    pending: Vec<MavMessage>,
    sent: Vec<(f64, BoatAction)>,
}

impl Flight {
    fn new(allow_arm: bool) -> Self {
        let mut config = Config::default();
        config.mpc.horizon.centralised = 20;
        let params = ControlParams::new(&config, DriverOptions::default()).expect("params");
        let usv = UsvController::new(params).expect("controller");
        let link = super::super::test_link(&config, crate::link::wire::Role::Boat);
        let opts = BoatMissionOptions {
            allow_arm,
            timeout_s: 1e9,
            log_decisions: true,
            vessel_system: None,
        };
        let mut m = BoatMission::new(&config, usv, link, Plant::Autopilot, opts);
        m.handle_origin(ORIGIN);
        Self {
            m,
            t: 0.0,
            k: 0,
            mode: ROVER_HOLD,
            armed: false,
            refuse: false,
            link_closed: false,
            telem: Telem::Fresh,
            peer: Peer::Fresh,
            pending: vec![MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
                latitude: ORIGIN.lat_e7,
                longitude: ORIGIN.lon_e7,
                altitude: ORIGIN.alt_mm,
                ..Default::default()
            })],
            sent: Vec::new(),
        }
    }

    fn heartbeat(&self) -> MavMessage {
        let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if self.armed {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: self.mode,
            mavtype: MavType::MAV_TYPE_SURFACE_BOAT,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn frames(&mut self) {
        if self.link_closed {
            return;
        }
        let mut frames = vec![self.heartbeat()];
        frames.append(&mut self.pending);
        let x = match self.telem {
            Telem::Fresh => Some(0.0),
            Telem::Stale => None,
            Telem::Nan => Some(f32::NAN),
        };
        if let Some(x) = x {
            frames.push(MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                x,
                vx: 0.5,
                ..Default::default()
            }));
        }
        for f in frames {
            self.m.handle_mavlink(self.t, 2, 1, &f);
        }
    }

    fn tick(&mut self) {
        self.k += 1;
        self.t = self.k as f64 * TS;
        self.frames();
        let due = match self.peer {
            Peer::Fresh => true,
            Peer::Stale => self.k.is_multiple_of(12),
            Peer::Lost => false,
        };
        if due {
            self.m.handle_peer(PeerMessage::UsvInputs {
                t0_s: self.t,
                inputs: vec![[0.2, 0.0]; 20],
            });
        }
        if self.k.is_multiple_of(10) {
            self.m.handle_housekeeping(self.t);
        }
        self.m.handle_tick(self.t, true);
        self.collect();
    }

    fn collect(&mut self) {
        while let Some(action) = self.m.poll_action() {
            if let BoatAction::Solve(j) = action {
                self.m.handle_job_result(j.run());
                continue;
            }
            if let BoatAction::Mavlink(MavMessage::COMMAND_LONG(c)) = &action {
                let obey = !self.refuse;
                match c.command {
                    MavCmd::MAV_CMD_DO_SET_MODE => {
                        if obey {
                            self.mode = c.param2 as u32;
                        }
                        self.pending.push(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                            command: c.command,
                            result: if obey {
                                MavResult::MAV_RESULT_ACCEPTED
                            } else {
                                MavResult::MAV_RESULT_DENIED
                            },
                            ..Default::default()
                        }));
                    }
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => self.armed = c.param1 > 0.5,
                    _ => {}
                }
            }
            self.sent.push((self.t, action));
        }
    }

    fn finish(&mut self) {
        let until = self.t + 10.0;
        while let Some(next) = self.m.poll_timeout() {
            assert!(self.t < until, "exit did not end");
            let frames_at = (self.k + 1) as f64 * TS;
            if next >= frames_at {
                self.k += 1;
                self.t = frames_at;
                self.frames();
            } else {
                self.t = next.max(self.t);
                self.m.handle_timeout(self.t);
            }
            self.collect();
        }
        assert!(self.m.is_finished());
    }
}

fn reach(stage: Stage) -> Flight {
    let mut f = Flight::new(true);
    for _ in 0..10 {
        f.tick();
    }
    assert_eq!(f.mode, ROVER_GUIDED, "the daemon asked for GUIDED");
    assert!(f.armed, "the daemon armed");
    match stage {
        Stage::Waiting => {
            // A daemon without --allow-arm, the autopilot in HOLD, never commanded.
            f = Flight::new(false);
            for _ in 0..10 {
                f.tick();
            }
            assert!(!f.m.commanding);
        }
        Stage::Commanding => {
            f.tick();
            assert!(f.m.commanding);
        }
        Stage::Released => {
            f.tick();
            f.mode = MANUAL;
            f.tick();
            assert!(f.m.released);
            // Back in GUIDED by the pilot's hand: still released.
            f.mode = ROVER_GUIDED;
            f.tick();
        }
    }
    f
}

fn mode_request(a: &BoatAction) -> Option<u32> {
    match a {
        BoatAction::Mavlink(MavMessage::COMMAND_LONG(c))
            if c.command == MavCmd::MAV_CMD_DO_SET_MODE =>
        {
            Some(c.param2 as u32)
        }
        _ => None,
    }
}

fn target(a: &BoatAction) -> Option<[f32; 2]> {
    match a {
        BoatAction::Mavlink(MavMessage::SET_POSITION_TARGET_LOCAL_NED(p)) => Some([p.vx, p.vy]),
        _ => None,
    }
}

fn case(stage: Stage, telem: Telem, pilot: Pilot, peer: Peer, exit: ExitCause) {
    let name =
        format!("stage {stage:?} telemetry {telem:?} mode {pilot:?} peer {peer:?} exit {exit:?}");
    let mut f = reach(stage);
    let start = f.sent.len();
    let from = f.t;
    f.telem = telem;
    f.peer = peer;
    match pilot {
        Pilot::Guided => {}
        Pilot::Takes => f.mode = MANUAL,
        Pilot::Refuses => f.refuse = true,
    }
    // What the daemon heard last at each tick, to judge its targets by.
    while f.t < from + CONDITION_S {
        let before = f.sent.len();
        let guided = f.mode == ROVER_GUIDED;
        f.tick();
        for (t, a) in &f.sent[before..] {
            if let Some(v) = target(a) {
                assert!(
                    guided && f.armed,
                    "{name}: a target at {t:.2} s outside GUIDED"
                );
                assert!(
                    v.iter().all(|x| x.is_finite()),
                    "{name}: a non-finite target"
                );
                assert!(
                    telem == Telem::Fresh || *t <= from + TELEMETRY_STALE_AFTER_S + TS,
                    "{name}: a target at {t:.2} s without fresh telemetry"
                );
                assert!(
                    stage != Stage::Released,
                    "{name}: a target to a released boat"
                );
            }
        }
    }
    let driving = f.m.commanding && !f.m.released && f.mode == ROVER_GUIDED && f.armed;
    let exit_from = f.sent.len();
    match exit {
        ExitCause::MissionTimeout => {
            f.m.opts.timeout_s = f.t - 1e-3;
            f.m.handle_housekeeping(f.t);
        }
        ExitCause::PeerFinished => f.m.handle_finished(f.t, true),
        ExitCause::MavlinkClosed => {
            f.link_closed = true;
            f.m.handle_exit(f.t, exit);
        }
        cause => f.m.handle_exit(f.t, cause),
    }
    f.collect();
    assert_eq!(f.m.exit_cause(), Some(exit), "{name}");
    f.finish();
    f.m.handle_tick(f.t + TS, true);
    f.m.handle_housekeeping(f.t + TS);
    f.m.handle_timeout(f.t + TS);
    assert!(f.m.poll_action().is_none(), "{name}: acted after the end");
    let after = &f.sent[exit_from..];
    let released = f.m.released;
    let report = f.m.into_report();
    let exit_report = report.exit.clone().expect("exit report");
    assert_eq!(report.exit_cause, Some(exit), "{name}");

    if pilot == Pilot::Takes && stage != Stage::Waiting {
        assert!(released, "{name}: not released");
        let (i, _) = f.sent[start..]
            .iter()
            .enumerate()
            .find(|(_, (t, _))| *t > from)
            .expect("ticks");
        assert!(
            f.sent[start + i..]
                .iter()
                .all(|(_, a)| target(a).is_none() && mode_request(a).is_none()),
            "{name}: commanded the pilot's boat"
        );
    }
    if exit == ExitCause::MavlinkClosed {
        assert!(
            after
                .iter()
                .all(|(_, a)| !matches!(a, BoatAction::Mavlink(_))),
            "{name}"
        );
    } else if driving {
        let asked: Vec<u32> = after.iter().filter_map(|(_, a)| mode_request(a)).collect();
        assert!(
            !asked.is_empty() && asked.iter().all(|m| *m == ROVER_HOLD),
            "{name}: {asked:?}"
        );
        assert_eq!(
            exit_report.mode_requested.as_deref(),
            Some("HOLD"),
            "{name}"
        );
        if pilot == Pilot::Refuses {
            assert_eq!(exit_report.outcome, ExitOutcome::Unconfirmed, "{name}");
            assert!(exit_report.requests >= 2, "{name}");
        } else {
            assert_eq!(exit_report.outcome, ExitOutcome::Confirmed, "{name}");
            assert_eq!(f.mode, ROVER_HOLD, "{name}");
        }
        // Meanwhile only stop targets.
        for (_, a) in after {
            if let Some(v) = target(a) {
                assert_eq!(
                    v,
                    [0.0, 0.0],
                    "{name}: a moving target during the hand-over"
                );
            }
        }
    } else {
        assert!(
            after.iter().all(|(_, a)| mode_request(a).is_none()),
            "{name}: HOLD asked of a boat not driven"
        );
        assert_eq!(exit_report.outcome, ExitOutcome::NotCommanding, "{name}");
    }
}

#[test]
fn every_case_of_the_boat_supervisor() {
    let mut n = 0;
    for stage in [Stage::Waiting, Stage::Commanding, Stage::Released] {
        for telem in [Telem::Fresh, Telem::Stale, Telem::Nan] {
            for pilot in [Pilot::Guided, Pilot::Takes, Pilot::Refuses] {
                for peer in [Peer::Fresh, Peer::Stale, Peer::Lost] {
                    for exit in [
                        ExitCause::PeerFinished,
                        ExitCause::Shutdown,
                        ExitCause::MissionTimeout,
                        ExitCause::MavlinkClosed,
                        ExitCause::Failure,
                    ] {
                        case(stage, telem, pilot, peer, exit);
                        n += 1;
                    }
                }
            }
        }
    }
    assert_eq!(n, 405);
}

/// On a shared link the drone's HEARTBEAT and positions come first: the boat daemon never
/// locks onto a multicopter, so it cannot command the drone.
#[test]
fn the_boat_daemon_never_locks_onto_the_drone() {
    let mut f = Flight::new(true);
    let drone = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 20,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    });
    for _ in 0..20 {
        f.t += TS;
        f.m.handle_mavlink(f.t, 1, 1, &drone);
        f.m.handle_mavlink(
            f.t,
            1,
            1,
            &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA::default()),
        );
        f.m.handle_tick(f.t, true);
        f.collect();
    }
    assert!(
        f.sent
            .iter()
            .all(|(_, a)| !matches!(a, BoatAction::Target(_) | BoatAction::Mavlink(_)))
    );
    for _ in 0..5 {
        f.tick();
    }
    assert!(matches!(f.sent.first(), Some((_, BoatAction::Target(2)))));
    let report = f.m.into_report();
    assert_eq!(report.vehicle_lock.system_id, Some(2));
    assert_eq!(report.vehicle_lock.refused_heartbeats, 20);
}

/// Beside a named vessel (issue 29; ArduPilot's SIM_SHIP is system 17 on the copter's own
/// link): its GLOBAL_POSITION_INT are its reports, in the shared frame; the copter's frames
/// lock nothing; even with `allow_arm` the daemon arms, asks and commands nothing; and the
/// tracker finds the vessel's course from the reports.
#[test]
fn beside_a_named_vessel_only_its_positions_are_read_and_nothing_is_commanded() {
    use mavlink::dialects::ardupilotmega::GLOBAL_POSITION_INT_DATA;
    let mut m = vessel_mission(Some(17));
    // The ship 20 m east and 10 m north of the drone's origin, 3 m/s east.
    let ship_at = |t: f64| ORIGIN.offset_by([20.0 + 3.0 * t, 10.0, 0.0]);
    let copter = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        ..Default::default()
    });
    let ship_heartbeat = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        mavtype: MavType::MAV_TYPE_SURFACE_BOAT,
        ..Default::default()
    });
    let position = |t: f64| {
        let g = ship_at(t);
        MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            lat: g.lat_e7,
            lon: g.lon_e7,
            alt: g.alt_mm,
            vx: 0,
            vy: 300,
            ..Default::default()
        })
    };
    // Before the drone's origin is known the ship cannot be placed: refused, counted.
    m.handle_mavlink(0.0, 17, 34, &position(0.0));
    assert_eq!(m.report.vessel_reports_refused, 1);
    m.handle_origin(ORIGIN);
    let mut sent = Vec::new();
    for k in 1..=100u32 {
        let t = f64::from(k) * TS;
        m.handle_mavlink(t, 1, 1, &copter);
        // A position from the copter is not the ship's.
        m.handle_mavlink(t, 1, 1, &position(t + 100.0));
        if k % 4 == 0 {
            m.handle_mavlink(t, 17, 34, &ship_heartbeat);
            m.handle_mavlink(t, 17, 34, &position(t));
        }
        if k % 10 == 0 {
            m.handle_housekeeping(t);
        }
        m.handle_tick(t, true);
        while let Some(action) = m.poll_action() {
            sent.push(action);
        }
    }
    for action in &sent {
        match action {
            BoatAction::Mavlink(MavMessage::HEARTBEAT(_)) | BoatAction::FlushLogs => {}
            other => panic!("beside a vessel the daemon did {other:?}"),
        }
    }
    assert_eq!(m.report.vessel_reports, 25);
    // A second report at the time of the last is not newer: refused, and counted.
    m.handle_mavlink(5.0, 17, 34, &position(5.0));
    assert_eq!(
        (m.report.vessel_reports, m.report.vessel_reports_refused),
        (25, 2)
    );
    assert_eq!(m.report.targets_sent, 0);
    assert_eq!(m.lock.stats().system_id, None, "{:?}", m.lock.stats());
    let e = m.usv.vessel_estimate(5.0).expect("an estimate");
    let truth = [20.0 + 15.0, 10.0];
    assert!(
        (e.state.px - truth[0]).hypot(e.state.py - truth[1]) < 0.05,
        "{e:?}"
    );
    assert!(
        (e.state.vx - 3.0).abs() < 0.01 && e.state.vy.abs() < 0.01,
        "{e:?}"
    );
    assert!(e.turn_rps.abs() < 1e-3, "{e:?}");
}

/// Beside a vessel whose own autopilot is the link (`usv --vessel --mavlink`, no system
/// named): the locked ArduRover's LOCAL_POSITION_NED are the vessel's reports, shifted into
/// the shared frame by the two origins, each taken once; even with `allow_arm` and the rover
/// in GUIDED, armed, the daemon arms, asks and commands nothing.
#[test]
fn beside_a_vessel_on_its_own_autopilot_its_telemetry_is_tracked_and_nothing_commanded() {
    let mut m = vessel_mission(None);
    // The rover's origin 100 m east of the drone's.
    let rover_origin = ORIGIN.offset_by([100.0, 0.0, 0.0]);
    m.handle_origin(ORIGIN);
    let rover = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: ROVER_GUIDED,
        mavtype: MavType::MAV_TYPE_SURFACE_BOAT,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    });
    let origin = MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
        latitude: rover_origin.lat_e7,
        longitude: rover_origin.lon_e7,
        altitude: rover_origin.alt_mm,
        ..Default::default()
    });
    let mut sent = Vec::new();
    for k in 1..=100u32 {
        let t = f64::from(k) * TS;
        m.handle_mavlink(t, 2, 1, &rover);
        if k == 1 {
            // Its answer to the daemon's request, once the rover is locked.
            m.handle_mavlink(t, 2, 1, &origin);
        }
        if k % 4 == 0 {
            // 2 m/s north from 10 m north of its own origin (NED).
            m.handle_mavlink(
                t,
                2,
                1,
                &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                    x: (10.0 + 2.0 * t) as f32,
                    vx: 2.0,
                    ..Default::default()
                }),
            );
        }
        if k % 10 == 0 {
            m.handle_housekeeping(t);
        }
        m.handle_tick(t, true);
        while let Some(action) = m.poll_action() {
            sent.push(action);
        }
    }
    for action in &sent {
        match action {
            BoatAction::Mavlink(MavMessage::COMMAND_LONG(c))
                if c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
                    || c.command == MavCmd::MAV_CMD_REQUEST_MESSAGE => {}
            BoatAction::Mavlink(MavMessage::HEARTBEAT(_))
            | BoatAction::FlushLogs
            | BoatAction::Target(_) => {}
            other => panic!("beside a vessel the daemon did {other:?}"),
        }
    }
    assert_eq!(m.report.targets_sent, 0);
    assert_eq!(m.report.vessel_reports, 25, "each position once");
    let e = m.usv.vessel_estimate(5.0).expect("an estimate");
    assert!(
        (e.state.px - 100.0).abs() < 0.05 && (e.state.py - 20.0).abs() < 0.05,
        "{e:?}"
    );
    assert!(
        e.state.vx.abs() < 0.01 && (e.state.vy - 2.0).abs() < 0.01,
        "{e:?}"
    );
}

/// A boat supervisor beside a vessel over MAVLink (`usv --vessel --mavlink`, the vessel's
/// system `vessel_system`), allowed to arm, so that not arming is its own choice.
fn vessel_mission(vessel_system: Option<u8>) -> BoatMission {
    let mut config = Config::default();
    config.usv.cooperative = false;
    let params = ControlParams::new(&config, DriverOptions::default()).expect("params");
    let usv = UsvController::new(params).expect("controller");
    let link = super::super::test_link(&config, crate::link::wire::Role::Boat);
    let opts = BoatMissionOptions {
        allow_arm: true,
        timeout_s: 1e9,
        log_decisions: false,
        vessel_system,
    };
    BoatMission::new(&config, usv, link, Plant::Autopilot, opts)
}
