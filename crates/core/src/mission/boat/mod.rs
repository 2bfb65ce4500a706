//! The boat daemon's supervisor, sans-IO: the boat's half of the landing control, and with a
//! boat autopilot (`usv --mavlink`, ArduRover) everything the daemon decides about it.
//!
//! The plant is either a **simulated hull** ([`SimulatedHull`]: the simulator's physics, which
//! the mission steps with each command and reads back), or a **boat autopilot**, whose frames
//! come through [`Mission::handle_mavlink`]: one ArduPilot boat or rover, locked
//! ([`VehicleLock`], [`VehicleClass::SurfaceVehicle`]); LOCAL_POSITION_NED older than
//! [`TELEMETRY_STALE_AFTER_S`] or not finite is no state. Its positions are shifted into the
//! shared frame (the drone autopilot's, whose origin comes over the link); until both origins
//! are known the boat takes no part.
//!
//! Mode policy with an autopilot: the daemon arms and asks for GUIDED only with `allow_arm`;
//! otherwise it waits for the pilot. While the autopilot is in GUIDED and armed the daemon
//! commands it (velocity targets `v + (a − kdb·v)·τ`, speed-limited); once it has, the pilot
//! leaving GUIDED releases the boat for good — no more targets, but the boat keeps sending
//! its state and plans, so the drone can still land on a boat steered by hand. Every exit
//! while commanding (the drone finished, shutdown, the mission timeout, a failed task) asks
//! for HOLD every [`EXIT_REQUEST_EVERY_S`] with stop targets meanwhile, until a HEARTBEAT shows
//! HOLD or [`EXIT_DEADLINE_S`] passes ([`ExitHandover`]); a closed link gets nothing.
//!
//! Beside a vessel that does not cooperate (`usv.cooperative = false`) the daemon commands
//! nothing — no arming, no mode, no targets — and feeds the vessel's reports to its tracker
//! (`crate::vessel`): a simulated hull's ([`HullReading::vessel`]); with an autopilot link,
//! GLOBAL_POSITION_INT from the system [`BoatMissionOptions::vessel_system`] names (ArduPilot's
//! SIM_SHIP, an AIS bridge), every other frame ignored; or, without one, the locked boat
//! autopilot's own LOCAL_POSITION_NED.
//!
//! It is a [`Mission`] with the link session to the drone inside: datagrams in
//! ([`Mission::handle_datagram`]: the drone's plans, its origin, its "finished"), datagrams
//! out ([`Action::Datagram`]); its timers ([`BoatTimer`]) are the control period, the
//! housekeeping and the exit hand-over's.

use std::collections::VecDeque;

use mavlink::dialects::ardupilotmega::{GLOBAL_POSITION_INT_DATA, MavMessage, MavModeFlag};
use serde::Serialize;
use tracing::{debug, info, warn};

use crate::config::Config;
use crate::control::PeerMessage;
use crate::control::boat::UsvController;
use crate::control::planner::{UsvJob, UsvJobDone};
use crate::link::wire::WireError;
use crate::link::{Incoming, PeerSession, link_time_us};
use crate::mavlink::{self as mav, ARDUROVER, GeoOrigin, Mode, ned_to_enu};
pub use crate::mission::exit::{EXIT_DEADLINE_S, EXIT_REQUEST_EVERY_S};
use crate::mission::exit::{
    ExitAction, ExitCause, ExitHandover, ExitOutcome, ExitReport, VehicleAtExit,
};
use crate::mission::lock::{self, LockStats, VehicleLock};
use crate::mission::record::BoatDecision;
use crate::mission::timers::{Periodic, TimerKind, TimerTable};
use crate::mission::{Action, Mission, Queued, next_action};
use crate::plan::PlanarState;
use crate::qp::Stopwatch;

