//! The boat's controller: its side of Algorithms 1 (centralised), 3 (distributed) and 5
//! (cascading).
//!
//! Centralised, the boat applies the input plan it received, indexed by the plan's age, so a
//! late or lost message still finds the right input; past the plan's end it keeps the last
//! input for `boat_input_hold_s`, then coasts (zero input). Distributed and cascading, it
//! solves its own problem 4.8 against the drone's shifted plan; before any drone plan it
//! keeps still and broadcasts its state as a one-point plan, so the drone can start.

use std::collections::VecDeque;

use serde::Serialize;

use super::planner::{UsvJob, UsvJobDone, UsvPlan, UsvPlanner};
use super::{ControlError, ControlParams, PeerMessage, PlanBook, planned_at, track};
use crate::config::{Algorithm, Exchange};
use crate::plan::{PlanarState, TimedPlan, age_steps};
use crate::qp::SolveInfo;

/// What the boat did this step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum UsvMode {
    /// No drone data yet: zero input.
    WaitingForPeer,
    /// Centralised: applying the received input plan.
    Following,
    /// Centralised: past the received plan, holding its last input.
    Holding,
    /// A plan was solved this step.
    Planned,
    /// Cascading: inner feedback tracking the newest plan.
    Tracking,
    /// The solve failed: the previous plan, shifted to now, supplied the input.
    Fallback,
    /// No usable input: zero input (coasting to rest on drag).
    Idle,
}

impl UsvMode {
    /// The snake_case name, as in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Self::WaitingForPeer => "waiting_for_peer",
            Self::Following => "following",
            Self::Holding => "holding",
            Self::Planned => "planned",
            Self::Tracking => "tracking",
            Self::Fallback => "fallback",
            Self::Idle => "idle",
        }
    }
}

/// The step's outcome, for logs and traces.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct UsvReport {
    pub k: u64,
    pub mode: UsvMode,
    pub peer_age_steps: Option<usize>,
    pub info: Option<SolveInfo>,
    pub failure: Option<String>,
}

/// The result of [`UsvController::step`].
#[derive(Clone, Debug, PartialEq, Serialize)]
#[must_use]
pub struct UsvStep {
    /// Horizontal acceleration command [m/s², ENU].
    pub command: [f64; 2],
    pub report: UsvReport,
}

/// The boat side of the chosen algorithm.
#[derive(Debug)]
pub struct UsvController {
    p: ControlParams,
    planner: Option<Box<UsvPlanner>>,
    plan: Option<UsvPlan>,
    inputs: Option<(f64, Vec<[f64; 2]>)>,
    drone_plan: Option<TimedPlan>,
    k: u64,
    outbox: VecDeque<PeerMessage>,
    /// The deck's heave estimate from the boat's own height telemetry.
    heave: crate::heave::HeaveEstimator,
    job: Option<UsvJob>,
    failures: u64,
    delivered: Option<(Option<SolveInfo>, Option<String>)>,
    /// The plan exchange's numbers, promise and link delay.
    book: PlanBook,
    /// Cascading: a delivered plan waiting for the step it starts at.
    pending: Option<UsvPlan>,
    /// Cascading: the revision of the drone plan the outstanding solve (job or pending plan)
    /// was made against, which the plan answers when it is committed.
    solved_against: u32,
}

impl UsvController {
    pub fn new(params: ControlParams) -> Result<Self, ControlError> {
        let planner = match params.algorithm {
            Algorithm::Centralised => None,
            _ => Some(Box::new(UsvPlanner::new(&params)?)),
        };
        Ok(Self {
            p: params,
            planner,
            plan: None,
            inputs: None,
            drone_plan: None,
            k: 0,
            outbox: VecDeque::new(),
            heave: crate::heave::HeaveEstimator::new(),
            job: None,
            failures: 0,
            delivered: None,
            book: PlanBook {
                hand_over_after_c: true,
                ..PlanBook::new()
            },
            pending: None,
            solved_against: 0,
        })
    }

    /// Solves one representative problem and forgets it (see `UavController::warm_up`).
    pub fn warm_up(&mut self) {
        if let Some(planner) = self.planner.as_mut() {
            let reference = vec![PlanarState::default(); self.p.horizon + 1];
            let _ = planner.plan(0.0, &PlanarState::new(10.0, 5.0, 0.0, 0.0), &reference);
        }
    }

