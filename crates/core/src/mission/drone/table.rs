//! The drone supervisor, table-driven: every reachable phase × telemetry (fresh, stale, NaN,
//! implausible) × autopilot mode (external, the pilot's, refusing) × boat link (fresh, stale,
//! lost) × every way out the driver can see (shutdown, mission timeout, the MAVLink link
//! closed, a failed task), on simulated time, no sockets. Each case is flown on a scripted
//! vehicle — a small autopilot model that obeys (or refuses) mode and arm commands and
//! answers parameter reads — and then checked against the properties that matter:
//!
//! - the pilot wins: once a HEARTBEAT shows a mode the pilot chose while the daemon commands,
//!   the next tick releases control, and nothing after it is a setpoint or a mode request;
//! - every exit while commanding asks for the position hold (or LAND, low over the deck),
//!   repeats until a HEARTBEAT shows it, and says how it ended;
//! - a link that closed gets nothing more written to it;
//! - without usable telemetry, nothing descends: the setpoints are holds that climb;
//! - telemetry unusable for the hand-over time while commanding ends in the position hold;
//! - nothing at all is sent once the hand-over has ended.
//!
//! A failing case names itself: `phase … telemetry … mode … peer … exit …`.

use mavlink::dialects::ardupilotmega::{
    ATTITUDE_DATA, COMMAND_ACK_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA, MavAutopilot, MavCmd,
    MavMessage, MavModeFlag, MavParamType, MavResult, MavState, MavType, PARAM_VALUE_DATA,
};

use super::*;
use crate::control::ControlParams;
use crate::control::DriverOptions;
use crate::mission::telemetry::TELEMETRY_LOST_HANDOVER_S;
use crate::plan::PlanarState;