/// Boat telemetry older than this stops the velocity targets [s].
pub const TELEMETRY_STALE_AFTER_S: f64 = 0.5;
/// Telemetry rate asked of the boat autopilot [Hz].
pub const TELEMETRY_RATE_HZ: f64 = 20.0;
/// How often the driver calls [`BoatMission::handle_housekeeping`] [s].
pub const HOUSEKEEPING_PERIOD_S: f64 = 0.5;
/// The onboard HEARTBEAT's period, and that of the stream and origin requests [s].
pub const HEARTBEAT_PERIOD_S: f64 = 1.0;
/// With `allow_arm`, the arm and GUIDED requests repeat this often until shown [s].
pub const COMMAND_REPEAT_S: f64 = 1.0;

/// A simulated hull the boat mission drives in place of a boat autopilot (`usv
/// --simulated-hull`, the SITL). Its physics are the simulator's; the mission hands it each
/// step's command and reads its state back before deciding the next.
pub trait SimulatedHull: Send {
    /// The hull moved on to `t_s` [s since the daemon started] under `command` [m/s², ENU]
    /// since the last call: its state then, in the shared frame, and what the boat measures of
    /// its deck's heave (`None`: nothing).
    fn advance(&mut self, t_s: f64, command: [f64; 2]) -> HullReading;
}

/// What a [`SimulatedHull`] reports.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HullReading {
    pub state: PlanarState,
    /// The deck's displacement above nominal [m] and its rate [m/s].
    pub heave: Option<(f64, f64)>,
    /// A vessel that keeps its own course: its newest report since the last reading (at
    /// its own rate, with its own noise; `None`: none since, or a hull under command).
    pub vessel: Option<crate::vessel::VesselReport>,
}

/// Where the boat's state comes from.
pub enum Plant {
    /// A simulated hull, stepped by the mission.
    Hull(Box<dyn SimulatedHull>),
    /// A boat autopilot over MAVLink.
    Autopilot,
}

impl Plant {
    fn is_autopilot(&self) -> bool {
        matches!(self, Self::Autopilot)
    }
}

/// What the boat's supervisor asks of its driver.
pub type BoatAction = Action<UsvJob, BoatDecision>;

/// The boat mission's timers, in the order they go when due at once.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BoatTimer {
    /// The control period: the hull moves on, one step.
    Control,
    /// Heartbeat, requests, the link's housekeeping, the mission timeout.
    Housekeeping,
    /// The exit hand-over's next request.
    HandOver,
}

impl TimerKind for BoatTimer {
    const ALL: &'static [Self] = &[Self::Control, Self::Housekeeping, Self::HandOver];
    fn index(self) -> usize {
        self as usize
    }
}

/// What the boat mission needs beyond the configuration.
#[derive(Clone, Copy, Debug)]
pub struct BoatMissionOptions {
    /// With an autopilot: arm and ask for GUIDED without a pilot.
    pub allow_arm: bool,
    /// Stop after this long [s].
    pub timeout_s: f64,
    /// Whether the driver keeps a decision log: without one no records are built.
    pub log_decisions: bool,
    /// Beside a vessel that does not cooperate, over MAVLink: the vessel's system id, whose
    /// GLOBAL_POSITION_INT are its reports (`None`: the locked boat autopilot's telemetry).
    pub vessel_system: Option<u8>,
}

/// What the daemon did. Field names are a stable interface (`usv --json`).
#[derive(Clone, Debug, Default, Serialize)]
pub struct BoatReport {
    pub steps: u64,
    pub solver_failures: u64,
    pub finished: bool,
    /// With `--mavlink`: velocity targets sent (the exit's stop targets included), steps
    /// without fresh telemetry, whether the pilot took the boat back.
    pub targets_sent: u64,
    pub stale_telemetry_steps: u64,
    pub released: bool,
    pub mavlink_parse_errors: u64,
    /// With `--mavlink` and signing: what it signed, accepted and refused.
    pub mavlink_signing: Option<crate::mavlink::signing::SigningStats>,
    pub link: crate::link::session::LinkStats,
    /// Errors reading the peer socket (counted; the drone's staleness is the failsafe).
    pub peer_socket_errors: u64,
    /// Decision records (and with `--mavlink`, `.tlog` frames) dropped because a log's writer
    /// thread fell behind (`rendezvous_daemon::logs::sink`).
    pub log_records_dropped: u64,
    /// Why the daemon stopped (`peer_finished`, `shutdown`, `mission_timeout`,
    /// `mavlink_closed`, `failure`).
    pub exit_cause: Option<ExitCause>,
    /// How the exit went: with `--mavlink`, a boat the daemon was driving is left in HOLD
    /// (`mode_requested`, `requests`, `outcome`, `after_s`, as for the drone).
    pub exit: Option<ExitReport>,
    /// With `--mavlink`: the boat autopilot locked onto, and the frames dropped as not its.
    pub vehicle_lock: LockStats,
    /// Beside a vessel that does not cooperate: its reports taken, and refused (not finite,
    /// not newer, or before the shared frame's origin was known).
    pub vessel_reports: u64,
    pub vessel_reports_refused: u64,
}

