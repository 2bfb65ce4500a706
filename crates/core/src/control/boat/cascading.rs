//! Algorithm 5 on the boat: an outer solve every c steps off the loop, taking turns with the
//! drone's, and the inner feedback tracking its newest plan every step (docs/design.md,
//! "Cascading turns").

use super::{BoatAlgorithm, BoatCore, UsvMode, UsvReport};
use crate::control::exchange::off_plan;
use crate::control::planner::{UsvJob, UsvJobDone, UsvPlan};
use crate::plan::{PlanarState, age_steps};
use crate::qp::SolveInfo;

/// The cascading boat.
#[derive(Debug, Default)]
pub(super) struct Cascading {
    job: Option<UsvJob>,
    /// The solve outcome of a job delivered since the last step, to report once.
    delivered: Option<(Option<SolveInfo>, Option<String>)>,
    /// A delivered plan waiting for the step it starts at.
    pending: Option<UsvPlan>,
    /// The revision of the drone plan the outstanding solve (job or pending plan) was made
    /// against, which the plan answers when it is committed.
    solved_against: u32,
}

impl Cascading {
    /// Cascading: whether the boat may start an outer solve now. It takes turns with the
    /// drone, as the token exchange does: only once the drone's newest plan answers the
    /// boat's own newest, so that the two never re-plan at once on each other's old plans
    /// (with a drifting boat and 0.6 s of delay those swung into the unsafe region); or out
    /// of turn when it is `replan_error_m` off its plan or the plan is running out.
    fn cascading_turn(core: &BoatCore, now_s: f64, state: &PlanarState) -> bool {
        let Some(plan) = &core.plan else { return true };
        let j = age_steps(plan.t0_s, now_s, core.p.ts);
        let answered = core
            .drone_plan
            .as_ref()
            .is_some_and(|d| d.answers == core.book.revision);
        let off_plan = off_plan(&plan.horizontal, plan.t0_s, now_s, state, &core.p);
        let ran_out =
            j + core.p.max_frozen_steps + core.p.cascading.c >= plan.horizontal.inputs.len();
        answered || off_plan || ran_out
    }

    /// `state` moved on `steps` steps by the boat's model under the inner feedback on `plan`
    /// from now.
    fn predicted_under_plan(
        core: &BoatCore,
        plan: &UsvPlan,
        now_s: f64,
        state: &PlanarState,
        steps: usize,
    ) -> PlanarState {
        let j = age_steps(plan.t0_s, now_s, core.p.ts);
        let model = &core.p.models.usv;
        let mut x = *state;
        for i in 0..steps {
            let Some(u) = core.track_plan(plan, j + i, &x) else {
                break;
            };
            x = PlanarState::from_axes(model.step(x.axis(0), u[0]), model.step(x.axis(1), u[1]));
        }
        x
    }
}

impl BoatAlgorithm for Cascading {
    fn command(
        &mut self,
        core: &mut BoatCore,
        now_s: f64,
        state: &PlanarState,
        report: &mut UsvReport,
    ) -> [f64; 2] {
        if let Some((info, failure)) = self.delivered.take() {
            report.info = info;
            report.failure = failure;
        }
        let reference = core.reference(now_s, report);
        let c = core.p.cascading.c as u64;
        match reference {
            Some(reference) => {
                let due = core.plan.is_none()
                    || (report.k.is_multiple_of(c) && Self::cascading_turn(core, now_s, state));
                if due
                    && self.job.is_none()
                    && self.pending.is_none()
                    && let Some(planner) = core.planner.take()
                {
                    // As the drone's: a plan solved now takes over c steps on, from where the
                    // boat will be then under the plan it replaces. Not later, whatever the
                    // link's delay: the drone learns of the plan a delay later in any case,
                    // and a hull's state predicted by the model a second ahead was metres off
                    // (the plan then started off the boat and its tracking circled).
                    let job = match (&core.plan, &core.drone_plan) {
                        (Some(plan), Some(drone)) => {
                            let lead = core.book.hand_over_steps(now_s, &core.p);
                            let t0_s = now_s + lead as f64 * core.p.ts;
                            let then = Self::predicted_under_plan(core, plan, now_s, state, lead);
                            let l = drone.age_steps(t0_s, core.p.ts);
                            let shifted = drone
                                .window(l, core.p.horizon + 1, core.p.ts, core.p.extrapolation)
                                .unwrap_or(reference);
                            UsvJob::new(planner, t0_s, then, shifted, false)
                        }
                        _ => UsvJob::new(planner, now_s, *state, reference, core.plan.is_none()),
                    };
                    self.solved_against = core.drone_revision();
                    self.job = Some(job);
                }
            }
            None => {
                report.mode = UsvMode::WaitingForPeer;
                core.announce_state(now_s, state);
                return [0.0, 0.0];
            }
        }
        let Some(plan) = &core.plan else {
            report.mode = UsvMode::Idle;
            // Keep announcing until the first own solve starts, and no longer: its plan is
            // stamped with the solve's start, and an announcement as new or newer would make
            // the drone (which takes only strictly newer plans) drop the first real one.
            if self.job.is_none() && core.planner.is_some() {
                core.announce_state(now_s, state);
            }
            return [0.0, 0.0];
        };
        let j = age_steps(plan.t0_s, now_s, core.p.ts);
        let Some(u) = core.track_plan(plan, j, state) else {
            report.mode = UsvMode::Idle;
            return [0.0, 0.0];
        };
        report.mode = UsvMode::Tracking;
        u
    }

    /// A delivered plan takes over at its start.
    fn begin_step(&mut self, core: &mut BoatCore, now_s: f64) {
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

    fn poll_job(&mut self) -> Option<UsvJob> {
        self.job.take()
    }

    fn handle_job_result(&mut self, core: &mut BoatCore, done: UsvJobDone) {
        core.planner = Some(done.planner);
        match done.result {
            Ok(plan) => {
                self.delivered = Some((Some(plan.info), None));
                if core.plan.is_none() {
                    let t0_s = plan.t0_s;
                    core.commit(plan, self.solved_against);
                    core.publish(t0_s, self.pending_t0_s());
                } else {
                    self.pending = Some(plan);
                }
            }
            Err(e) => {
                core.failures += 1;
                self.delivered = Some((None, Some(e.to_string())));
            }
        }
    }
}
