//! The drone's controller: Algorithms 1 (centralised), 2 (distributed) and 4 (cascading).
//!
//! See the module docs of [`crate::control`] for the call order. Safe behaviours owned
//! here: no boat data yet → brake and hold altitude; a failed solve → follow the previous
//! plan, shifted to now; no plan left → brake and hold altitude. Every command is finite
//! and inside the input limits.

use std::collections::VecDeque;

use serde::Serialize;

use super::planner::{
    BoatKnowledge, PlanError, UavJob, UavJobDone, UavPlan, UavPlanInput, UavPlanner, deck_profile,
};
use super::{ControlError, ControlParams, PeerMessage, PlanBook, brake, planned_at, track};
use crate::attitude::{AttitudeCommand, command_angles};
use crate::config::{Algorithm, Exchange};
use crate::heave::{DeckMotion, DeckPoint};
use crate::plan::{PlanarState, TimedPlan, VerticalState, age_steps, state_at};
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
    fn new(k: u64) -> Self {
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

/// The drone side of the chosen algorithm.
#[derive(Debug)]
pub struct UavController {
    p: ControlParams,
    /// `None` while lent to a cascading job.
    planner: Option<Box<UavPlanner>>,
    plan: Option<UavPlan>,
    boat_state: Option<BoatReport>,
    boat_plan: Option<TimedPlan>,
    k: u64,
    outbox: VecDeque<PeerMessage>,
    job: Option<UavJob>,
    /// Solves that failed, counted over the controller's life.
    failures: u64,
    /// The solve outcome of a job delivered since the last step, to report once.
    delivered: Option<(Option<SolveInfo>, Option<SolveInfo>, Option<String>)>,
    /// An injected solver fault (SITL fault scenarios only).
    fault: Option<super::planner::SolverFault>,
    /// The climb commands of the last `climb_delay_steps` steps, oldest first: still on
    /// their way through the autopilot's delay.
    climb_in_flight: VecDeque<f64>,
    /// The acceleration commands of the last `attitude_delay_steps` steps, oldest first:
    /// still on their way through the autopilot's attitude response.
    accel_in_flight: VecDeque<[f64; 2]>,
    /// The last measurement a step was given, and its open-loop continuation through a
    /// telemetry hold (see [`Self::telemetry_hold`]).
    last_measured: Option<UavMeasurement>,
    last_measured_at: Option<f64>,
    dead_reckoned: Option<UavMeasurement>,
    /// The plan exchange's numbers, promise and link delay.
    book: PlanBook,
    /// When a boat message last arrived (at step granularity).
    last_heard_s: Option<f64>,
    /// The boat's link session was replaced (its daemon restarted) and nothing has come in
    /// the new one yet: the link counts as lost.
    awaiting_restarted_peer: bool,
    /// Token exchange: the newest descent plan and when it was made (the vertical problem is
    /// solved every step on the committed horizontal plan).
    descent: Option<(f64, crate::plan::VerticalTrajectory)>,
    /// Cascading: a delivered plan waiting for the step it starts at.
    pending: Option<UavPlan>,
    /// Cascading: the revision of the boat plan the outstanding solve (job or pending plan)
    /// was made against, which the plan answers when it is committed.
    solved_against: u32,
    /// Centralised: the boat input plans sent, oldest first (`t0_s`, inputs).
    sent_inputs: VecDeque<(f64, Vec<[f64; 2]>)>,
    /// The boat's newest deck-motion estimate (`None`: a flat deck at nominal height).
    deck: Option<DeckMotion>,
}

#[derive(Clone, Copy, Debug)]
struct BoatReport {
    t_s: f64,
    state: PlanarState,
    applied: [f64; 2],
    following_t0_s: Option<f64>,
}

/// Centralised: how many of its input plans the drone remembers, to know what the boat has
/// applied since its last report (2 s at 20 Hz: beyond the lost-link limits).
const SENT_INPUTS_KEPT: usize = 40;

impl UavController {
    pub fn new(params: ControlParams) -> Result<Self, ControlError> {
        let planner = UavPlanner::new(&params)?;
        Ok(Self {
            p: params,
            planner: Some(Box::new(planner)),
            plan: None,
            boat_state: None,
            boat_plan: None,
            k: 0,
            outbox: VecDeque::new(),
            job: None,
            failures: 0,
            delivered: None,
            fault: None,
            climb_in_flight: VecDeque::new(),
            accel_in_flight: VecDeque::new(),
            last_measured: None,
            last_measured_at: None,
            dead_reckoned: None,
            book: PlanBook::new(),
            last_heard_s: None,
            awaiting_restarted_peer: false,
            descent: None,
            pending: None,
            solved_against: 0,
            sent_inputs: VecDeque::new(),
            deck: None,
        })
    }

    /// Makes every solve from now on fail with `fault` (`None`: solve again). For SITL fault
    /// scenarios: the fallback is what is under test.
    pub fn inject_solver_fault(&mut self, fault: Option<super::planner::SolverFault>) {
        self.fault = fault;
    }

    /// Solves one representative problem and forgets it, so that the first real step does
    /// not pay for first-touch memory and caches (it can otherwise exceed its time limit).
    pub fn warm_up(&mut self) {
        let boat = PlanarState::new(10.0, 5.0, 0.0, 0.0);
        let knowledge = match self.p.algorithm {
            Algorithm::Centralised => BoatKnowledge::State(boat),
            _ => BoatKnowledge::Plan(vec![boat; self.p.horizon + 1]),
        };
        let start = UavMeasurement {
            vertical: VerticalState { h: 5.0, w: 0.0 },
            ..UavMeasurement::default()
        };
        let input = self.plan_input(0.0, &start, knowledge);
        if let Some(planner) = self.planner.as_mut() {
            let _ = planner.plan(&input);
        }
    }

    pub fn params(&self) -> &ControlParams {
        &self.p
    }

    /// Solves that failed so far.
    pub fn failures(&self) -> u64 {
        self.failures
    }

    /// The plan being followed, if any.
    pub fn plan(&self) -> Option<&UavPlan> {
        self.plan.as_ref()
    }

    /// Takes a message from the boat. Older data than what is held is ignored (reordering).
    pub fn handle_peer(&mut self, msg: PeerMessage) {
        match msg {
            PeerMessage::UsvState {
                t_s,
                state,
                applied,
                following_t0_s,
            } => {
                if state.is_finite()
                    && applied.iter().all(|a| a.is_finite())
                    && self.boat_state.is_none_or(|b| t_s > b.t_s)
                {
                    self.book.heard = true;
                    self.boat_state = Some(BoatReport {
                        t_s,
                        state,
                        applied,
                        following_t0_s: following_t0_s.filter(|t| t.is_finite()),
                    });
                }
            }
            PeerMessage::Plan(plan) => self.book.receive(&mut self.boat_plan, plan),
            PeerMessage::Deck(deck) => {
                if deck.invalid_field().is_none() && self.deck.is_none_or(|d| deck.t_s > d.t_s) {
                    self.deck = Some(deck);
                }
            }
            // The drone never receives boat inputs; drop it.
            PeerMessage::UsvInputs { .. } => {}
        }
    }

    /// The boat's link session was replaced: its daemon restarted, so the plan numbers it
    /// answered belong to another process. What it sent before stays the best knowledge of
    /// where the boat is (the descent guard uses it), but the link counts as lost — the
    /// drone climbs to hs — until data of the new session arrive.
    pub fn handle_peer_restart(&mut self) {
        self.awaiting_restarted_peer = true;
        self.book.answered = 0;
    }

    /// The deck predicted at `t_s` from the boat's newest estimate (`None`: none received;
    /// the deck is then flat at nominal height).
    pub fn deck_at(&self, t_s: f64) -> Option<DeckPoint> {
        self.deck.map(|d| d.predict(t_s))
    }

    /// The boat's newest deck-motion estimate.
    pub fn deck(&self) -> Option<&DeckMotion> {
        self.deck.as_ref()
    }

    /// How high [m] the deck can come, with its margin (0 without an estimate): away from
    /// the boat the drone keeps hs above that.
    fn deck_crest(&self) -> f64 {
        self.deck.map_or(0.0, |d| d.crest_m().max(0.0))
    }

    /// A message for the boat, if one is due.
    pub fn poll_transmit(&mut self) -> Option<PeerMessage> {
        self.outbox.pop_front()
    }

    /// An outer solve to run off the loop (cascading only).
    pub fn poll_job(&mut self) -> Option<UavJob> {
        self.job.take()
    }

    /// Takes back a finished outer solve (cascading). The first plan is followed at once; a
    /// later one starts where the plan it replaces hands over (its `t0_s`, c steps after the
    /// solve began) and waits until then.
    pub fn handle_job_result(&mut self, done: UavJobDone) {
        self.planner = Some(done.planner);
        let result = match self.fault {
            Some(fault) => Err(fault.error()),
            None => done.result,
        };
        match result {
            Ok(plan) => {
                self.delivered = Some((Some(plan.horizontal_info), Some(plan.vertical_info), None));
                if self.plan.is_none() {
                    self.commit(plan, self.solved_against);
                    self.publish(None);
                } else {
                    self.pending = Some(plan);
                }
            }
            Err(e) => {
                self.failures += 1;
                self.delivered = Some((None, None, Some(e.to_string())));
            }
        }
    }

    /// Makes `plan` the one followed and published, with the next revision number; it
    /// answers the boat's plan number `answers`.
    fn commit(&mut self, plan: UavPlan, answers: u32) {
        self.book.commit(answers);
        self.plan = Some(plan);
    }

    /// The number of the boat's newest plan (0: none yet).
    fn boat_revision(&self) -> u32 {
        self.boat_plan.as_ref().map_or(0, |b| b.revision)
    }

    /// Queues the committed plan for the boat (sent again every step by the plan-exchanging
    /// algorithms, so that a lost datagram costs one step and the boat can tell the link's
    /// age); `now_s` is the sending time (`None`: the plan's own start).
    fn publish(&mut self, now_s: Option<f64>) {
        let Some(plan) = &self.plan else { return };
        if self
            .outbox
            .iter()
            .any(|m| matches!(m, PeerMessage::Plan(_)))
        {
            return;
        }
        let t0_s = plan.horizontal_t0_s(self.p.ts);
        let sent_s = now_s.unwrap_or(plan.t0_s);
        let states = plan.horizontal.states.clone();
        let pending = self.pending.as_ref().map(|p| p.t0_s);
        let message = self.book.message(&self.p, t0_s, states, sent_s, pending);
        self.outbox.push_back(message);
    }

    /// How many steps a plan made at `now_s` keeps of the committed one (`PlanBook`).
    fn frozen_steps(&self, now_s: f64) -> usize {
        self.book
            .frozen_steps(now_s, self.p.ts, self.p.max_frozen_steps)
    }

    /// The command this step really sent, when the driver replaced the step's own
    /// (take-off, touchdown, late telemetry): the delay predictions must know what is on
    /// its way.
    pub fn replace_command(&mut self, c: &UavCommand) {
        if let Some(last) = self.climb_in_flight.back_mut()
            && c.w_des.is_finite()
        {
            *last = c.w_des;
        }
        if let Some(last) = self.accel_in_flight.back_mut()
            && c.ax.is_finite()
            && c.ay.is_finite()
        {
            *last = [c.ax, c.ay];
        }
    }

    /// A command sent now (by a step, or by the driver without one: a hold while telemetry
    /// is bad): on its way through the delays like the others.
    fn note_command(&mut self, c: &UavCommand) {
        if self.p.climb_delay_steps > 0 && c.w_des.is_finite() {
            self.climb_in_flight.push_back(c.w_des);
            while self.climb_in_flight.len() > self.p.climb_delay_steps {
                self.climb_in_flight.pop_front();
            }
        }
        if self.p.attitude_delay_steps > 0 && c.ax.is_finite() && c.ay.is_finite() {
            self.accel_in_flight.push_back([c.ax, c.ay]);
            while self.accel_in_flight.len() > self.p.attitude_delay_steps {
                self.accel_in_flight.pop_front();
            }
        }
    }

    /// The command for one period at `now_s` while telemetry cannot be used (stale, NaN,
    /// refused): brake on the drone's dead-reckoned state (the last measurement moved on by
    /// the models with the commands sent since), so that it does not coast on at cruise
    /// speed, and climb at `climb_mps` (higher is never less safe), with the descent guard
    /// on that state allowing for the drone's own stray since the last measurement as for
    /// the boat's. (Following the last plan open loop instead was tried: with the real
    /// copter's attitude and climb lags the open-loop path drifted metres from the plan.)
    /// `None` before any measurement.
    pub fn telemetry_hold(&mut self, now_s: f64, climb_mps: f64) -> Option<AttitudeCommand> {
        let mut est = self.dead_reckoned.or(self.last_measured)?;
        let [ax, ay] = brake(&est.planar, &self.p.uav);
        let mut c = UavCommand {
            ax,
            ay,
            w_des: climb_mps.clamp(self.p.wmin, self.p.wmax),
        };
        if let Some((b, age_s)) = self.boat_estimate(now_s) {
            let blind_s = self.last_measured_at.map_or(0.0, |t| (now_s - t).max(0.0));
            self.guard_descent(&mut c, &est, &b, age_s + blind_s);
        }
        let c = self.sanitise(c, &est);
        let attitude = command_angles(
            c.ax,
            c.ay,
            c.w_des,
            est.vertical.w,
            est.heading_enu_rad,
            &self.p.attitude,
        );
        let models = &self.p.models;
        let x = models.uav_x.step([est.planar.px, est.planar.vx], c.ax);
        let y = models.uav_y.step([est.planar.py, est.planar.vy], c.ay);
        let v = models.uav_v.step([est.vertical.h, est.vertical.w], c.w_des);
        est.planar = PlanarState::new(x[0], y[0], x[1], y[1]);
        est.vertical = VerticalState { h: v[0], w: v[1] };
        self.dead_reckoned = Some(est);
        self.note_command(&c);
        Some(attitude)
    }

    /// The boat's state at `now_s` as the drone believes it, and the age [s] of the data it
    /// comes from; `None` before any boat data.
    fn boat_estimate(&self, now_s: f64) -> Option<(PlanarState, f64)> {
        let mut report = UavReport::new(self.k);
        let boat = match self.boat_knowledge(now_s, &mut report)? {
            BoatKnowledge::State(s) => s,
            BoatKnowledge::Plan(p) => *p.first()?,
        };
        Some((boat, self.stray_age_s(now_s)))
    }

    /// For how long [s] the boat may have strayed from what the drone knows of it: since
    /// its report (centralised), or since the end of what its plan is committed to.
    fn stray_age_s(&self, now_s: f64) -> f64 {
        match (self.p.algorithm, self.p.exchange) {
            (Algorithm::Distributed, Exchange::Token) | (Algorithm::Cascading, _) => {
                self.boat_plan.as_ref().map_or(0.0, |p| {
                    (now_s - p.committed_until_s.max(p.sent_s)).max(0.0)
                })
            }
            _ => self.link_age_s(now_s).unwrap_or(0.0),
        }
    }

    /// Centralised: the input the boat applies at `t_s`, from the newest of the drone's
    /// plans that started at least `lag_s` before (the boat's own rule, `usv::centralised`).
    fn boat_input_at(&self, t_s: f64, lag_s: f64) -> Option<[f64; 2]> {
        let ts = self.p.ts;
        let (t0, inputs) = self
            .sent_inputs
            .iter()
            .rev()
            .find(|(t0, _)| *t0 <= t_s - lag_s + 0.5 * ts)?;
        let j = age_steps(*t0, t_s, ts);
        match inputs.get(j) {
            Some(u) => Some(*u),
            None if (j + 1 - inputs.len()) as f64 * ts <= self.p.boat_input_hold_s => {
                inputs.last().copied()
            }
            None => Some([0.0, 0.0]),
        }
    }

    /// Centralised: the input the boat will apply at the first stage of a plan made now
    /// (`now_s` plus the attitude lead), when that is still an earlier plan's: the boat said
    /// which plan it follows, and the plan made now reaches it a step or more later.
    fn boat_input_pinned(&self, now_s: f64) -> Option<[f64; 2]> {
        if self.p.algorithm != Algorithm::Centralised {
            return None;
        }
        let b = self.boat_state?;
        let lag = b.t_s - b.following_t0_s?;
        if lag <= 0.5 * self.p.ts {
            return None;
        }
        let t = now_s + self.p.attitude_delay_steps as f64 * self.p.ts;
        self.boat_input_at(t, lag)
    }

    /// Age [s] of the newest boat datagram by its sending time (`None` before any).
    fn link_age_s(&self, now_s: f64) -> Option<f64> {
        let sent_s = match self.p.algorithm {
            Algorithm::Centralised => self.boat_state.map(|b| b.t_s),
            _ => self.boat_plan.as_ref().map(|p| p.sent_s),
        }?;
        Some((now_s - sent_s).max(0.0))
    }

    /// The lost-link rule: nothing heard from the boat for `peer_lost_after_s`, or what is
    /// heard took longer than `max_link_delay_s` to come (never before the first datagram:
    /// that is waiting, not a loss).
    fn link_lost(&self, now_s: f64) -> bool {
        let silent = self
            .last_heard_s
            .is_some_and(|t| now_s - t > self.p.peer_lost_after_s + 1e-9);
        let late = self
            .link_age_s(now_s)
            .is_some_and(|a| a > self.p.max_link_delay_s + 1e-9);
        silent || late || self.awaiting_restarted_peer
    }

    /// `m` with its vertical state moved on over the climb delay by the vertical model and
    /// the climb commands already sent, and its horizontal state over the attitude lag by
    /// the horizontal models and the accelerations already sent (Smith predictors: the
    /// command decided now acts only then, so the plans start there). Unchanged without
    /// delays.
    fn predicted(&self, m: &UavMeasurement) -> UavMeasurement {
        let mut p = *m;
        let models = &self.p.models;
        let mut x = [m.vertical.h, m.vertical.w];
        for &w in &self.climb_in_flight {
            x = models.uav_v.step(x, w);
        }
        p.vertical = VerticalState { h: x[0], w: x[1] };
        let (mut ex, mut ny) = (m.planar.axis(0), m.planar.axis(1));
        for &[ax, ay] in &self.accel_in_flight {
            ex = models.uav_x.step(ex, ax);
            ny = models.uav_y.step(ny, ay);
        }
        p.planar = PlanarState::from_axes(ex, ny);
        p
    }

    /// One control period at time `now_s` with the drone's measured state. With a climb
    /// delay, every vertical decision (plan, guard, lost-link climb) is made on the state
    /// predicted over it.
    pub fn step(&mut self, now_s: f64, measured: &UavMeasurement) -> UavStep {
        let k = self.k;
        self.k += 1;
        self.last_measured = Some(*measured);
        self.last_measured_at = Some(now_s);
        self.dead_reckoned = None;
        if self.book.on_step(self.link_age_s(now_s)) {
            self.last_heard_s = Some(now_s);
            self.awaiting_restarted_peer = false;
        }
        if self
            .pending
            .as_ref()
            .is_some_and(|p| p.t0_s <= now_s + 0.5 * self.p.ts)
            && let Some(plan) = self.pending.take()
        {
            self.commit(plan, self.solved_against);
        }
        let predicted = self.predicted(measured);
        let m = &predicted;
        let mut report = UavReport::new(k);
        let boat = self.boat_knowledge(now_s, &mut report);
        report.link_age_steps = self.link_age_s(now_s).map(|a| age_steps(0.0, a, self.p.ts));
        let boat_now = boat.as_ref().and_then(|b| match b {
            BoatKnowledge::State(s) => Some(*s),
            BoatKnowledge::Plan(p) => p.first().copied(),
        });
        report.boat_estimate = boat_now;
        // The plans start where the drone will be when the command decided now acts: the
        // boat is taken there too.
        let lead_h = self.p.attitude_delay_steps;
        let plan_boat = if lead_h == 0 {
            boat
        } else {
            self.boat_knowledge(now_s + lead_h as f64 * self.p.ts, &mut UavReport::new(k))
        };
        let mut command = match (self.p.algorithm, self.p.exchange) {
            (Algorithm::Distributed, Exchange::Token) => self.token_exchange(now_s, m, &mut report),
            (Algorithm::Centralised | Algorithm::Distributed, _) => {
                self.receding_horizon(now_s, m, plan_boat, &mut report)
            }
            (Algorithm::Cascading, _) => self.cascading(now_s, m, plan_boat, &mut report),
        };
        if matches!(
            (self.p.algorithm, self.p.exchange),
            (Algorithm::Cascading, _) | (Algorithm::Distributed, Exchange::Token)
        ) {
            self.publish(Some(now_s));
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
        let t_vertical = now_s + self.p.climb_delay_steps as f64 * self.p.ts;
        let deck = self.deck_at(t_vertical).unwrap_or_default();
        let relative = UavMeasurement {
            vertical: VerticalState {
                h: m.vertical.h - deck.z_m,
                w: m.vertical.w - deck.vz_mps,
            },
            ..*m
        };
        let inside = boat_now.is_some_and(|b| {
            relative.vertical.h < self.p.geometry.min_height(m.planar.distance(&b))
        });
        if (self.p.algorithm == Algorithm::Cascading || stale || open_loop || inside)
            && let Some(b) = boat_now
        {
            command.w_des -= deck.vz_mps;
            report.guarded =
                self.guard_descent(&mut command, &relative, &b, self.stray_age_s(now_s));
            command.w_des += deck.vz_mps;
        }
        if self.link_lost(now_s) {
            report.peer_lost = true;
            command.w_des = self.climb_to_safe_height(m);
        }
        let command = self.sanitise(command, m);
        self.note_command(&command);
        let attitude = command_angles(
            command.ax,
            command.ay,
            command.w_des,
            m.vertical.w,
            m.heading_enu_rad,
            &self.p.attitude,
        );
        UavStep {
            command,
            attitude,
            report,
        }
    }

    /// What the drone knows of the boat at `now_s`, or `None` before any data.
    fn boat_knowledge(&self, now_s: f64, report: &mut UavReport) -> Option<BoatKnowledge> {
        let ts = self.p.ts;
        match self.p.algorithm {
            Algorithm::Centralised => {
                let b = self.boat_state?;
                let age = age_steps(b.t_s, now_s, ts);
                report.peer_age_steps = Some(age);
                // Delay compensation: advance the reported state by its age with the inputs
                // the boat has applied since — the drone's own plans, as the boat indexes
                // them, when the boat said which it follows; else the input it reported
                // (holding it alone lost the landing from 0.75 s boat → drone delay).
                let mut x = b.state.axis(0);
                let mut y = b.state.axis(1);
                let lag = b.following_t0_s.map(|f| b.t_s - f);
                for i in 0..age.min(SENT_INPUTS_KEPT * 4) {
                    let t = b.t_s + i as f64 * ts;
                    let u = match lag {
                        Some(lag) if i > 0 => self.boat_input_at(t, lag).unwrap_or(b.applied),
                        _ => b.applied,
                    };
                    x = self.p.models.usv.step(x, u[0]);
                    y = self.p.models.usv.step(y, u[1]);
                }
                Some(BoatKnowledge::State(PlanarState::from_axes(x, y)))
            }
            Algorithm::Distributed | Algorithm::Cascading => {
                let plan = self.boat_plan.as_ref()?;
                let l = plan.age_steps(now_s, ts);
                report.peer_age_steps = Some(l);
                plan.window(l, self.p.horizon + 1, ts, self.p.extrapolation)
                    .map(BoatKnowledge::Plan)
            }
        }
    }

    /// Algorithms 1 and 2: solve every step, apply the first input.
    fn receding_horizon(
        &mut self,
        now_s: f64,
        m: &UavMeasurement,
        boat: Option<BoatKnowledge>,
        report: &mut UavReport,
    ) -> UavCommand {
        let Some(boat) = boat else {
            report.mode = UavMode::WaitingForPeer;
            return self.hover(m);
        };
        let boat_now = match &boat {
            BoatKnowledge::State(s) => Some(*s),
            BoatKnowledge::Plan(p) => p.first().copied(),
        };
        let input = self.plan_input(now_s, m, boat);
        // Centralised: the boat's first planned input is the one it will really apply then —
        // an older plan's, when the new one reaches it only later (issue 14 §3).
        let pin = self.boat_input_pinned(now_s);
        if let Some(planner) = self.planner.as_mut() {
            planner.pin_boat_input(pin);
        }
        // Invariant: receding-horizon algorithms never lend the planner out.
        let result = match (self.planner.as_mut(), self.fault) {
            (_, Some(fault)) => Err(fault.error()),
            (Some(planner), None) => planner.plan(&input),
            (None, None) => Err(PlanError::NoReference),
        };
        match result {
            Ok(plan) => {
                report.mode = UavMode::Planned;
                report.plan_index = Some(0);
                report.horizontal = Some(plan.horizontal_info);
                report.vertical = Some(plan.vertical_info);
                report.stages_in_zone = plan.stages_in_zone;
                let t0_s = plan.horizontal_t0_s(self.p.ts);
                let boat_inputs = match (&plan.boat_inputs, self.p.algorithm) {
                    (Some(inputs), Algorithm::Centralised) => {
                        self.sent_inputs.push_back((t0_s, inputs.clone()));
                        while self.sent_inputs.len() > SENT_INPUTS_KEPT {
                            self.sent_inputs.pop_front();
                        }
                        Some(PeerMessage::UsvInputs {
                            t0_s,
                            inputs: inputs.clone(),
                        })
                    }
                    _ => None,
                };
                let command = command_from_plan(&plan, 0);
                self.commit(plan, self.boat_revision());
                match boat_inputs {
                    Some(message) => self.outbox.push_back(message),
                    None => self.publish(Some(now_s)),
                }
                command.unwrap_or_else(|| self.hover(m))
            }
            Err(e) => {
                self.failures += 1;
                report.failure = Some(e.to_string());
                self.follow_previous(now_s, m, boat_now, report)
            }
        }
    }

    /// The previous plan followed with the inner feedback (cascading's, on the error to its
    /// states: open loop, its inputs alone drifted the drone 1.3 m off the plan and 0.1 m
    /// into the unsafe region over 1.5 s of solver time-outs), or hover when it has run out.
    /// The planned states are moved by where the boat is now against where the plan
    /// expected it (`boat_now`, the latest knowledge): what the plan keeps is the drone's
    /// place relative to the deck, not a place on the sea (tracking the old plan's absolute
    /// states drifted the drone 1.6 m away from a boat that re-planned, and 0.5 m into the
    /// unsafe region, over 1.5 s of solver time-outs with ArduCopter's climb lag).
    fn follow_previous(
        &self,
        now_s: f64,
        m: &UavMeasurement,
        boat_now: Option<PlanarState>,
        report: &mut UavReport,
    ) -> UavCommand {
        if let Some(plan) = &self.plan {
            let j = age_steps(plan.t0_s, now_s, self.p.ts);
            // Feedback needs a measurement: without a finite one, the plan's inputs alone.
            let finite =
                m.planar.is_finite() && m.vertical.h.is_finite() && m.vertical.w.is_finite();
            let c = if finite && j < plan.horizontal.inputs.len() {
                let shift = boat_now
                    .filter(PlanarState::is_finite)
                    .zip(plan.boat.get(j))
                    .map(|(now, then)| now.minus(then));
                self.track_plan(plan, j, m, shift)
            } else {
                command_from_plan(plan, j)
            };
            if let Some(c) = c {
                report.mode = UavMode::Fallback;
                report.plan_index = Some(j);
                report.stages_in_zone = plan.stages_in_zone;
                return c;
            }
        }
        report.mode = UavMode::Hover;
        self.hover(m)
    }

    /// Algorithm 2 with the token exchange (docs/design.md, "The plan exchange"): the drone
    /// re-plans horizontally only when the boat's newest plan answers the drone's own
    /// newest one (or it has none yet), keeping the inputs it has already published over
    /// the link's delay; otherwise it tracks its committed plan with the inner feedback.
    /// The descent is re-planned every step on the committed plan and the boat's.
    fn token_exchange(
        &mut self,
        now_s: f64,
        m: &UavMeasurement,
        report: &mut UavReport,
    ) -> UavCommand {
        let ts = self.p.ts;
        let Some(boat_plan) = self.boat_plan.clone() else {
            report.mode = UavMode::WaitingForPeer;
            return self.hover(m);
        };
        let off_plan = self
            .plan
            .as_ref()
            .is_some_and(|p| super::off_plan(&p.horizontal, p.t0_s, now_s, &m.planar, &self.p));
        // A committed plan that has run out is re-planned whoever's turn it is.
        let ran_out = self.plan.as_ref().is_some_and(|p| {
            age_steps(p.t0_s, now_s, ts) + self.p.max_frozen_steps >= p.horizontal.inputs.len()
        });
        let due =
            self.plan.is_none() || boat_plan.answers == self.book.revision || off_plan || ran_out;
        if due {
            match self.replan_frozen(now_s, m, &boat_plan) {
                Ok((plan, info)) => {
                    report.mode = UavMode::Planned;
                    report.horizontal = Some(info);
                    self.commit(plan, boat_plan.revision);
                }
                Err(e) => {
                    // As the every-step algorithms do: the previous plan, moved with the
                    // boat, while it lasts; then hover.
                    self.failures += 1;
                    report.failure = Some(e.to_string());
                    let boat_now = boat_plan.state_at(
                        boat_plan.age_steps(now_s, ts) + self.p.attitude_delay_steps,
                        ts,
                        self.p.extrapolation,
                    );
                    return self.follow_previous(now_s, m, boat_now, report);
                }
            }
        }
        let Some(plan) = &self.plan else {
            report.mode = UavMode::Hover;
            return self.hover(m);
        };
        let j = age_steps(plan.t0_s, now_s, ts);
        report.plan_index = Some(j);
        if report.mode != UavMode::Planned {
            report.mode = if report.failure.is_some() {
                UavMode::Fallback
            } else {
                UavMode::Tracking
            };
        }
        // The descent, on the distances the committed plan and the boat's will keep.
        let lead_h = self.p.attitude_delay_steps as isize;
        let lead_v = self.p.climb_delay_steps;
        let l_boat = boat_plan.age_steps(now_s, ts);
        let distances: Option<Vec<f64>> = (0..=self.p.horizon)
            .map(|i| {
                let q = (j as isize + lead_v as isize - lead_h + i as isize).max(0) as usize;
                let d = state_at(&plan.horizontal.states, q, ts, self.p.extrapolation)?;
                let b = boat_plan.state_at(l_boat + lead_v + i, ts, self.p.extrapolation)?;
                Some(d.distance(&b))
            })
            .collect();
        let vertical = match (distances, self.planner.as_mut(), self.fault) {
            (_, _, Some(fault)) => Err(fault.error()),
            (Some(d), Some(planner), None) => {
                let t_vertical = now_s + lead_v as f64 * ts;
                let deck = deck_profile(self.deck.as_ref(), t_vertical, ts, self.p.horizon);
                planner.plan_vertical(m.vertical, &d, deck)
            }
            _ => Err(PlanError::NoReference),
        };
        let w_des = match vertical {
            Ok(v) => {
                report.vertical = Some(v.info);
                report.stages_in_zone = v.stages_in_zone;
                let w = v.trajectory.inputs.first().copied();
                self.descent = Some((now_s, v.trajectory));
                w
            }
            Err(e) => {
                if report.failure.is_none() {
                    self.failures += 1;
                    report.failure = Some(e.to_string());
                    report.mode = UavMode::Fallback;
                }
                None
            }
        };
        let Some(plan) = &self.plan else {
            return self.hover(m);
        };
        // The descent solve failed (a failed horizontal re-plan returned above): as
        // `follow_previous`, the plan is kept relative to the boat, moved by where the boat is
        // now against where it expected it.
        let shift = report
            .failure
            .as_ref()
            .and(boat_plan.state_at(l_boat + lead_h as usize, ts, self.p.extrapolation))
            .filter(PlanarState::is_finite)
            .zip(plan.boat.get(j))
            .map(|(now, then)| now.minus(then));
        let Some(mut command) = self.track_plan(plan, j, m, shift) else {
            report.mode = UavMode::Hover;
            return self.hover(m);
        };
        command.w_des = match (w_des, &self.descent) {
            (Some(w), _) => w,
            // A failed descent solve: the last descent plan, tracked at its age.
            (None, Some((t0, v))) => {
                let i = age_steps(*t0, now_s, ts);
                let last = v.states.len().saturating_sub(1);
                let x = v.states.get(i.min(last)).copied().unwrap_or(m.vertical);
                let ff = v.inputs.get(i).copied().unwrap_or(0.0);
                let g = self.p.cascading.uav_vertical_gain;
                ff + g[0] * (x.h - m.vertical.h) + g[1] * (x.w - m.vertical.w)
            }
            (None, None) => 0.0,
        }
        .clamp(self.p.wmin, self.p.wmax);
        command
    }

    /// A new horizontal plan from now whose first F inputs are the committed plan's (F: the
    /// link's delay in steps, at most `max_frozen_steps`), so that the boat's copy of the
    /// drone's near future stays exact; the rest is solved against the boat's plan from
    /// where the prefix ends. Returns the plan (its vertical part is the descent solved at
    /// the same time) and the horizontal solve's figures.
    fn replan_frozen(
        &mut self,
        now_s: f64,
        m: &UavMeasurement,
        boat_plan: &TimedPlan,
    ) -> Result<(UavPlan, SolveInfo), PlanError> {
        if let Some(fault) = self.fault {
            return Err(fault.error());
        }
        let ts = self.p.ts;
        let lead_h = self.p.attitude_delay_steps;
        let (frozen, j) = match &self.plan {
            Some(plan) => (self.frozen_steps(now_s), age_steps(plan.t0_s, now_s, ts)),
            None => (0, 0),
        };
        let committed: &[[f64; 2]] = self
            .plan
            .as_ref()
            .map_or(&[], |p| p.horizontal.inputs.as_slice());
        let models = &self.p.models;
        let prefix = super::roll_forward(
            &m.planar,
            committed,
            j,
            frozen,
            [&models.uav_x, &models.uav_y],
        );
        let start = *prefix.states.last().unwrap_or(&m.planar);
        let n = self.p.horizon;
        let l = boat_plan.age_steps(now_s + (lead_h + frozen) as f64 * ts, ts);
        let window = boat_plan
            .window(l, n + 1, ts, self.p.extrapolation)
            .ok_or(PlanError::NoReference)?;
        let planner = self.planner.as_mut().ok_or(PlanError::NoReference)?;
        let solved = planner.plan_horizontal(&start, &BoatKnowledge::Plan(window))?;
        let horizontal = super::splice(prefix, &solved.trajectory);
        let l0 = boat_plan.age_steps(now_s + lead_h as f64 * ts, ts);
        let boat = boat_plan
            .window(l0, horizontal.states.len(), ts, self.p.extrapolation)
            .ok_or(PlanError::NoReference)?;
        let distances: Vec<f64> = horizontal
            .states
            .iter()
            .zip(&boat)
            .map(|(d, b)| d.distance(b))
            .collect();
        Ok((
            UavPlan {
                t0_s: now_s,
                horizontal_lead_steps: lead_h,
                horizontal,
                vertical: crate::plan::VerticalTrajectory::default(),
                boat,
                boat_inputs: None,
                distances,
                stages_in_zone: 0,
                horizontal_info: solved.info,
                vertical_info: solved.info,
            },
            solved.info,
        ))
    }

    /// Algorithm 4: outer solve every c steps off the loop, inner feedback every step.
    fn cascading(
        &mut self,
        now_s: f64,
        m: &UavMeasurement,
        boat: Option<BoatKnowledge>,
        report: &mut UavReport,
    ) -> UavCommand {
        if let Some((h, v, failure)) = self.delivered.take() {
            report.horizontal = h;
            report.vertical = v;
            report.failure = failure;
        }
        let c = self.p.cascading.c;
        if let Some(boat) = boat {
            let due = self.plan.is_none() || report.k.is_multiple_of(c as u64);
            if due
                && self.job.is_none()
                && self.pending.is_none()
                && let Some(planner) = self.planner.take()
            {
                // A plan solved now is followed only from c steps on, when it is delivered:
                // it starts where the drone will be then under the plan it replaces, against
                // the boat as it will be then (a plan from the state now began with c inputs
                // that were never applied, and its switch-in cycled for good, issue 14).
                let input = match &self.plan {
                    Some(plan) => {
                        let j = age_steps(plan.t0_s, now_s, self.p.ts);
                        let lead_steps = self.book.hand_over_steps(now_s, &self.p);
                        let then = self.predicted_under_plan(plan, j, m, lead_steps);
                        let t0_s = now_s + lead_steps as f64 * self.p.ts;
                        let lead = self.p.attitude_delay_steps as f64 * self.p.ts;
                        let boat_then = self
                            .boat_knowledge(t0_s + lead, &mut UavReport::new(report.k))
                            .unwrap_or(boat);
                        self.plan_input(t0_s, &then, boat_then)
                    }
                    None => self.plan_input(now_s, m, boat),
                };
                self.solved_against = self.boat_revision();
                self.job = Some(UavJob::new(planner, input, self.plan.is_none()));
            }
        }
        let Some(plan) = &self.plan else {
            report.mode = if self.boat_plan.is_none() {
                UavMode::WaitingForPeer
            } else {
                UavMode::Hover
            };
            return self.hover(m);
        };
        let j = age_steps(plan.t0_s, now_s, self.p.ts);
        report.mode = UavMode::Tracking;
        report.plan_index = Some(j);
        report.stages_in_zone = plan.stages_in_zone;
        match self.track_plan(plan, j, m, None) {
            Some(c) => c,
            None => {
                report.mode = UavMode::Hover;
                self.hover(m)
            }
        }
    }

    /// The inputs of a plan made for `t0_s` from `m` (its states predicted over the attitude
    /// and climb delays) against `boat`.
    fn plan_input(&self, t0_s: f64, m: &UavMeasurement, boat: BoatKnowledge) -> UavPlanInput {
        UavPlanInput {
            t0_s,
            planar: m.planar,
            horizontal_lead_steps: self.p.attitude_delay_steps,
            vertical: m.vertical,
            vertical_lead_steps: self.p.climb_delay_steps,
            boat,
            deck: self.deck,
        }
    }

    /// `m` moved on `steps` steps by the models under the inner feedback on `plan` from its
    /// step `j`: where the drone will be when a plan solved now takes over.
    fn predicted_under_plan(
        &self,
        plan: &UavPlan,
        j: usize,
        m: &UavMeasurement,
        steps: usize,
    ) -> UavMeasurement {
        let models = &self.p.models;
        let mut x = *m;
        for i in 0..steps {
            let Some(c) = self.track_plan(plan, j + i, &x, None) else {
                break;
            };
            let ex = models.uav_x.step(x.planar.axis(0), c.ax);
            let ny = models.uav_y.step(x.planar.axis(1), c.ay);
            x.planar = PlanarState::from_axes(ex, ny);
            let v = models.uav_v.step(x.vertical.as_array(), c.w_des);
            x.vertical = VerticalState { h: v[0], w: v[1] };
        }
        x
    }

    /// The inner feedback on `plan` at its step `j`: the planned inputs as feedforward (if
    /// configured) plus gains on the error to the planned states (moved by `shift`, when
    /// given), horizontal and vertical; `None` for an empty plan.
    fn track_plan(
        &self,
        plan: &UavPlan,
        j: usize,
        m: &UavMeasurement,
        shift: Option<PlanarState>,
    ) -> Option<UavCommand> {
        let ts = self.p.ts;
        let cp = &self.p.cascading;
        let (x_plan, ff) = planned_at(&plan.horizontal, j, ts, self.p.extrapolation)?;
        let x_plan = shift.map_or(x_plan, |s| x_plan.plus(&s));
        let ff = if cp.feedforward { ff } else { [0.0, 0.0] };
        let [ax, ay] = track(ff, &x_plan, &m.planar, &cp.uav_gains, &self.p.uav);
        // Vertical: past the plan's end hold its last state with no feedforward.
        let last = plan.vertical.states.len().saturating_sub(1);
        let v_plan = plan
            .vertical
            .states
            .get(j.min(last))
            .copied()
            .unwrap_or(m.vertical);
        let w_ff = if cp.feedforward {
            plan.vertical.inputs.get(j).copied().unwrap_or(0.0)
        } else {
            0.0
        };
        let g = cp.uav_vertical_gain;
        let w_des = w_ff + g[0] * (v_plan.h - m.vertical.h) + g[1] * (v_plan.w - m.vertical.w);
        Some(UavCommand {
            ax,
            ay,
            w_des: w_des.clamp(self.p.wmin, self.p.wmax),
        })
    }

    /// Cascading's inner loop follows a plan made up to c steps ago; when the drone lags its
    /// plan horizontally, the planned descent no longer matches the true distance. The guard
    /// bounds the climb command from below by the measured margin to the unsafe region,
    /// `w_des ≥ −(h − h_min(d)) / (τw + DESCENT_GUARD_HORIZON_S)`, so the drone never
    /// descends faster than it can stop before the boundary. The boat is taken to be
    /// farther than its estimate by how far it can have strayed from it since the data were
    /// fresh, `½·a_max·age²` (at most ds): an estimate extrapolated over a lossy link can be
    /// a metre off after a second. Returns whether it acted.
    fn guard_descent(
        &self,
        c: &mut UavCommand,
        m: &UavMeasurement,
        boat: &PlanarState,
        age_s: f64,
    ) -> bool {
        // The vertical response's time constant and a second to spare. (Adding the climb
        // delay as well made cascading landings 12 % slower and kept none of the fault
        // campaign's rows safer on the default SITL.)
        let tau_w = self.p.attitude.tau_w;
        let horizon = tau_w + DESCENT_GUARD_HORIZON_S;
        // The tighter of the bounds now and where both are heading within the horizon.
        let g = &self.p.geometry;
        let stray = (0.5 * self.p.boat_stray_accel_mps2 * age_s * age_s).min(g.ds);
        let margin_d = stray;
        let bound_now = g.min_height(m.planar.distance(boat) + margin_d);
        let bound_ahead =
            g.min_height(m.planar.coast(horizon).distance(&boat.coast(horizon)) + margin_d);
        let margin = m.vertical.h - bound_now.max(bound_ahead);
        // Inside the region already: out of it within GUARD_ESCAPE_S, not the horizon.
        let floor = if margin < 0.0 {
            -margin / GUARD_ESCAPE_S
        } else {
            -margin / horizon
        }
        .clamp(self.p.wmin, self.p.wmax);
        if c.w_des < floor {
            c.w_des = floor;
            true
        } else {
            false
        }
    }

    /// Lost link: never descend; climb to the safe height hs (above the deck's crest when it
    /// heaves) with a 1 s time constant.
    fn climb_to_safe_height(&self, m: &UavMeasurement) -> f64 {
        const CLIMB_TIME_S: f64 = 1.0;
        if !m.vertical.h.is_finite() {
            return 0.0;
        }
        let target = self.p.geometry.hs + self.deck_crest();
        ((target - m.vertical.h) / CLIMB_TIME_S).clamp(0.0, self.p.wmax)
    }

    /// Brake horizontally, hold altitude — or climb back to the plans' lowest height away
    /// from the boat (hs plus the plan margin) when below it: a hover may last, and riding
    /// the safe height's edge leaves noise and lag nothing to spare.
    fn hover(&self, m: &UavMeasurement) -> UavCommand {
        const CLIMB_TIME_S: f64 = 1.0;
        let [ax, ay] = brake(&m.planar, &self.p.uav);
        let floor = self.p.geometry.hs + self.p.geometry.plan_margin + self.deck_crest();
        let w_des = if m.vertical.h.is_finite() && m.vertical.h < floor {
            ((floor - m.vertical.h) / CLIMB_TIME_S).clamp(0.0, self.p.wmax)
        } else {
            0.0
        };
        UavCommand { ax, ay, w_des }
    }

    /// Last line of defence: never a NaN or out-of-range command.
    fn sanitise(&self, c: UavCommand, m: &UavMeasurement) -> UavCommand {
        if ![c.ax, c.ay, c.w_des].iter().all(|v| v.is_finite()) {
            let safe = PlanarState::default();
            let [ax, ay] = if m.planar.is_finite() {
                brake(&m.planar, &self.p.uav)
            } else {
                brake(&safe, &self.p.uav)
            };
            return UavCommand { ax, ay, w_des: 0.0 };
        }
        let [lx, ly] = [self.p.uav.axes[0].amax, self.p.uav.axes[1].amax];
        UavCommand {
            ax: c.ax.clamp(-lx, lx),
            ay: c.ay.clamp(-ly, ly),
            w_des: c.w_des.clamp(self.p.wmin, self.p.wmax),
        }
    }
}

/// Inside the unsafe region, the guard climbs out within this time [s] (its own horizon
/// would climb at a few cm/s while a drift deepens the entry).
const GUARD_ESCAPE_S: f64 = 0.5;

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