const AP: Autopilot = Autopilot::Ardupilot;
const TS: f64 = 0.05;
/// ArduCopter's ALT_HOLD: a mode the pilot chooses.
const PILOTS_MODE: Mode = Mode::Other(2);
/// How long each case's condition lasts [s]: past the stale-telemetry hand-over.
const CONDITION_S: f64 = 4.2;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Telem {
    Fresh,
    Stale,
    Nan,
    Implausible,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Pilot {
    /// The autopilot stays in the external mode and obeys mode requests.
    External,
    /// The pilot switches to ALT_HOLD at the condition's start, and the autopilot stays there.
    Takes,
    /// The autopilot refuses every mode request (COMMAND_ACK DENIED) and stays where it is.
    Refuses,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Peer {
    Fresh,
    /// A boat state every 0.6 s: late, not lost.
    Stale,
    Lost,
}

/// What happened, in order: (time, the action).
struct Sent {
    t: f64,
    action: DroneAction,
}

/// A mission flown against a scripted autopilot.
struct Flight {
    m: DroneMission,
    t: f64,
    k: u64,
    // The autopilot.
    mode: Mode,
    armed: bool,
    refuse_modes: bool,
    pilot_holds: bool,
    answer_params: bool,
    guid_options: f32,
    link_closed: bool,
    pending: Vec<MavMessage>,
    // The vehicle's scripted motion (ENU above the deck) and the boat (still, at 0, 0).
    h: f64,
    w: f64,
    px: f64,
    telem: Telem,
    peer: Peer,
    /// The boat's velocity east [m/s] (it stays at the origin: only its report moves).
    boat_vx: f64,
    /// Added to the velocity east the autopilot reports (its position does not move for it).
    velocity_bias_e: f64,
    /// A HEARTBEAT every this many control periods (ArduPilot's 1 Hz: 20).
    heartbeat_every: u64,
    sent: Vec<Sent>,
}

fn config() -> Config {
    // A short horizon: the supervisor is under test, not the controller.
    let mut c = Config::default().for_autopilot(AP);
    c.mpc.horizon.centralised = 20;
    c
}

impl Flight {
    fn new(allow_arm: bool) -> Self {
        Self::on_line(allow_arm, None)
    }

    /// A flight over a serial line at `baud` (`None`: UDP, no budget).
    fn on_line(allow_arm: bool, line_baud: Option<u32>) -> Self {
        Self::with(allow_arm, line_baud, false)
    }

    /// `crash_loop`: the daemon's state record says it crashed twice in this landing.
    fn with(allow_arm: bool, line_baud: Option<u32>, crash_loop: bool) -> Self {
        let config = config();
        let params = ControlParams::new(&config, DriverOptions::default()).expect("params");
        let uav = UavController::new(params).expect("controller");
        let m = DroneMission::new(
            &config,
            uav,
            super::super::test_link(&config, crate::link::wire::Role::Drone),
            MissionOptions {
                autopilot: AP,
                allow_arm,
                takeoff_height_m: Some(2.0),
                frames: Frames {
                    origin_enu_m: [0.0; 3],
                    deck_height_m: 0.0,
                },
                timeout_s: 1e9,
                log_decisions: true,
                line_baud,
                signed_link: false,
                crash_loop,
            },
        );
        Self {
            m,
            t: 0.0,
            k: 0,
            mode: Mode::External,
            armed: true,
            refuse_modes: false,
            pilot_holds: false,
            answer_params: true,
            guid_options: 0.0,
            link_closed: false,
            pending: Vec::new(),
            h: 3.0,
            w: 0.0,
            px: 0.0,
            telem: Telem::Fresh,
            peer: Peer::Fresh,
            boat_vx: 0.0,
            velocity_bias_e: 0.0,
            heartbeat_every: 1,
            sent: Vec::new(),
        }
    }

    fn heartbeat(&self) -> MavMessage {
        let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if self.armed {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: AP.copter().custom_mode(self.mode).unwrap_or(0),
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn frame(&mut self, msg: &MavMessage) {
        if !self.link_closed {
            self.m.handle_mavlink(self.t, 1, 1, msg);
        }
    }

    /// One control period: the autopilot's frames, the boat's message, housekeeping, the
    /// tick, and the autopilot's answers to what came out.
    fn tick(&mut self) {
        self.t = (self.k + 1) as f64 * TS;
        self.k += 1;
        self.h = (self.h + self.w * TS).max(0.0);
        if self.h == 0.0 {
            self.w = 0.0;
        }
        for msg in std::mem::take(&mut self.pending) {
            self.frame(&msg);
        }
        if self.k.is_multiple_of(self.heartbeat_every) {
            let hb = self.heartbeat();
            self.frame(&hb);
        }
        if let Some(pos) = self.position() {
            self.frame(&pos);
            self.frame(&MavMessage::ATTITUDE(ATTITUDE_DATA::default()));
        }
        let boat_due = match self.peer {
            Peer::Fresh => true,
            Peer::Stale => self.k.is_multiple_of(12),
            Peer::Lost => false,
        };
        if boat_due && !self.m.exiting() {
            self.m.handle_peer(PeerMessage::UsvState {
                t_s: self.t,
                state: PlanarState::new(0.0, 0.0, self.boat_vx, 0.0),
                applied: [0.0, 0.0],
                following_t0_s: None,
            });
        }
        if self.k.is_multiple_of(10) {
            self.m.handle_housekeeping(self.t);
        }
        self.m.handle_tick(self.t);
        self.collect();
    }

    fn position(&self) -> Option<MavMessage> {
        let (x, z) = match self.telem {
            Telem::Fresh => (0.0, -self.h),
            Telem::Stale => return None,
            Telem::Nan => (f64::NAN, -self.h),
            // Jumps of a kilometre, never the same twice running (so no estimator reset).
            Telem::Implausible if self.k.is_multiple_of(2) => (1000.0, -self.h),
            Telem::Implausible => (-1000.0, -self.h),
        };
        // NED: the scripted east offset is y.
        Some(MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: (self.t * 1e3) as u32,
            x: x as f32,
            y: self.px as f32,
            z: z as f32,
            vx: 0.0,
            vy: self.velocity_bias_e as f32,
            vz: -self.w as f32,
        }))
    }

    /// Takes every action out, as a driver would, and plays the autopilot's part.
    fn collect(&mut self) {
        while let Some(action) = self.m.poll_action() {
            match &action {
                Action::Solve(_) => {
                    let Action::Solve(j) = action else {
                        unreachable!()
                    };
                    self.m.handle_job_result(j.run());
                    continue;
                }
                Action::Mavlink(msg) | Action::Setpoint(msg) => self.autopilot(msg),
                _ => {}
            }
            self.sent.push(Sent { t: self.t, action });
        }
    }

    /// The autopilot's answer to a frame from the daemon (seen at the next tick).
    fn autopilot(&mut self, msg: &MavMessage) {
        match msg {
            MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_DO_SET_MODE => {
                let obey = !self.refuse_modes && !self.pilot_holds;
                if obey {
                    self.mode = AP.copter().mode(c.param2 as u32);
                }
                let result = if obey {
                    MavResult::MAV_RESULT_ACCEPTED
                } else {
                    MavResult::MAV_RESULT_DENIED
                };
                self.pending.push(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: c.command,
                    result,
                    ..Default::default()
                }));
            }
            MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                self.armed = c.param1 > 0.5;
            }
            MavMessage::PARAM_REQUEST_READ(r) if self.answer_params => {
                let name = mav::param_name(&r.param_id.to_vec());
                let value = match name.as_str() {
                    "WPNAV_SPEED_UP" => 250.0,
                    "WPNAV_SPEED_DN" => 150.0,
                    "WPNAV_ACCEL_Z" => 100.0,
                    "PSC_JERK_Z" => 5.0,
                    "GUID_OPTIONS" => self.guid_options,
                    "GUID_TIMEOUT" => 3.0,
                    _ => return,
                };
                self.pending.push(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
                    param_value: value,
                    param_count: 6,
                    param_index: 0,
                    param_id: name.as_str().into(),
                    param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
                }));
            }
            _ => {}
        }
    }

    fn fly_until(&mut self, what: &str, limit_s: f64, done: impl Fn(&Self) -> bool) {
        let until = self.t + limit_s;
        while !done(self) {
            assert!(self.t < until, "{what}: not reached by {until:.2} s");
            self.tick();
        }
    }

    /// Runs the exit hand-over to its end the way a driver does: the autopilot's frames at
    /// each control period, `handle_timeout` at the instants the mission names.
    fn finish(&mut self) {
        let until = self.t + 10.0;
        while let Some(next) = self.m.poll_timeout() {
            assert!(self.t < until, "exit did not end");
            let next_frames = (self.k + 1) as f64 * TS;
            if next >= next_frames {
                self.t = next_frames;
                self.k += 1;
                for msg in std::mem::take(&mut self.pending) {
                    self.frame(&msg);
                }
                let hb = self.heartbeat();
                self.frame(&hb);
            } else {
                self.t = next.max(self.t);
                self.m.handle_timeout(self.t);
            }
            self.collect();
        }
        assert!(self.m.is_finished());
    }
}

