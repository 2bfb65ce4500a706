//! Planners: the QPs one vehicle solves per plan, bundled so that a cascading controller
//! can lend them to a worker thread as one [`UavJob`] / [`UsvJob`] and get them back.

use serde::Serialize;
use thiserror::Error;

use super::{ControlError, ControlParams};
use crate::config::Algorithm;
use crate::heave::DeckMotion;
use crate::plan::{PlanarState, PlanarTrajectory, VerticalState, VerticalTrajectory};
use crate::qp::horizontal::{CentralisedHorizontal, TrackingHorizontal};
use crate::qp::vertical::{DeckProfile, VerticalQp, VerticalSolution};
use crate::qp::{QpError, SolveInfo};

/// Which problem of a plan failed.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum PlanError {
    #[error("horizontal problem: {0}")]
    Horizontal(QpError),
    #[error("vertical problem: {0}")]
    Vertical(QpError),
    #[error("the other vehicle's trajectory is empty")]
    NoReference,
}

/// What the drone knows of the boat when it plans.
#[derive(Clone, Debug, PartialEq)]
pub enum BoatKnowledge {
    /// Centralised: the boat's state now (estimated from its last report).
    State(PlanarState),
    /// Distributed: the boat's received plan shifted to now, N+1 states.
    Plan(Vec<PlanarState>),
}

/// The inputs of one drone plan.
#[derive(Clone, Debug, PartialEq)]
pub struct UavPlanInput {
    /// Time [s] the plan is made at.
    pub t0_s: f64,
    /// The drone's horizontal state `horizontal_lead_steps` ahead of `t0_s` (predicted over
    /// the attitude lag): the horizontal plan starts there, and so does `boat`.
    pub planar: PlanarState,
    pub horizontal_lead_steps: usize,
    /// The vertical state `vertical_lead_steps` ahead of `t0_s` (predicted over the climb
    /// delay): the vertical plan starts there, and pairs its stage i with the horizontal
    /// plan's stage i + vertical lead − horizontal lead (the first when that is negative).
    pub vertical: VerticalState,
    pub vertical_lead_steps: usize,
    pub boat: BoatKnowledge,
    /// The boat's newest deck-motion estimate (`None`: a flat deck at nominal height).
    pub deck: Option<DeckMotion>,
    /// How much farther [m] than planned the boat may be at each horizontal stage (a
    /// vessel's prediction spread; empty: none): added to the distances the descent is
    /// planned on.
    pub boat_margin_m: Vec<f64>,
}

/// The deck predicted at the vertical stages i = 0…N, stage 0 at `t_s`, `ts` apart.
pub fn deck_profile(deck: Option<&DeckMotion>, t_s: f64, ts: f64, n: usize) -> Option<DeckProfile> {
    let deck = deck?;
    Some(DeckProfile {
        points: (0..=n).map(|i| deck.predict(t_s + i as f64 * ts)).collect(),
        crest_m: deck.crest_m(),
    })
}

impl UavPlan {
    /// Time [s] of the horizontal plan's first state (what the boat is told).
    pub fn horizontal_t0_s(&self, ts: f64) -> f64 {
        self.t0_s + self.horizontal_lead_steps as f64 * ts
    }
}

/// A solved drone plan.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct UavPlan {
    /// When the plan was made. Input i of either plan is sent at t0 + i·Ts; the horizontal
    /// states start `horizontal_lead_steps` later, the vertical ones the climb delay later.
    pub t0_s: f64,
    pub horizontal_lead_steps: usize,
    pub horizontal: PlanarTrajectory,
    pub vertical: VerticalTrajectory,
    /// The boat's predicted states used for d and b (its planned trajectory when centralised).
    pub boat: Vec<PlanarState>,
    /// Centralised: the boat's planned inputs.
    pub boat_inputs: Option<Vec<[f64; 2]>>,
    /// Predicted horizontal distances d_i, i = 0…N.
    pub distances: Vec<f64>,
    pub stages_in_zone: usize,
    pub horizontal_info: SolveInfo,
    pub vertical_info: SolveInfo,
}

#[derive(Debug)]
enum UavHorizontal {
    Centralised(CentralisedHorizontal),
    Tracking(TrackingHorizontal),
}

