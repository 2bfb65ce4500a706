//! The drone daemon's supervisor, sans-IO: what it does with the autopilot's frames, the
//! boat's datagrams and the passing of time, from the first HEARTBEAT to the hand-over on exit.
//!
//! [`DroneMission`] holds the landing controller, the link session to the boat and everything
//! the daemon decides about the vehicle: which autopilot it listens to ([`VehicleLock`]),
//! whether telemetry is usable (fresh, finite, plausible: [`TelemetryGate`]), the mission
//! phase ([`phase::decide`]), the external-mode requests and arming, the failsafes, the
//! STATUSTEXT for the operator and the exit hand-over ([`ExitHandover`]). It is a
//! [`Mission`]: the driver (`rendezvous_daemon::driver`) hands in what it reads and the time,
//! and carries out what [`Mission::poll_action`] gives out, in order, until
//! [`Mission::poll_timeout`] is `None`. Its timers ([`DroneTimer`]):
//!
//! - `Control`: every Ts, one step ([`step`]: the controller's, the phase rules, the setpoint);
//! - `Housekeeping`: every [`HOUSEKEEPING_PERIOD_S`] (heartbeat, parameter and stream
//!   requests, the link's hello or clock ping, the shared origin for the boat, the mission
//!   timeout);
//! - `HandOver`: once an exit has begun, the next request of the hand-over or the next
//!   STATUSTEXT for the operator.
//!
//! No sockets, no tokio, no files: every path is a table test (`table.rs`, and
//! `docs/design.md` for the phase chart).

use std::collections::VecDeque;

use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage, MavSeverity};
use serde::Serialize;
use tracing::{info, warn};

use crate::config::Config;
use crate::control::PeerMessage;
use crate::control::drone::{UavController, UavMeasurement, UavMode, UavStep};
use crate::control::planner::{UavJob, UavJobDone};
use crate::control::tasks::Task;
use crate::heave::DeckMotion;
use crate::link::wire::WireError;
use crate::link::{Incoming, PeerSession, link_time_us};
use crate::mavlink::{
    self as mav, Autopilot, Frames, GeoOrigin, Mode, ThrustMapping, VehicleProfile,
};
use crate::mission::exit::{
    ExitAction, ExitCause, ExitHandover, ExitOutcome, ExitReport, VehicleAtExit,
};
use crate::mission::latency::LinkLatency;
use crate::mission::lock::{self, LockStats, VehicleLock};
use crate::mission::phase::{Limits, Phase};
use crate::mission::record::{self as flightlog, DroneDecision};
use crate::mission::request::{ExternalModeRequests, StopReason};
use crate::mission::status::{StatusStats, StatusTexts};
use crate::mission::telemetry::{
    GateVerdict, TELEMETRY_LATE_AFTER_S, TELEMETRY_STALE_AFTER_S, Telemetry, TelemetryAction,
    TelemetryGate, TelemetryWatch, dead_reckoned,
};
use crate::mission::timers::{Periodic, TimerKind, TimerTable};
use crate::mission::velocity::VelocityBias;
use crate::mission::{Action, Mission, Queued, next_action};
use crate::qp::Stopwatch;

/// Setpoints streamed before the external mode is requested.
pub const SETPOINTS_BEFORE_MODE_REQUEST: u64 = 10;
/// How long the daemon waits for the autopilot's parameters before it takes control with
/// the profile's defaults for those not read [s].
pub const PARAMS_WAIT_S: f64 = 5.0;
/// Telemetry rate asked of the autopilot [Hz].
pub const TELEMETRY_RATE_HZ: f64 = 50.0;
/// EXTENDED_SYS_STATE (the autopilot's landed state) rate asked of the autopilot [Hz].
pub const LANDED_STATE_RATE_HZ: f64 = 5.0;
/// HEARTBEAT rate asked of the autopilot off a serial line [Hz] (a serial line keeps the
/// default 1 Hz, within its budget): ArduPilot takes it as an interval, PX4 refuses one and
/// is asked for each HEARTBEAT while the daemon commands. The mode is known only from a
/// HEARTBEAT, and each link's comes on that link's own schedule: at 1 Hz PX4's own battery
/// Hold reached the daemon up to 0.10 s after another link saw it, and 3 setpoints went
/// after it (`docs/reliability.md`).
pub const HEARTBEAT_RATE_HZ: f64 = 5.0;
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
/// A vessel faster than this [m/s] is a moving deck: at contact the drone holds level on it,
/// pressing down, rather than asking for LAND (which holds the ground position).
pub const MOVING_DECK_MPS: f64 = 0.3;
/// How long [s] that hold waits for the autopilot to see the landing before LAND.
pub const DECK_HOLD_S: f64 = 5.0;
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
    /// The baud rate of a serial line to the autopilot (`None`: UDP or TCP, no budget):
    /// the telemetry asked for is fitted to it (`crate::mavlink::budget`).
    pub line_baud: Option<u32>,
    /// The autopilot link is signed (13 more bytes a frame).
    pub signed_link: bool,
    /// The daemon was started again into a landing it already crashed in twice (the
    /// daemon's state record): it hands over instead of resuming, after
    /// [`CRASH_LOOP_WAIT_S`] of level hold for the boat link to say where the deck is.
    pub crash_loop: bool,
}

