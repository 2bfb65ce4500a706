//! The drone's controller: Algorithms 1 (centralised), 2 (distributed, with the thesis's
//! every-step exchange or the token exchange) and 4 (cascading), one type each behind
//! [`DroneAlgorithm`] over a shared [`DroneCore`], and the setpoint tasks besides the landing
//! ([`super::tasks`]).
//!
//! See the module docs of [`crate::control`] for the call order. Safe behaviours owned
//! here: no boat data yet → brake and hold altitude; a failed solve → follow the previous
//! plan, shifted to now; no plan left → brake and hold altitude. Every command is finite
//! and inside the input limits.

mod cascading;
mod centralised;
mod core;
mod distributed;
#[cfg(test)]
mod guard_tests;

use serde::Serialize;

use self::cascading::Cascading;
use self::centralised::Centralised;
pub(crate) use self::core::DroneCore;
use self::distributed::{Distributed, TokenExchange};
use super::planner::{BoatKnowledge, DronePlanning, UavJob, UavJobDone, UavPlan, UavPlanner};
use super::{ControlError, ControlParams, PeerMessage};
use crate::attitude::{AttitudeCommand, command_angles};
use crate::config::{Algorithm, Exchange};
use crate::control::laws::brake;
use crate::heave::{DeckMotion, DeckPoint};
use crate::plan::{PlanarState, VerticalState, age_steps, state_at};
use crate::qp::SolveInfo;

pub use crate::plan::UavMeasurement;

/// The virtual inputs: horizontal accelerations [m/s², ENU] and climb command [m/s].
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct UavCommand {
    pub ax: f64,
    pub ay: f64,
    pub w_des: f64,
}

/// What the controller did this step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum UavMode {
    /// No boat data yet: braking, holding altitude.
    WaitingForPeer,
    /// A plan was solved this step and its first input applied.
    Planned,
    /// Cascading: the inner feedback tracked the newest plan.
    Tracking,
    /// The solve failed: the previous plan, shifted to now, supplied the input.
    Fallback,
    /// No usable plan: braking, holding altitude.
    Hover,
}

impl UavMode {
    /// The snake_case name, as in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Self::WaitingForPeer => "waiting_for_peer",
            Self::Planned => "planned",
            Self::Tracking => "tracking",
            Self::Fallback => "fallback",
            Self::Hover => "hover",
        }
    }
}

/// The step's outcome, for logs and traces.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct UavReport {
    pub k: u64,
    pub mode: UavMode,
    /// Age in steps of the boat data used (state or plan), if any.
    pub peer_age_steps: Option<usize>,
    /// Age in steps of the newest boat datagram (its sending time): the link's delay when
    /// datagrams flow. The descent guard and the lost-link rule go by it.
    pub link_age_steps: Option<usize>,
    /// Steps since the start of the plan being followed.
    pub plan_index: Option<usize>,
    pub horizontal: Option<SolveInfo>,
    pub vertical: Option<SolveInfo>,
    /// Why this step's solve failed, if it did.
    pub failure: Option<String>,
    /// Number of stages of the followed plan inside the landing zone (b = 1).
    pub stages_in_zone: usize,
    /// Cascading: the descent guard raised the climb command (see `guard_descent`).
    pub guarded: bool,
    /// The boat's data is older than `peer_lost_after_s`: the drone climbs to hs and holds
    /// there, following the boat's last plan (extrapolated), until fresh data arrive.
    pub peer_lost: bool,
    /// The boat's state now as the drone believes it (from its report or plan).
    pub boat_estimate: Option<PlanarState>,
}

impl UavReport {
    /// A step's report before anything was decided: hovering, nothing known.
    pub(super) fn new(k: u64) -> Self {
        Self {
            k,
            mode: UavMode::Hover,
            peer_age_steps: None,
            link_age_steps: None,
            plan_index: None,
            horizontal: None,
            vertical: None,
            failure: None,
            stages_in_zone: 0,
            guarded: false,
            peer_lost: false,
            boat_estimate: None,
        }
    }
}