/// A solved horizontal drone problem (see [`UavPlanner::plan_horizontal`]).
#[derive(Clone, Debug, PartialEq)]
pub struct HorizontalPlan {
    pub trajectory: PlanarTrajectory,
    pub boat: Vec<PlanarState>,
    pub boat_inputs: Option<Vec<[f64; 2]>>,
    pub info: SolveInfo,
}

/// The drone's problems as its controller solves them: [`UavPlanner`], or a wrapper around
/// it that the caller builds (`UavController::with_planner`; the SITL's solver faults).
pub trait DronePlanning: std::fmt::Debug + Send {
    /// Solves the horizontal problem, then the vertical one on its predicted distances.
    fn plan(&mut self, input: &UavPlanInput) -> Result<UavPlan, PlanError>;

    /// An outer solve run off the control loop ([`UavJob::run`]): as [`Self::plan`].
    fn plan_job(&mut self, input: &UavPlanInput) -> Result<UavPlan, PlanError> {
        self.plan(input)
    }

    /// Solves the horizontal problem from `planar` against what is known of the boat.
    fn plan_horizontal(
        &mut self,
        planar: &PlanarState,
        boat: &BoatKnowledge,
    ) -> Result<HorizontalPlan, PlanError>;

    /// Solves the vertical problem from `vertical` on the distance profile `distances`.
    fn plan_vertical(
        &mut self,
        vertical: VerticalState,
        distances: &[f64],
        deck: Option<DeckProfile>,
    ) -> Result<VerticalSolution, PlanError>;

    /// Centralised: holds the boat's first planned input at `pin` (`None`: free).
    fn pin_boat_input(&mut self, pin: Option<[f64; 2]>);
}

impl DronePlanning for UavPlanner {
    fn plan(&mut self, input: &UavPlanInput) -> Result<UavPlan, PlanError> {
        UavPlanner::plan(self, input)
    }

    fn plan_horizontal(
        &mut self,
        planar: &PlanarState,
        boat: &BoatKnowledge,
    ) -> Result<HorizontalPlan, PlanError> {
        UavPlanner::plan_horizontal(self, planar, boat)
    }

    fn plan_vertical(
        &mut self,
        vertical: VerticalState,
        distances: &[f64],
        deck: Option<DeckProfile>,
    ) -> Result<VerticalSolution, PlanError> {
        UavPlanner::plan_vertical(self, vertical, distances, deck)
    }

    fn pin_boat_input(&mut self, pin: Option<[f64; 2]>) {
        UavPlanner::pin_boat_input(self, pin)
    }
}

/// The drone's problems: horizontal (4.3 or 4.7, per axis) and vertical (4.6).
#[derive(Debug)]
pub struct UavPlanner {
    horizontal: UavHorizontal,
    vertical: VerticalQp,
    ts: f64,
}

impl UavPlanner {
    pub fn new(p: &ControlParams) -> Result<Self, ControlError> {
        let setup = |problem| move |source| ControlError::Setup { problem, source };
        // A vessel that does not cooperate has no inputs to plan: the drone's own problem
        // against its predicted course, whatever the algorithm.
        let horizontal = match p.algorithm {
            Algorithm::Centralised if p.cooperative => UavHorizontal::Centralised(
                CentralisedHorizontal::new(
                    p.horizon,
                    &p.uav,
                    &p.usv,
                    &p.centralised_weights,
                    p.constraints,
                    p.solver,
                )
                .map_err(setup("centralised horizontal"))?,
            ),
            Algorithm::Centralised | Algorithm::Distributed | Algorithm::Cascading => {
                UavHorizontal::Tracking(
                    TrackingHorizontal::new(
                        p.horizon,
                        &p.uav,
                        &p.uav_weights,
                        p.constraints,
                        p.solver,
                    )
                    .map_err(setup("drone horizontal"))?,
                )
            }
        };
        let vertical = VerticalQp::new(
            p.horizon,
            &p.models.uav_v,
            &p.geometry,
            p.wmax,
            &p.vertical_weights,
            p.constraints,
            p.solver,
        )
        .map_err(setup("vertical"))?;
        Ok(Self {
            horizontal,
            vertical,
            ts: p.ts,
        })
    }