/// What the boat autopilot told us.
#[derive(Default)]
struct BoatTelemetry {
    system_id: Option<u8>,
    position: Option<(f64, [f64; 4])>,
    origin: Option<GeoOrigin>,
    mode: Option<u32>,
    armed: bool,
}

impl BoatTelemetry {
    fn guided(&self) -> bool {
        self.mode.map(|m| ARDUROVER.mode(m)) == Some(Mode::External)
    }
}

/// The boat daemon's supervisor (module docs).
pub struct BoatMission {
    plant: Plant,
    opts: BoatMissionOptions,
    ts_s: f64,
    drag_per_s: f64,
    velocity_tau_s: f64,
    /// Feed the autopilot's height to the heave estimator (`boat_autopilot.heave_from_telemetry`).
    heave_from_telemetry: bool,
    vmax_mps: f64,
    /// The boat takes part (false: a vessel; the daemon commands nothing).
    cooperative: bool,
    /// The time of the last autopilot telemetry fed to the vessel tracker.
    vessel_fed_s: Option<f64>,
    usv: UsvController,
    tel: BoatTelemetry,
    lock: VehicleLock,
    /// The shared frame's origin (the drone's), from the link.
    shared_origin: Option<GeoOrigin>,
    /// A simulated hull's state, as the driver last handed it in.
    hull: Option<PlanarState>,
    command: [f64; 2],
    commanding: bool,
    released: bool,
    last_request_s: f64,
    last_heartbeat_s: f64,
    report: BoatReport,
    exit: Option<ExitHandover>,
    /// The link to the drone.
    link: PeerSession,
    timers: TimerTable<BoatTimer>,
    control: Periodic,
    housekeeping: Periodic,
    /// The driver's clock, lent for a step's wall time in its record (`step_ms`).
    stopwatch: Option<Stopwatch>,
    actions: VecDeque<Queued<UsvJob, BoatDecision>>,
}

impl BoatMission {
    /// A supervisor for `usv` on `plant`, talking to the drone over `link`; its first step
    /// and housekeeping are due at time 0 (a simulated hull reports its start at once, for
    /// whoever watches it).
    pub fn new(
        config: &Config,
        usv: UsvController,
        link: PeerSession,
        mut plant: Plant,
        opts: BoatMissionOptions,
    ) -> Self {
        if let Plant::Hull(hull) = &mut plant {
            let _ = hull.advance(0.0, [0.0; 2]);
        }
        let control = Periodic::new(config.timing.ts_s);
        let housekeeping = Periodic::new(HOUSEKEEPING_PERIOD_S);
        let mut timers = TimerTable::default();
        timers.set(BoatTimer::Control, control.deadline_s());
        timers.set(BoatTimer::Housekeeping, housekeeping.deadline_s());
        Self {
            plant,
            opts,
            ts_s: config.timing.ts_s,
            drag_per_s: config.usv.kdb_per_s,
            velocity_tau_s: config.boat_autopilot.velocity_tau_s,
            heave_from_telemetry: config.boat_autopilot.heave_from_telemetry,
            vmax_mps: config.usv.vmax_mps,
            cooperative: config.usv.cooperative,
            vessel_fed_s: None,
            stopwatch: usv.params().solver.stopwatch,
            usv,
            tel: BoatTelemetry::default(),
            lock: VehicleLock::new(&ARDUROVER),
            shared_origin: None,
            hull: None,
            command: [0.0; 2],
            commanding: false,
            released: false,
            last_request_s: f64::NEG_INFINITY,
            last_heartbeat_s: f64::NEG_INFINITY,
            report: BoatReport::default(),
            exit: None,
            link,
            timers,
            control,
            housekeeping,
            actions: VecDeque::new(),
        }
    }