/// Time [s] over which the descent guard lets the drone close its margin to the unsafe
/// region, on top of the vertical time constant.
pub const DESCENT_GUARD_HORIZON_S: f64 = 1.0;

/// Boat data at least this old [steps] turn the descent guard on for every algorithm.
pub const GUARD_PEER_AGE_STEPS: usize = 3;

/// The result of [`UavController::step`].
#[derive(Clone, Debug, PartialEq, Serialize)]
#[must_use]
pub struct UavStep {
    pub command: UavCommand,
    pub attitude: AttitudeCommand,
    pub report: UavReport,
}

/// What one landing algorithm does on the drone, over the state every algorithm shares.
pub(crate) trait DroneAlgorithm: std::fmt::Debug + Send {
    /// This step's command, before the shared guards; `boat`: what the drone knows of the
    /// boat where the plans start (the attitude lead ahead).
    fn command(
        &mut self,
        core: &mut DroneCore,
        now_s: f64,
        m: &UavMeasurement,
        boat: Option<BoatKnowledge>,
        report: &mut UavReport,
    ) -> UavCommand;

    /// What the drone knows of the boat at `now_s` (`None` before any data): its newest
    /// plan by default.
    fn boat_knowledge(
        &self,
        core: &DroneCore,
        now_s: f64,
        report: &mut UavReport,
    ) -> Option<BoatKnowledge> {
        core.plan_knowledge(now_s, report)
    }

    /// When the newest boat datagram was sent [s]: its plan copy's time by default.
    fn boat_sent_s(&self, core: &DroneCore) -> Option<f64> {
        core.boat_plan.as_ref().map(|p| p.sent_s)
    }

    /// For how long [s] the boat may have strayed from what the drone knows of it: the
    /// link's age by default.
    fn stray_age_s(&self, _core: &DroneCore, _now_s: f64, link_age_s: Option<f64>) -> f64 {
        link_age_s.unwrap_or(0.0)
    }

    /// At the start of a step, before anything is decided.
    fn begin_step(&mut self, _core: &mut DroneCore, _now_s: f64) {}

    /// Whether the committed plan goes to the boat every step, with its promise (the token
    /// exchange and cascading).
    fn republishes(&self) -> bool {
        false
    }

    /// When the plan waiting to take over starts (cascading).
    fn pending_t0_s(&self) -> Option<f64> {
        None
    }

    /// Whether the descent guard is always on (cascading: its inner loop follows a plan
    /// made up to c steps ago).
    fn always_guarded(&self) -> bool {
        false
    }

    /// An outer solve to run off the loop (cascading).
    fn poll_job(&mut self) -> Option<UavJob> {
        None
    }

    /// A finished outer solve (cascading); the planner comes back with it.
    fn handle_job_result(&mut self, core: &mut DroneCore, done: UavJobDone) {
        core.planner = Some(done.planner);
    }

    /// What a warm-up solve plans against: a boat plan by default.
    fn warm_up_knowledge(&self, boat: PlanarState, horizon: usize) -> BoatKnowledge {
        BoatKnowledge::Plan(vec![boat; horizon + 1])
    }
}

/// The boat's report, centralised: its state at `t_s`, the input it applied then, and the
/// start of the drone input plan it took it from.
#[derive(Clone, Copy, Debug)]
pub(crate) struct BoatReport {
    pub(crate) t_s: f64,
    pub(crate) state: PlanarState,
    pub(crate) applied: [f64; 2],
    pub(crate) following_t0_s: Option<f64>,
}

/// The drone side of the chosen algorithm.
#[derive(Debug)]
pub struct UavController {
    core: DroneCore,
    algorithm: Box<dyn DroneAlgorithm>,
}

/// Inside the unsafe region, the guard climbs out within this time [s] (its own horizon
/// would climb at a few cm/s while a drift deepens the entry).
const GUARD_ESCAPE_S: f64 = 0.5;

