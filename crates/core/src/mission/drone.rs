//! The drone daemon's supervisor, sans-IO: what it does with the autopilot's frames, the
//! boat's messages and the passing of time, from the first HEARTBEAT to the hand-over on exit.
//!
//! [`DroneMission`] holds the landing controller and everything the daemon decides about the
//! vehicle: which autopilot it listens to ([`VehicleLock`]), whether telemetry is usable (fresh,
//! finite, plausible: [`TelemetryGate`]), the mission phase ([`phase::decide`]), the
//! external-mode requests and arming, the failsafes, the STATUSTEXT for the operator and the
//! exit hand-over ([`ExitHandover`]). The driver (`runtime::drone`) hands in what it reads and
//! the time —
//!
//! - [`DroneMission::handle_mavlink`]: one frame from the autopilot link;
//! - [`DroneMission::handle_peer`]: one control message from the boat;
//! - [`DroneMission::handle_tick`]: the control period Ts has come round;
//! - [`DroneMission::handle_housekeeping`]: every [`HOUSEKEEPING_PERIOD_S`] (heartbeat,
//!   parameter and stream requests, the mission timeout);
//! - [`DroneMission::handle_exit`]: a way out the driver saw (shutdown, the link closed, a
//!   failed task);
//! - [`DroneMission::handle_timeout`]: the instant [`DroneMission::poll_timeout`] named;
//!
//! — and sends what [`DroneMission::poll_action`] gives out, in order, until
//! [`DroneMission::is_finished`]. No sockets, no tokio, no files: every path is a table test
//! (see the tests at the end, and `docs/design.md` for the phase chart).

use std::collections::VecDeque;

use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage, MavSeverity};
use serde::Serialize;
use tracing::{debug, info, warn};

use crate::config::Config;
use crate::control::PeerMessage;
use crate::control::drone::{UavController, UavMeasurement, UavMode, UavStep};
use crate::control::planner::{UavJob, UavJobDone};
use crate::control::tasks::Task;
use crate::heave::DeckMotion;
use crate::mavlink::{
    self as mav, Autopilot, Frames, GeoOrigin, Mode, ThrustMapping, VehicleProfile,
};
use crate::mission::exit::{
    ExitAction, ExitCause, ExitHandover, ExitOutcome, ExitReport, VehicleAtExit,
};
use crate::mission::lock::{self, LockStats, VehicleLock};
use crate::mission::phase::{self, Decision, Facts, Limits, Phase};
use crate::mission::record::{self as flightlog, DroneDecision};
use crate::mission::request::{ExternalModeRequests, StopReason};
use crate::mission::status::{StatusStats, StatusTexts};
use crate::mission::telemetry::{
    GateVerdict, TELEMETRY_LATE_AFTER_S, TELEMETRY_STALE_AFTER_S, Telemetry, TelemetryAction,
    TelemetryGate, TelemetryWatch, dead_reckoned,
};

/// Setpoints streamed before the external mode is requested.
pub const SETPOINTS_BEFORE_MODE_REQUEST: u64 = 10;
/// How long the daemon waits for the autopilot's parameters before it takes control with
/// the profile's defaults for those not read [s].
pub const PARAMS_WAIT_S: f64 = 5.0;
/// Telemetry rate asked of the autopilot [Hz].
pub const TELEMETRY_RATE_HZ: f64 = 50.0;
/// EXTENDED_SYS_STATE (the autopilot's landed state) rate asked of the autopilot [Hz].
pub const LANDED_STATE_RATE_HZ: f64 = 5.0;
/// At or above this height above the deck [m] the drone counts as airborne: no landing can
/// be declared before it has been (a ground start would otherwise be "landed" at once).
pub const AIRBORNE_HEIGHT_M: f64 = 0.5;
pub use crate::control::tasks::TAKEOFF_CLIMB_MPS;
/// How often the driver calls [`DroneMission::handle_housekeeping`] [s].
pub const HOUSEKEEPING_PERIOD_S: f64 = 0.5;
/// The onboard HEARTBEAT's period, and that of the parameter, origin and stream requests [s].
pub const HEARTBEAT_PERIOD_S: f64 = 1.0;
/// While streaming, the LAND request on contact and the arm request repeat this often [s].
pub const COMMAND_REPEAT_S: f64 = 1.0;
/// "Waiting for the pilot to arm" is logged this often [s].
const ARM_NOTICE_EVERY_S: f64 = 5.0;

/// What the supervisor needs beyond the configuration.
#[derive(Clone, Debug)]
pub struct MissionOptions {
    pub autopilot: Autopilot,
    /// Arm and take control without a pilot; from the ground, take off.
    pub allow_arm: bool,
    /// Height above the deck [m] of the daemon's own take-off (`None`: `safety.hs_m`).
    pub takeoff_height_m: Option<f64>,
    pub frames: Frames,
    /// Stop after this long even if not landed [s].
    pub timeout_s: f64,
    /// Whether the driver keeps a decision log: without one no records are built.
    pub log_decisions: bool,
}

/// What the supervisor asks of the driver, in the order it is to be done.
#[derive(Debug)]
pub enum Action {
    /// This control tick's setpoint (SET_ATTITUDE_TARGET) for the autopilot.
    Setpoint(MavMessage),
    /// Any other frame for the autopilot (mode, arm, requests, heartbeat, STATUSTEXT).
    Mavlink(MavMessage),
    /// The autopilot locked onto: address the link's commands to this system.
    Target(u8),
    /// A control message for the boat.
    Peer(PeerMessage),
    /// Tell the boat the drone has finished (`landed`: on the deck).
    PeerFinished { landed: bool },
    /// A cascading outer solve to run off the control path; its result comes back through
    /// [`DroneMission::handle_job_result`].
    Solve(UavJob),
    /// A decision record for the flight log.
    Log(Box<DroneDecision>),
}