    pub fn failures(&self) -> u64 {
        self.failures
    }

    /// Takes a message from the drone; older data than what is held is ignored.
    pub fn handle_peer(&mut self, msg: PeerMessage) {
        match msg {
            PeerMessage::UsvInputs { t0_s, inputs } => {
                if !inputs.is_empty()
                    && inputs.iter().flatten().all(|a| a.is_finite())
                    && self.inputs.as_ref().is_none_or(|(t, _)| t0_s > *t)
                {
                    self.inputs = Some((t0_s, inputs));
                }
            }
            PeerMessage::Plan(plan) => self.book.receive(&mut self.drone_plan, plan),
            PeerMessage::UsvState { .. } | PeerMessage::Deck(_) => {}
        }
    }

    /// The drone's link session was replaced: its daemon restarted, so its input and plan
    /// were another process's. They are dropped; the boat goes on as before any drone data
    /// (its own course) until the new session's arrive.
    pub fn handle_peer_restart(&mut self) {
        self.inputs = None;
        self.drone_plan = None;
        self.book.answered = 0;
    }

    /// One sample of the deck's height above nominal [m] and its rate [m/s] at `t_s`, from
    /// the boat's own telemetry. Once the heave estimator has converged, its estimate goes
    /// out with this step's messages.
    pub fn observe_deck(&mut self, t_s: f64, z_m: f64, vz_mps: f64) {
        self.heave.observe(t_s, z_m, vz_mps);
        if let Some(deck) = self.heave.estimate() {
            // Only the newest estimate waits to go out.
            self.outbox.retain(|m| !matches!(m, PeerMessage::Deck(_)));
            self.outbox.push_back(PeerMessage::Deck(deck));
        }
    }

    /// The heave estimator's newest estimate, if it has converged.
    pub fn deck_estimate(&self) -> Option<crate::heave::DeckMotion> {
        self.heave.estimate()
    }

    pub fn poll_transmit(&mut self) -> Option<PeerMessage> {
        self.outbox.pop_front()
    }

    pub fn poll_job(&mut self) -> Option<UsvJob> {
        self.job.take()
    }

    /// Takes back a finished outer solve (cascading): the first plan is followed at once, a
    /// later one from its `t0_s` (where the plan it replaces hands over).
    pub fn handle_job_result(&mut self, done: UsvJobDone) {
        self.planner = Some(done.planner);
        match done.result {
            Ok(plan) => {
                self.delivered = Some((Some(plan.info), None));
                if self.plan.is_none() {
                    let t0_s = plan.t0_s;
                    self.commit(plan, self.solved_against);
                    self.publish(t0_s);
                } else {
                    self.pending = Some(plan);
                }
            }
            Err(e) => {
                self.failures += 1;
                self.delivered = Some((None, Some(e.to_string())));
            }
        }
    }

    /// Makes `plan` the one followed and published, with the next revision number; it
    /// answers the drone's plan number `answers`.
    fn commit(&mut self, plan: UsvPlan, answers: u32) {
        self.book.commit(answers);
        self.plan = Some(plan);
    }

    /// The number of the drone's newest plan (0: none yet).
    fn drone_revision(&self) -> u32 {
        self.drone_plan.as_ref().map_or(0, |d| d.revision)
    }

    /// Queues the committed plan for the drone, sent at `now_s`, unless one is queued.
    fn publish(&mut self, now_s: f64) {
        let Some(plan) = &self.plan else { return };
        if self
            .outbox
            .iter()
            .any(|m| matches!(m, PeerMessage::Plan(_)))
        {
            return;
        }
        let states = plan.horizontal.states.clone();
        let t0_s = plan.t0_s;
        let pending = self.pending.as_ref().map(|p| p.t0_s);
        let message = self.book.message(&self.p, t0_s, states, now_s, pending);
        self.outbox.push_back(message);
    }

    /// How many steps a plan made at `now_s` keeps of the committed one (`PlanBook`).
    fn frozen_steps(&self, now_s: f64) -> usize {
        self.book
            .frozen_steps(now_s, self.p.ts, self.p.max_frozen_steps)
    }