impl UavController {
    pub fn new(params: ControlParams) -> Result<Self, ControlError> {
        Self::with_planner(params, |planner| Box::new(planner))
    }

    /// A controller whose solves go through `wrap`'s planner: the real one it is given, or a
    /// wrapper around it (the SITL's solver faults).
    pub fn with_planner(
        params: ControlParams,
        wrap: impl FnOnce(UavPlanner) -> Box<dyn DronePlanning>,
    ) -> Result<Self, ControlError> {
        let planner = wrap(UavPlanner::new(&params)?);
        let algorithm: Box<dyn DroneAlgorithm> = match (params.algorithm, params.exchange) {
            // A vessel answers no plan and applies no input: the drone re-plans every step
            // against the course the boat daemon predicts for it.
            (Algorithm::Centralised | Algorithm::Distributed, _) if !params.cooperative => {
                Box::new(Distributed)
            }
            (Algorithm::Centralised, _) => Box::new(Centralised::default()),
            (Algorithm::Distributed, Exchange::EveryStep) => Box::new(Distributed),
            (Algorithm::Distributed, Exchange::Token) => Box::new(TokenExchange::default()),
            (Algorithm::Cascading, _) => Box::new(Cascading::default()),
        };
        Ok(Self {
            core: DroneCore::new(params, planner),
            algorithm,
        })
    }

    /// Solves one representative problem and forgets it, so that the first real step does
    /// not pay for first-touch memory and caches (it can otherwise exceed its time limit).
    pub fn warm_up(&mut self) {
        let boat = PlanarState::new(10.0, 5.0, 0.0, 0.0);
        let knowledge = self.algorithm.warm_up_knowledge(boat, self.core.p.horizon);
        let start = UavMeasurement {
            vertical: VerticalState { h: 5.0, w: 0.0 },
            ..UavMeasurement::default()
        };
        let input = self.core.plan_input(0.0, &start, knowledge);
        if let Some(planner) = self.core.planner.as_mut() {
            let _ = planner.plan(&input);
        }
    }

    pub fn params(&self) -> &ControlParams {
        &self.core.p
    }

    /// Solves that failed so far.
    pub fn failures(&self) -> u64 {
        self.core.failures
    }

    /// The plan being followed, if any.
    pub fn plan(&self) -> Option<&UavPlan> {
        self.core.plan.as_ref()
    }

    /// Takes a message from the boat. Older data than what is held is ignored (reordering).
    pub fn handle_peer(&mut self, msg: PeerMessage) {
        self.core.handle_peer(msg);
    }

    /// The boat's link session was replaced: its daemon restarted, so the plan numbers it
    /// answered belong to another process. What it sent before stays the best knowledge of
    /// where the boat is (the descent guard uses it), but the link counts as lost — the
    /// drone climbs to hs — until data of the new session arrive.
    pub fn handle_peer_restart(&mut self) {
        self.core.handle_peer_restart();
    }

    /// The deck predicted at `t_s` from the boat's newest estimate (`None`: none received;
    /// the deck is then flat at nominal height).
    pub fn deck_at(&self, t_s: f64) -> Option<DeckPoint> {
        self.core.deck_at(t_s)
    }

    /// The boat's newest deck-motion estimate.
    pub fn deck(&self) -> Option<&DeckMotion> {
        self.core.deck()
    }

    /// Adds the companion link's round trip, in control steps, to the dead time the
    /// controller predicts over (the configured attitude and climb delays stay under it).
    pub fn set_link_delay_steps(&mut self, steps: usize) {
        self.core.set_link_delay_steps(steps);
    }

    /// The round trip [steps] added by [`Self::set_link_delay_steps`].
    pub fn link_delay_steps(&self) -> usize {
        self.core.link_delay_steps()
    }

    /// A vessel that does not cooperate: its estimated speed over ground [m/s] (`None`: a
    /// boat that cooperates, or no estimate yet).
    pub fn vessel_speed_mps(&self) -> Option<f64> {
        self.core.vessel.map(|v| v.state.vx.hypot(v.state.vy))
    }

