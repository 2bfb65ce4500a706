//! Algorithm 1 on the drone: it solves for both vehicles every step and sends the boat its
//! whole planned input sequence; what it knows of the boat is the boat's report, advanced by
//! its age with the inputs the boat has applied since (delay compensation).

use std::collections::VecDeque;

use super::{BoatReport, DroneAlgorithm, DroneCore, UavCommand, UavMeasurement, UavReport};
use crate::control::PeerMessage;
use crate::control::planner::BoatKnowledge;
use crate::plan::{PlanarState, age_steps};

/// How many of its input plans the drone remembers, to know what the boat has applied since
/// its last report (2 s at 20 Hz: beyond the lost-link limits).
const SENT_INPUTS_KEPT: usize = 40;

/// The centralised drone.
#[derive(Debug, Default)]
pub(super) struct Centralised {
    /// The boat input plans sent, oldest first (`t0_s`, inputs).
    sent_inputs: VecDeque<(f64, Vec<[f64; 2]>)>,
}

impl Centralised {
    /// Centralised: the input the boat applies at `t_s`, from the newest of the drone's
    /// plans that started at least `lag_s` before (the boat's own rule, `usv::centralised`).
    fn boat_input_at(&self, core: &DroneCore, t_s: f64, lag_s: f64) -> Option<[f64; 2]> {
        let ts = core.p.ts;
        let (t0, inputs) = self
            .sent_inputs
            .iter()
            .rev()
            .find(|(t0, _)| *t0 <= t_s - lag_s + 0.5 * ts)?;
        let j = age_steps(*t0, t_s, ts);
        match inputs.get(j) {
            Some(u) => Some(*u),
            None if (j + 1 - inputs.len()) as f64 * ts <= core.p.boat_input_hold_s => {
                inputs.last().copied()
            }
            None => Some([0.0, 0.0]),
        }
    }

    /// Centralised: the input the boat will apply at the first stage of a plan made now
    /// (`now_s` plus the attitude lead), when that is still an earlier plan's: the boat said
    /// which plan it follows, and the plan made now reaches it a step or more later.
    fn boat_input_pinned(&self, core: &DroneCore, now_s: f64) -> Option<[f64; 2]> {
        let b = core.boat_state?;
        let lag = b.t_s - b.following_t0_s?;
        if lag <= 0.5 * core.p.ts {
            return None;
        }
        let t = now_s + core.p.attitude_delay_steps as f64 * core.p.ts;
        self.boat_input_at(core, t, lag)
    }
}

impl DroneAlgorithm for Centralised {
    fn command(
        &mut self,
        core: &mut DroneCore,
        now_s: f64,
        m: &UavMeasurement,
        boat: Option<BoatKnowledge>,
        report: &mut UavReport,
    ) -> UavCommand {
        // The boat's first planned input is the one it will really apply then — an older
        // plan's, when the new one reaches it only later (issue 14 §3).
        let pin = self.boat_input_pinned(core, now_s);
        let (command, planned) = core.receding_horizon(now_s, m, boat, pin, report);
        if planned
            && let Some(plan) = &core.plan
            && let Some(inputs) = &plan.boat_inputs
        {
            let t0_s = plan.horizontal_t0_s(core.p.ts);
            self.sent_inputs.push_back((t0_s, inputs.clone()));
            while self.sent_inputs.len() > SENT_INPUTS_KEPT {
                self.sent_inputs.pop_front();
            }
            core.outbox.push_back(PeerMessage::UsvInputs {
                t0_s,
                inputs: inputs.clone(),
            });
        }
        command
    }

    /// The boat's report moved on by its age.
    fn boat_knowledge(
        &self,
        core: &DroneCore,
        now_s: f64,
        report: &mut UavReport,
    ) -> Option<BoatKnowledge> {
        let ts = core.p.ts;
        let b = core.boat_state?;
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
                Some(lag) if i > 0 => self.boat_input_at(core, t, lag).unwrap_or(b.applied),
                _ => b.applied,
            };
            x = core.p.models.usv.step(x, u[0]);
            y = core.p.models.usv.step(y, u[1]);
        }
        Some(BoatKnowledge::State(PlanarState::from_axes(x, y)))
    }

    fn boat_sent_s(&self, core: &DroneCore) -> Option<f64> {
        core.boat_state.map(|b: BoatReport| b.t_s)
    }

    fn warm_up_knowledge(&self, boat: PlanarState, _horizon: usize) -> BoatKnowledge {
        BoatKnowledge::State(boat)
    }
}