    /// The acceleration command of the last step [m/s², ENU] (a simulated hull's input).
    pub fn command(&self) -> [f64; 2] {
        self.command
    }

    pub fn is_finished(&self) -> bool {
        self.exit.as_ref().is_some_and(|e| e.is_done())
    }

    pub fn exit_cause(&self) -> Option<ExitCause> {
        self.exit.as_ref().map(|e| e.cause())
    }

    /// The deck's height above nominal [m, up] and its rate [m/s] at `now_s` (a simulated
    /// hull's heave; with an autopilot, its LOCAL_POSITION_NED when
    /// `boat_autopilot.heave_from_telemetry` is on): the heave estimator's samples.
    pub fn handle_deck_height(&mut self, now_s: f64, z_m: f64, vz_mps: f64) {
        if self.exit.is_none() {
            self.usv.observe_deck(now_s, z_m, vz_mps);
        }
    }

    /// The shared frame's origin, from the drone.
    pub fn handle_origin(&mut self, o: GeoOrigin) {
        if self.shared_origin != Some(o) {
            info!(?o, "shared frame origin (the drone's)");
        }
        self.shared_origin = Some(o);
    }

    /// A control message from the drone.
    pub fn handle_peer(&mut self, message: PeerMessage) {
        if self.exit.is_none() {
            self.usv.handle_peer(message);
        }
    }

    /// The controller and the link start afresh, as after a crash and restart of the boat's
    /// control (the SITL's fault `boat_restart_at_s`, through its wrapper mission); what the
    /// mission knows of the hull and the shared frame stays, and the old session's counts stay
    /// in the report.
    pub fn restart_control(&mut self, usv: UsvController, mut link: PeerSession) {
        self.usv = usv;
        link.stats = self.link.stats.clone();
        self.link = link;
    }

    /// The link to the drone opened a new session in place of the old: the drone daemon
    /// restarted, and its plan is dropped until the new session's arrives.
    pub fn handle_peer_restart(&mut self) {
        self.usv.handle_peer_restart();
    }

    /// The drone has finished (landed or not): the boat's part is over.
    pub fn handle_finished(&mut self, now_s: f64, landed: bool) {
        info!(landed, "drone finished");
        self.report.finished = true;
        self.handle_exit(now_s, ExitCause::PeerFinished);
    }

    /// Every [`HOUSEKEEPING_PERIOD_S`]: the onboard HEARTBEAT, stream and origin requests,
    /// and the mission timeout.
    fn handle_housekeeping(&mut self, now_s: f64) {
        if self.exit.is_some() {
            return;
        }
        if self.plant.is_autopilot() && now_s - self.last_heartbeat_s >= HEARTBEAT_PERIOD_S {
            self.last_heartbeat_s = now_s;
            self.mavlink(mav::onboard_heartbeat());
            if let Some(sys) = self.tel.system_id {
                let slow = self
                    .tel
                    .position
                    .as_ref()
                    .is_none_or(|(at, _)| now_s - at > 2.0 / TELEMETRY_RATE_HZ);
                if slow {
                    self.mavlink(mav::set_message_interval(
                        sys,
                        mav::LOCAL_POSITION_NED_ID,
                        TELEMETRY_RATE_HZ,
                    ));
                }
                if self.tel.origin.is_none() {
                    self.mavlink(mav::request_message(sys, mav::GPS_GLOBAL_ORIGIN_ID));
                }
            }
        }
        if now_s > self.opts.timeout_s {
            warn!("mission timeout after {now_s:.1} s");
            self.handle_exit(now_s, ExitCause::MissionTimeout);
        }
    }