    /// On a moving deck after contact: level, at the measured heading, with the lowest climb
    /// command, so that the autopilot's land detector sees the landing while the deck carries
    /// the drone (its LAND would hold the ground position and drag it across the deck).
    pub fn deck_hold(&self, m: &UavMeasurement) -> AttitudeCommand {
        let p = &self.core.p;
        command_angles(
            0.0,
            0.0,
            p.wmin,
            m.vertical.w,
            m.heading_enu_rad,
            &p.attitude,
        )
    }

    /// A message for the boat, if one is due.
    pub fn poll_transmit(&mut self) -> Option<PeerMessage> {
        self.core.outbox.pop_front()
    }

    /// An outer solve to run off the loop (cascading only).
    pub fn poll_job(&mut self) -> Option<UavJob> {
        self.algorithm.poll_job()
    }

    /// Takes back a finished outer solve (cascading). The first plan is followed at once; a
    /// later one starts where the plan it replaces hands over (its `t0_s`, c steps after the
    /// solve began) and waits until then.
    pub fn handle_job_result(&mut self, done: UavJobDone) {
        self.algorithm.handle_job_result(&mut self.core, done);
    }

    /// The command for one period at `now_s` while telemetry cannot be used (stale, NaN,
    /// refused): brake on the drone's dead-reckoned state (the last measurement moved on by
    /// the models with the commands sent since), so that it does not coast on at cruise
    /// speed, and climb at `climb_mps` (higher is never less safe), with the descent guard
    /// on that state allowing for the drone's own stray since the last measurement as for
    /// the boat's. (Following the last plan open loop instead was tried: with the real
    /// copter's attitude and climb lags the open-loop path drifted metres from the plan.)
    /// `None` before any measurement. With `with_boat` (the drone's own position in doubt,
    /// the boat's report good) it brakes to the boat's velocity instead of to rest, so that a
    /// drone low over a deck under way stays over it while it climbs (measured on the real
    /// ArduCopter: braked to rest at 3 m beside a boat at 2.2 m/s, a distributed drone was
    /// 1.8 m inside the unsafe region a second later).
    pub fn telemetry_hold(
        &mut self,
        now_s: f64,
        climb_mps: f64,
        with_boat: bool,
    ) -> Option<AttitudeCommand> {
        let core = &self.core;
        let mut est = core.dead_reckoned.or(core.last_measured)?;
        let boat_velocity = match (with_boat, self.boat_estimate(now_s)) {
            (true, Some((b, _))) => [b.vx, b.vy],
            _ => [0.0, 0.0],
        };
        let relative = PlanarState::new(
            est.planar.px,
            est.planar.py,
            est.planar.vx - boat_velocity[0],
            est.planar.vy - boat_velocity[1],
        );
        let [ax, ay] = brake(&relative, &core.p.uav);
        let mut c = UavCommand {
            ax,
            ay,
            w_des: climb_mps.clamp(core.p.wmin, core.p.wmax),
        };
        if let Some((b, age_s)) = self.boat_estimate(now_s) {
            let blind_s = core.last_measured_at.map_or(0.0, |t| (now_s - t).max(0.0));
            core.guard_descent(&mut c, &est, &b, age_s + blind_s, None);
        }
        let c = core.sanitise(c, &est);
        let attitude = command_angles(
            c.ax,
            c.ay,
            c.w_des,
            est.vertical.w,
            est.heading_enu_rad,
            &core.p.attitude,
        );
        let models = &core.p.models;
        let x = models.uav_x.step([est.planar.px, est.planar.vx], c.ax);
        let y = models.uav_y.step([est.planar.py, est.planar.vy], c.ay);
        let v = models.uav_v.step([est.vertical.h, est.vertical.w], c.w_des);
        est.planar = PlanarState::new(x[0], y[0], x[1], y[1]);
        est.vertical = VerticalState { h: v[0], w: v[1] };
        self.core.dead_reckoned = Some(est);
        self.core.note_command(&c);
        Some(attitude)
    }