    /// Solves the horizontal problem from `planar` against what is known of the boat: the
    /// drone's trajectory, the boat's trajectory it was planned against (its planned one when
    /// centralised) and, centralised, the boat's planned inputs.
    pub fn plan_horizontal(
        &mut self,
        planar: &PlanarState,
        boat: &BoatKnowledge,
    ) -> Result<HorizontalPlan, PlanError> {
        let (trajectory, boat, boat_inputs, info) = match (&mut self.horizontal, boat) {
            (UavHorizontal::Centralised(h), BoatKnowledge::State(b)) => {
                let (drone, boat, info) = h.solve(planar, b).map_err(PlanError::Horizontal)?;
                (drone, boat.states, Some(boat.inputs), info)
            }
            (UavHorizontal::Tracking(h), BoatKnowledge::Plan(reference)) => {
                if reference.is_empty() {
                    return Err(PlanError::NoReference);
                }
                let (drone, info) = h.solve(planar, reference).map_err(PlanError::Horizontal)?;
                (drone, reference.clone(), None, info)
            }
            // A centralised planner given a plan (or the reverse) plans against the boat's
            // first state / a constant trajectory rather than failing.
            (UavHorizontal::Centralised(h), BoatKnowledge::Plan(reference)) => {
                let b = reference.first().ok_or(PlanError::NoReference)?;
                let (drone, boat, info) = h.solve(planar, b).map_err(PlanError::Horizontal)?;
                (drone, boat.states, Some(boat.inputs), info)
            }
            (UavHorizontal::Tracking(h), BoatKnowledge::State(b)) => {
                let reference = vec![*b; h.horizon() + 1];
                let (drone, info) = h.solve(planar, &reference).map_err(PlanError::Horizontal)?;
                (drone, reference, None, info)
            }
        };
        Ok(HorizontalPlan {
            trajectory,
            boat,
            boat_inputs,
            info,
        })
    }

    /// Centralised: holds the boat's first planned input at `pin`, the input the boat is known
    /// to apply then (`None`: free; other algorithms ignore it).
    pub fn pin_boat_input(&mut self, pin: Option<[f64; 2]>) {
        if let UavHorizontal::Centralised(h) = &mut self.horizontal {
            h.pin_usv_input(pin);
        }
    }

    /// Solves the vertical problem from `vertical` on the distance profile `distances`
    /// (N+1 values, stage i at the vertical state's time + i steps).
    pub fn plan_vertical(
        &mut self,
        vertical: VerticalState,
        distances: &[f64],
        deck: Option<DeckProfile>,
    ) -> Result<VerticalSolution, PlanError> {
        self.vertical.set_deck(deck);
        self.vertical
            .solve(vertical, distances)
            .map_err(PlanError::Vertical)
    }

    /// Solves the horizontal problem, then the vertical one on its predicted distances.
    pub fn plan(&mut self, input: &UavPlanInput) -> Result<UavPlan, PlanError> {
        let HorizontalPlan {
            trajectory: horizontal,
            boat,
            boat_inputs,
            info: horizontal_info,
        } = self.plan_horizontal(&input.planar, &input.boat)?;
        let distances: Vec<f64> = horizontal
            .states
            .iter()
            .zip(&boat)
            .enumerate()
            .map(|(i, (d, b))| d.distance(b) + input.boat_margin_m.get(i).copied().unwrap_or(0.0))
            .collect();
        let lead = input.vertical_lead_steps as isize - input.horizontal_lead_steps as isize;
        let shifted;
        let vertical_distances = if lead == 0 {
            &distances
        } else {
            let last = distances.len().saturating_sub(1) as isize;
            shifted = (0..distances.len())
                .map(|i| distances[(i as isize + lead).clamp(0, last) as usize])
                .collect::<Vec<f64>>();
            &shifted
        };
        let n = self.vertical.horizon();
        let t_vertical = input.t0_s + input.vertical_lead_steps as f64 * self.ts;
        self.vertical
            .set_deck(deck_profile(input.deck.as_ref(), t_vertical, self.ts, n));
        let v = self
            .vertical
            .solve(input.vertical, vertical_distances)
            .map_err(PlanError::Vertical)?;
        Ok(UavPlan {
            t0_s: input.t0_s,
            horizontal_lead_steps: input.horizontal_lead_steps,
            horizontal,
            vertical: v.trajectory,
            boat,
            boat_inputs,
            distances,
            stages_in_zone: v.stages_in_zone,
            horizontal_info,
            vertical_info: v.info,
        })
    }
}