/// The scripted flight to `phase`, the autopilot in the external mode and armed at the end.
fn reach(phase: Phase) -> Flight {
    let mut f = Flight::new(phase == Phase::Takeoff);
    match phase {
        Phase::WaitingTelemetry => {
            f.telem = Telem::Stale;
            for _ in 0..10 {
                f.tick();
            }
        }
        Phase::Streaming => {
            // Airborne, the parameters not answered yet: level, holding height.
            f.answer_params = false;
            for _ in 0..10 {
                f.tick();
            }
        }
        Phase::Takeoff => {
            // On the ground, disarmed, in the pilot's STABILIZE: the daemon asks for the
            // external mode, arms, and climbs.
            f.h = 0.0;
            f.armed = false;
            f.mode = Mode::Other(0);
            f.fly_until("takeoff", 20.0, |f| f.m.phase() == Phase::Takeoff);
            f.w = 1.0;
            f.fly_until("1 m", 2.0, |f| f.h >= 1.0);
        }
        Phase::Active => f.fly_until("active", 10.0, |f| f.m.phase() == Phase::Active),
        Phase::Touchdown | Phase::Handover => {
            f.fly_until("active", 10.0, |f| f.m.phase() == Phase::Active);
            f.w = -0.3;
            f.fly_until("touchdown", 15.0, |f| f.m.phase() == Phase::Touchdown);
            if phase == Phase::Handover {
                f.w = -0.15;
                f.fly_until("handover", 5.0, |f| f.m.phase() == Phase::Handover);
                // The autopilot's LAND has the vehicle; it is still descending the last
                // centimetres, armed.
                assert_eq!(f.mode, Mode::Land);
            } else {
                f.w = 0.0;
            }
        }
        Phase::Released | Phase::Done => unreachable!("ends: see the exit tests"),
    }
    assert_eq!(f.m.phase(), phase, "reached");
    assert!(!f.m.exiting(), "{phase:?}: an exit began on the way");
    f
}