    /// A command sent now, on its way through the autopilot's delays like the others.
    pub(crate) fn note_command(&mut self, c: &UavCommand) {
        self.core.note_command(c);
    }

    /// A step's measured climb rate and the climb command sent, into the measure of what the
    /// vertical model does not explain.
    pub(crate) fn observe_climb(&mut self, now_s: f64, w: f64, w_sent: f64) {
        let core = &mut self.core;
        core.gusts.on_step(
            now_s,
            core.p.ts,
            w,
            w_sent,
            &core.p.models.uav_v,
            core.p.climb_delay_steps,
        );
    }

    /// The climb rate's unexplained downward part (`control::gusts`).
    pub fn climb_disturbance(&self) -> &crate::control::gusts::ClimbDisturbance {
        &self.core.gusts
    }

    /// The boat's state at `now_s` as the drone believes it, and the age [s] of the data it
    /// comes from; `None` before any boat data.
    fn boat_estimate(&self, now_s: f64) -> Option<(PlanarState, f64)> {
        let mut report = UavReport::new(self.core.k);
        let boat = match self
            .algorithm
            .boat_knowledge(&self.core, now_s, &mut report)?
        {
            BoatKnowledge::State(s) => s,
            BoatKnowledge::Plan(p) => *p.first()?,
        };
        Some((boat, self.stray_age_s(now_s)))
    }

    /// Age [s] of the newest boat datagram by its sending time (`None` before any).
    fn link_age_s(&self, now_s: f64) -> Option<f64> {
        DroneCore::link_age_s(now_s, self.algorithm.boat_sent_s(&self.core))
    }

    fn stray_age_s(&self, now_s: f64) -> f64 {
        self.algorithm
            .stray_age_s(&self.core, now_s, self.link_age_s(now_s))
    }

    /// One control period at time `now_s` with the drone's measured state. With a climb
    /// delay, every vertical decision (plan, guard, lost-link climb) is made on the state
    /// predicted over it.
    pub fn step(&mut self, now_s: f64, measured: &UavMeasurement) -> UavStep {
        let step = self.decide(now_s, measured);
        self.core.note_command(&step.command);
        step
    }

