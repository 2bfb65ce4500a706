//! Algorithm 1 on the boat: it applies the drone's input plan, indexed by the plan's age, so
//! a late or lost message still finds the right input; past the plan's end it keeps the last
//! input for `boat_input_hold_s`, then coasts. Each step it reports its state, the input it
//! applied and which plan it took it from.

use super::{BoatAlgorithm, BoatCore, UsvMode, UsvReport};
use crate::control::PeerMessage;
use crate::plan::{PlanarState, age_steps};

/// The centralised boat.
#[derive(Debug)]
pub(super) struct Centralised;

impl BoatAlgorithm for Centralised {
    fn command(
        &mut self,
        core: &mut BoatCore,
        now_s: f64,
        _state: &PlanarState,
        report: &mut UsvReport,
    ) -> [f64; 2] {
        let Some((t0, inputs)) = &core.inputs else {
            report.mode = UsvMode::WaitingForPeer;
            return [0.0, 0.0];
        };
        let j = age_steps(*t0, now_s, core.p.ts);
        report.peer_age_steps = Some(j);
        if let Some(u) = inputs.get(j) {
            report.mode = UsvMode::Following;
            return *u;
        }
        let past_end_s = (j + 1 - inputs.len()) as f64 * core.p.ts;
        if past_end_s <= core.p.boat_input_hold_s {
            report.mode = UsvMode::Holding;
            // Invariant: `inputs` is non-empty (checked on receipt).
            inputs.last().copied().unwrap_or([0.0, 0.0])
        } else {
            report.mode = UsvMode::Idle;
            [0.0, 0.0]
        }
    }

    /// The boat's report for the drone.
    fn end_step(
        &mut self,
        core: &mut BoatCore,
        now_s: f64,
        state: &PlanarState,
        command: [f64; 2],
        report: &UsvReport,
    ) {
        let following_t0_s = match report.mode {
            UsvMode::Following | UsvMode::Holding => core.inputs.as_ref().map(|(t0, _)| *t0),
            _ => None,
        };
        core.outbox.push_back(PeerMessage::UsvState {
            t_s: now_s,
            state: *state,
            applied: command,
            following_t0_s,
        });
    }
}
