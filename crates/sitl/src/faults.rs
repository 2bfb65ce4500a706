//! Faults the SITL injects into the daemons themselves, through wrappers around their
//! production types that only the SITL builds: a drone planner whose solves fail in a
//! window ([`FaultyPlanner`], scenario `faults.solver_failure_s`, `solver_timeout_s`), and a
//! boat mission whose control restarts ([`Restarting`], `faults.boat_restart_at_s`). The
//! daemons carry no test hooks; what is under test is their fallback.

use rendezvous_core::control::boat::UsvController;
use rendezvous_core::control::planner::{
    BoatKnowledge, DronePlanning, HorizontalPlan, PlanError, UavPlan, UavPlanInput,
};
use rendezvous_core::link::PeerSession;
use rendezvous_core::link::wire::WireError;
use rendezvous_core::mission::Mission;
use rendezvous_core::mission::boat::{BoatAction, BoatMission, BoatReport};
use rendezvous_core::mission::exit::ExitCause;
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
    /// The first solve in the window blocks its thread until the window ends, then solves:
    /// the control loop stalls.
    Hang,
}

impl SolverFault {
    /// The error a solve returns with this fault.
    pub fn error(self) -> PlanError {
        let status = match self {
            Self::Failure => SolveStatus::MaxIterations,
            Self::Timeout | Self::Hang => SolveStatus::MaxTime,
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
        (scenario.faults.solver_hang_s, SolverFault::Hang),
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
    /// A hang has been served (once per flight).
    hung: bool,
}

impl FaultyPlanner {
    pub fn new(inner: Box<dyn DronePlanning>, windows: Vec<([f64; 2], SolverFault)>) -> Self {
        Self {
            inner,
            windows,
            start: tokio::time::Instant::now(),
            hung: false,
        }
    }

    /// The fault in force now, if any; a hang is served here (the thread blocks until its
    /// window ends) and then the solve goes ahead.
    fn fault(&mut self) -> Option<SolverFault> {
        let t = self.start.elapsed().as_secs_f64();
        let (window, fault) = self
            .windows
            .iter()
            .find(|([a, b], _)| t >= *a && t < *b)
            .copied()?;
        if fault != SolverFault::Hang {
            return Some(fault);
        }
        if !self.hung {
            self.hung = true;
            tracing::warn!(seconds = window[1] - t, "fault: the solve hangs");
            std::thread::sleep(std::time::Duration::from_secs_f64(window[1] - t));
        }
        None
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

/// What a restart of the boat's control builds afresh: a controller and a link session.
pub type Fresh =
    Box<dyn FnMut() -> Result<(UsvController, PeerSession), rendezvous_daemon::DaemonError> + Send>;

/// The boat mission, whose controller and link start afresh at `at_s` as after a crash and
/// restart of the boat's control (the hull keeps its state, the drone sees a new session).
/// Before an exit only; otherwise it is the mission it wraps.
pub struct Restarting {
    inner: BoatMission,
    at_s: f64,
    restarted: bool,
    fresh: Fresh,
}

impl Restarting {
    pub fn new(inner: BoatMission, at_s: f64, fresh: Fresh) -> Self {
        Self {
            inner,
            at_s,
            restarted: false,
            fresh,
        }
    }

    fn restart_due(&self) -> bool {
        !self.restarted && !self.inner.exiting()
    }
}

impl Mission for Restarting {
    type Job = <BoatMission as Mission>::Job;
    type Record = <BoatMission as Mission>::Record;
    type Report = BoatReport;

    fn poll_action(&mut self) -> Option<BoatAction> {
        self.inner.poll_action()
    }

    fn poll_timeout(&self) -> Option<f64> {
        let inner = self.inner.poll_timeout();
        match (self.restart_due(), inner) {
            (true, Some(t)) => Some(t.min(self.at_s)),
            (_, inner) => inner,
        }
    }

    /// The restart goes before the mission's own timers due at the same instant.
    fn handle_timeout(&mut self, now_s: f64) {
        if !self.restart_due() || now_s < self.at_s {
            return self.inner.handle_timeout(now_s);
        }
        self.restarted = true;
        tracing::warn!("fault: the boat's link and controller restart");
        match (self.fresh)() {
            Ok((usv, link)) => self.inner.restart_control(usv, link),
            Err(e) => {
                tracing::error!(error = %e, "the boat's control could not restart");
                self.inner.handle_exit(now_s, ExitCause::Failure);
            }
        }
    }

    fn handle_mavlink(
        &mut self,
        now_s: f64,
        system_id: u32,
        component_id: u8,
        message: &mavlink::dialects::ardupilotmega::MavMessage,
    ) {
        self.inner
            .handle_mavlink(now_s, system_id, component_id, message);
    }

    fn handle_mavlink_error(&mut self) {
        self.inner.handle_mavlink_error();
    }

    fn handle_link_closed(&mut self, now_s: f64, reopened: bool) {
        self.inner.handle_link_closed(now_s, reopened);
    }

    fn handle_datagram(&mut self, now_s: f64, bytes: &[u8]) -> Result<(), WireError> {
        self.inner.handle_datagram(now_s, bytes)
    }

    fn handle_job_result(
        &mut self,
        done: <Self::Job as rendezvous_core::control::planner::OuterSolve>::Done,
    ) {
        self.inner.handle_job_result(done);
    }

    fn handle_exit(&mut self, now_s: f64, cause: ExitCause) {
        self.inner.handle_exit(now_s, cause);
    }

    fn exiting(&self) -> bool {
        self.inner.exiting()
    }

    fn into_report(self) -> BoatReport {
        self.inner.into_report()
    }
}

/// The boat daemon, its control restarting at `restart_at_s` if given.
pub async fn run_boat(
    opts: rendezvous_daemon::boat::BoatOptions,
    socket: tokio::net::UdpSocket,
    hull: Option<Box<dyn rendezvous_daemon::boat::SimulatedHull>>,
    restart_at_s: Option<f64>,
    shutdown: tokio_util::sync::CancellationToken,
) -> Result<BoatReport, rendezvous_daemon::DaemonError> {
    use rendezvous_daemon::boat;
    let Some(at_s) = restart_at_s else {
        return boat::run(opts, socket, hull, shutdown).await;
    };
    let fresh_opts = opts.clone();
    let fresh: Fresh =
        Box::new(move || Ok((boat::controller(&fresh_opts)?, boat::link(&fresh_opts)?)));
    boat::run_wrapped(opts, socket, hull, shutdown, |mission| {
        Restarting::new(mission, at_s, fresh)
    })
    .await
}
