//! The boat daemon beside a vessel that does not cooperate (`usv.cooperative = false`): it
//! commands nothing. It takes the vessel's reports ([`super::UsvController::observe_vessel`]),
//! and every step sends the drone the tracker's estimate moved to now
//! ([`crate::vessel::VesselEstimate`]); the drone plans against the course it predicts.

use super::{BoatAlgorithm, BoatCore, UsvMode, UsvReport};
use crate::control::PeerMessage;
use crate::plan::PlanarState;

/// The boat beside a vessel.
#[derive(Debug)]
pub(super) struct Vessel;

impl BoatAlgorithm for Vessel {
    fn command(
        &mut self,
        core: &mut BoatCore,
        now_s: f64,
        _state: &PlanarState,
        report: &mut UsvReport,
    ) -> [f64; 2] {
        report.mode = match core.tracker.estimate(now_s) {
            Some(_) => UsvMode::Observing,
            None => UsvMode::WaitingForVessel,
        };
        [0.0, 0.0]
    }

    fn end_step(
        &mut self,
        core: &mut BoatCore,
        now_s: f64,
        _state: &PlanarState,
        _command: [f64; 2],
        _report: &UsvReport,
    ) {
        if let Some(estimate) = core.tracker.estimate(now_s) {
            core.outbox.retain(|m| !matches!(m, PeerMessage::Vessel(_)));
            core.outbox.push_back(PeerMessage::Vessel(estimate));
        }
    }
}
