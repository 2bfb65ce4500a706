//! The boat's controller: its side of Algorithms 1 (centralised), 3 (distributed, with the
//! thesis's every-step exchange or the token exchange) and 5 (cascading), one type each
//! behind [`BoatAlgorithm`] over a shared [`BoatCore`].
//!
//! Centralised, the boat applies the input plan it received, indexed by the plan's age, so a
//! late or lost message still finds the right input; past the plan's end it keeps the last
//! input for `boat_input_hold_s`, then coasts (zero input). Distributed and cascading, it
//! solves its own problem 4.8 against the drone's shifted plan; before any drone plan it
//! keeps still and broadcasts its state as a one-point plan, so the drone can start. Beside
//! a vessel that does not cooperate (`usv.cooperative = false`), every algorithm's boat is
//! [`vessel`]'s: it commands nothing and sends the vessel's estimated motion.

mod cascading;
mod centralised;
mod core;
mod distributed;
mod vessel;

use std::collections::VecDeque;

use serde::Serialize;

use self::cascading::Cascading;
use self::centralised::Centralised;
pub(crate) use self::core::BoatCore;
use self::distributed::{Distributed, TokenExchange};
use self::vessel::Vessel;
use super::exchange::PlanBook;
use super::planner::{UsvJob, UsvJobDone, UsvPlanner};
use super::{ControlError, ControlParams, PeerMessage};
use crate::config::{Algorithm, Exchange};
use crate::plan::PlanarState;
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
    /// A vessel that does not cooperate: commanding nothing, its motion estimated and sent.
    Observing,
    /// A vessel that does not cooperate, with too few fresh reports for an estimate.
    WaitingForVessel,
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
            Self::Observing => "observing",
            Self::WaitingForVessel => "waiting_for_vessel",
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

/// What one landing algorithm does on the boat, over the state every algorithm shares.
pub(crate) trait BoatAlgorithm: std::fmt::Debug + Send {
    /// This step's acceleration command [m/s², ENU], before it is made safe.
    fn command(
        &mut self,
        core: &mut BoatCore,
        now_s: f64,
        state: &PlanarState,
        report: &mut UsvReport,
    ) -> [f64; 2];

    /// At the start of a step, before anything is decided.
    fn begin_step(&mut self, _core: &mut BoatCore, _now_s: f64) {}

    /// At the end of a step, with the command applied.
    fn end_step(
        &mut self,
        _core: &mut BoatCore,
        _now_s: f64,
        _state: &PlanarState,
        _command: [f64; 2],
        _report: &UsvReport,
    ) {
    }

    /// Whether the committed plan goes to the drone every step, with its promise.
    fn republishes(&self) -> bool {
        false
    }

    /// When the plan waiting to take over starts (cascading).
    fn pending_t0_s(&self) -> Option<f64> {
        None
    }

    /// An outer solve to run off the loop (cascading).
    fn poll_job(&mut self) -> Option<UsvJob> {
        None
    }

    /// A finished outer solve (cascading); the planner comes back with it.
    fn handle_job_result(&mut self, core: &mut BoatCore, done: UsvJobDone) {
        core.planner = Some(done.planner);
    }
}

/// The boat side of the chosen algorithm.
#[derive(Debug)]
pub struct UsvController {
    core: BoatCore,
    algorithm: Box<dyn BoatAlgorithm>,
}

impl UsvController {
    pub fn new(params: ControlParams) -> Result<Self, ControlError> {
        let (planner, algorithm): (_, Box<dyn BoatAlgorithm>) =
            match (params.algorithm, params.exchange) {
                _ if !params.cooperative => (None, Box::new(Vessel)),
                (Algorithm::Centralised, _) => (None, Box::new(Centralised)),
                (Algorithm::Distributed, Exchange::EveryStep) => (
                    Some(Box::new(UsvPlanner::new(&params)?)),
                    Box::new(Distributed),
                ),
                (Algorithm::Distributed, Exchange::Token) => (
                    Some(Box::new(UsvPlanner::new(&params)?)),
                    Box::new(TokenExchange),
                ),
                (Algorithm::Cascading, _) => (
                    Some(Box::new(UsvPlanner::new(&params)?)),
                    Box::new(Cascading::default()),
                ),
            };
        Ok(Self {
            core: BoatCore {
                p: params,
                planner,
                plan: None,
                inputs: None,
                drone_plan: None,
                k: 0,
                outbox: VecDeque::new(),
                heave: crate::heave::HeaveEstimator::new(),
                failures: 0,
                book: PlanBook {
                    hand_over_after_c: true,
                    ..PlanBook::new()
                },
                tracker: crate::vessel::VesselTracker::new(),
            },
            algorithm,
        })
    }

