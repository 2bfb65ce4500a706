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
use super::{ControlError, ControlParams, PeerMessage, planned_at, track};
use crate::config::Algorithm;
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
    job: Option<UsvJob>,
    failures: u64,
    delivered: Option<(Option<SolveInfo>, Option<String>)>,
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
            job: None,
            failures: 0,
            delivered: None,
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
            PeerMessage::Plan(plan) => {
                if !plan.states.is_empty()
                    && plan.states.iter().all(PlanarState::is_finite)
                    && self.drone_plan.as_ref().is_none_or(|d| plan.t0_s > d.t0_s)
                {
                    self.drone_plan = Some(plan);
                }
            }
            PeerMessage::UsvState { .. } => {}
        }
    }

    pub fn poll_transmit(&mut self) -> Option<PeerMessage> {
        self.outbox.pop_front()
    }

    pub fn poll_job(&mut self) -> Option<UsvJob> {
        self.job.take()
    }

    pub fn handle_job_result(&mut self, done: UsvJobDone) {
        self.planner = Some(done.planner);
        match done.result {
            Ok(plan) => {
                self.delivered = Some((Some(plan.info), None));
                self.outbox.push_back(PeerMessage::Plan(TimedPlan {
                    t0_s: plan.t0_s,
                    states: plan.horizontal.states.clone(),
                }));
                self.plan = Some(plan);
            }
            Err(e) => {
                self.failures += 1;
                self.delivered = Some((None, Some(e.to_string())));
            }
        }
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
        let command = match self.p.algorithm {
            Algorithm::Centralised => self.centralised(now_s, state, &mut report),
            Algorithm::Distributed => self.distributed(now_s, state, &mut report),
            Algorithm::Cascading => self.cascading(now_s, state, &mut report),
        };
        let command = self.sanitise(command);
        if self.p.algorithm == Algorithm::Centralised {
            self.outbox.push_back(PeerMessage::UsvState {
                t_s: now_s,
                state: *state,
                applied: command,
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
        self.outbox.push_back(PeerMessage::Plan(TimedPlan {
            t0_s: now_s,
            states: vec![*state],
        }));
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
                self.outbox.push_back(PeerMessage::Plan(TimedPlan {
                    t0_s: now_s,
                    states: plan.horizontal.states.clone(),
                }));
                let u = plan
                    .horizontal
                    .inputs
                    .first()
                    .copied()
                    .unwrap_or([0.0, 0.0]);
                self.plan = Some(plan);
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
                let due = self.plan.is_none() || report.k.is_multiple_of(c);
                if due
                    && self.job.is_none()
                    && let Some(planner) = self.planner.take()
                {
                    self.job = Some(UsvJob::new(
                        planner,
                        now_s,
                        *state,
                        reference,
                        self.plan.is_none(),
                    ));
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
        let Some((x_plan, ff)) = planned_at(&plan.horizontal, j, self.p.ts, self.p.extrapolation)
        else {
            report.mode = UsvMode::Idle;
            return [0.0, 0.0];
        };
        report.mode = UsvMode::Tracking;
        let cp = &self.p.cascading;
        let ff = if cp.feedforward { ff } else { [0.0, 0.0] };
        track(ff, &x_plan, state, &cp.usv_gains, &self.p.usv)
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