/// How long a daemon in a crash loop holds level before it hands over [s]: the boat link's
/// first estimate decides between LAND (low over the deck) and the position hold.
pub const CRASH_LOOP_WAIT_S: f64 = 1.0;

/// What the drone's supervisor asks of its driver.
pub type DroneAction = Action<UavJob, DroneDecision>;

/// The drone mission's timers, in the order they go when due at once.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DroneTimer {
    /// The control period: one step.
    Control,
    /// Heartbeat, requests, the link's housekeeping, the mission timeout.
    Housekeeping,
    /// The exit hand-over's next request, or the operator's next STATUSTEXT.
    HandOver,
}

impl TimerKind for DroneTimer {
    const ALL: &'static [Self] = &[Self::Control, Self::Housekeeping, Self::HandOver];
    fn index(self) -> usize {
        self as usize
    }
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
    /// When [s since start] the autopilot's estimator doubted its position while the daemon
    /// commanded (exit `position_suspect`), and the highest test ratio it reported.
    pub position_suspect_at_s: Option<f64>,
    pub estimator_worst_ratio: Option<f32>,
    /// The largest bias of the autopilot's horizontal velocity against its own position
    /// that the daemon estimated and took out [m/s] (`mission::velocity`; 0 when they agree).
    pub velocity_bias_worst_mps: f64,
    /// The companion link's round trip to the autopilot (TIMESYNC, `mission::latency`) at the
    /// end and its largest [s] (`null`: the autopilot never answered), and the control steps
    /// of dead time it added to the controller's prediction at the end.
    pub autopilot_round_trip_s: Option<f64>,
    pub autopilot_round_trip_worst_s: Option<f64>,
    pub link_delay_steps: usize,
    /// Gusts low over the deck (`mission::lull`): the waits for a lull begun, the time spent
    /// waiting [s], and the largest measure of the climb rate's unexplained downward part
    /// while landing within 2 m of the deck [m/s] (`control::gusts`; waiting starts over
    /// 0.12).
    pub lull_waits: u32,
    pub lull_wait_s: f64,
    pub climb_disturbance_worst_mps: f64,
    pub mavlink_parse_errors: u64,
    /// What MAVLink signing signed, accepted and refused (`null` without signing).
    pub mavlink_signing: Option<crate::mavlink::signing::SigningStats>,
    /// A serial line's budget: what the daemon's stream and the telemetry it asks for need
    /// against what the line carries, and the rate it asked for (`null` off a serial line).
    pub link_budget: Option<crate::mavlink::budget::LinkBudget>,
    /// The MAVLink bytes that crossed the autopilot link each way, as measured by the
    /// driver (whole frames, as received and as sent).
    pub mavlink_bytes: Option<MavlinkBytes>,
    /// The autopilot parameters read at start (the profile's `params`), as used.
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
    /// What a crash of this daemon would do with the autopilot's loss-of-setpoint timeout
    /// as read (`null` until read; `safety::CrashBound`).
    pub crash_bound: Option<crate::safety::CrashBound>,
    /// The warning when that timeout is longer than the largest safe one (also sent as a
    /// STATUSTEXT), naming the height below which a crash would touch down too fast.
    pub crash_warning: Option<String>,
    /// Why the daemon refused to take control (a parameter the mapping cannot work with).
    pub refused: Option<String>,
    /// Why the daemon stopped asking for the external mode: the autopilot refused it or
    /// the pilot chose another mode (`mission::request`).
    pub external_mode_refused: Option<StopReason>,
    /// The downward rangefinder's correction of the height over the deck
    /// ([`crate::rangefinder`]); `null` when no reading was used.
    pub rangefinder: Option<crate::rangefinder::RangefinderReport>,
    /// Log records (`.tlog` frames, decision records) dropped because a log's writer thread
    /// fell behind (`rendezvous_daemon::logs::sink`): the control loop never waits for a disk.
    pub log_records_dropped: u64,
    /// MAVLink frames written to the `.tlog` (0 without logs).
    pub tlog_frames: u64,
    pub link: crate::link::session::LinkStats,
}

