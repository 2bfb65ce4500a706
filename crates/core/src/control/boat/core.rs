//! What every boat algorithm shares ([`BoatCore`]): the drone's data as received, the plan
//! followed and its exchange bookkeeping, the heave estimator, and the laws they share.

use std::collections::VecDeque;

use super::UsvReport;
use crate::control::exchange::PlanBook;
use crate::control::laws::{planned_at, track};
use crate::control::planner::{UsvPlan, UsvPlanner};
use crate::control::{ControlParams, PeerMessage};
use crate::plan::{PlanarState, TimedPlan};

/// The state every boat algorithm keeps.
#[derive(Debug)]
pub(crate) struct BoatCore {
    pub(super) p: ControlParams,
    /// `None` for the centralised boat (it solves nothing), and while lent to a cascading job.
    pub(super) planner: Option<Box<UsvPlanner>>,
    pub(super) plan: Option<UsvPlan>,
    /// Centralised: the drone's newest input plan for the boat (its first input's time).
    pub(super) inputs: Option<(f64, Vec<[f64; 2]>)>,
    pub(super) drone_plan: Option<TimedPlan>,
    pub(super) k: u64,
    pub(super) outbox: VecDeque<PeerMessage>,
    /// The deck's heave estimate from the boat's own height telemetry.
    pub(super) heave: crate::heave::HeaveEstimator,
    pub(super) failures: u64,
    /// The plan exchange's numbers, promise and link delay.
    pub(super) book: PlanBook,
    /// A vessel that does not cooperate: its motion, estimated from its reports.
    pub(super) tracker: crate::vessel::VesselTracker,
}

impl BoatCore {
    /// Makes `plan` the one followed and published, with the next revision number; it
    /// answers the drone's plan number `answers`.
    pub(super) fn commit(&mut self, plan: UsvPlan, answers: u32) {
        self.book.commit(answers);
        self.plan = Some(plan);
    }

    /// The number of the drone's newest plan (0: none yet).
    pub(super) fn drone_revision(&self) -> u32 {
        self.drone_plan.as_ref().map_or(0, |d| d.revision)
    }

    /// How many steps a plan made at `now_s` keeps of the committed one (`PlanBook`).
    pub(super) fn frozen_steps(&self, now_s: f64) -> usize {
        self.book
            .frozen_steps(now_s, self.p.ts, self.p.max_frozen_steps)
    }

    /// The drone's received plan shifted to now, N+1 states, if any.
    pub(super) fn reference(&self, now_s: f64, report: &mut UsvReport) -> Option<Vec<PlanarState>> {
        let plan = self.drone_plan.as_ref()?;
        let l = plan.age_steps(now_s, self.p.ts);
        report.peer_age_steps = Some(l);
        plan.window(l, self.p.horizon + 1, self.p.ts, self.p.extrapolation)
    }

    pub(super) fn announce_state(&mut self, now_s: f64, state: &PlanarState) {
        self.outbox
            .push_back(PeerMessage::Plan(TimedPlan::new(now_s, vec![*state])));
    }

    /// Cascading's inner law on `plan` at its step `j` from `state`: the planned input as
    /// feedforward (if configured) plus gains on the error to the planned state; `None` for
    /// an empty plan.
    pub(super) fn track_plan(
        &self,
        plan: &UsvPlan,
        j: usize,
        state: &PlanarState,
    ) -> Option<[f64; 2]> {
        let (x_plan, ff) = planned_at(&plan.horizontal, j, self.p.ts, self.p.extrapolation)?;
        let cp = &self.p.cascading;
        let ff = if cp.feedforward { ff } else { [0.0, 0.0] };
        Some(track(ff, &x_plan, state, &cp.usv_gains, &self.p.usv))
    }

    pub(super) fn sanitise(&self, u: [f64; 2]) -> [f64; 2] {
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

    /// Takes a message from the drone; older data than what is held is ignored.
    pub(super) fn handle_peer(&mut self, msg: PeerMessage) {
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
            PeerMessage::UsvState { .. } | PeerMessage::Deck(_) | PeerMessage::Vessel(_) => {}
        }
    }

    /// The drone's link session was replaced: its daemon restarted, so its input and plan
    /// were another process's. They are dropped; the boat goes on as before any drone data
    /// (its own course) until the new session's arrive.
    pub(super) fn handle_peer_restart(&mut self) {
        self.inputs = None;
        self.drone_plan = None;
        self.book.answered = 0;
    }

    /// One sample of the deck's height above nominal [m] and its rate [m/s] at `t_s`, from
    /// the boat's own telemetry. Once the heave estimator has converged, its estimate goes
    /// out with this step's messages.
    pub(super) fn observe_deck(&mut self, t_s: f64, z_m: f64, vz_mps: f64) {
        self.heave.observe(t_s, z_m, vz_mps);
        if let Some(deck) = self.heave.estimate() {
            // Only the newest estimate waits to go out.
            self.outbox.retain(|m| !matches!(m, PeerMessage::Deck(_)));
            self.outbox.push_back(PeerMessage::Deck(deck));
        }
    }

    /// Queues the committed plan for the drone, sent at `now_s`, unless one is queued;
    /// `pending_t0_s`: when a plan waiting to take over starts (cascading).
    pub(super) fn publish(&mut self, now_s: f64, pending_t0_s: Option<f64>) {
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
        let message = self
            .book
            .message(&self.p, t0_s, states, now_s, pending_t0_s);
        self.outbox.push_back(message);
    }
}