fn is_mode_request(a: &DroneAction) -> Option<Mode> {
    match a {
        Action::Mavlink(MavMessage::COMMAND_LONG(c))
            if c.command == MavCmd::MAV_CMD_DO_SET_MODE =>
        {
            Some(AP.copter().mode(c.param2 as u32))
        }
        _ => None,
    }
}

fn is_setpoint(a: &DroneAction) -> Option<f32> {
    match a {
        Action::Setpoint(MavMessage::SET_ATTITUDE_TARGET(s))
        | Action::Mavlink(MavMessage::SET_ATTITUDE_TARGET(s)) => Some(s.thrust),
        _ => None,
    }
}

fn to_autopilot(a: &DroneAction) -> bool {
    matches!(a, Action::Setpoint(_) | Action::Mavlink(_))
}

/// One case's conditions.
#[derive(Clone, Copy, Debug)]
struct Case {
    phase: Phase,
    telem: Telem,
    pilot: Pilot,
    peer: Peer,
    exit: ExitCause,
}

/// How a case went, for the properties.
struct Flown {
    name: String,
    f: Flight,
    /// Where the condition began: the time and the first action.
    condition_from: f64,
    start: usize,
    /// Where the exit began: the time and the first action after it.
    exit_t: f64,
    exit_from: usize,
    /// The autopilot's mode and arming as the daemon last heard them before the exit.
    at_exit: (Mode, bool),
    /// The exit the mission began by itself, if it did.
    ended_itself: Option<ExitCause>,
    cause: ExitCause,
    exit_report: ExitReport,
}

impl Flown {
    fn after(&self) -> &[Sent] {
        &self.f.sent[self.exit_from..]
    }
}

/// One case: the condition for [`CONDITION_S`] (or until an exit begins), then the exit
/// cause (if the mission has not ended itself), then the hand-over to its end, and the
/// properties checked.
fn case(phase: Phase, telem: Telem, pilot: Pilot, peer: Peer, exit: ExitCause) {
    let c = Case {
        phase,
        telem,
        pilot,
        peer,
        exit,
    };
    let flown = fly(c);
    pilot_wins(c, &flown);
    closed_link_gets_nothing(&flown);
    exit_asks_for_the_hold(c, &flown);
    nothing_descends_blind(c, &flown);
    operator_told_of_a_lost_boat(c, &flown);
}

