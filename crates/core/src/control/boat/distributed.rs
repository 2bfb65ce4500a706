//! Algorithm 3 on the boat: it solves its own problem 4.8 against the drone's shifted plan;
//! before any drone plan it keeps still and announces its state as a one-point plan, so the
//! drone can start. With the thesis's exchange it re-plans every step ([`Distributed`]);
//! with the token exchange only on a drone plan it has not answered ([`TokenExchange`]).

use super::{BoatAlgorithm, BoatCore, UsvMode, UsvReport};
use crate::control::exchange::{off_plan, roll_forward, splice};
use crate::control::planner::{PlanError, UsvPlan};
use crate::plan::{PlanarState, TimedPlan, age_steps};

/// The distributed boat with the thesis's exchange.
#[derive(Debug)]
pub(super) struct Distributed;

impl BoatAlgorithm for Distributed {
    fn command(
        &mut self,
        core: &mut BoatCore,
        now_s: f64,
        state: &PlanarState,
        report: &mut UsvReport,
    ) -> [f64; 2] {
        let Some(reference) = core.reference(now_s, report) else {
            report.mode = UsvMode::WaitingForPeer;
            core.announce_state(now_s, state);
            return [0.0, 0.0];
        };
        let result = match core.planner.as_mut() {
            Some(planner) => planner.plan(now_s, state, &reference),
            None => Err(PlanError::NoReference),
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
                core.commit(plan, core.drone_revision());
                core.publish(now_s, None);
                u
            }
            Err(e) => {
                core.failures += 1;
                report.failure = Some(e.to_string());
                if let Some(plan) = &core.plan {
                    let j = age_steps(plan.t0_s, now_s, core.p.ts);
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
}

/// The distributed boat with the token exchange.
#[derive(Debug)]
pub(super) struct TokenExchange;

impl BoatAlgorithm for TokenExchange {
    /// The boat's side of the token exchange (see `UavController::token_exchange`): it
    /// re-plans only on a drone plan it has not answered yet, keeping its published inputs
    /// over the link's delay, and otherwise tracks its committed plan.
    fn command(
        &mut self,
        core: &mut BoatCore,
        now_s: f64,
        state: &PlanarState,
        report: &mut UsvReport,
    ) -> [f64; 2] {
        let ts = core.p.ts;
        let Some(drone_plan) = core.drone_plan.clone() else {
            report.mode = UsvMode::WaitingForPeer;
            core.announce_state(now_s, state);
            return [0.0, 0.0];
        };
        report.peer_age_steps = Some(drone_plan.age_steps(now_s, ts));
        let off_plan = core
            .plan
            .as_ref()
            .is_some_and(|p| off_plan(&p.horizontal, p.t0_s, now_s, state, &core.p));
        if core.plan.is_none() || drone_plan.revision != core.book.answered || off_plan {
            match replan_frozen(core, now_s, state, &drone_plan) {
                Ok(plan) => {
                    report.mode = UsvMode::Planned;
                    report.info = Some(plan.info);
                    core.commit(plan, drone_plan.revision);
                }
                Err(e) => {
                    core.failures += 1;
                    report.failure = Some(e.to_string());
                }
            }
        }
        let Some(plan) = &core.plan else {
            report.mode = UsvMode::WaitingForPeer;
            core.announce_state(now_s, state);
            return [0.0, 0.0];
        };
        let j = age_steps(plan.t0_s, now_s, ts);
        let Some(u) = core.track_plan(plan, j, state) else {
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

    fn republishes(&self) -> bool {
        true
    }
}

/// A new plan from now whose first F inputs are the committed plan's (F: the link's
/// delay, at most `max_frozen_steps`); the rest is solved against the drone's plan.
fn replan_frozen(
    core: &mut BoatCore,
    now_s: f64,
    state: &PlanarState,
    drone_plan: &TimedPlan,
) -> Result<UsvPlan, PlanError> {
    let ts = core.p.ts;
    let (frozen, j) = match &core.plan {
        Some(plan) => (core.frozen_steps(now_s), age_steps(plan.t0_s, now_s, ts)),
        None => (0, 0),
    };
    let committed: &[[f64; 2]] = core
        .plan
        .as_ref()
        .map_or(&[], |p| p.horizontal.inputs.as_slice());
    let usv = &core.p.models.usv;
    let prefix = roll_forward(state, committed, j, frozen, [usv, usv]);
    let start = *prefix.states.last().unwrap_or(state);
    let t_start = now_s + frozen as f64 * ts;
    let reference = drone_plan
        .window(
            drone_plan.age_steps(t_start, ts),
            core.p.horizon + 1,
            ts,
            core.p.extrapolation,
        )
        .ok_or(PlanError::NoReference)?;
    let planner = core.planner.as_mut().ok_or(PlanError::NoReference)?;
    let solved = planner.plan(t_start, &start, &reference)?;
    Ok(UsvPlan {
        t0_s: now_s,
        horizontal: splice(prefix, &solved.horizontal),
        info: solved.info,
    })
}