    /// The step's command and attitude, and its report; the command is not yet noted as on
    /// its way (a setpoint task may replace it: [`Self::step_task`]).
    pub(crate) fn decide(&mut self, now_s: f64, measured: &UavMeasurement) -> UavStep {
        let link_age_s = self.link_age_s(now_s);
        let core = &mut self.core;
        let k = core.k;
        core.k += 1;
        core.last_measured = Some(*measured);
        core.last_measured_at = Some(now_s);
        core.dead_reckoned = None;
        if core.book.on_step(link_age_s) {
            core.last_heard_s = Some(now_s);
            core.awaiting_restarted_peer = false;
        }
        self.algorithm.begin_step(&mut self.core, now_s);
        let predicted = self.core.predicted(measured);
        let m = &predicted;
        let mut report = UavReport::new(k);
        let boat = self
            .algorithm
            .boat_knowledge(&self.core, now_s, &mut report);
        let ts = self.core.p.ts;
        report.link_age_steps = self.link_age_s(now_s).map(|a| age_steps(0.0, a, ts));
        let boat_now = boat.as_ref().and_then(|b| match b {
            BoatKnowledge::State(s) => Some(*s),
            BoatKnowledge::Plan(p) => p.first().copied(),
        });
        report.boat_estimate = boat_now;
        // The plans start where the drone will be when the command decided now acts: the
        // boat is taken there too.
        let lead_h = self.core.p.attitude_delay_steps;
        let plan_boat = if lead_h == 0 {
            boat
        } else {
            let at = now_s + lead_h as f64 * ts;
            self.algorithm
                .boat_knowledge(&self.core, at, &mut UavReport::new(k))
        };
        let mut command = self
            .algorithm
            .command(&mut self.core, now_s, m, plan_boat, &mut report);
        if self.algorithm.republishes() {
            let pending = self.algorithm.pending_t0_s();
            self.core.publish(Some(now_s), pending);
        }
        // The guard and the lost-link climb compare the drone with the boat now.
        let guard_m = UavMeasurement {
            planar: measured.planar,
            ..predicted
        };
        let m = &guard_m;
        // The guard protects against a wrong belief about the boat, which grows with the age
        // of what the plan was made from: always for cascading (plans up to c steps old),
        // for the others once the boat's data are old, and whenever the solve failed and
        // the command is an old plan's, open loop (its descent assumed where the drone
        // would be by now; 5 s of failed solves took the drone 3 m into the unsafe region
        // without the guard).
        let stale = report
            .link_age_steps
            .is_some_and(|l| l >= GUARD_PEER_AGE_STEPS);
        let open_loop = report.mode == UavMode::Fallback;
        // And whenever the drone is inside the unsafe region now (a drift while solves
        // failed, a gust): a plan may descend on distances it predicts to close, but not
        // before they have (with the attitude lag predicted, 1 of 57 fault rows descended
        // 0.17 m into the region right after 1.5 s of solver time-outs).
        // Over a heaving deck the guard and the climbs work on the height above the deck
        // where it will be when the climb command acts.
        let core = &self.core;
        let t_vertical = now_s + core.p.climb_delay_steps as f64 * ts;
        let deck = core.deck_at(t_vertical).unwrap_or_default();
        let relative = UavMeasurement {
            vertical: VerticalState {
                h: m.vertical.h - deck.z_m,
                w: m.vertical.w - deck.vz_mps,
            },
            ..*m
        };
        let inside = boat_now.is_some_and(|b| {
            relative.vertical.h < core.p.geometry.min_height(m.planar.distance(&b))
        });
        if (self.algorithm.always_guarded() || stale || open_loop || inside)
            && let Some(b) = boat_now
        {
            // Cascading's inner loop tracking its plan: the drone will be where the plan
            // goes. Braking (hover), open loop, and centralised and distributed (whose
            // guard is the fallback for stale data): where it coasts. (The path rule for
            // those as well let a distributed drone meet a heaving deck at −0.33 m/s through
            // a 0.2 s link, `sitl_heaving_deck_is_met_within_the_touchdown_limit_…`.)
            let follows = self.algorithm.always_guarded() && report.mode == UavMode::Tracking;
            let path = core
                .plan
                .as_ref()
                .filter(|_| follows)
                .and_then(|plan| core.guard_path(plan, now_s, &relative.planar));
            command.w_des -= deck.vz_mps;
            report.guarded = core.guard_descent(
                &mut command,
                &relative,
                &b,
                self.stray_age_s(now_s),
                path.as_deref(),
            );
            command.w_des += deck.vz_mps;
        }
        if core.link_lost(now_s, self.link_age_s(now_s)) {
            report.peer_lost = true;
            command.w_des = core.climb_to_safe_height(m);
        }
        let command = core.sanitise(command, m);
        let attitude = command_angles(
            command.ax,
            command.ay,
            command.w_des,
            m.vertical.w,
            m.heading_enu_rad,
            &core.p.attitude,
        );
        UavStep {
            command,
            attitude,
            report,
        }
    }
}

/// The plan's inputs at step `j`, or `None` once it has run out.
fn command_from_plan(plan: &UavPlan, j: usize) -> Option<UavCommand> {
    let [ax, ay] = *plan.horizontal.inputs.get(j)?;
    let w_des = *plan.vertical.inputs.get(j)?;
    Some(UavCommand { ax, ay, w_des })
}

/// The drone's planned horizontal state `j` steps into `plan` (extrapolated past its end).
pub fn planned_state(plan: &UavPlan, j: usize, params: &ControlParams) -> Option<PlanarState> {
    state_at(&plan.horizontal.states, j, params.ts, params.extrapolation)
}
