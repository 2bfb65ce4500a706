//! Faults the SITL injects into the daemons themselves, through wrappers around their
//! production types that only the SITL builds: a drone planner whose solves fail in a
//! window ([`FaultyPlanner`], scenario `faults.solver_failure_s`, `solver_timeout_s`). The
//! daemons carry no test hooks; what is under test is their fallback.

use rendezvous_core::control::planner::{
    BoatKnowledge, DronePlanning, HorizontalPlan, PlanError, UavPlan, UavPlanInput,
};
use rendezvous_core::plan::{PlanarState, VerticalState};
use rendezvous_core::qp::vertical::{DeckProfile, VerticalSolution};
use rendezvous_core::qp::{QpError, SolveStatus};

use crate::scenario::Scenario;

/// How a solve fails.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SolverFault {
    /// The solver stops at its iteration limit, as a solver bug or a corrupt problem would.
    Failure,
    /// The solver runs out of its time, as on an overloaded computer.
    Timeout,
}

impl SolverFault {
    /// The error a solve returns with this fault.
    pub fn error(self) -> PlanError {
        let status = match self {
            Self::Failure => SolveStatus::MaxIterations,
            Self::Timeout => SolveStatus::MaxTime,
        };
        PlanError::Horizontal(QpError::Failed {
            status,
            iterations: 0,
        })
    }
}

/// The solver faults of a scenario: windows [from, to) [s since the daemon started].
pub fn solver_faults(scenario: &Scenario) -> Vec<([f64; 2], SolverFault)> {
    [
        (scenario.faults.solver_failure_s, SolverFault::Failure),
        (scenario.faults.solver_timeout_s, SolverFault::Timeout),
    ]
    .into_iter()
    .filter_map(|(w, f)| w.map(|w| (w, f)))
    .collect()
}

/// The drone's planner, failing every solve in its windows: an inline solve fails without
/// running, an outer solve off the loop (cascading) runs and then fails. The time is the
/// runtime's since `start` (the daemon's start), on whatever clock the flight runs.
#[derive(Debug)]
pub struct FaultyPlanner {
    inner: Box<dyn DronePlanning>,
    windows: Vec<([f64; 2], SolverFault)>,
    start: tokio::time::Instant,
}

impl FaultyPlanner {
    pub fn new(inner: Box<dyn DronePlanning>, windows: Vec<([f64; 2], SolverFault)>) -> Self {
        Self {
            inner,
            windows,
            start: tokio::time::Instant::now(),
        }
    }

    /// The fault in force now, if any.
    fn fault(&self) -> Option<SolverFault> {
        let t = self.start.elapsed().as_secs_f64();
        self.windows
            .iter()
            .find(|([a, b], _)| t >= *a && t < *b)
            .map(|(_, f)| *f)
    }
}

impl DronePlanning for FaultyPlanner {
    fn plan(&mut self, input: &UavPlanInput) -> Result<UavPlan, PlanError> {
        match self.fault() {
            Some(f) => Err(f.error()),
            None => self.inner.plan(input),
        }
    }

    fn plan_job(&mut self, input: &UavPlanInput) -> Result<UavPlan, PlanError> {
        let result = self.inner.plan_job(input);
        match self.fault() {
            Some(f) => Err(f.error()),
            None => result,
        }
    }

    fn plan_horizontal(
        &mut self,
        planar: &PlanarState,
        boat: &BoatKnowledge,
    ) -> Result<HorizontalPlan, PlanError> {
        match self.fault() {
            Some(f) => Err(f.error()),
            None => self.inner.plan_horizontal(planar, boat),
        }
    }

    fn plan_vertical(
        &mut self,
        vertical: VerticalState,
        distances: &[f64],
        deck: Option<DeckProfile>,
    ) -> Result<VerticalSolution, PlanError> {
        match self.fault() {
            Some(f) => Err(f.error()),
            None => self.inner.plan_vertical(vertical, distances, deck),
        }
    }

    fn pin_boat_input(&mut self, pin: Option<[f64; 2]>) {
        self.inner.pin_boat_input(pin);
    }
}