    /// One control period at `now_s` with the boat's measured state.
    pub fn step(&mut self, now_s: f64, state: &PlanarState) -> UsvStep {
        let k = self.k;
        self.k += 1;
        let mut report = UsvReport {
            k,
            mode: UsvMode::Idle,
            peer_age_steps: None,
            info: None,
            failure: None,
        };
        let age_s = self
            .drone_plan
            .as_ref()
            .map(|d| (now_s - d.sent_s).max(0.0));
        self.book.on_step(age_s);
        if self
            .pending
            .as_ref()
            .is_some_and(|p| p.t0_s <= now_s + 0.5 * self.p.ts)
            && let Some(plan) = self.pending.take()
        {
            self.commit(plan, self.solved_against);
        }
        let command = match (self.p.algorithm, self.p.exchange) {
            (Algorithm::Centralised, _) => self.centralised(now_s, state, &mut report),
            (Algorithm::Distributed, Exchange::Token) => {
                self.token_exchange(now_s, state, &mut report)
            }
            (Algorithm::Distributed, Exchange::EveryStep) => {
                self.distributed(now_s, state, &mut report)
            }
            (Algorithm::Cascading, _) => self.cascading(now_s, state, &mut report),
        };
        if matches!(
            (self.p.algorithm, self.p.exchange),
            (Algorithm::Cascading, _) | (Algorithm::Distributed, Exchange::Token)
        ) {
            self.publish(now_s);
        }
        let command = self.sanitise(command);
        if self.p.algorithm == Algorithm::Centralised {
            let following_t0_s = match report.mode {
                UsvMode::Following | UsvMode::Holding => self.inputs.as_ref().map(|(t0, _)| *t0),
                _ => None,
            };
            self.outbox.push_back(PeerMessage::UsvState {
                t_s: now_s,
                state: *state,
                applied: command,
                following_t0_s,
            });
        }
        UsvStep { command, report }
    }

    fn centralised(&self, now_s: f64, _state: &PlanarState, report: &mut UsvReport) -> [f64; 2] {
        let Some((t0, inputs)) = &self.inputs else {
            report.mode = UsvMode::WaitingForPeer;
            return [0.0, 0.0];
        };
        let j = age_steps(*t0, now_s, self.p.ts);
        report.peer_age_steps = Some(j);
        if let Some(u) = inputs.get(j) {
            report.mode = UsvMode::Following;
            return *u;
        }
        let past_end_s = (j + 1 - inputs.len()) as f64 * self.p.ts;
        if past_end_s <= self.p.boat_input_hold_s {
            report.mode = UsvMode::Holding;
            // Invariant: `inputs` is non-empty (checked on receipt).
            inputs.last().copied().unwrap_or([0.0, 0.0])
        } else {
            report.mode = UsvMode::Idle;
            [0.0, 0.0]
        }
    }

    /// The drone's received plan shifted to now, N+1 states, if any.
    fn reference(&self, now_s: f64, report: &mut UsvReport) -> Option<Vec<PlanarState>> {
        let plan = self.drone_plan.as_ref()?;
        let l = plan.age_steps(now_s, self.p.ts);
        report.peer_age_steps = Some(l);
        plan.window(l, self.p.horizon + 1, self.p.ts, self.p.extrapolation)
    }

    fn announce_state(&mut self, now_s: f64, state: &PlanarState) {
        self.outbox
            .push_back(PeerMessage::Plan(TimedPlan::new(now_s, vec![*state])));
    }

    fn distributed(&mut self, now_s: f64, state: &PlanarState, report: &mut UsvReport) -> [f64; 2] {
        let Some(reference) = self.reference(now_s, report) else {
            report.mode = UsvMode::WaitingForPeer;
            self.announce_state(now_s, state);
            return [0.0, 0.0];
        };
        let result = match self.planner.as_mut() {
            Some(planner) => planner.plan(now_s, state, &reference),
            None => Err(super::planner::PlanError::NoReference),
        };
        match result {
            Ok(plan) => {
                report.mode = UsvMode::Planned;
                report.info = Some(plan.info);
                let u = plan
                    .horizontal
                    .inputs
                    .first()
                    .copied()
                    .unwrap_or([0.0, 0.0]);
                self.commit(plan, self.drone_revision());
                self.publish(now_s);
                u
            }
            Err(e) => {
                self.failures += 1;
                report.failure = Some(e.to_string());
                if let Some(plan) = &self.plan {
                    let j = age_steps(plan.t0_s, now_s, self.p.ts);
                    if let Some(u) = plan.horizontal.inputs.get(j) {
                        report.mode = UsvMode::Fallback;
                        return *u;
                    }
                }
                report.mode = UsvMode::Idle;
                [0.0, 0.0]
            }
        }
    }