fn fly(c: Case) -> Flown {
    let Case {
        phase,
        telem,
        pilot,
        peer,
        exit,
    } = c;
    let name =
        format!("phase {phase:?} telemetry {telem:?} mode {pilot:?} peer {peer:?} exit {exit:?}");
    let mut f = reach(phase);
    let start = f.sent.len();
    f.telem = telem;
    f.peer = peer;
    match pilot {
        Pilot::External => {}
        Pilot::Takes => {
            f.mode = PILOTS_MODE;
            f.pilot_holds = true;
        }
        Pilot::Refuses => f.refuse_modes = true,
    }
    let condition_from = f.t;
    let mut exit_at = None;
    let mut at_exit = (f.mode, f.armed);
    while f.t < condition_from + CONDITION_S && !f.m.exiting() {
        let before = f.sent.len();
        at_exit = (f.mode, f.armed);
        f.tick();
        if f.m.exiting() {
            exit_at = Some((f.t, before));
        }
    }
    let ended_itself = f.m.exit_cause();
    if !f.m.exiting() {
        at_exit = (f.mode, f.armed);
        exit_at = Some((f.t, f.sent.len()));
        match exit {
            ExitCause::MissionTimeout => {
                f.m.opts.timeout_s = f.t - 1e-3;
                f.m.handle_housekeeping(f.t);
            }
            ExitCause::MavlinkClosed => {
                f.link_closed = true;
                f.m.handle_exit(f.t, exit);
            }
            cause => f.m.handle_exit(f.t, cause),
        }
        f.collect();
    }
    let (exit_t, exit_from) = exit_at.expect("an exit began");
    let cause = f.m.exit_cause().expect("an exit began");
    assert!(
        ended_itself.is_some() || cause == exit,
        "{name}: ended by {cause:?}"
    );
    f.finish();
    // Nothing after the end.
    f.m.handle_tick(f.t + TS);
    f.m.handle_housekeeping(f.t + TS);
    f.m.handle_timeout(f.t + TS);
    assert!(f.m.poll_action().is_none(), "{name}: acted after the end");
    let exit_report =
        f.m.exit
            .as_ref()
            .map(|e| e.report(f.m.profile))
            .expect("exit report");
    Flown {
        name,
        f,
        condition_from,
        start,
        exit_t,
        exit_from,
        at_exit,
        ended_itself,
        cause,
        exit_report,
    }
}

/// The pilot wins: released at the first tick after the HEARTBEAT, nothing commanded after;
/// streaming under the pilot's mode, the external mode is not asked for again and again.
fn pilot_wins(c: Case, o: &Flown) {
    let name = &o.name;
    if c.pilot == Pilot::Takes && c.phase.commanding() {
        assert_eq!(o.cause, ExitCause::PilotTookOver, "{name}");
        assert!(
            o.exit_t <= o.condition_from + TS + 1e-9,
            "{name}: released at {:.2} s",
            o.exit_t
        );
        assert!(
            o.after()
                .iter()
                .all(|s| is_setpoint(&s.action).is_none() && is_mode_request(&s.action).is_none()),
            "{name}: a setpoint or mode request after the release"
        );
        assert_eq!(o.exit_report.requests, 0, "{name}");
        assert_eq!(o.exit_report.outcome, ExitOutcome::NotCommanding, "{name}");
    }
    if c.pilot == Pilot::Takes && c.phase == Phase::Streaming {
        let asked = o.f.sent[o.start..]
            .iter()
            .filter(|s| is_mode_request(&s.action) == Some(Mode::External))
            .count();
        assert!(
            asked <= 1,
            "{name}: asked for the external mode {asked} times"
        );
    }
}

/// A link that closed gets nothing more.
fn closed_link_gets_nothing(o: &Flown) {
    if o.cause != ExitCause::MavlinkClosed {
        return;
    }
    let name = &o.name;
    assert!(
        o.after().iter().all(|s| !to_autopilot(&s.action)),
        "{name}: wrote to a closed link"
    );
    assert!(
        matches!(
            o.exit_report.outcome,
            ExitOutcome::LinkClosed | ExitOutcome::NotCommanding
        ),
        "{name}: {:?}",
        o.exit_report.outcome
    );
}

/// Every exit while commanding asks for the hold (or LAND low over the deck) until shown;
/// no mode request over a vehicle the daemon was not flying.
fn exit_asks_for_the_hold(c: Case, o: &Flown) {
    let name = &o.name;
    let was_commanding = o.at_exit == (Mode::External, true);
    let link_open = o.cause != ExitCause::MavlinkClosed;
    let asked: Vec<Mode> = o
        .after()
        .iter()
        .filter_map(|s| is_mode_request(&s.action))
        .collect();
    if !(was_commanding && link_open) {
        assert!(
            asked.is_empty(),
            "{name}: a mode request over a vehicle the daemon was not flying (or a closed link)"
        );
        return;
    }
    assert!(!asked.is_empty(), "{name}: no mode request on exit");
    let low_over_deck =
        c.phase == Phase::Touchdown && c.telem == Telem::Fresh && c.peer == Peer::Fresh;
    if low_over_deck {
        assert!(
            asked.iter().all(|m| *m == Mode::Land),
            "{name}: asked {asked:?}"
        );
    } else {
        assert!(
            asked.iter().all(|m| matches!(m, Mode::Hold | Mode::Land)),
            "{name}: asked {asked:?}"
        );
    }
    let report = &o.exit_report;
    if c.pilot == Pilot::Refuses {
        assert_eq!(report.outcome, ExitOutcome::Unconfirmed, "{name}");
        assert!(
            report.requests >= 2,
            "{name}: asked only once against a refusal"
        );
    } else {
        assert_eq!(report.outcome, ExitOutcome::Confirmed, "{name}");
        assert_eq!(asked.len() as u32, report.requests, "{name}");
        assert_eq!(
            Some(o.f.mode),
            asked.last().copied(),
            "{name}: left in {:?}",
            o.f.mode
        );
    }
}