    /// The control period at `now_s`; `link_ready`: the link to the drone has agreed.
    fn handle_tick(&mut self, now_s: f64, link_ready: bool) {
        if self.exit.is_some() {
            return;
        }
        let t = now_s;
        let started_s = self.stopwatch.map(Stopwatch::now_s);
        self.report.steps += 1;
        let own = match self.cooperative {
            true => self.own_state(t),
            false => self.vessel_state(t),
        };
        let Some(own) = own.filter(|_| link_ready) else {
            return;
        };
        let step = self.usv.step(t, &own);
        self.command = step.command;
        if let Some(why) = &step.report.failure {
            warn!(t_s = t, mode = ?step.report.mode, reason = %why, "boat solve failed");
        }
        let velocity_setpoint = self.drive(t, &own);
        if self.report.steps.is_multiple_of(20) {
            debug!(t_s = t, px = own.px, py = own.py, vx = own.vx, vy = own.vy,
                ax = self.command[0], ay = self.command[1], mode = ?step.report.mode, "boat control");
        }
        if self.opts.log_decisions {
            // Its wall time on the driver's stopwatch (0 without one: the core reads no clock
            // of its own).
            let step_ms = started_s
                .zip(self.stopwatch)
                .map_or(0.0, |(at, clock)| (clock.now_s() - at) * 1e3);
            let mut record = BoatDecision::of(t, own, &step, step_ms);
            record.velocity_setpoint = velocity_setpoint;
            self.push(Action::Log(Box::new(record)));
        }
        self.transmit();
        if let Some(j) = self.usv.poll_job() {
            self.push(Action::Solve(j));
        }
    }

    /// The boat's state in the shared frame, if it can be known at `t`.
    fn own_state(&mut self, t: f64) -> Option<PlanarState> {
        if !self.plant.is_autopilot() {
            return self.hull;
        }
        let fresh = self
            .tel
            .position
            .filter(|(at, _)| t - at <= TELEMETRY_STALE_AFTER_S);
        match (fresh, self.tel.origin, self.shared_origin) {
            (Some((_, [px, py, vx, vy])), Some(own_origin), Some(shared)) => {
                let off = shared.enu_of(&own_origin);
                Some(PlanarState::new(px + off[0], py + off[1], vx, vy))
            }
            (None, ..) if self.tel.position.is_some() => {
                self.report.stale_telemetry_steps += 1;
                let n = self.report.stale_telemetry_steps;
                if n == 1 || n.is_multiple_of(20) {
                    warn!("boat telemetry stale: not commanding, not reporting");
                }
                None
            }
            _ => None, // no telemetry yet, or an origin still unknown
        }
    }

    /// Beside a vessel: the locked autopilot's telemetry, when it is the vessel's report,
    /// goes to the tracker once; then the vessel's estimated state now, if there is one.
    fn vessel_state(&mut self, t: f64) -> Option<PlanarState> {
        if self.plant.is_autopilot() && self.opts.vessel_system.is_none() {
            let at = self.tel.position.map(|(at, _)| at);
            if at.is_some() && at != self.vessel_fed_s {
                self.vessel_fed_s = at;
                if let Some(state) = self.own_state(t) {
                    self.observe_vessel(crate::vessel::VesselReport {
                        t_s: at.unwrap_or(t),
                        state,
                    });
                }
            }
        }
        self.usv.vessel_estimate(t).map(|e| e.state)
    }

    fn observe_vessel(&mut self, report: crate::vessel::VesselReport) {
        if self.exit.is_some() {
            return;
        }
        // The tracker's verdict: not finite, or not newer than the last, is refused.
        if self.usv.observe_vessel(report) {
            self.report.vessel_reports += 1;
        } else {
            self.report.vessel_reports_refused += 1;
        }
    }