    fn cascading(&mut self, now_s: f64, state: &PlanarState, report: &mut UsvReport) -> [f64; 2] {
        if let Some((info, failure)) = self.delivered.take() {
            report.info = info;
            report.failure = failure;
        }
        let reference = self.reference(now_s, report);
        let c = self.p.cascading.c as u64;
        match reference {
            Some(reference) => {
                let due = self.plan.is_none()
                    || (report.k.is_multiple_of(c) && self.cascading_turn(now_s, state));
                if due
                    && self.job.is_none()
                    && self.pending.is_none()
                    && let Some(planner) = self.planner.take()
                {
                    // As the drone's: a plan solved now takes over c steps on, from where the
                    // boat will be then under the plan it replaces. Not later, whatever the
                    // link's delay: the drone learns of the plan a delay later in any case,
                    // and a hull's state predicted by the model a second ahead was metres off
                    // (the plan then started off the boat and its tracking circled).
                    let job = match (&self.plan, &self.drone_plan) {
                        (Some(plan), Some(drone)) => {
                            let lead = self.book.hand_over_steps(now_s, &self.p);
                            let t0_s = now_s + lead as f64 * self.p.ts;
                            let then = self.predicted_under_plan(plan, now_s, state, lead);
                            let l = drone.age_steps(t0_s, self.p.ts);
                            let shifted = drone
                                .window(l, self.p.horizon + 1, self.p.ts, self.p.extrapolation)
                                .unwrap_or(reference);
                            UsvJob::new(planner, t0_s, then, shifted, false)
                        }
                        _ => UsvJob::new(planner, now_s, *state, reference, self.plan.is_none()),
                    };
                    self.solved_against = self.drone_revision();
                    self.job = Some(job);
                }
            }
            None => {
                report.mode = UsvMode::WaitingForPeer;
                self.announce_state(now_s, state);
                return [0.0, 0.0];
            }
        }
        let Some(plan) = &self.plan else {
            report.mode = UsvMode::Idle;
            // Keep announcing until the first own solve starts, and no longer: its plan is
            // stamped with the solve's start, and an announcement as new or newer would make
            // the drone (which takes only strictly newer plans) drop the first real one.
            if self.job.is_none() && self.planner.is_some() {
                self.announce_state(now_s, state);
            }
            return [0.0, 0.0];
        };
        let j = age_steps(plan.t0_s, now_s, self.p.ts);
        let Some(u) = self.track_plan(plan, j, state) else {
            report.mode = UsvMode::Idle;
            return [0.0, 0.0];
        };
        report.mode = UsvMode::Tracking;
        u
    }

    /// Cascading: whether the boat may start an outer solve now. It takes turns with the
    /// drone, as the token exchange does: only once the drone's newest plan answers the
    /// boat's own newest, so that the two never re-plan at once on each other's old plans
    /// (with a drifting boat and 0.6 s of delay those swung into the unsafe region); or out
    /// of turn when it is `replan_error_m` off its plan or the plan is running out.
    fn cascading_turn(&self, now_s: f64, state: &PlanarState) -> bool {
        let Some(plan) = &self.plan else { return true };
        let j = age_steps(plan.t0_s, now_s, self.p.ts);
        let answered = self
            .drone_plan
            .as_ref()
            .is_some_and(|d| d.answers == self.book.revision);
        let off_plan = super::off_plan(&plan.horizontal, plan.t0_s, now_s, state, &self.p);
        let ran_out =
            j + self.p.max_frozen_steps + self.p.cascading.c >= plan.horizontal.inputs.len();
        answered || off_plan || ran_out
    }

    /// `state` moved on `steps` steps by the boat's model under the inner feedback on `plan`
    /// from now.
    fn predicted_under_plan(
        &self,
        plan: &UsvPlan,
        now_s: f64,
        state: &PlanarState,
        steps: usize,
    ) -> PlanarState {
        let j = age_steps(plan.t0_s, now_s, self.p.ts);
        let model = &self.p.models.usv;
        let mut x = *state;
        for i in 0..steps {
            let Some(u) = self.track_plan(plan, j + i, &x) else {
                break;
            };
            x = PlanarState::from_axes(model.step(x.axis(0), u[0]), model.step(x.axis(1), u[1]));
        }
        x
    }