/// Without usable telemetry nothing descends (ArduPilot: thrust 0.5 is zero climb), and
/// while commanding it ends in the hand-over within its time.
fn nothing_descends_blind(c: Case, o: &Flown) {
    if c.telem == Telem::Fresh {
        return;
    }
    let name = &o.name;
    for s in &o.f.sent[o.start..] {
        if s.t > o.condition_from + TELEMETRY_STALE_AFTER_S + TS
            && let Some(thrust) = is_setpoint(&s.action)
        {
            assert!(
                thrust >= 0.5 - 1e-6,
                "{name}: thrust {thrust} at {:.2} s while blind",
                s.t
            );
        }
    }
    if c.phase.commanding() && c.pilot == Pilot::External {
        assert_eq!(o.ended_itself, Some(ExitCause::TelemetryLost), "{name}");
        let handed_over_after = o.exit_t - o.condition_from;
        assert!(
            (TELEMETRY_LOST_HANDOVER_S
                ..TELEMETRY_LOST_HANDOVER_S + TELEMETRY_STALE_AFTER_S + 2.0 * TS)
                .contains(&handed_over_after),
            "{name}: handed over after {handed_over_after:.2} s"
        );
    }
}

/// The boat lost while flying: the operator told.
fn operator_told_of_a_lost_boat(c: Case, o: &Flown) {
    if !(c.peer == Peer::Lost
        && c.phase == Phase::Active
        && c.telem == Telem::Fresh
        && c.pilot != Pilot::Takes)
    {
        return;
    }
    let told = o.f.sent.iter().any(|s| {
        matches!(&s.action, Action::Mavlink(MavMessage::STATUSTEXT(t)) if mav::statustext_text(t).contains("boat link lost"))
    });
    assert!(
        told,
        "{}: the operator was not told the boat link was lost",
        o.name
    );
}

const EXITS: [ExitCause; 4] = [
    ExitCause::Shutdown,
    ExitCause::MissionTimeout,
    ExitCause::MavlinkClosed,
    ExitCause::Failure,
];
const TELEMETRY: [Telem; 4] = [Telem::Fresh, Telem::Stale, Telem::Nan, Telem::Implausible];
const MODES: [Pilot; 3] = [Pilot::External, Pilot::Takes, Pilot::Refuses];
const PEERS: [Peer; 3] = [Peer::Fresh, Peer::Stale, Peer::Lost];

fn every_case_from(phase: Phase) {
    let mut n = 0;
    for telem in TELEMETRY {
        for pilot in MODES {
            for peer in PEERS {
                for exit in EXITS {
                    case(phase, telem, pilot, peer, exit);
                    n += 1;
                }
            }
        }
    }
    assert_eq!(n, 144);
}

#[test]
fn every_case_while_waiting_for_telemetry() {
    every_case_from(Phase::WaitingTelemetry);
}

#[test]
fn every_case_while_streaming() {
    every_case_from(Phase::Streaming);
}

#[test]
fn every_case_while_taking_off() {
    every_case_from(Phase::Takeoff);
}

#[test]
fn every_case_while_active() {
    every_case_from(Phase::Active);
}

#[test]
fn every_case_at_touchdown() {
    every_case_from(Phase::Touchdown);
}