/// What the daemon did (`uav --json`: `drone`). Field names are a stable interface.
#[derive(Clone, Debug, Default, Serialize)]
pub struct DroneReport {
    pub phase: Phase,
    pub landed: bool,
    /// Time [s] since start at which the controller saw the drone at the landed height.
    pub landing_time_s: Option<f64>,
    /// Time [s] since start at which the MPC took control (the autopilot in the external
    /// mode, the drone airborne: after the take-off when there was one).
    pub active_since_s: Option<f64>,
    /// Time [s] since start at which the daemon's own take-off began, if it took off.
    pub takeoff_since_s: Option<f64>,
    /// What decided the landing: the drone at the landed height within the landing radius
    /// of a fresh boat estimate (`landed_distance_m` from it, `landed_boat_age_s` old).
    pub landed_distance_m: Option<f64>,
    pub landed_boat_age_s: Option<f64>,
    /// What confirmed contact with the deck: `autopilot_landed_state` (EXTENDED_SYS_STATE
    /// on ground), `stopped_at_deck` (own height ≤ contact height, no longer descending) or
    /// `timeout` (the touchdown phase ran out).
    pub contact_evidence: Option<&'static str>,
    /// Distance [m] from the boat's latest estimate at contact: `landed` also needs it within
    /// the landing radius.
    pub contact_distance_m: Option<f64>,
    pub setpoints_sent: u64,
    /// From each control tick's scheduled instant to its setpoint handed to the MAVLink
    /// socket [ms] (wake-up, solves and all the step does): p50, p99, max.
    pub setpoint_latency_ms: crate::stats::Percentiles,
    pub steps: u64,
    pub solver_failures: u64,
    pub fallback_steps: u64,
    pub stale_telemetry_steps: u64,
    /// Level hover setpoints sent while telemetry was stale or unusable.
    pub hover_setpoints: u64,
    /// Telemetry samples refused as implausible (a jump no vehicle can make).
    pub implausible_telemetry: u64,
    pub mavlink_parse_errors: u64,
    /// What MAVLink signing signed, accepted and refused (`null` without signing).
    pub mavlink_signing: Option<crate::mavlink::signing::SigningStats>,
    /// The autopilot parameters read at start (`mav::required_params`), as used.
    pub autopilot_params: std::collections::BTreeMap<String, f32>,
    /// Errors reading the peer socket (counted; the link's staleness is the failsafe).
    pub peer_socket_errors: u64,
    /// How the daemon ended and what it left the autopilot in (`mission::exit`).
    pub exit: Option<ExitReport>,
    /// The autopilot locked onto and the MAVLink frames dropped as not its
    /// (`mission::telemetry`).
    pub vehicle_lock: LockStats,
    /// STATUSTEXT sent to the autopilot for the operator, and dropped by the rate limit.
    pub statustext: StatusStats,
    /// Parameters the daemon flew with although the controller's model was identified at
    /// other values (`AutopilotParams::model_warnings`), one line each.
    pub autopilot_param_warnings: Vec<String>,
    /// Why the daemon refused to take control (a parameter the mapping cannot work with).
    pub refused: Option<String>,
    /// Why the daemon stopped asking for the external mode: the autopilot refused it or
    /// the pilot chose another mode (`mission::request`).
    pub external_mode_refused: Option<StopReason>,
    /// The downward rangefinder's correction of the height over the deck
    /// ([`crate::rangefinder`]); `null` when no reading was used.
    pub rangefinder: Option<crate::rangefinder::RangefinderReport>,
    /// Log records (`.tlog` frames, decision records) dropped because a log's writer thread
    /// fell behind (`crate::logsink`): the control loop never waits for a disk.
    pub log_records_dropped: u64,
    /// MAVLink frames written to the `.tlog` (0 without logs).
    pub tlog_frames: u64,
    pub link: crate::link::session::LinkStats,
}

/// Failsafe episodes already told to the operator (one STATUSTEXT at each start).
#[derive(Default)]
struct Told {
    stale: bool,
    peer_lost: bool,
    fallback: bool,
}

/// The drone daemon's supervisor (module docs).
pub struct DroneMission {
    opts: MissionOptions,
    /// The autopilot's modes, parameters and identity.
    profile: &'static VehicleProfile,
    uav: UavController,
    thrust: ThrustMapping,
    ts_s: f64,
    telemetry_lost_climb_mps: f64,
    exit_land_below_m: f64,
    limits: Limits,
    geometry: crate::safety::SafetyGeometry,
    tel: Telemetry,
    lock: VehicleLock,
    gate: TelemetryGate,
    watch: TelemetryWatch,
    requests: ExternalModeRequests,
    status: StatusTexts,
    phase: Phase,
    report: DroneReport,
    last_heartbeat_s: f64,
    last_mode_request_s: f64,
    last_arm_notice_s: f64,
    rate_requests: u32,
    first_heard_s: Option<f64>,
    params_taken: bool,
    /// Whether the drone has been airborne under this daemon (or was when it first saw it).
    airborne: bool,
    /// Whether the daemon has seen the vehicle disarmed: then it was on the ground, and once
    /// armed it takes off before the MPC flies, whatever the height estimate says (PX4's
    /// EKF can read a metre, climbing, in the second after boot: a CI run armed then, counted
    /// the drone airborne and let the MPC fly it from the ground).
    seen_disarmed: bool,
    /// Within the landing radius of the boat estimate at the last step (a downward
    /// rangefinder then sees the deck).
    over_deck: bool,
    last_height_m: Option<f64>,
    told: Told,
    exit: Option<ExitHandover>,
    actions: VecDeque<Action>,
}