/// The MAVLink bytes that crossed the autopilot link, each way, over the run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct MavlinkBytes {
    pub bytes_in: u64,
    pub bytes_out: u64,
    /// The run's length they were counted over [s].
    pub seconds: f64,
    pub in_bytes_per_s: f64,
    pub out_bytes_per_s: f64,
}

impl MavlinkBytes {
    pub fn over(bytes_in: u64, bytes_out: u64, seconds: f64) -> Self {
        let per_s = |b: u64| {
            if seconds > 0.0 {
                b as f64 / seconds
            } else {
                0.0
            }
        };
        Self {
            bytes_in,
            bytes_out,
            seconds,
            in_bytes_per_s: per_s(bytes_in),
            out_bytes_per_s: per_s(bytes_out),
        }
    }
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
    /// The reported velocity's bias against the reported position (`mission::velocity`).
    velocity_bias: VelocityBias,
    /// The companion link's round trip (`mission::latency`).
    latency: LinkLatency,
    /// The wait over the deck for a lull in gusts (`mission::lull`).
    lull: crate::mission::lull::LullWait,
    watch: TelemetryWatch,
    requests: ExternalModeRequests,
    status: StatusTexts,
    phase: Phase,
    report: DroneReport,
    last_heartbeat_s: f64,
    last_mode_request_s: f64,
    /// After contact on a moving deck: until when [s] the drone holds level on it, pressing
    /// down, for the autopilot's land detector (`None`: LAND at contact).
    deck_hold_until_s: Option<f64>,
    last_arm_notice_s: f64,
    rate_requests: u32,
    /// The telemetry rate asked for [Hz]: [`TELEMETRY_RATE_HZ`], or lower to fit a serial
    /// line's budget.
    telemetry_hz: f64,
    /// The serial line cannot carry what the daemon needs: it refuses to take control.
    budget_refusal: Option<crate::mavlink::budget::BudgetRefusal>,
    /// The cone a crash is bounded by, and whether an unsafe timeout is refused.
    cone: crate::safety::DescentCone,
    refuse_unsafe_timeout: bool,
    first_heard_s: Option<f64>,
    params_taken: bool,
    /// Whether the drone has been airborne under this daemon (or was when it first saw it).
    airborne: bool,
    /// Whether the daemon has seen the vehicle disarmed: then it was on the ground, and once
    /// armed it takes off before the MPC flies, whatever the height estimate says (PX4's
    /// EKF can read a metre, climbing, in the second after boot: a CI run armed then, counted
    /// the drone airborne and let the MPC fly it from the ground).
    seen_disarmed: bool,
    /// The autopilot's estimator doubted the drone's position while the daemon commanded:
    /// from then on nothing is flown on it (a hold that climbs, then the hand-over).
    position_suspect: bool,
    /// Telemetry came back after being unusable since this time while the daemon
    /// commanded: nothing is commanded until a HEARTBEAT newer than that says the autopilot
    /// is still in the external mode (its own failsafe may have taken over meanwhile, and
    /// ArduPilot says so only once a second).
    resume_after_heartbeat: Option<f64>,
    /// Within the landing radius of the boat estimate at the last step (a downward
    /// rangefinder then sees the deck).
    over_deck: bool,
    last_height_m: Option<f64>,
    told: Told,
    exit: Option<ExitHandover>,
    /// The link to the boat.
    link: PeerSession,
    timers: TimerTable<DroneTimer>,
    control: Periodic,
    housekeeping: Periodic,
    /// The driver's clock, lent for a step's wall time in its record (`step_ms`).
    stopwatch: Option<Stopwatch>,
    /// When the step under way began, on the stopwatch [s].
    step_started_s: Option<f64>,
    actions: VecDeque<Queued<UavJob, DroneDecision>>,
}