    /// A vessel's GLOBAL_POSITION_INT: its report in the shared frame, once the drone's
    /// origin is known (before, it is refused: nobody could say where it is).
    fn handle_vessel_position(&mut self, now_s: f64, p: &GLOBAL_POSITION_INT_DATA) {
        let Some(shared) = self.shared_origin else {
            self.report.vessel_reports_refused += 1;
            return;
        };
        let at = GeoOrigin {
            lat_e7: p.lat,
            lon_e7: p.lon,
            alt_mm: p.alt,
        };
        let enu = shared.enu_of(&at);
        // GLOBAL_POSITION_INT's velocity is NED [cm/s].
        let (vn, ve) = (f64::from(p.vx) * 1e-2, f64::from(p.vy) * 1e-2);
        self.observe_vessel(crate::vessel::VesselReport {
            t_s: now_s,
            state: PlanarState::new(enu[0], enu[1], ve, vn),
        });
    }

    /// The boat autopilot's part of a step: release, the velocity target, or the requests
    /// that put it in GUIDED. The target sent, if one was. Nothing beside a vessel.
    fn drive(&mut self, t: f64, own: &PlanarState) -> Option<[f64; 2]> {
        if !self.cooperative {
            return None;
        }
        let sys = self.tel.system_id.filter(|_| self.plant.is_autopilot())?;
        if self.commanding && !self.tel.guided() && !self.released {
            warn!("boat autopilot left GUIDED: releasing the boat to its pilot");
            self.released = true;
            self.report.released = true;
        }
        if self.released {
            return None;
        }
        if self.tel.guided() && self.tel.armed {
            self.commanding = true;
            let v = self.velocity_target(own);
            self.mavlink(mav::velocity_target(v, sys, ms(t)));
            self.report.targets_sent += 1;
            return Some(v);
        }
        if self.opts.allow_arm && t - self.last_request_s > COMMAND_REPEAT_S {
            self.last_request_s = t;
            if !self.tel.armed {
                self.mavlink(mav::arm(sys, true));
            }
            self.request_mode(Mode::External, sys);
        }
        None
    }

    /// The velocity the command leads to through the autopilot's velocity loop, limited to
    /// the boat's speed.
    fn velocity_target(&self, own: &PlanarState) -> [f64; 2] {
        let mut v = [0, 1].map(|a| {
            let vel = [own.vx, own.vy][a];
            vel + (self.command[a] - self.drag_per_s * vel) * self.velocity_tau_s
        });
        let speed = v[0].hypot(v[1]);
        if speed > self.vmax_mps {
            v = v.map(|x| x * self.vmax_mps / speed);
        }
        v
    }

    fn begin_exit(&mut self, now_s: f64, cause: ExitCause, link_open: bool) {
        if self.exit.is_some() {
            return;
        }
        let driving = self.plant.is_autopilot() && self.commanding && !self.released;
        let vehicle = VehicleAtExit {
            mode: (driving && self.tel.guided()).then_some(Mode::External),
            armed: self.tel.armed,
            over_deck: false,
            height_m: None,
        };
        let exit = ExitHandover::new(cause, &vehicle, 0.0, self.ts_s, link_open, now_s);
        if !exit.is_done() {
            warn!(
                cause = cause.name(),
                "leaving the boat to its autopilot: HOLD"
            );
        }
        self.report.exit_cause = Some(cause);
        self.exit = Some(exit);
        // No more steps or housekeeping: the hand-over's own timer from now on.
        self.timers.stop(BoatTimer::Control);
        self.timers.stop(BoatTimer::Housekeeping);
        self.hand_over(now_s);
    }