    /// The boat's side of the token exchange (see `UavController::token_exchange`): it
    /// re-plans only on a drone plan it has not answered yet, keeping its published inputs
    /// over the link's delay, and otherwise tracks its committed plan.
    fn token_exchange(
        &mut self,
        now_s: f64,
        state: &PlanarState,
        report: &mut UsvReport,
    ) -> [f64; 2] {
        let ts = self.p.ts;
        let Some(drone_plan) = self.drone_plan.clone() else {
            report.mode = UsvMode::WaitingForPeer;
            self.announce_state(now_s, state);
            return [0.0, 0.0];
        };
        report.peer_age_steps = Some(drone_plan.age_steps(now_s, ts));
        let off_plan = self
            .plan
            .as_ref()
            .is_some_and(|p| super::off_plan(&p.horizontal, p.t0_s, now_s, state, &self.p));
        if self.plan.is_none() || drone_plan.revision != self.book.answered || off_plan {
            match self.replan_frozen(now_s, state, &drone_plan) {
                Ok(plan) => {
                    report.mode = UsvMode::Planned;
                    report.info = Some(plan.info);
                    self.commit(plan, drone_plan.revision);
                }
                Err(e) => {
                    self.failures += 1;
                    report.failure = Some(e.to_string());
                }
            }
        }
        let Some(plan) = &self.plan else {
            report.mode = UsvMode::WaitingForPeer;
            self.announce_state(now_s, state);
            return [0.0, 0.0];
        };
        let j = age_steps(plan.t0_s, now_s, ts);
        let Some(u) = self.track_plan(plan, j, state) else {
            report.mode = UsvMode::Idle;
            return [0.0, 0.0];
        };
        if report.mode != UsvMode::Planned {
            report.mode = if report.failure.is_some() {
                UsvMode::Fallback
            } else {
                UsvMode::Tracking
            };
        }
        u
    }

    /// Cascading's inner law on `plan` at its step `j` from `state`: the planned input as
    /// feedforward (if configured) plus gains on the error to the planned state; `None` for
    /// an empty plan.
    fn track_plan(&self, plan: &UsvPlan, j: usize, state: &PlanarState) -> Option<[f64; 2]> {
        let (x_plan, ff) = planned_at(&plan.horizontal, j, self.p.ts, self.p.extrapolation)?;
        let cp = &self.p.cascading;
        let ff = if cp.feedforward { ff } else { [0.0, 0.0] };
        Some(track(ff, &x_plan, state, &cp.usv_gains, &self.p.usv))
    }

    /// A new plan from now whose first F inputs are the committed plan's (F: the link's
    /// delay, at most `max_frozen_steps`); the rest is solved against the drone's plan.
    fn replan_frozen(
        &mut self,
        now_s: f64,
        state: &PlanarState,
        drone_plan: &TimedPlan,
    ) -> Result<UsvPlan, super::planner::PlanError> {
        let ts = self.p.ts;
        let (frozen, j) = match &self.plan {
            Some(plan) => (self.frozen_steps(now_s), age_steps(plan.t0_s, now_s, ts)),
            None => (0, 0),
        };
        let committed: &[[f64; 2]] = self
            .plan
            .as_ref()
            .map_or(&[], |p| p.horizontal.inputs.as_slice());
        let usv = &self.p.models.usv;
        let prefix = super::roll_forward(state, committed, j, frozen, [usv, usv]);
        let start = *prefix.states.last().unwrap_or(state);
        let t_start = now_s + frozen as f64 * ts;
        let reference = drone_plan
            .window(
                drone_plan.age_steps(t_start, ts),
                self.p.horizon + 1,
                ts,
                self.p.extrapolation,
            )
            .ok_or(super::planner::PlanError::NoReference)?;
        let planner = self
            .planner
            .as_mut()
            .ok_or(super::planner::PlanError::NoReference)?;
        let solved = planner.plan(t_start, &start, &reference)?;
        Ok(UsvPlan {
            t0_s: now_s,
            horizontal: super::splice(prefix, &solved.horizontal),
            info: solved.info,
        })
    }

    fn sanitise(&self, u: [f64; 2]) -> [f64; 2] {
        let mut out = [0.0; 2];
        for a in 0..2 {
            let lim = self.p.usv.axes[a].amax;
            out[a] = if u[a].is_finite() {
                u[a].clamp(-lim, lim)
            } else {
                0.0
            };
        }
        out
    }
}