/// The boat's problem 4.8, per axis.
#[derive(Debug)]
pub struct UsvPlanner {
    horizontal: TrackingHorizontal,
}

/// A solved boat plan.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct UsvPlan {
    pub t0_s: f64,
    pub horizontal: PlanarTrajectory,
    pub info: SolveInfo,
}

impl UsvPlanner {
    pub fn new(p: &ControlParams) -> Result<Self, ControlError> {
        Ok(Self {
            horizontal: TrackingHorizontal::new(
                p.horizon,
                &p.usv,
                &p.usv_weights,
                p.constraints,
                p.solver,
            )
            .map_err(|source| ControlError::Setup {
                problem: "boat horizontal",
                source,
            })?,
        })
    }

    /// Plans from `own` at `t0_s` toward the drone's shifted plan `reference` (N+1 states).
    pub fn plan(
        &mut self,
        t0_s: f64,
        own: &PlanarState,
        reference: &[PlanarState],
    ) -> Result<UsvPlan, PlanError> {
        if reference.is_empty() {
            return Err(PlanError::NoReference);
        }
        let (horizontal, info) = self
            .horizontal
            .solve(own, reference)
            .map_err(PlanError::Horizontal)?;
        Ok(UsvPlan {
            t0_s,
            horizontal,
            info,
        })
    }
}

/// An outer drone solve to run off the control loop (cascading). Owns the planner while out.
#[derive(Debug)]
#[must_use = "a job holds the planner; run it and hand the result back"]
pub struct UavJob {
    planner: Box<dyn DronePlanning>,
    pub input: UavPlanInput,
    /// The controller has no plan yet and hovers until this one is back: run it now.
    pub blocking: bool,
}

/// A finished drone job: the planner comes back with the result.
#[derive(Debug)]
pub struct UavJobDone {
    pub(crate) planner: Box<dyn DronePlanning>,
    pub result: Result<UavPlan, PlanError>,
}

impl UavJob {
    pub(crate) fn new(
        planner: Box<dyn DronePlanning>,
        input: UavPlanInput,
        blocking: bool,
    ) -> Self {
        Self {
            planner,
            input,
            blocking,
        }
    }

    /// Solves; pure computation, safe to run on any thread.
    pub fn run(mut self) -> UavJobDone {
        let result = self.planner.plan_job(&self.input);
        UavJobDone {
            planner: self.planner,
            result,
        }
    }
}

/// An outer boat solve to run off the control loop (cascading).
#[derive(Debug)]
#[must_use = "a job holds the planner; run it and hand the result back"]
pub struct UsvJob {
    planner: Box<UsvPlanner>,
    pub t0_s: f64,
    pub own: PlanarState,
    pub reference: Vec<PlanarState>,
    pub blocking: bool,
}

/// A finished boat job.
#[derive(Debug)]
pub struct UsvJobDone {
    pub(crate) planner: Box<UsvPlanner>,
    pub result: Result<UsvPlan, PlanError>,
}

impl UsvJob {
    pub(crate) fn new(
        planner: Box<UsvPlanner>,
        t0_s: f64,
        own: PlanarState,
        reference: Vec<PlanarState>,
        blocking: bool,
    ) -> Self {
        Self {
            planner,
            t0_s,
            own,
            reference,
            blocking,
        }
    }

    pub fn run(mut self) -> UsvJobDone {
        let result = self.planner.plan(self.t0_s, &self.own, &self.reference);
        UsvJobDone {
            planner: self.planner,
            result,
        }
    }
}

/// A solve a mission hands its driver to run off the control path: pure computation, sent
/// to another thread and its result handed back ([`crate::mission::Mission::handle_job_result`]).
pub trait OuterSolve: Send + 'static {
    type Done: Send + 'static;
    fn run(self) -> Self::Done;
}

impl OuterSolve for UavJob {
    type Done = UavJobDone;
    fn run(self) -> UavJobDone {
        UavJob::run(self)
    }
}

impl OuterSolve for UsvJob {
    type Done = UsvJobDone;
    fn run(self) -> UsvJobDone {
        UsvJob::run(self)
    }
}

// Jobs cross threads: make that a compile-time fact.
const _: () = {
    const fn assert_send<T: Send>() {}
    assert_send::<UavJob>();
    assert_send::<UavJobDone>();
    assert_send::<UsvJob>();
    assert_send::<UsvJobDone>();
};