    /// The exit hand-over's next requests due at `now_s`; then the `HandOver` timer for the
    /// next.
    fn hand_over(&mut self, now_s: f64) {
        let Some(mut exit) = self.exit.take() else {
            return;
        };
        while let Some(action) = exit.poll_action(now_s) {
            let Some(sys) = self.tel.system_id else { break };
            match action {
                ExitAction::RequestMode(m) => self.request_mode(m, sys),
                // GUIDED still: stop where it is.
                ExitAction::HoldSetpoint => {
                    self.mavlink(mav::velocity_target([0.0, 0.0], sys, ms(now_s)));
                    self.report.targets_sent += 1;
                }
            }
        }
        let finished = exit.is_done();
        self.exit = Some(exit);
        if finished {
            let report = self.exit_report();
            match report.as_ref().map(|r| r.outcome) {
                Some(ExitOutcome::Confirmed) => info!("the boat autopilot holds"),
                Some(ExitOutcome::Unconfirmed) => {
                    tracing::error!("the boat autopilot did not show HOLD")
                }
                _ => {}
            }
        }
        match self.exit.as_ref().and_then(ExitHandover::poll_timeout) {
            Some(at) => self.timers.set(BoatTimer::HandOver, at),
            None => self.timers.stop(BoatTimer::HandOver),
        }
    }

    fn exit_report(&self) -> Option<ExitReport> {
        Some(self.exit.as_ref()?.report(&ARDUROVER))
    }

    fn transmit(&mut self) {
        while let Some(msg) = self.usv.poll_transmit() {
            self.actions.push_back(Queued::Peer(msg));
        }
    }

    fn push(&mut self, action: BoatAction) {
        self.actions.push_back(Queued::Do(action));
    }

    fn mavlink(&mut self, message: MavMessage) {
        self.push(Action::Mavlink(message));
    }

    /// MAV_CMD_DO_SET_MODE for `mode` in ArduRover's numbers.
    fn request_mode(&mut self, mode: Mode, sys: u8) {
        if let Some(request) = ARDUROVER.mode_request(mode, sys) {
            self.mavlink(request);
        }
    }
}

impl Mission for BoatMission {
    type Job = UsvJob;
    type Record = BoatDecision;
    type Report = BoatReport;

    fn poll_action(&mut self) -> Option<BoatAction> {
        next_action(&mut self.actions, &mut self.link)
    }

    fn poll_timeout(&self) -> Option<f64> {
        self.timers.next().map(|(_, at)| at)
    }

    fn handle_timeout(&mut self, now_s: f64) {
        match self.timers.expire(now_s) {
            Some(BoatTimer::Control) => {
                self.control
                    .rearm(&mut self.timers, BoatTimer::Control, now_s);
                // A simulated hull moves on under the last command: its state now, before
                // the step that uses it.
                if let Plant::Hull(hull) = &mut self.plant {
                    let reading = hull.advance(now_s, self.command);
                    self.hull = Some(reading.state);
                    if let Some((z, vz)) = reading.heave {
                        self.handle_deck_height(now_s, z, vz);
                    }
                    if let Some(report) = reading.vessel.filter(|_| !self.cooperative) {
                        self.observe_vessel(report);
                    }
                }
                let ready = self.link.ready();
                self.handle_tick(now_s, ready);
            }
            Some(BoatTimer::Housekeeping) => {
                self.housekeeping
                    .rearm(&mut self.timers, BoatTimer::Housekeeping, now_s);
                self.push(Action::FlushLogs);
                self.link.handle_timer(link_time_us(now_s));
                self.handle_housekeeping(now_s);
            }
            Some(BoatTimer::HandOver) => self.hand_over(now_s),
            None => {}
        }
    }