#[test]
fn every_case_in_the_handover() {
    every_case_from(Phase::Handover);
}

/// GUID_OPTIONS bit 3 makes the thrust field raw thrust: the daemon says why, never asks for
/// the external mode, and leaves with `refused`.
#[test]
fn a_refused_parameter_never_takes_control() {
    let mut f = Flight::new(true);
    f.mode = Mode::Other(0);
    f.guid_options = 8.0;
    f.fly_until("refused", 10.0, |f| f.m.exiting());
    f.finish();
    assert!(f.sent.iter().all(|s| is_mode_request(&s.action).is_none()));
    let said_why = f.sent.iter().any(|s| {
        matches!(&s.action, Action::Mavlink(MavMessage::STATUSTEXT(t)) if mav::statustext_text(t).contains("refused: GUID_OPTIONS"))
    });
    assert!(said_why, "the operator was not told why");
    let report = f.m.into_report();
    assert_eq!(report.exit.map(|e| e.cause), Some(ExitCause::Refused));
    assert!(
        report
            .refused
            .is_some_and(|r| r.contains("GUID_OPTIONS = 8"))
    );
}

/// Started into a landing it crashed in twice (the copter flying in the external mode, 3 m
/// up), the daemon holds level for a second, says why, and hands over to the position hold
/// rather than resuming.
#[test]
fn a_daemon_in_a_crash_loop_hands_over_instead_of_resuming() {
    let mut f = Flight::with(false, None, true);
    f.fly_until("exit", 10.0, |f| f.m.exiting());
    assert!(f.t >= super::CRASH_LOOP_WAIT_S, "{}", f.t);
    f.fly_until("no timers", 10.0, |f| f.m.poll_timeout().is_none());
    let asked: Vec<Mode> = f
        .sent
        .iter()
        .filter_map(|s| is_mode_request(&s.action))
        .collect();
    assert_eq!(asked.first(), Some(&Mode::Hold), "{asked:?}");
    let said = f.sent.iter().any(|s| {
        matches!(&s.action, Action::Mavlink(MavMessage::STATUSTEXT(t)) if mav::statustext_text(t).contains("not resuming"))
    });
    assert!(said, "the operator was not told");
    // Only level holds were streamed: a thrust at the hover's.
    let report = f.m.into_report();
    assert_eq!(report.exit.map(|e| e.cause), Some(ExitCause::CrashLoop));
    assert!(!report.landed);
}

/// A 19 200 baud line cannot carry the telemetry at the floor (1 991 of 1 536 usable bytes
/// a second): the daemon says so with the numbers and never asks for the external mode.
#[test]
fn a_line_too_slow_for_the_telemetry_is_refused_with_its_numbers() {
    let mut f = Flight::on_line(true, Some(19_200));
    f.mode = Mode::Other(0);
    f.fly_until("refused", 10.0, |f| f.m.exiting());
    f.finish();
    assert!(f.sent.iter().all(|s| is_mode_request(&s.action).is_none()));
    let said = f.sent.iter().any(|s| {
        matches!(&s.action, Action::Mavlink(MavMessage::STATUSTEXT(t)) if mav::statustext_text(t).contains("refused: link budget"))
    });
    assert!(said, "the operator was not told why");
    let report = f.m.into_report();
    assert_eq!(report.exit.map(|e| e.cause), Some(ExitCause::Refused));
    let why = report.refused.expect("refused");
    assert!(
        why.contains("19200 baud") && why.contains("1991 bytes/s"),
        "{why}"
    );
}

