//! The plan exchange's bookkeeping ([`PlanBook`], docs/design.md "The plan exchange"): plan
//! numbers, promises, the link's measured delay, and the frozen prefix a re-plan keeps.

use super::PeerMessage;
use super::params::ControlParams;
use crate::config::{Algorithm, Exchange};
use crate::model::AxisModel;
use crate::plan::{PlanarState, PlanarTrajectory, TimedPlan, age_steps, state_at};

/// The frozen prefix of a re-plan: `x` moved on `steps` steps by `model` per axis with
/// `inputs[from..]` (zero past their end) — the states visited, `x` first (`steps + 1` of
/// them), and the inputs used. The re-plan is solved from its last state and appended with
/// [`splice`].
pub(crate) fn roll_forward(
    x: &PlanarState,
    inputs: &[[f64; 2]],
    from: usize,
    steps: usize,
    models: [&AxisModel; 2],
) -> PlanarTrajectory {
    let mut states = Vec::with_capacity(steps + 1);
    let mut used = Vec::with_capacity(steps);
    let (mut ex, mut ny) = (x.axis(0), x.axis(1));
    states.push(*x);
    for i in 0..steps {
        let u = inputs.get(from + i).copied().unwrap_or([0.0, 0.0]);
        ex = models[0].step(ex, u[0]);
        ny = models[1].step(ny, u[1]);
        states.push(PlanarState::from_axes(ex, ny));
        used.push(u);
    }
    PlanarTrajectory {
        states,
        inputs: used,
    }
}

/// `prefix` continued by `tail`, a trajectory that starts at the prefix's last state.
pub(crate) fn splice(mut prefix: PlanarTrajectory, tail: &PlanarTrajectory) -> PlanarTrajectory {
    prefix.states.extend(tail.states.iter().skip(1));
    prefix.inputs.extend(tail.inputs.iter());
    prefix
}

/// Whether `actual` is farther than `replan_error_m` from where `trajectory`, which starts at
/// `t0_s`, has it at `now_s` (never without a planned state there): the plan-exchanging
/// vehicles then re-plan out of turn.
pub(crate) fn off_plan(
    trajectory: &PlanarTrajectory,
    t0_s: f64,
    now_s: f64,
    actual: &PlanarState,
    p: &ControlParams,
) -> bool {
    let j = age_steps(t0_s, now_s, p.ts);
    state_at(&trajectory.states, j, p.ts, p.extrapolation)
        .is_some_and(|s| s.distance(actual) > p.replan_error_m)
}

/// One vehicle's bookkeeping of the plan exchange (docs/design.md, "The plan exchange"): its
/// plan numbers, what it has promised to fly, and what it has measured of the link.
#[derive(Clone, Debug)]
pub(crate) struct PlanBook {
    /// The number of the vehicle's newest plan (0: none yet), and of the other's plan it was
    /// made against.
    pub revision: u32,
    pub answered: u32,
    /// The latest `committed_until_s` published: until then the vehicle flies the trajectory
    /// it has published, whatever it re-plans (a re-plan keeps those inputs).
    pub promised_until_s: f64,
    /// Something arrived from the other since the last step.
    pub heard: bool,
    /// The link's one-way delay [s]: the newest datagram's age when it arrived.
    pub link_delay_s: Option<f64>,
    /// Cascading: a plan solved now takes over c steps on, whatever the link's delay (the
    /// boat); otherwise after the frozen prefix when that is longer (the drone).
    pub hand_over_after_c: bool,
}

impl PlanBook {
    pub fn new() -> Self {
        Self {
            revision: 0,
            answered: 0,
            promised_until_s: f64::NEG_INFINITY,
            heard: false,
            link_delay_s: None,
            hand_over_after_c: false,
        }
    }

    /// A new own plan, made against the other's plan number `peer_revision`.
    pub fn commit(&mut self, peer_revision: u32) {
        self.revision = self.revision.wrapping_add(1).max(1);
        self.answered = peer_revision;
    }

