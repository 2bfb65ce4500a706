//! Algorithm 2 on the drone: it solves its own problem against the boat's received plan,
//! shifted by its age and extended past its end. Two exchanges (docs/design.md, "The plan
//! exchange"): the thesis's, both vehicles re-planning every step ([`Distributed`]), and the
//! token exchange, the two taking turns with a frozen prefix ([`TokenExchange`]).

use super::{DroneAlgorithm, DroneCore, UavCommand, UavMeasurement, UavMode, UavReport};
use crate::control::exchange::{off_plan, roll_forward, splice};
use crate::control::planner::{BoatKnowledge, PlanError, UavPlan, deck_profile};
use crate::plan::{PlanarState, TimedPlan, age_steps, state_at};
use crate::qp::SolveInfo;

/// The distributed drone with the thesis's exchange: a receding-horizon solve every step.
#[derive(Debug)]
pub(super) struct Distributed;

impl DroneAlgorithm for Distributed {
    fn command(
        &mut self,
        core: &mut DroneCore,
        now_s: f64,
        m: &UavMeasurement,
        boat: Option<BoatKnowledge>,
        report: &mut UavReport,
    ) -> UavCommand {
        let (command, planned) = core.receding_horizon(now_s, m, boat, None, report);
        if planned {
            core.publish(Some(now_s), None);
        }
        command
    }
}

/// The distributed drone with the token exchange.
#[derive(Debug, Default)]
pub(super) struct TokenExchange {
    /// The newest descent plan and when it was made (the vertical problem is solved every
    /// step on the committed horizontal plan).
    descent: Option<(f64, crate::plan::VerticalTrajectory)>,
}

impl TokenExchange {
    /// Algorithm 2 with the token exchange (docs/design.md, "The plan exchange"): the drone
    /// re-plans horizontally only when the boat's newest plan answers the drone's own
    /// newest one (or it has none yet), keeping the inputs it has already published over
    /// the link's delay; otherwise it tracks its committed plan with the inner feedback.
    /// The descent is re-planned every step on the committed plan and the boat's.
    fn token_exchange(
        &mut self,
        core: &mut DroneCore,
        now_s: f64,
        m: &UavMeasurement,
        report: &mut UavReport,
    ) -> UavCommand {
        let ts = core.p.ts;
        let Some(boat_plan) = core.boat_plan.clone() else {
            report.mode = UavMode::WaitingForPeer;
            return core.hover(m);
        };
        let off_plan = core
            .plan
            .as_ref()
            .is_some_and(|p| off_plan(&p.horizontal, p.t0_s, now_s, &m.planar, &core.p));
        // A committed plan that has run out is re-planned whoever's turn it is.
        let ran_out = core.plan.as_ref().is_some_and(|p| {
            age_steps(p.t0_s, now_s, ts) + core.p.max_frozen_steps >= p.horizontal.inputs.len()
        });
        let due =
            core.plan.is_none() || boat_plan.answers == core.book.revision || off_plan || ran_out;
        if due {
            match Self::replan_frozen(core, now_s, m, &boat_plan) {
                Ok((plan, info)) => {
                    report.mode = UavMode::Planned;
                    report.horizontal = Some(info);
                    core.commit(plan, boat_plan.revision);
                }
                Err(e) => {
                    // As the every-step algorithms do: the previous plan, moved with the
                    // boat, while it lasts; then hover.
                    core.failures += 1;
                    report.failure = Some(e.to_string());
                    let boat_now = boat_plan.state_at(
                        boat_plan.age_steps(now_s, ts) + core.p.attitude_delay_steps,
                        ts,
                        core.p.extrapolation,
                    );
                    return core.follow_previous(now_s, m, boat_now, report);
                }
            }
        }
        let Some(plan) = &core.plan else {
            report.mode = UavMode::Hover;
            return core.hover(m);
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
        let lead_h = core.p.attitude_delay_steps as isize;
        let lead_v = core.p.climb_delay_steps;
        let l_boat = boat_plan.age_steps(now_s, ts);
        let distances: Option<Vec<f64>> = (0..=core.p.horizon)
            .map(|i| {
                let q = (j as isize + lead_v as isize - lead_h + i as isize).max(0) as usize;
                let d = state_at(&plan.horizontal.states, q, ts, core.p.extrapolation)?;
                let b = boat_plan.state_at(l_boat + lead_v + i, ts, core.p.extrapolation)?;
                Some(d.distance(&b))
            })
            .collect();
        let vertical = match (distances, core.planner.as_mut()) {
            (Some(d), Some(planner)) => {
                let t_vertical = now_s + lead_v as f64 * ts;
                let deck = deck_profile(core.deck.as_ref(), t_vertical, ts, core.p.horizon);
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
                    core.failures += 1;
                    report.failure = Some(e.to_string());
                    report.mode = UavMode::Fallback;
                }
                None
            }
        };
        let Some(plan) = &core.plan else {
            return core.hover(m);
        };
        // The descent solve failed (a failed horizontal re-plan returned above): as
        // `follow_previous`, the plan is kept relative to the boat, moved by where the boat is
        // now against where it expected it.
        let shift = report
            .failure
            .as_ref()
            .and(boat_plan.state_at(l_boat + lead_h as usize, ts, core.p.extrapolation))
            .filter(PlanarState::is_finite)
            .zip(plan.boat.get(j))
            .map(|(now, then)| now.minus(then));
        let Some(mut command) = core.track_plan(plan, j, m, shift) else {
            report.mode = UavMode::Hover;
            return core.hover(m);
        };
        command.w_des = match (w_des, &self.descent) {
            (Some(w), _) => w,
            // A failed descent solve: the last descent plan, tracked at its age.
            (None, Some((t0, v))) => {
                let i = age_steps(*t0, now_s, ts);
                let last = v.states.len().saturating_sub(1);
                let x = v.states.get(i.min(last)).copied().unwrap_or(m.vertical);
                let ff = v.inputs.get(i).copied().unwrap_or(0.0);
                let g = core.p.cascading.uav_vertical_gain;
                ff + g[0] * (x.h - m.vertical.h) + g[1] * (x.w - m.vertical.w)
            }
            (None, None) => 0.0,
        }
        .clamp(core.p.wmin, core.p.wmax);
        command
    }