/// A 38 400 baud line carries 33 Hz of the 50 Hz wanted: the daemon asks for 33 Hz, says
/// so, reports the budget and flies.
#[test]
fn a_slow_line_gets_a_lower_telemetry_rate() {
    let mut f = Flight::on_line(true, Some(38_400));
    f.fly_until("3 s", 4.0, |f| f.t >= 3.0);
    let intervals: Vec<(f32, f32)> = f
        .sent
        .iter()
        .filter_map(|s| match &s.action {
            Action::Mavlink(MavMessage::COMMAND_LONG(c))
                if c.command
                    == mavlink::dialects::ardupilotmega::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL =>
            {
                Some((c.param1, c.param2))
            }
            _ => None,
        })
        .collect();
    let position = f32::from(mav::LOCAL_POSITION_NED_ID as u16);
    let asked: Vec<f32> = intervals
        .iter()
        .filter(|(id, _)| *id == position)
        .map(|(_, us)| *us)
        .collect();
    assert!(!asked.is_empty(), "{intervals:?}");
    assert!(
        asked.iter().all(|us| (us - 1e6 / 33.0).abs() < 1.0),
        "{asked:?}"
    );
    let told = f.sent.iter().any(|s| {
        matches!(&s.action, Action::Mavlink(MavMessage::STATUSTEXT(t)) if mav::statustext_text(t).contains("telemetry 33 Hz"))
    });
    assert!(told, "the operator was not told of the lower rate");
    let report = f.m.into_report();
    let budget = report.link_budget.expect("budget");
    assert_eq!(
        (budget.baud, budget.telemetry_rate_hz, budget.lowered),
        (38_400, 33.0, true)
    );
    assert!(report.refused.is_none());
}

/// The autopilot's LAND finishes (it disarms): done, landed, and nothing asked of it after.
#[test]
fn a_landing_ends_in_the_autopilots_land_without_a_request() {
    let mut f = reach(Phase::Handover);
    f.h = 0.0;
    f.armed = false;
    let from = f.sent.len();
    f.fly_until("done", 2.0, |f| f.m.exiting());
    f.finish();
    assert!(
        f.sent[from..]
            .iter()
            .all(|s| is_mode_request(&s.action).is_none())
    );
    assert!(
        f.sent[from..]
            .iter()
            .all(|s| is_setpoint(&s.action).is_none())
    );
    let report = f.m.into_report();
    assert!(report.landed);
    assert_eq!(report.phase, Phase::Done);
    let exit = report.exit.expect("exit");
    assert_eq!(
        (exit.cause, exit.outcome),
        (ExitCause::Landed, ExitOutcome::NotCommanding)
    );
}

/// A daemon started under an autopilot already flying in the external mode (restarted in
/// flight) flies nothing but a level hold until the parameters are read.
#[test]
fn nothing_is_flown_before_the_parameters_are_read() {
    let mut f = Flight::new(false);
    f.answer_params = false;
    f.fly_until("5 s", 6.0, |f| f.t >= 5.0);
    assert_eq!(f.m.phase(), Phase::Streaming);
    let thrusts: Vec<f32> = f
        .sent
        .iter()
        .filter_map(|s| is_setpoint(&s.action))
        .collect();
    assert!(thrusts.len() > 50);
    assert!(
        thrusts.iter().all(|t| (t - 0.5).abs() < 1e-6),
        "climb or descent demanded under an unread mapping"
    );
    f.answer_params = true;
    f.fly_until("active", 3.0, |f| f.m.phase() == Phase::Active);
}

/// The MAVLink connection closed and the driver opened it again: the same hand-over as any
/// exit (BRAKE, asked for until shown); not opened again: nothing is written.
#[test]
fn a_link_opened_again_gets_the_hand_over() {
    for reopened in [true, false] {
        let mut f = reach(Phase::Active);
        let from = f.sent.len();
        f.link_closed = !reopened;
        f.m.handle_link_closed(f.t, reopened);
        f.collect();
        f.finish();
        let asked: Vec<Mode> = f.sent[from..]
            .iter()
            .filter_map(|s| is_mode_request(&s.action))
            .collect();
        let exit = f.m.into_report().exit.expect("exit");
        assert_eq!(exit.cause, ExitCause::MavlinkClosed);
        if reopened {
            assert_eq!(asked, vec![Mode::Hold]);
            assert_eq!(exit.outcome, ExitOutcome::Confirmed);
            assert_eq!(f.mode, Mode::Hold);
        } else {
            assert!(f.sent[from..].iter().all(|s| !to_autopilot(&s.action)));
            assert_eq!(exit.outcome, ExitOutcome::LinkClosed);
        }
    }
}

mod gusts;
mod link_latency;
mod position_suspect;