impl DroneMission {
    /// A supervisor for `uav` under `config` (already [`Config::for_autopilot`]), talking to
    /// the boat over `link`, starting in [`Phase::WaitingTelemetry`] at time 0 (its first step
    /// and housekeeping are due then).
    pub fn new(
        config: &Config,
        uav: UavController,
        link: PeerSession,
        opts: MissionOptions,
    ) -> Self {
        let (line_baud, signed_link) = (opts.line_baud, opts.signed_link);
        let control = Periodic::new(config.timing.ts_s);
        let housekeeping = Periodic::new(HOUSEKEEPING_PERIOD_S);
        let mut timers = TimerTable::default();
        timers.set(DroneTimer::Control, control.deadline_s());
        timers.set(DroneTimer::Housekeeping, housekeeping.deadline_s());
        let takeoff_height_m = opts.takeoff_height_m.unwrap_or(config.safety.hs_m);
        let keep_asking = opts.allow_arm || config.failsafe.keep_requesting_external_mode;
        let mut mission = Self {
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
            velocity_bias: VelocityBias::default(),
            latency: LinkLatency::default(),
            lull: crate::mission::lull::LullWait::new(config.failsafe.exit_land_below_m),
            watch: TelemetryWatch::default(),
            requests: ExternalModeRequests::new(keep_asking),
            status: StatusTexts::default(),
            phase: Phase::WaitingTelemetry,
            report: DroneReport::default(),
            last_heartbeat_s: f64::NEG_INFINITY,
            last_mode_request_s: f64::NEG_INFINITY,
            deck_hold_until_s: None,
            last_arm_notice_s: f64::NEG_INFINITY,
            rate_requests: 0,
            telemetry_hz: TELEMETRY_RATE_HZ,
            budget_refusal: None,
            cone: crate::safety::DescentCone::new(config),
            refuse_unsafe_timeout: config.failsafe.refuse_unsafe_setpoint_timeout,
            first_heard_s: None,
            params_taken: false,
            airborne: false,
            seen_disarmed: false,
            position_suspect: false,
            resume_after_heartbeat: None,
            over_deck: false,
            last_height_m: None,
            told: Told::default(),
            exit: None,
            link,
            timers,
            control,
            housekeeping,
            stopwatch: uav.params().solver.stopwatch,
            step_started_s: None,
            actions: VecDeque::new(),
            uav,
            opts,
        };
        if let Some(baud) = line_baud {
            mission.fit_to_line(baud, signed_link, 1.0 / config.timing.ts_s);
        }
        mission
    }

    /// Fits the telemetry asked for to a serial line at `baud`, or notes why the line cannot
    /// carry the landing (`take_control` then refuses).
    fn fit_to_line(&mut self, baud: u32, signed: bool, control_hz: f64) {
        use crate::mavlink::budget;
        match budget::plan(
            baud,
            signed,
            TELEMETRY_RATE_HZ,
            LANDED_STATE_RATE_HZ,
            control_hz,
        ) {
            Ok(b) => {
                if b.lowered {
                    warn!(
                        baud,
                        telemetry_hz = b.telemetry_rate_hz,
                        need_in = b.need_in_bytes_per_s,
                        usable = b.usable_bytes_per_s,
                        "link budget: telemetry rate lowered to fit the serial line"
                    );
                    self.status.say(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        &format!(
                            "link {baud}: telemetry {:.0} Hz, {:.0}/{:.0} B/s",
                            b.telemetry_rate_hz, b.need_in_bytes_per_s, b.usable_bytes_per_s
                        ),
                    );
                } else {
                    info!(
                        baud,
                        need_in = b.need_in_bytes_per_s,
                        need_out = b.need_out_bytes_per_s,
                        usable = b.usable_bytes_per_s,
                        "link budget: the serial line carries the telemetry asked for"
                    );
                }
                self.telemetry_hz = b.telemetry_rate_hz;
                self.report.link_budget = Some(b);
            }
            Err(refusal) => {
                warn!(baud, "link budget: {refusal}");
                self.budget_refusal = Some(refusal);
            }
        }
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The autopilot's local-frame origin once known (sent to the boat as the shared frame's).
    pub fn origin(&self) -> Option<GeoOrigin> {
        self.tel.origin
    }