    /// A new horizontal plan from now whose first F inputs are the committed plan's (F: the
    /// link's delay in steps, at most `max_frozen_steps`), so that the boat's copy of the
    /// drone's near future stays exact; the rest is solved against the boat's plan from
    /// where the prefix ends. Returns the plan (its vertical part is the descent solved at
    /// the same time) and the horizontal solve's figures.
    fn replan_frozen(
        core: &mut DroneCore,
        now_s: f64,
        m: &UavMeasurement,
        boat_plan: &TimedPlan,
    ) -> Result<(UavPlan, SolveInfo), PlanError> {
        let ts = core.p.ts;
        let lead_h = core.p.attitude_delay_steps;
        let (frozen, j) = match &core.plan {
            Some(plan) => (core.frozen_steps(now_s), age_steps(plan.t0_s, now_s, ts)),
            None => (0, 0),
        };
        let committed: &[[f64; 2]] = core
            .plan
            .as_ref()
            .map_or(&[], |p| p.horizontal.inputs.as_slice());
        let models = &core.p.models;
        let prefix = roll_forward(
            &m.planar,
            committed,
            j,
            frozen,
            [&models.uav_x, &models.uav_y],
        );
        let start = *prefix.states.last().unwrap_or(&m.planar);
        let n = core.p.horizon;
        let l = boat_plan.age_steps(now_s + (lead_h + frozen) as f64 * ts, ts);
        let window = boat_plan
            .window(l, n + 1, ts, core.p.extrapolation)
            .ok_or(PlanError::NoReference)?;
        let planner = core.planner.as_mut().ok_or(PlanError::NoReference)?;
        let solved = planner.plan_horizontal(&start, &BoatKnowledge::Plan(window))?;
        let horizontal = splice(prefix, &solved.trajectory);
        let l0 = boat_plan.age_steps(now_s + lead_h as f64 * ts, ts);
        let boat = boat_plan
            .window(l0, horizontal.states.len(), ts, core.p.extrapolation)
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
}

impl DroneAlgorithm for TokenExchange {
    fn command(
        &mut self,
        core: &mut DroneCore,
        now_s: f64,
        m: &UavMeasurement,
        _boat: Option<BoatKnowledge>,
        report: &mut UavReport,
    ) -> UavCommand {
        self.token_exchange(core, now_s, m, report)
    }

    fn republishes(&self) -> bool {
        true
    }

    /// Since the end of what the boat's plan is committed to.
    fn stray_age_s(&self, core: &DroneCore, now_s: f64, _link_age_s: Option<f64>) -> f64 {
        committed_stray_age_s(core, now_s)
    }
}

/// For how long [s] a boat that publishes what it commits to may have strayed from it: since
/// the end of its commitment (or its plan copy's sending).
pub(super) fn committed_stray_age_s(core: &DroneCore, now_s: f64) -> f64 {
    core.boat_plan.as_ref().map_or(0.0, |p| {
        (now_s - p.committed_until_s.max(p.sent_s)).max(0.0)
    })
}