    /// Takes a plan of the other's into `held`: a newer one replaces it; the same one sent
    /// again moves on its sending time and commitment; an older one (reordered) is dropped,
    /// as is one with no states or a non-finite number.
    pub fn receive(&mut self, held: &mut Option<TimedPlan>, plan: TimedPlan) {
        if plan.states.is_empty()
            || !plan.states.iter().all(PlanarState::is_finite)
            || !plan.sent_s.is_finite()
            || !plan.committed_until_s.is_finite()
        {
            return;
        }
        match held {
            Some(h) if h.t0_s == plan.t0_s && h.revision == plan.revision => {
                if plan.sent_s > h.sent_s {
                    h.sent_s = plan.sent_s;
                    h.committed_until_s = h.committed_until_s.max(plan.committed_until_s);
                    self.heard = true;
                }
            }
            Some(h) if plan.t0_s <= h.t0_s => {}
            _ => {
                self.heard = true;
                *held = Some(plan);
            }
        }
    }

    /// At the start of a step at `now_s`: when something arrived since the last, the link's
    /// delay is measured on it (`age_s`, the newest datagram's age now). Returns whether it did.
    pub fn on_step(&mut self, age_s: Option<f64>) -> bool {
        let heard = std::mem::take(&mut self.heard);
        if heard {
            self.link_delay_s = age_s.or(self.link_delay_s);
        }
        heard
    }

    /// How many steps a plan made at `now_s` keeps of the committed one: the link's delay,
    /// at least up to what was promised, at most `max_steps`.
    pub fn frozen_steps(&self, now_s: f64, ts: f64, max_steps: usize) -> usize {
        let link = self.link_delay_s.map_or(0, |a| age_steps(0.0, a, ts));
        let promised = ((self.promised_until_s - now_s) / ts).ceil();
        let promised = if promised.is_finite() && promised > 0.0 {
            promised as usize
        } else {
            0
        };
        link.max(promised).min(max_steps)
    }

    /// Cascading: how many steps after `now_s` an outer plan solved now takes over — c for
    /// the boat (`hand_over_after_c`); for the drone the frozen prefix when that is longer.
    pub fn hand_over_steps(&self, now_s: f64, p: &ControlParams) -> usize {
        if self.hand_over_after_c {
            p.cascading.c
        } else {
            self.frozen_steps(now_s, p.ts, p.max_frozen_steps)
                .max(p.cascading.c)
        }
    }

    /// Until when [s] a vehicle that publishes at `sent_s` is committed to its plan, given
    /// the hand-over time of a plan already waiting (`pending_t0_s`), and records the promise:
    /// the token exchange keeps the frozen prefix; cascading at least c steps (a solve
    /// started now takes over no sooner); the every-step algorithms promise nothing.
    pub fn promise(&mut self, p: &ControlParams, sent_s: f64, pending_t0_s: Option<f64>) -> f64 {
        let frozen = self.frozen_steps(sent_s, p.ts, p.max_frozen_steps);
        let until = match (p.algorithm, p.exchange) {
            (Algorithm::Distributed, Exchange::Token) => sent_s + frozen as f64 * p.ts,
            (Algorithm::Cascading, _) => {
                pending_t0_s.unwrap_or(sent_s + self.hand_over_steps(sent_s, p) as f64 * p.ts)
            }
            _ => sent_s,
        }
        .max(self.promised_until_s);
        self.promised_until_s = until;
        until
    }

    /// The committed plan as it goes on the link.
    pub fn message(
        &mut self,
        p: &ControlParams,
        t0_s: f64,
        states: Vec<PlanarState>,
        sent_s: f64,
        pending_t0_s: Option<f64>,
    ) -> PeerMessage {
        let committed_until_s = self.promise(p, sent_s, pending_t0_s);
        PeerMessage::Plan(TimedPlan {
            t0_s,
            states,
            revision: self.revision,
            answers: self.answered,
            sent_s,
            committed_until_s,
        })
    }
}