    /// Whether the daemon has finished: an exit began and its hand-over ended.
    pub fn is_finished(&self) -> bool {
        self.exit.as_ref().is_some_and(|e| e.is_done())
    }

    /// Why it is ending, once an exit has begun.
    pub fn exit_cause(&self) -> Option<ExitCause> {
        self.exit.as_ref().map(|e| e.cause())
    }

    /// The exit hand-over's next requests and the operator's STATUSTEXT due at `now_s`; then
    /// the `HandOver` timer for what is due next.
    fn hand_over(&mut self, now_s: f64) {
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
                    if let Some(hold) = self.uav.telemetry_hold(now_s, 0.0, false) {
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
        let next = self.exit.as_ref().and_then(ExitHandover::poll_timeout);
        match next.map(|e| self.status.poll_timeout().map_or(e, |s| s.min(e))) {
            Some(at) => self.timers.set(DroneTimer::HandOver, at),
            None => self.timers.stop(DroneTimer::HandOver),
        }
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

    fn begin_exit(&mut self, now_s: f64, cause: ExitCause, link_open: bool) {
        if self.exit.is_some() {
            return;
        }
        let vehicle = VehicleAtExit {
            mode: self.tel.mode,
            armed: self.tel.armed,
            // With its position in doubt the drone does not know it is over the deck.
            over_deck: self.over_deck && cause != ExitCause::PositionSuspect,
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
        // No more steps or housekeeping: the hand-over's own timer from now on.
        self.timers.stop(DroneTimer::Control);
        self.timers.stop(DroneTimer::Housekeeping);
        self.hand_over(now_s);
    }

    /// Every [`HOUSEKEEPING_PERIOD_S`]: the onboard HEARTBEAT, the parameter, origin and
    /// stream requests, and the mission timeout.
    fn handle_housekeeping(&mut self, now_s: f64) {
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
                let timesync = self.latency.request(now_s);
                self.mavlink(timesync);
                // Ask in the first seconds whatever comes (a stream at the right rate may be
                // someone else's request), then again each second while the rates are wrong:
                // a request can be lost, an autopilot can restart.
                self.rate_requests += 1;
                let slow = self
                    .tel
                    .position
                    .as_ref()
                    .is_none_or(|(at, _)| now_s - at > 2.0 / self.telemetry_hz);
                if self.rate_requests <= 3 || slow {
                    self.mavlink(mav::set_message_interval(
                        sys,
                        mav::LOCAL_POSITION_NED_ID,
                        self.telemetry_hz,
                    ));
                    self.mavlink(mav::set_message_interval(
                        sys,
                        mav::ATTITUDE_ID,
                        self.telemetry_hz,
                    ));
                    self.mavlink(mav::set_message_interval(
                        sys,
                        mav::EXTENDED_SYS_STATE_ID,
                        LANDED_STATE_RATE_HZ,
                    ));
                    let estimator = match self.profile.autopilot {
                        crate::mavlink::Autopilot::Ardupilot => mav::EKF_STATUS_REPORT_ID,
                        crate::mavlink::Autopilot::Px4 => mav::ESTIMATOR_STATUS_ID,
                    };
                    self.mavlink(mav::set_message_interval(
                        sys,
                        estimator,
                        LANDED_STATE_RATE_HZ,
                    ));
                    if self.opts.line_baud.is_none() {
                        self.mavlink(mav::set_message_interval(
                            sys,
                            mav::HEARTBEAT_ID,
                            HEARTBEAT_RATE_HZ,
                        ));
                    }
                }
            }
        }
        if now_s > self.opts.timeout_s {
            warn!("mission timeout after {now_s:.1} s");
            self.handle_exit(now_s, ExitCause::MissionTimeout);
        }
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
                self.push(Action::Target(id));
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
            self.actions.push_back(Queued::Peer(msg));
        }
    }

    /// The operator's STATUSTEXT due by `now_s`.
    fn tell_operator(&mut self, now_s: f64) {
        while let Some((severity, text)) = self.status.poll(now_s) {
            self.mavlink(mav::statustext(severity, &text));
        }
    }

    fn push(&mut self, action: DroneAction) {
        self.actions.push_back(Queued::Do(action));
    }

    fn mavlink(&mut self, message: MavMessage) {
        self.push(Action::Mavlink(message));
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
            self.push(Action::Log(Box::new(record)));
        }
    }
}

impl Mission for DroneMission {
    type Job = UavJob;
    type Record = DroneDecision;
    type Report = DroneReport;