impl DroneMission {
    /// A supervisor for `uav` under `config` (already [`Config::for_autopilot`]), starting in
    /// [`Phase::WaitingTelemetry`] at time 0.
    pub fn new(config: &Config, uav: UavController, opts: MissionOptions) -> Self {
        let takeoff_height_m = opts.takeoff_height_m.unwrap_or(config.safety.hs_m);
        let keep_asking = opts.allow_arm || config.failsafe.keep_requesting_external_mode;
        Self {
            thrust: ThrustMapping::new(opts.autopilot, config.uav.g_mps2),
            ts_s: config.timing.ts_s,
            telemetry_lost_climb_mps: config.failsafe.telemetry_lost_climb_mps,
            exit_land_below_m: config.failsafe.exit_land_below_m,
            limits: Limits {
                landed_height_m: config.safety.landed_height_m,
                landing_radius_m: config.safety.dl_m,
                takeoff_height_m,
            },
            geometry: crate::safety::SafetyGeometry::new(config),
            tel: Telemetry::default(),
            lock: VehicleLock::new(opts.autopilot.copter()),
            profile: opts.autopilot.copter(),
            gate: TelemetryGate::default(),
            watch: TelemetryWatch::default(),
            requests: ExternalModeRequests::new(keep_asking),
            status: StatusTexts::default(),
            phase: Phase::WaitingTelemetry,
            report: DroneReport::default(),
            last_heartbeat_s: f64::NEG_INFINITY,
            last_mode_request_s: f64::NEG_INFINITY,
            last_arm_notice_s: f64::NEG_INFINITY,
            rate_requests: 0,
            first_heard_s: None,
            params_taken: false,
            airborne: false,
            seen_disarmed: false,
            over_deck: false,
            last_height_m: None,
            told: Told::default(),
            exit: None,
            actions: VecDeque::new(),
            uav,
            opts,
        }
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The autopilot's local-frame origin once known (the driver sends it to the boat).
    pub fn origin(&self) -> Option<GeoOrigin> {
        self.tel.origin
    }

    /// Whether an exit has begun (the driver then stops ticking and reading the boat).
    pub fn exiting(&self) -> bool {
        self.exit.is_some()
    }

    /// Whether the daemon has finished: an exit began and its hand-over ended.
    pub fn is_finished(&self) -> bool {
        self.exit.as_ref().is_some_and(|e| e.is_done())
    }

    /// Why it is ending, once an exit has begun.
    pub fn exit_cause(&self) -> Option<ExitCause> {
        self.exit.as_ref().map(|e| e.cause())
    }

    /// The next action, in order (call until `None` after every `handle_*`).
    pub fn poll_action(&mut self) -> Option<Action> {
        self.actions.pop_front()
    }

    /// The next instant [s] at which [`Self::handle_timeout`] has something to do, besides
    /// the ticks and housekeeping the driver calls anyway; `None` once finished (or before
    /// an exit, where the ticks are all it takes).
    pub fn poll_timeout(&self) -> Option<f64> {
        let exit = self.exit.as_ref()?.poll_timeout()?;
        Some(self.status.poll_timeout().map_or(exit, |s| s.min(exit)))
    }

    /// The time named by [`Self::poll_timeout`] has come (or any later one).
    pub fn handle_timeout(&mut self, now_s: f64) {
        let Some(mut exit) = self.exit.take() else {
            return;
        };
        // While the link is there, the operator's queue at its own rate.
        let link_open = exit.link_open();
        if link_open {
            self.tell_operator(now_s);
        }
        while let Some(action) = exit.poll_action(now_s) {
            let Some(sys) = self.tel.system_id else { break };
            match action {
                ExitAction::RequestMode(m) => {
                    self.request_mode(m, sys);
                }
                ExitAction::HoldSetpoint => {
                    if let Some(hold) = self.uav.telemetry_hold(now_s, 0.0) {
                        self.mavlink(mav::attitude_target(&hold, &self.thrust, sys, ms(now_s)));
                        self.report.setpoints_sent += 1;
                        self.report.hover_setpoints += 1;
                    }
                }
            }
        }
        let finished = exit.is_done();
        self.exit = Some(exit);
        if finished {
            // What is still due for the operator (a refusal, the last phase) goes too.
            if link_open {
                self.tell_operator(now_s);
            }
            self.log_exit();
        }
    }

    /// One frame from the autopilot link (`system_id`, `component_id` as on the wire).
    pub fn handle_mavlink(
        &mut self,
        now_s: f64,
        system_id: u32,
        component_id: u8,
        message: &MavMessage,
    ) {
        if !self.take_in(system_id, component_id, message) {
            return;
        }
        let streaming = self.phase == Phase::Streaming && self.exit.is_none();
        // Before anything else, the answers to the external-mode requests.
        if let (true, MavMessage::COMMAND_ACK(a)) = (streaming, message)
            && a.command == MavCmd::MAV_CMD_DO_SET_MODE
        {
            self.requests.handle_ack(a.result);
        }
        let heartbeat = matches!(message, MavMessage::HEARTBEAT(_));
        self.tel.take(system_id, message, now_s, self.profile);
        if heartbeat {
            if streaming {
                self.requests.handle_mode(self.tel.mode);
            }
            if let Some(exit) = self.exit.as_mut() {
                let was_done = exit.is_done();
                exit.handle_heartbeat(now_s, self.tel.mode);
                if !was_done && exit.is_done() {
                    self.handle_timeout(now_s);
                }
            }
        }
    }

    /// A frame from the autopilot link that did not parse (counted).
    pub fn handle_mavlink_error(&mut self) {
        self.report.mavlink_parse_errors += 1;
    }

    /// One control message from the boat.
    pub fn handle_peer(&mut self, message: PeerMessage) {
        if self.exit.is_none() {
            self.uav.handle_peer(message);
        }
    }

    /// The link to the boat opened a new session in place of the old: the boat daemon
    /// restarted. The controller counts the link lost until the new session's data arrive.
    pub fn handle_peer_restart(&mut self) {
        self.uav.handle_peer_restart();
    }

    /// An outer solve handed out by [`Action::Solve`] has finished.
    pub fn handle_job_result(&mut self, done: UavJobDone) {
        self.uav.handle_job_result(done);
        self.transmit();
    }

    /// A way out the driver saw at `now_s` (shutdown, the MAVLink link closed, a failed
    /// task). The first exit wins; later ones are ignored.
    pub fn handle_exit(&mut self, now_s: f64, cause: ExitCause) {
        self.begin_exit(now_s, cause, cause != ExitCause::MavlinkClosed);
    }

    /// The MAVLink connection closed at `now_s`; `reopened`: the driver has opened it again
    /// (then the hand-over asks the autopilot as on any exit; else nothing can be asked).
    pub fn handle_link_closed(&mut self, now_s: f64, reopened: bool) {
        self.begin_exit(now_s, ExitCause::MavlinkClosed, reopened);
    }

    fn begin_exit(&mut self, now_s: f64, cause: ExitCause, link_open: bool) {
        if self.exit.is_some() {
            return;
        }
        let vehicle = VehicleAtExit {
            mode: self.tel.mode,
            armed: self.tel.armed,
            over_deck: self.over_deck,
            height_m: self.last_height_m,
        };
        let exit = ExitHandover::new(
            cause,
            &vehicle,
            self.exit_land_below_m,
            self.ts_s,
            link_open,
            now_s,
        );
        if !exit.is_done() {
            warn!(cause = cause.name(), "leaving the vehicle to the autopilot");
            let asked = exit.report(self.profile).mode_requested.unwrap_or_default();
            self.status.say(
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!("exit {}: {asked}", cause.name()),
            );
        }
        self.exit = Some(exit);
        self.handle_timeout(now_s);
    }

    /// Every [`HOUSEKEEPING_PERIOD_S`]: the onboard HEARTBEAT, the parameter, origin and
    /// stream requests, and the mission timeout.
    pub fn handle_housekeeping(&mut self, now_s: f64) {
        if self.exit.is_some() {
            return;
        }
        if now_s - self.last_heartbeat_s >= HEARTBEAT_PERIOD_S {
            self.last_heartbeat_s = now_s;
            self.mavlink(mav::onboard_heartbeat());
            if let Some(sys) = self.tel.system_id {
                self.first_heard_s.get_or_insert(now_s);
                if !self.params_taken {
                    for name in self.tel.params.missing(self.profile) {
                        self.mavlink(mav::param_request_read(sys, name));
                    }
                }
                if self.tel.origin.is_none() {
                    self.mavlink(mav::request_message(sys, mav::GPS_GLOBAL_ORIGIN_ID));
                }
                // Ask in the first seconds whatever comes (a stream at the right rate may be
                // someone else's request), then again each second while the rates are wrong:
                // a request can be lost, an autopilot can restart.
                self.rate_requests += 1;
                let slow = self
                    .tel
                    .position
                    .as_ref()
                    .is_none_or(|(at, _)| now_s - at > 2.0 / TELEMETRY_RATE_HZ);
                if self.rate_requests <= 3 || slow {
                    self.mavlink(mav::set_message_interval(sys, 32, TELEMETRY_RATE_HZ));
                    self.mavlink(mav::set_message_interval(sys, 30, TELEMETRY_RATE_HZ));
                    self.mavlink(mav::set_message_interval(
                        sys,
                        mav::EXTENDED_SYS_STATE_ID,
                        LANDED_STATE_RATE_HZ,
                    ));
                }
            }
        }
        if now_s > self.opts.timeout_s {
            warn!("mission timeout after {now_s:.1} s");
            self.handle_exit(now_s, ExitCause::MissionTimeout);
        }
    }

    /// The control period has come round at `now_s`: one step of the mission.
    pub fn handle_tick(&mut self, now_s: f64) {
        if self.exit.is_some() {
            return;
        }
        let t = now_s;
        self.report.steps += 1;
        self.tell_operator(t);
        let Some(sys) = self.tel.system_id else {
            return;
        };
        // The pilot took over: stop at once, whatever the telemetry (the HEARTBEAT is all it
        // takes; a stall must not keep the daemon commanding, and then asking for a position
        // hold over the pilot's choice).
        if phase::released(self.phase, self.tel.mode) {
            warn!(mode = ?self.tel.mode, "autopilot left the external mode: releasing control");
            self.set_phase(Phase::Released, t);
            return self.handle_exit(t, ExitCause::PilotTookOver);
        }
        let (fresh, usable) = self.usable_measurement(t);
        // Telemetry fault while commanding: the autopilot would fly on with the last setpoint
        // (ArduPilot for GUID_TIMEOUT, 3 s; PX4 for COM_OF_LOSS_T), which may be a descent.
        // Hold instead: level, the last heading, climbing at
        // failsafe.telemetry_lost_climb_mps; after TELEMETRY_LOST_HANDOVER_S ask for the
        // autopilot's own position hold.
        let watched = self.watch.on_step(
            t,
            self.phase,
            usable.is_some(),
            self.tel.mode,
            self.tel.armed,
        );
        match watched {
            TelemetryAction::Fly | TelemetryAction::Wait => {}
            TelemetryAction::HandOver => {
                warn!(
                    stale_s = self.watch.stale_for_s(t),
                    "telemetry lost: handing over to the autopilot's position hold"
                );
                self.set_phase(Phase::Released, t);
                return self.handle_exit(t, ExitCause::TelemetryLost);
            }
            TelemetryAction::Hold => {
                let climb = self.telemetry_lost_climb_mps;
                if let Some(hold) = self.uav.telemetry_hold(t, climb) {
                    let setpoint = mav::attitude_target(&hold, &self.thrust, sys, ms(t));
                    self.actions.push_back(Action::Setpoint(setpoint));
                    self.report.setpoints_sent += 1;
                    self.report.hover_setpoints += 1;
                }
            }
        }
        if !fresh {
            if self.phase != Phase::WaitingTelemetry {
                self.log(|me| DroneDecision {
                    k: me.report.steps,
                    t_s: t,
                    phase: me.phase.name().into(),
                    mode: "telemetry_stale".into(),
                    ..DroneDecision::default()
                });
                self.report.stale_telemetry_steps += 1;
                let n = self.report.stale_telemetry_steps;
                if n == 1 || n.is_multiple_of(20) {
                    warn!("telemetry stale: holding level, climbing slowly");
                }
                if !self.told.stale {
                    self.told.stale = true;
                    self.status.say(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        "telemetry stale: holding, climbing",
                    );
                }
            }
            return;
        }
        self.told.stale = false;
        let Some(mut m) = usable else {
            self.report.stale_telemetry_steps += 1;
            return;
        };
        // Over the deck, a downward rangefinder corrects the autopilot's height.
        let (roll, pitch) = self
            .tel
            .attitude
            .as_ref()
            .map_or((0.0, 0.0), |(_, a)| (a.roll.into(), a.pitch.into()));
        // The rangefinder measures the height above the deck where it is now: the
        // correction works on the height relative to the predicted deck.
        let deck_z = self.uav.deck_at(t).map_or(0.0, |d| d.z_m);
        m.vertical.h = deck_z
            + self
                .tel
                .deck_height
                .correct(t, m.vertical.h - deck_z, roll, pitch, self.over_deck);
        self.last_height_m = Some(m.vertical.h);
        if self.phase == Phase::WaitingTelemetry {
            self.set_phase(Phase::Streaming, t);
        }
        // Airborne: armed, not reported on the ground, and up. A disarmed vehicle is on the
        // ground whatever its estimate says (PX4's EKF reads a metre of height in its first
        // second, before it converges).
        if !self.tel.armed && self.phase == Phase::Streaming {
            self.seen_disarmed = true;
        }
        if !self.airborne
            && self.tel.armed
            && !self.tel.on_ground
            && m.vertical.h >= AIRBORNE_HEIGHT_M
        {
            self.airborne = true;
        }
        match self.phase {
            Phase::Done => return self.handle_exit(t, ExitCause::Landed),
            Phase::Handover => return self.handover_step(t, sys, &m),
            _ => {}
        }
        self.control_step(t, sys, m);
    }

    /// Position and attitude both fresh (an old attitude is stale telemetry too, and a
    /// missing one is no heading), and then the measurement if it is finite and plausible.
    fn usable_measurement(&mut self, t: f64) -> (bool, Option<UavMeasurement>) {
        let fresh_within = |at: f64| t - at <= TELEMETRY_STALE_AFTER_S;
        let (Some((pos_at, pos)), Some((att_at, att))) = (&self.tel.position, &self.tel.attitude)
        else {
            return (false, None);
        };
        if !fresh_within(*pos_at) || !fresh_within(*att_at) {
            return (false, None);
        }
        let Some(m) =
            mav::measurement(pos, att, &self.opts.frames).map(|m| dead_reckoned(m, t - pos_at))
        else {
            return (true, None);
        };
        let accepted = match self.gate.check(t, m) {
            GateVerdict::Plausible => Some(m),
            GateVerdict::Reset => {
                warn!(
                    h = m.vertical.h,
                    px = m.planar.px,
                    py = m.planar.py,
                    "telemetry jumped and stayed there: accepting it as a position reset"
                );
                Some(m)
            }
            GateVerdict::Implausible => {
                self.report.implausible_telemetry += 1;
                let n = self.report.implausible_telemetry;
                if n == 1 || n.is_multiple_of(20) {
                    warn!(
                        h = m.vertical.h,
                        px = m.planar.px,
                        py = m.planar.py,
                        "implausible telemetry (a jump no vehicle can make): holding"
                    );
                }
                None
            }
        };
        (true, accepted)
    }

    /// After contact: the autopilot's LAND finishes; done once it says the vehicle is down.
    /// No setpoint; the decision log still gets the step (mode `autopilot_land`), so that it
    /// runs to the end of the flight.
    fn handover_step(&mut self, t: f64, sys: u8, m: &UavMeasurement) {
        self.log(|me| DroneDecision {
            k: me.report.steps,
            t_s: t,
            phase: me.phase.name().into(),
            mode: "autopilot_land".into(),
            own: Some(drone_state(m)),
            ..DroneDecision::default()
        });
        if self.tel.mode != Some(Mode::Land) && t - self.last_mode_request_s > COMMAND_REPEAT_S {
            self.last_mode_request_s = t;
            self.request_mode(Mode::Land, sys);
        }
        let landing_over = self.facts(t, m);
        if phase::decide(self.phase, &landing_over, &self.limits) == Decision::Done {
            info!("autopilot reports the vehicle on the deck");
            if self.tel.armed && self.opts.allow_arm {
                self.mavlink(mav::arm(sys, false));
            }
            self.set_phase(Phase::Done, t);
        }
    }

    /// Streaming, taking off, active, touching down: the controller's step, the driver's
    /// overrides, the setpoint, and the phase rules on what is known now.
    fn control_step(&mut self, t: f64, sys: u8, m: UavMeasurement) {
        // Telemetry late (a stall beginning; it is dead-reckoned until stale): stop
        // descending now, not once it is stale — a real ArduCopter needs a second or more to
        // turn a descent into a climb.
        let telemetry_age = self.tel.position.as_ref().map_or(0.0, |(at, _)| t - at);
        let late = telemetry_age > TELEMETRY_LATE_AFTER_S;
        let step = self.uav.step_task(t, &m, self.task(), late);
        self.transmit();
        if let Some(j) = self.uav.poll_job() {
            self.actions.push_back(Action::Solve(j));
        }
        if self.report.steps.is_multiple_of(20) {
            debug!(
                t_s = t,
                h = m.vertical.h,
                w = m.vertical.w,
                px = m.planar.px,
                py = m.planar.py,
                mode = ?step.report.mode,
                plan_index = ?step.report.plan_index,
                peer_age = ?step.report.peer_age_steps,
                in_zone = step.report.stages_in_zone,
                "control"
            );
        }
        if let Some(why) = &step.report.failure {
            warn!(t_s = t, mode = ?step.report.mode, reason = %why, "solve failed");
        }
        let fallback = matches!(step.report.mode, UavMode::Fallback);
        if fallback {
            self.report.fallback_steps += 1;
        }
        if fallback && !self.told.fallback {
            self.status.say(
                MavSeverity::MAV_SEVERITY_WARNING,
                "solve failed: following the last plan",
            );
        }
        self.told.fallback = fallback;
        if step.report.peer_lost && !self.told.peer_lost {
            self.status.say(
                MavSeverity::MAV_SEVERITY_WARNING,
                "boat link lost: climbing to safe height",
            );
        }
        self.told.peer_lost = step.report.peer_lost;
        let setpoint = mav::attitude_target(&step.attitude, &self.thrust, sys, ms(t));
        self.actions.push_back(Action::Setpoint(setpoint));
        self.report.setpoints_sent += 1;
        self.log_step(t, &m, &step);
        self.advance(t, sys, &m, &step);
    }

    /// What the drone flies in this phase: on the ground before the take-off, level and
    /// asking to descend (nothing lifts off); during the take-off, a level climb; in the air
    /// before the thrust mapping's parameters are read (the autopilot not yet in the
    /// external mode), level and holding height; over the deck, the touchdown; else the
    /// landing. The MPC's commands wait until the drone is up.
    fn task(&self) -> Task {
        match self.phase {
            Phase::Streaming if !self.airborne => Task::Grounded,
            Phase::Streaming if !self.params_taken => Task::Level,
            Phase::Takeoff => Task::TakeOff,
            Phase::Touchdown => Task::Touchdown,
            _ => Task::Land,
        }
    }

    /// The phase rules (mission::phase) on what is known after a control step, and what the
    /// decision leads to.
    fn advance(&mut self, t: f64, sys: u8, m: &UavMeasurement, step: &UavStep) {
        // How old the newest boat datagram is, unless the controller counts the link as
        // lost: a plan the boat still re-broadcasts is as fresh as the link, however long
        // ago it was made (the plan-exchanging algorithms keep plans for seconds), and a
        // report that took up to the delay limit to come is usable.
        let boat_fresh = step
            .report
            .link_age_steps
            .filter(|_| !step.report.peer_lost)
            .map(|l| l as f64 * self.ts_s);
        let boat_distance = step.report.boat_estimate.map(|b| b.distance(&m.planar));
        self.over_deck = boat_distance.is_some_and(|d| d <= self.limits.landing_radius_m);
        let now_known = Facts {
            boat: boat_distance.zip(boat_fresh),
            touchdown_for_s: self.report.landing_time_s.map_or(0.0, |since| t - since),
            ..self.facts(t, m)
        };
        let mut decision = phase::decide(self.phase, &now_known, &self.limits);
        // Nothing is flown before the parameters the thrust mapping depends on are read (or
        // waited for), even when the autopilot is already in the external mode and armed (a
        // daemon restarted in flight).
        if self.phase == Phase::Streaming && (decision == Decision::Stay || !self.params_taken) {
            self.take_control(t, sys);
            if self.exit.is_some() {
                return;
            }
            if !self.params_taken {
                decision = Decision::Stay;
            }
        }
        match decision {
            Decision::Stay | Decision::Done => {}
            Decision::TakeOff => {
                info!(
                    target_m = self.limits.takeoff_height_m,
                    "taking off: level climb before the MPC flies"
                );
                self.report.takeoff_since_s = Some(t);
                self.set_phase(Phase::Takeoff, t);
            }
            Decision::Activate => {
                self.report.active_since_s = Some(t);
                self.set_phase(Phase::Active, t);
            }
            // Landed: at the landed height, having been airborne, within the landing radius
            // of a boat estimate that is not older than the lost-link limit.
            Decision::Touchdown {
                distance_m: d,
                boat_age_s: age,
            } => {
                self.report.landed = true;
                self.report.landing_time_s = Some(t);
                self.report.landed_distance_m = Some(d);
                self.report.landed_boat_age_s = Some(age);
                info!(
                    distance_m = d,
                    boat_age_s = age,
                    "at the landed height on the deck"
                );
                self.status.say(
                    MavSeverity::MAV_SEVERITY_NOTICE,
                    &format!("on deck {d:.2} m off centre"),
                );
                self.set_phase(Phase::Touchdown, t);
            }
            // Contact: the autopilot says so, or the drone is at the deck and no longer
            // descending; or the touchdown takes too long. Then the autopilot's own landing
            // finishes (disarm). On the deck means within the landing radius of the boat's
            // latest estimate at contact too.
            Decision::Contact {
                evidence,
                on_deck,
                distance_m,
            } => {
                self.report.contact_distance_m = distance_m;
                if on_deck {
                    info!(evidence, distance_m = ?distance_m, "deck contact");
                    self.status.say(
                        MavSeverity::MAV_SEVERITY_NOTICE,
                        &format!("contact ({evidence}): LAND"),
                    );
                } else {
                    self.report.landed = false;
                    warn!(evidence, distance_m = ?distance_m, "contact off the deck: not landed");
                    self.status.say(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "contact off the deck: LAND",
                    );
                }
                self.report.contact_evidence = Some(evidence);
                // The boat holds its course until now: the drone's last steps need fresh
                // boat data.
                self.actions
                    .push_back(Action::PeerFinished { landed: true });
                self.last_mode_request_s = t;
                self.request_mode(Mode::Land, sys);
                self.set_phase(Phase::Handover, t);
            }
        }
    }

    /// Streaming, nothing else to decide: read the parameters the thrust mapping needs, then
    /// ask for the external mode, then arm (a disarmed vehicle can change mode; an armed one
    /// on the ground must not wait long for a climb demand).
    fn take_control(&mut self, t: f64, sys: u8) {
        if !self.params_taken {
            // Without an answer within PARAMS_WAIT_S, the profile's defaults.
            let waited = self.first_heard_s.is_some_and(|f| t - f >= PARAMS_WAIT_S);
            let missing = self.tel.params.missing(self.profile);
            if missing.is_empty() || waited {
                self.take_params(&missing);
                if let Some(why) = self.tel.params.refusal(self.profile, self.ts_s) {
                    warn!("refusing to take control: {why}");
                    self.status.say(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        &format!("refused: {why}"),
                    );
                    self.report.refused = Some(why);
                    self.handle_exit(t, ExitCause::Refused);
                }
            }
            return;
        }
        if self.report.setpoints_sent < SETPOINTS_BEFORE_MODE_REQUEST {
            return;
        }
        if self.requests.due(t, self.tel.mode) {
            self.request_mode(Mode::External, sys);
        } else if self.tel.mode == Some(Mode::External)
            && t - self.last_mode_request_s > COMMAND_REPEAT_S
        {
            self.last_mode_request_s = t;
            if self.opts.allow_arm {
                self.mavlink(mav::arm(sys, true));
            } else if t - self.last_arm_notice_s >= ARM_NOTICE_EVERY_S {
                self.last_arm_notice_s = t;
                info!("in the external mode, disarmed: waiting for the pilot to arm");
            }
        }
        if let Some(why) = self.requests.stopped()
            && self.report.external_mode_refused.is_none()
        {
            warn!(reason = ?why, "the pilot or the autopilot said no to the external mode: no more requests");
            self.status.say(
                MavSeverity::MAV_SEVERITY_WARNING,
                "external mode refused: not asking again",
            );
            self.report.external_mode_refused = Some(why.clone());
        }
    }

    /// The autopilot's parameters into the thrust mapping and the report.
    fn take_params(&mut self, missing: &[&str]) {
        self.params_taken = true;
        self.tel.params.apply(&mut self.thrust);
        self.report.autopilot_params = self.tel.params.values.clone();
        info!(
            params = ?self.tel.params.values,
            speed_up_mps = self.thrust.speed_up_mps,
            speed_dn_mps = self.thrust.speed_dn_mps,
            hover_thrust = self.thrust.hover_thrust,
            "autopilot parameters"
        );
        if !missing.is_empty() {
            warn!(
                ?missing,
                "autopilot parameters not read: flying with the profile's defaults for them"
            );
        }
        for why in self.tel.params.model_warnings(self.opts.autopilot) {
            warn!("autopilot parameter: {why}");
            self.report.autopilot_param_warnings.push(why);
        }
    }

    /// The report, once finished (the driver adds what only it measures: latencies, log and
    /// link figures).
    pub fn into_report(mut self) -> DroneReport {
        self.report.phase = self.phase;
        self.report.exit = self.exit.as_ref().map(|e| e.report(self.profile));
        self.report.statustext = self.status.stats().clone();
        self.report.vehicle_lock = self.lock.stats().clone();
        self.report.rangefinder = self.tel.deck_height.report();
        self.report.solver_failures = self.uav.failures();
        self.report
    }

    fn log_exit(&self) {
        let Some(exit) = &self.exit else { return };
        let exit = exit.report(self.profile);
        match exit.outcome {
            ExitOutcome::Confirmed => {
                info!(cause = exit.cause.name(), mode = ?exit.mode_requested, after_s = ?exit.after_s, "the autopilot took over")
            }
            ExitOutcome::NotCommanding => info!(
                cause = exit.cause.name(),
                "exit: the vehicle was not under the daemon's control"
            ),
            ExitOutcome::PilotChose => {
                info!(cause = exit.cause.name(), mode = ?self.tel.mode, "exit: the pilot chose a mode")
            }
            ExitOutcome::Unconfirmed | ExitOutcome::LinkClosed => {
                tracing::error!(cause = exit.cause.name(), mode = ?exit.mode_requested, outcome = ?exit.outcome, "exit: the autopilot's hand-over mode was not confirmed")
            }
        }
    }

    /// Whether a frame is the locked vehicle's (`mission::telemetry`): locks on the first
    /// acceptable HEARTBEAT (and points the link at it), names a refused one now and then.
    fn take_in(&mut self, system_id: u32, component_id: u8, message: &MavMessage) -> bool {
        match self.lock.check(system_id, component_id, message) {
            lock::Verdict::Take => true,
            lock::Verdict::Locked(id) => {
                info!(system_id = id, "locked onto the autopilot");
                self.actions.push_back(Action::Target(id));
                true
            }
            lock::Verdict::Foreign => false,
            lock::Verdict::Refused(why) => {
                let n = self.lock.stats().refused_heartbeats;
                if n == 1 || n.is_multiple_of(30) {
                    warn!(system_id, reason = ?why, count = n, "HEARTBEAT from an autopilot this profile cannot fly: ignored (check --autopilot)");
                }
                false
            }
        }
    }

    /// What the phase rules need, from the telemetry and the measurement (no boat yet).
    /// Height and climb rate are relative to the deck (predicted from the boat's heave
    /// estimate when it heaves).
    fn facts(&self, t: f64, m: &UavMeasurement) -> Facts {
        let deck = self.uav.deck_at(t).unwrap_or_default();
        Facts {
            mode: self.tel.mode,
            armed: self.tel.armed,
            on_ground: self.tel.on_ground,
            airborne: self.airborne,
            seen_disarmed: self.seen_disarmed,
            h_m: m.vertical.h - deck.z_m,
            w_mps: m.vertical.w - deck.vz_mps,
            boat: None,
            touchdown_for_s: 0.0,
            deck_heaves: self.uav.deck().is_some_and(DeckMotion::heaves),
        }
    }

    /// Moves to `next`, logged and told to the operator (STATUSTEXT).
    fn set_phase(&mut self, next: Phase, t: f64) {
        if self.phase != next {
            info!(from = ?self.phase, to = ?next, t_s = t, "phase");
            let severity = match next {
                Phase::Released => MavSeverity::MAV_SEVERITY_WARNING,
                Phase::WaitingTelemetry | Phase::Streaming => MavSeverity::MAV_SEVERITY_INFO,
                _ => MavSeverity::MAV_SEVERITY_NOTICE,
            };
            self.status.say(severity, &format!("phase {}", next.name()));
            self.phase = next;
        }
    }

    /// The controller's messages for the boat.
    fn transmit(&mut self) {
        while let Some(msg) = self.uav.poll_transmit() {
            self.actions.push_back(Action::Peer(msg));
        }
    }

    /// The operator's STATUSTEXT due by `now_s`.
    fn tell_operator(&mut self, now_s: f64) {
        while let Some((severity, text)) = self.status.poll(now_s) {
            self.mavlink(mav::statustext(severity, &text));
        }
    }

    fn mavlink(&mut self, message: MavMessage) {
        self.actions.push_back(Action::Mavlink(message));
    }

    /// MAV_CMD_DO_SET_MODE for `mode` in the profile's numbers.
    fn request_mode(&mut self, mode: Mode, sys: u8) {
        if let Some(request) = self.profile.mode_request(mode, sys) {
            self.mavlink(request);
        }
    }

    /// A decision record, built only when the driver keeps a decision log.
    fn log(&mut self, record: impl FnOnce(&Self) -> DroneDecision) {
        if self.opts.log_decisions {
            let record = record(self);
            self.actions.push_back(Action::Log(Box::new(record)));
        }
    }

    /// The step's decision record; its `step_ms` is the driver's to fill in (the core reads
    /// no clock).
    fn log_step(&mut self, t: f64, m: &UavMeasurement, step: &UavStep) {
        self.log(|me| {
            let distance = step.report.boat_estimate.map(|b| b.distance(&m.planar));
            let a = &step.attitude;
            let deck = me.uav.deck_at(t);
            DroneDecision {
                k: me.report.steps,
                t_s: t,
                phase: me.phase.name().into(),
                own: Some(drone_state(m)),
                setpoint: Some(flightlog::Setpoint {
                    roll_rad: a.roll_rad,
                    pitch_rad: a.pitch_rad,
                    heading_enu_rad: a.heading_enu_rad,
                    thrust: me.thrust.thrust(a),
                    tilt_limited: a.tilt_limited,
                }),
                distance_m: distance,
                safety_margin_m: distance.map(|d| {
                    m.vertical.h - deck.map_or(0.0, |p| p.z_m) - me.geometry.min_height(d)
                }),
                deck_z_m: deck.map(|p| p.z_m),
                deck_vz_mps: deck.map(|p| p.vz_mps),
                ..DroneDecision::default()
            }
            .with_step(step)
        });
    }
}

/// The measured state as the decision log has it.
fn drone_state(m: &UavMeasurement) -> flightlog::DroneState {
    flightlog::DroneState {
        px: m.planar.px,
        py: m.planar.py,
        vx: m.planar.vx,
        vy: m.planar.vy,
        h: m.vertical.h,
        w: m.vertical.w,
    }
}

/// A time [s] as MAVLink's `time_boot_ms`.
fn ms(t_s: f64) -> u32 {
    (t_s * 1e3) as u32
}

#[cfg(test)]
#[path = "drone_table.rs"]
mod table;