    /// One frame from the boat autopilot link.
    fn handle_mavlink(&mut self, now_s: f64, system_id: u32, component_id: u8, msg: &MavMessage) {
        // Beside a named vessel, its positions are all the daemon reads: the other systems
        // on the link (the copter, with ArduPilot's SIM_SHIP) are nobody's to lock or drive.
        if let (false, Some(vessel)) = (self.cooperative, self.opts.vessel_system) {
            if let (true, MavMessage::GLOBAL_POSITION_INT(p)) =
                (system_id == u32::from(vessel), msg)
            {
                self.handle_vessel_position(now_s, p);
            }
            return;
        }
        match self.lock.check(system_id, component_id, msg) {
            lock::Verdict::Take => {}
            lock::Verdict::Locked(id) => {
                info!(system_id = id, "locked onto the boat autopilot");
                self.push(Action::Target(id));
            }
            lock::Verdict::Foreign => return,
            lock::Verdict::Refused(why) => {
                let n = self.lock.stats().refused_heartbeats;
                if n == 1 || n.is_multiple_of(30) {
                    warn!(system_id, reason = ?why, count = n, "HEARTBEAT from a vehicle the boat daemon cannot drive: ignored");
                }
                return;
            }
        }
        match msg {
            MavMessage::HEARTBEAT(h) => {
                let Ok(id) = u8::try_from(system_id) else {
                    return;
                };
                if self.tel.system_id.is_none() {
                    info!("boat autopilot heartbeat received");
                }
                self.tel.system_id = Some(id);
                self.tel.mode = Some(h.custom_mode);
                self.tel.armed = h
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                if let Some(exit) = self.exit.as_mut() {
                    let was_done = exit.is_done();
                    exit.handle_heartbeat(now_s, Some(ARDUROVER.mode(h.custom_mode)));
                    if !was_done && exit.is_done() {
                        self.hand_over(now_s);
                    }
                }
            }
            MavMessage::LOCAL_POSITION_NED(p) => {
                let pos = ned_to_enu([p.x.into(), p.y.into(), p.z.into()]);
                let vel = ned_to_enu([p.vx.into(), p.vy.into(), p.vz.into()]);
                let s = [pos[0], pos[1], vel[0], vel[1]];
                if s.iter().all(|v| v.is_finite()) {
                    self.tel.position = Some((now_s, s));
                }
                if self.heave_from_telemetry {
                    self.handle_deck_height(now_s, pos[2], vel[2]);
                }
            }
            MavMessage::GPS_GLOBAL_ORIGIN(o) => {
                let origin = GeoOrigin {
                    lat_e7: o.latitude,
                    lon_e7: o.longitude,
                    alt_mm: o.altitude,
                };
                if origin.is_valid() && self.tel.origin != Some(origin) {
                    info!(?origin, "boat autopilot frame origin");
                    self.tel.origin = Some(origin);
                }
            }
            _ => {}
        }
    }

    fn handle_mavlink_error(&mut self) {
        self.report.mavlink_parse_errors += 1;
    }

    fn handle_link_closed(&mut self, now_s: f64, reopened: bool) {
        self.begin_exit(now_s, ExitCause::MavlinkClosed, reopened);
    }

    /// The drone's plans reach the controller, its origin the shared frame, its "finished"
    /// the exit; a new session in place of the old (the drone daemon restarted) first drops
    /// the old session's plan.
    fn handle_datagram(&mut self, now_s: f64, bytes: &[u8]) -> Result<(), WireError> {
        let incoming = self.link.handle_datagram(link_time_us(now_s), bytes);
        if self.link.take_peer_restart() {
            self.handle_peer_restart();
        }
        match incoming? {
            Incoming::Control(message) => self.handle_peer(message),
            Incoming::Finished { landed } => self.handle_finished(now_s, landed),
            Incoming::Origin(origin) => self.handle_origin(origin),
            Incoming::Internal => {}
        }
        Ok(())
    }

    fn handle_job_result(&mut self, done: UsvJobDone) {
        self.usv.handle_job_result(done);
        self.transmit();
    }

    fn handle_exit(&mut self, now_s: f64, cause: ExitCause) {
        self.begin_exit(now_s, cause, cause != ExitCause::MavlinkClosed);
    }

    fn exiting(&self) -> bool {
        self.exit.is_some()
    }

    /// The report (the driver adds its log and signing figures).
    fn into_report(mut self) -> BoatReport {
        self.report.link = self.link.stats.clone();
        self.report.exit = self.exit_report();
        self.report.vehicle_lock = self.lock.stats().clone();
        self.report.solver_failures = self.usv.failures();
        self.report
    }
}

fn ms(t_s: f64) -> u32 {
    (t_s * 1e3) as u32
}

#[cfg(test)]
mod table;