    fn poll_action(&mut self) -> Option<DroneAction> {
        next_action(&mut self.actions, &mut self.link)
    }

    fn poll_timeout(&self) -> Option<f64> {
        self.timers.next().map(|(_, at)| at)
    }

    fn handle_timeout(&mut self, now_s: f64) {
        match self.timers.expire(now_s) {
            Some(DroneTimer::Control) => {
                self.control
                    .rearm(&mut self.timers, DroneTimer::Control, now_s);
                self.handle_tick(now_s);
            }
            Some(DroneTimer::Housekeeping) => {
                self.housekeeping
                    .rearm(&mut self.timers, DroneTimer::Housekeeping, now_s);
                self.push(Action::FlushLogs);
                self.link.handle_timer(link_time_us(now_s));
                if let Some(origin) = self.tel.origin {
                    self.link.send_origin(origin);
                }
                self.handle_housekeeping(now_s);
            }
            Some(DroneTimer::HandOver) => self.hand_over(now_s),
            None => {}
        }
    }

    fn handle_mavlink(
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
        if let MavMessage::TIMESYNC(sync) = message {
            self.latency.on_timesync(now_s, sync);
            let link_steps = self.latency.delay_steps(self.ts_s);
            if link_steps != self.uav.link_delay_steps() {
                info!(
                    steps = link_steps,
                    round_trip_ms = self.latency.round_trip_s().map(|r| r * 1e3),
                    "the companion link's round trip added to the predicted dead time"
                );
                self.uav.set_link_delay_steps(link_steps);
            }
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
                    self.hand_over(now_s);
                }
            }
        }
    }

    fn handle_mavlink_error(&mut self) {
        self.report.mavlink_parse_errors += 1;
    }

    fn handle_link_closed(&mut self, now_s: f64, reopened: bool) {
        self.begin_exit(now_s, ExitCause::MavlinkClosed, reopened);
    }

    /// The boat's control messages reach the controller; a new session in place of the old
    /// (the boat daemon restarted) first tells the controller its data are gone.
    fn handle_datagram(&mut self, now_s: f64, bytes: &[u8]) -> Result<(), WireError> {
        let incoming = self.link.handle_datagram(link_time_us(now_s), bytes);
        if self.link.take_peer_restart() {
            self.handle_peer_restart();
        }
        if let Incoming::Control(message) = incoming? {
            self.handle_peer(message);
        }
        Ok(())
    }

    fn handle_job_result(&mut self, done: UavJobDone) {
        self.uav.handle_job_result(done);
        self.transmit();
    }

    /// The MAVLink link closing goes to [`Mission::handle_link_closed`]; any other cause
    /// leaves the link open for the hand-over's requests.
    fn handle_exit(&mut self, now_s: f64, cause: ExitCause) {
        self.begin_exit(now_s, cause, cause != ExitCause::MavlinkClosed);
    }

    fn exiting(&self) -> bool {
        self.exit.is_some()
    }

    /// The report, once finished (the driver adds what only it measures: latencies, log and
    /// signing figures).
    fn into_report(mut self) -> DroneReport {
        self.report.link = self.link.stats.clone();
        self.report.phase = self.phase;
        self.report.exit = self.exit.as_ref().map(|e| e.report(self.profile));
        self.report.statustext = self.status.stats().clone();
        self.report.vehicle_lock = self.lock.stats().clone();
        self.report.rangefinder = self.tel.deck_height.report();
        self.report.solver_failures = self.uav.failures();
        self.report.estimator_worst_ratio =
            self.tel.estimator.last.map(|_| self.tel.estimator.worst);
        self.report.velocity_bias_worst_mps = self.velocity_bias.worst_mps;
        self.report.autopilot_round_trip_s = self.latency.round_trip_s();
        self.report.autopilot_round_trip_worst_s = self.latency.worst_s;
        self.report.link_delay_steps = self.uav.link_delay_steps();
        self.report.lull_waits = self.lull.waits;
        self.report.lull_wait_s = self.lull.waited_s;
        self.report.climb_disturbance_worst_mps = self.lull.worst_mps;
        self.report
    }
}

/// A time [s] as MAVLink's `time_boot_ms`.
fn ms(t_s: f64) -> u32 {
    (t_s * 1e3) as u32
}

mod step;

#[cfg(test)]
mod table;
