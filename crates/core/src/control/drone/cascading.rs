//! Algorithm 4 on the drone: a long-horizon outer solve every c steps, off the control loop
//! (the driver runs the [`UavJob`] and hands the result back), and the inner feedback
//! tracking the newest plan every step. A plan solved now takes over where the plan it
//! replaces hands over (docs/design.md, "Cascading hand-over").

use super::distributed::committed_stray_age_s;
use super::{DroneAlgorithm, DroneCore, UavCommand, UavMeasurement, UavMode, UavReport};
use crate::control::planner::{BoatKnowledge, UavJob, UavJobDone, UavPlan};
use crate::plan::age_steps;
use crate::qp::SolveInfo;

/// The cascading drone.
#[derive(Debug, Default)]
pub(super) struct Cascading {
    /// An outer solve to run off the loop.
    job: Option<UavJob>,
    /// The solve outcome of a job delivered since the last step, to report once.
    delivered: Option<(Option<SolveInfo>, Option<SolveInfo>, Option<String>)>,
    /// A delivered plan waiting for the step it starts at.
    pending: Option<UavPlan>,
    /// The revision of the boat plan the outstanding solve (job or pending plan) was made
    /// against, which the plan answers when it is committed.
    solved_against: u32,
}

impl Cascading {
    /// Algorithm 4: outer solve every c steps off the loop, inner feedback every step.
    fn cascading(
        &mut self,
        core: &mut DroneCore,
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
        let c = core.p.cascading.c;
        if let Some(boat) = boat {
            let due = core.plan.is_none() || report.k.is_multiple_of(c as u64);
            if due
                && self.job.is_none()
                && self.pending.is_none()
                && let Some(planner) = core.planner.take()
            {
                // A plan solved now is followed only from c steps on, when it is delivered:
                // it starts where the drone will be then under the plan it replaces, against
                // the boat as it will be then (a plan from the state now began with c inputs
                // that were never applied, and its switch-in cycled for good, issue 14).
                let input = match &core.plan {
                    Some(plan) => {
                        let j = age_steps(plan.t0_s, now_s, core.p.ts);
                        let lead_steps = core.book.hand_over_steps(now_s, &core.p);
                        let then = core.predicted_under_plan(plan, j, m, lead_steps);
                        let t0_s = now_s + lead_steps as f64 * core.p.ts;
                        let lead = core.p.attitude_delay_steps as f64 * core.p.ts;
                        let boat_then = core
                            .plan_knowledge(t0_s + lead, &mut UavReport::new(report.k))
                            .unwrap_or(boat);
                        core.plan_input(t0_s, &then, boat_then)
                    }
                    None => core.plan_input(now_s, m, boat),
                };
                self.solved_against = core.boat_revision();
                self.job = Some(UavJob::new(planner, input, core.plan.is_none()));
            }
        }
        let Some(plan) = &core.plan else {
            report.mode = if core.boat_plan.is_none() {
                UavMode::WaitingForPeer
            } else {
                UavMode::Hover
            };
            return core.hover(m);
        };
        let j = age_steps(plan.t0_s, now_s, core.p.ts);
        report.mode = UavMode::Tracking;
        report.plan_index = Some(j);
        report.stages_in_zone = plan.stages_in_zone;
        match core.track_plan(plan, j, m, None) {
            Some(c) => c,
            None => {
                report.mode = UavMode::Hover;
                core.hover(m)
            }
        }
    }
}

impl DroneAlgorithm for Cascading {
    fn command(
        &mut self,
        core: &mut DroneCore,
        now_s: f64,
        m: &UavMeasurement,
        boat: Option<BoatKnowledge>,
        report: &mut UavReport,
    ) -> UavCommand {
        self.cascading(core, now_s, m, boat, report)
    }

    /// A delivered plan takes over at its start.
    fn begin_step(&mut self, core: &mut DroneCore, now_s: f64) {
        if self
            .pending
            .as_ref()
            .is_some_and(|p| p.t0_s <= now_s + 0.5 * core.p.ts)
            && let Some(plan) = self.pending.take()
        {
            core.commit(plan, self.solved_against);
        }
    }

    fn republishes(&self) -> bool {
        true
    }

    fn pending_t0_s(&self) -> Option<f64> {
        self.pending.as_ref().map(|p| p.t0_s)
    }

    fn always_guarded(&self) -> bool {
        true
    }

    fn poll_job(&mut self) -> Option<UavJob> {
        self.job.take()
    }

    fn handle_job_result(&mut self, core: &mut DroneCore, done: UavJobDone) {
        core.planner = Some(done.planner);
        match done.result {
            Ok(plan) => {
                self.delivered = Some((Some(plan.horizontal_info), Some(plan.vertical_info), None));
                if core.plan.is_none() {
                    core.commit(plan, self.solved_against);
                    core.publish(None, self.pending_t0_s());
                } else {
                    self.pending = Some(plan);
                }
            }
            Err(e) => {
                core.failures += 1;
                self.delivered = Some((None, None, Some(e.to_string())));
            }
        }
    }

    /// Since the end of what the boat's plan is committed to.
    fn stray_age_s(&self, core: &DroneCore, now_s: f64, _link_age_s: Option<f64>) -> f64 {
        committed_stray_age_s(core, now_s)
    }
}