    /// Solves one representative problem and forgets it (see `UavController::warm_up`).
    pub fn warm_up(&mut self) {
        if let Some(planner) = self.core.planner.as_mut() {
            let reference = vec![PlanarState::default(); self.core.p.horizon + 1];
            let _ = planner.plan(0.0, &PlanarState::new(10.0, 5.0, 0.0, 0.0), &reference);
        }
    }

    /// The parameters it was built with.
    pub fn params(&self) -> &ControlParams {
        &self.core.p
    }

    pub fn failures(&self) -> u64 {
        self.core.failures
    }

    /// Takes a message from the drone; older data than what is held is ignored.
    pub fn handle_peer(&mut self, msg: PeerMessage) {
        self.core.handle_peer(msg);
    }

    /// The drone's link session was replaced: its daemon restarted, so its input and plan
    /// were another process's. They are dropped; the boat goes on as before any drone data
    /// (its own course) until the new session's arrive.
    pub fn handle_peer_restart(&mut self) {
        self.core.handle_peer_restart();
    }

    /// One sample of the deck's height above nominal [m] and its rate [m/s] at `t_s`, from
    /// the boat's own telemetry. Once the heave estimator has converged, its estimate goes
    /// out with this step's messages.
    pub fn observe_deck(&mut self, t_s: f64, z_m: f64, vz_mps: f64) {
        self.core.observe_deck(t_s, z_m, vz_mps);
    }

    /// One report of a vessel that does not cooperate: its position and velocity in the
    /// shared frame. Whether the tracker took it (false when the boat cooperates, or the
    /// report is not finite or not newer than the last).
    pub fn observe_vessel(&mut self, report: crate::vessel::VesselReport) -> bool {
        !self.core.p.cooperative && self.core.tracker.observe(report)
    }

    /// The vessel's estimated motion at `t_s` (`None`: the boat cooperates, or too few
    /// fresh reports).
    pub fn vessel_estimate(&self, t_s: f64) -> Option<crate::vessel::VesselEstimate> {
        (!self.core.p.cooperative)
            .then(|| self.core.tracker.estimate(t_s))
            .flatten()
    }

    /// The heave estimator's newest estimate, if it has converged.
    pub fn deck_estimate(&self) -> Option<crate::heave::DeckMotion> {
        self.core.heave.estimate()
    }

    pub fn poll_transmit(&mut self) -> Option<PeerMessage> {
        self.core.outbox.pop_front()
    }

    pub fn poll_job(&mut self) -> Option<UsvJob> {
        self.algorithm.poll_job()
    }

    /// Takes back a finished outer solve (cascading): the first plan is followed at once, a
    /// later one from its `t0_s` (where the plan it replaces hands over).
    pub fn handle_job_result(&mut self, done: UsvJobDone) {
        self.algorithm.handle_job_result(&mut self.core, done);
    }

    /// One control period at `now_s` with the boat's measured state.
    pub fn step(&mut self, now_s: f64, state: &PlanarState) -> UsvStep {
        let core = &mut self.core;
        let k = core.k;
        core.k += 1;
        let mut report = UsvReport {
            k,
            mode: UsvMode::Idle,
            peer_age_steps: None,
            info: None,
            failure: None,
        };
        let age_s = core
            .drone_plan
            .as_ref()
            .map(|d| (now_s - d.sent_s).max(0.0));
        core.book.on_step(age_s);
        self.algorithm.begin_step(&mut self.core, now_s);
        let command = self
            .algorithm
            .command(&mut self.core, now_s, state, &mut report);
        if self.algorithm.republishes() {
            let pending = self.algorithm.pending_t0_s();
            self.core.publish(now_s, pending);
        }
        let command = self.core.sanitise(command);
        self.algorithm
            .end_step(&mut self.core, now_s, state, command, &report);
        UsvStep { command, report }
    }
}
