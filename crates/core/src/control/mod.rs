//! The landing algorithms of SPEC §6 as steppable, clock-free state machines.
//!
//! Each vehicle's controller ([`uav::UavController`], [`usv::UsvController`]) is its own
//! value with its own inputs and outputs — exactly what runs in two processes on two
//! machines. Call order, every control period Ts:
//!
//! 1. [`handle_peer`](uav::UavController::handle_peer) for each message that arrived,
//! 2. [`handle_job_result`](uav::UavController::handle_job_result) for a finished outer solve
//!    (cascading only),
//! 3. [`step`](uav::UavController::step) with the time and measured state: returns the command,
//! 4. drain [`poll_transmit`](uav::UavController::poll_transmit) (messages for the peer) and
//!    [`poll_job`](uav::UavController::poll_job) (an outer solve to run off the loop).
//!
//! Time is an argument (`now_s`, seconds in the time base the two vehicles share); nothing
//! here reads a clock, spawns a thread or touches a socket.

pub mod planner;
pub mod uav;
pub mod usv;

use nalgebra::RowVector2;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::config::{Algorithm, Config, Exchange, Extrapolation, axis_blocks};
use crate::feedback::{FeedbackError, place_poles};
use crate::model::{AxisModel, Models};
use crate::plan::{PlanarState, PlanarTrajectory, TimedPlan, age_steps, state_at};
use crate::qp::QpSettings;
use crate::qp::horizontal::{AxisVehicle, AxisWeights, PlanarVehicle, StateConstraints};
use crate::qp::vertical::VerticalWeights;
use crate::safety::SafetyGeometry;

/// What crosses the link between the two vehicles (the codec is the runtime's business).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum PeerMessage {
    /// Boat → drone, centralised: the boat's measured state at `t_s`, the input it applied
    /// then, and the `t0_s` of the drone's input plan it took that input from (none yet):
    /// the drone then knows which of its own plans the boat applies until the report.
    UsvState {
        t_s: f64,
        state: PlanarState,
        applied: [f64; 2],
        following_t0_s: Option<f64>,
    },
    /// Drone → boat, centralised: the boat's planned inputs, the first one for time `t0_s`.
    UsvInputs { t0_s: f64, inputs: Vec<[f64; 2]> },
    /// Either way, distributed and cascading: the sender's predicted trajectory.
    Plan(TimedPlan),
    /// Boat → drone, every algorithm: the boat's estimate of its deck motion.
    Deck(crate::heave::DeckMotion),
}

/// Errors building a controller from a configuration.
#[derive(Debug, Error)]
pub enum ControlError {
    /// A QP could not be set up.
    #[error("cannot set up the {problem} problem: {source}")]
    Setup {
        problem: &'static str,
        source: crate::qp::QpError,
    },
    /// The inner feedback gains could not be placed.
    #[error("cannot place the inner feedback poles of the {subsystem}: {source}")]
    Feedback {
        subsystem: &'static str,
        source: FeedbackError,
    },
}

/// Everything the controllers derive from a [`Config`] once.
#[derive(Clone, Debug)]
pub struct ControlParams {
    pub algorithm: Algorithm,
    pub ts: f64,
    pub horizon: usize,
    pub models: Models,
    pub geometry: SafetyGeometry,
    pub uav: PlanarVehicle,
    pub usv: PlanarVehicle,
    /// Vertical command bounds [m/s].
    pub wmin: f64,
    pub wmax: f64,
    pub centralised_weights: [AxisWeights; 2],
    pub uav_weights: [AxisWeights; 2],
    pub usv_weights: [AxisWeights; 2],
    pub vertical_weights: VerticalWeights,
    pub constraints: StateConstraints,
    pub extrapolation: Extrapolation,
    pub solver: QpSettings,
    pub attitude: crate::attitude::AttitudeParams,
    pub cascading: CascadingParams,
    /// Centralised boat: how long [s] to keep the last received input past its plan.
    pub boat_input_hold_s: f64,
    /// Drone: nothing heard from the boat for this long [s] counts as a lost link.
    pub peer_lost_after_s: f64,
    /// Drone: boat data that took longer than this [s] to arrive count as a lost link.
    pub max_link_delay_s: f64,
    /// Distributed: how the two vehicles take turns.
    pub exchange: Exchange,
    /// Distributed, token exchange: the longest frozen prefix [steps].
    pub max_frozen_steps: usize,
    /// Distributed, token exchange: re-plan out of turn this far [m] off the committed plan.
    pub replan_error_m: f64,
    /// Drone: steps before a climb command starts to act (`uav.climb_delay_s`); the
    /// controller plans from its vertical state predicted that far ahead.
    pub climb_delay_steps: usize,
    /// Drone: steps before an acceleration command starts to act (`uav.attitude_delay_s`):
    /// the horizontal plan starts from the state predicted this far ahead.
    pub attitude_delay_steps: usize,
    /// Drone: how fast the boat may be taken to stray from its last known plan [m/s²]
    /// (the descent guard's `½·a·age²`).
    pub boat_stray_accel_mps2: f64,
}

/// Cascading-specific parameters and the placed inner gains.
#[derive(Clone, Debug)]
pub struct CascadingParams {
    pub c: usize,
    pub feedforward: bool,
    pub uav_gains: [RowVector2<f64>; 2],
    pub uav_vertical_gain: RowVector2<f64>,
    pub usv_gains: [RowVector2<f64>; 2],
}

/// Options the driver chooses, not the vehicle's configuration.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DriverOptions {
    /// Give each QP a wall-time limit derived from the step budget. A driver on a simulated
    /// clock turns this off so that results do not depend on the machine's load.
    pub solver_time_limit: bool,
    /// The driver's monotonic clock, lent to the solvers: it times the solves and applies
    /// the limit (none: solves untimed and unlimited).
    pub stopwatch: Option<crate::qp::Stopwatch>,
}

impl ControlParams {
    /// Derives the controller parameters from a validated configuration.
    pub fn new(config: &Config, options: DriverOptions) -> Result<Self, ControlError> {
        let algorithm = config.mpc.algorithm;
        let models = Models::new(config);
        let ts = config.ts();
        let sqrt2 = std::f64::consts::SQRT_2;
        let w = &config.weights;
        let vehicle =
            |models: [&AxisModel; 2], vmax: f64, amax: f64, r: &[[f64; 2]; 2], rd: f64| {
                PlanarVehicle {
                    axes: [0, 1].map(|a| AxisVehicle {
                        model: *models[a],
                        vmax: vmax / sqrt2,
                        amax: amax / sqrt2,
                        r: r[a][a],
                        rd,
                        course_weight: 0.0,
                        course_mps: 0.0,
                    }),
                }
            };
        let uav = vehicle(
            [&models.uav_x, &models.uav_y],
            config.uav.vmax_mps,
            config.uav.amax_mps2,
            &w.rh,
            w.rdh,
        );
        let mut usv = vehicle(
            [&models.usv, &models.usv],
            config.usv.vmax_mps,
            config.usv.amax_mps2,
            &w.rb,
            w.rdb,
        );
        // The boat's own objective, in every algorithm's boat problem.
        for (a, axis) in usv.axes.iter_mut().enumerate() {
            axis.course_weight = config.usv.course_weight;
            axis.course_mps = config.usv.course_mps[a];
        }
        let weights = |q, p| {
            let (qb, pb) = (axis_blocks(q), axis_blocks(p));
            [0, 1].map(|a| AxisWeights { q: qb[a], p: pb[a] })
        };
        let d = &w.distributed;
        // Distributed problems carry their own input weights.
        let mut uav_d = uav;
        let mut usv_d = usv;
        for a in 0..2 {
            uav_d.axes[a].r = d.r_uav[a][a];
            usv_d.axes[a].r = d.r_usv[a][a];
            // Cascading: the boat keeps its course (at rest by default) with at least this
            // weight. A drift of both vehicles together costs neither one's relative cost,
            // and the two long outer plans carried the pair back to the boat's start after
            // they met, a turn at 2 m/s that a hull cannot fly as planned (issue 14).
            if algorithm == Algorithm::Cascading {
                usv_d.axes[a].course_weight = usv_d.axes[a]
                    .course_weight
                    .max(config.cascading.boat_course_weight);
            }
        }
        let horizon = config.horizon();
        let c = config.cascading.c;
        let budget_s = match algorithm {
            Algorithm::Cascading => ts * c as f64,
            _ => ts,
        };
        // The drone solves up to three QPs per step (two axes and the vertical).
        let time_limit_s = if options.solver_time_limit {
            config.mpc.solver_time_fraction * budget_s / 3.0
        } else {
            f64::INFINITY
        };
        let poles = config.cascading.inner_poles;
        let gain = |m: &AxisModel, subsystem: &'static str| {
            place_poles(m, poles).map_err(|source| ControlError::Feedback { subsystem, source })
        };
        let cascading = CascadingParams {
            c,
            feedforward: config.cascading.feedforward,
            uav_gains: [
                gain(&models.uav_x, "drone east axis")?,
                gain(&models.uav_y, "drone north axis")?,
            ],
            uav_vertical_gain: gain(&models.uav_v, "drone vertical axis")?,
            usv_gains: [
                gain(&models.usv, "boat axes")?,
                gain(&models.usv, "boat axes")?,
            ],
        };
        Ok(Self {
            algorithm,
            ts,
            horizon,
            geometry: SafetyGeometry::new(config),
            uav: if algorithm == Algorithm::Centralised {
                uav
            } else {
                uav_d
            },
            usv: if algorithm == Algorithm::Centralised {
                usv
            } else {
                usv_d
            },
            wmin: config.uav.wmin_mps,
            wmax: config.uav.wmax_mps,
            centralised_weights: weights(&w.q, &w.p),
            uav_weights: weights(&d.q_uav, &d.p_uav),
            usv_weights: weights(&d.q_usv, &d.p_usv),
            vertical_weights: VerticalWeights {
                qv: w.qv,
                pv: w.pv,
                rv: w.rv,
                rdv: w.rdv,
            },
            constraints: StateConstraints::Soft(config.mpc.soft_penalty),
            extrapolation: config.mpc.extrapolation,
            solver: QpSettings {
                max_iterations: config.mpc.solver_max_iterations,
                time_limit_s,
                stopwatch: options.stopwatch,
                kind: config.mpc.solver,
                tolerance: None,
                warm_start: config.mpc.warm_start,
            },
            attitude: crate::attitude::AttitudeParams::new(config),
            cascading,
            boat_input_hold_s: config.failsafe.boat_input_hold_s,
            peer_lost_after_s: config.failsafe.peer_lost_after_s,
            max_link_delay_s: match algorithm {
                Algorithm::Cascading => config
                    .failsafe
                    .max_link_delay_s
                    .min(config.cascading.max_link_delay_s),
                _ => config.failsafe.max_link_delay_s,
            },
            exchange: config.distributed.exchange,
            max_frozen_steps: (config.distributed.frozen_prefix_max_s / ts).round() as usize,
            replan_error_m: config.distributed.replan_error_m,
            climb_delay_steps: config.climb_delay_steps(),
            attitude_delay_steps: config.attitude_delay_steps(),
            boat_stray_accel_mps2: config.failsafe.boat_stray_accel_mps2,
            models,
        })
    }
}

/// A braking "hover": decelerate to rest with time constant 1 s, within the input box.
pub(crate) fn brake(state: &PlanarState, vehicle: &PlanarVehicle) -> [f64; 2] {
    const BRAKE_TIME_S: f64 = 1.0;
    let axis = |v: f64, a: usize| {
        let lim = vehicle.axes[a].amax;
        (-v / BRAKE_TIME_S).clamp(-lim, lim)
    };
    [axis(state.vx, 0), axis(state.vy, 1)]
}

/// The inner tracking law of the cascading algorithm, per axis, clamped to the input box:
/// `u = u_ff + K (x_plan − x)`.
pub(crate) fn track(
    feedforward: [f64; 2],
    planned: &PlanarState,
    actual: &PlanarState,
    gains: &[RowVector2<f64>; 2],
    vehicle: &PlanarVehicle,
) -> [f64; 2] {
    let mut u = [0.0; 2];
    for a in 0..2 {
        let [pp, pv] = planned.axis(a);
        let [xp, xv] = actual.axis(a);
        let fb = gains[a][0] * (pp - xp) + gains[a][1] * (pv - xv);
        let lim = vehicle.axes[a].amax;
        u[a] = (feedforward[a] + fb).clamp(-lim, lim);
    }
    u
}

/// Planned state and feedforward input of `trajectory` at step `j` after its start; past
/// the end the state is extrapolated and the feedforward is zero.
pub(crate) fn planned_at(
    trajectory: &PlanarTrajectory,
    j: usize,
    ts: f64,
    extrapolation: Extrapolation,
) -> Option<(PlanarState, [f64; 2])> {
    let state = state_at(&trajectory.states, j, ts, extrapolation)?;
    let ff = trajectory.inputs.get(j).copied().unwrap_or([0.0, 0.0]);
    Some((state, ff))
}

/// The frozen prefix of a re-plan: `x` moved on `steps` steps by `model` per axis with
/// `inputs[from..]` (zero past their end) — the states visited, `x` first (`steps + 1` of
/// them), and the inputs used. The re-plan is solved from its last state and appended with
/// [`splice`].
pub(crate) fn roll_forward(
    x: &PlanarState,
    inputs: &[[f64; 2]],
    from: usize,
    steps: usize,
    models: [&AxisModel; 2],
) -> PlanarTrajectory {
    let mut states = Vec::with_capacity(steps + 1);
    let mut used = Vec::with_capacity(steps);
    let (mut ex, mut ny) = (x.axis(0), x.axis(1));
    states.push(*x);
    for i in 0..steps {
        let u = inputs.get(from + i).copied().unwrap_or([0.0, 0.0]);
        ex = models[0].step(ex, u[0]);
        ny = models[1].step(ny, u[1]);
        states.push(PlanarState::from_axes(ex, ny));
        used.push(u);
    }
    PlanarTrajectory {
        states,
        inputs: used,
    }
}

/// `prefix` continued by `tail`, a trajectory that starts at the prefix's last state.
pub(crate) fn splice(mut prefix: PlanarTrajectory, tail: &PlanarTrajectory) -> PlanarTrajectory {
    prefix.states.extend(tail.states.iter().skip(1));
    prefix.inputs.extend(tail.inputs.iter());
    prefix
}

/// Whether `actual` is farther than `replan_error_m` from where `trajectory`, which starts at
/// `t0_s`, has it at `now_s` (never without a planned state there): the plan-exchanging
/// vehicles then re-plan out of turn.
pub(crate) fn off_plan(
    trajectory: &PlanarTrajectory,
    t0_s: f64,
    now_s: f64,
    actual: &PlanarState,
    p: &ControlParams,
) -> bool {
    let j = age_steps(t0_s, now_s, p.ts);
    state_at(&trajectory.states, j, p.ts, p.extrapolation)
        .is_some_and(|s| s.distance(actual) > p.replan_error_m)
}

/// One vehicle's bookkeeping of the plan exchange (docs/design.md, "The plan exchange"): its
/// plan numbers, what it has promised to fly, and what it has measured of the link.
#[derive(Clone, Debug)]
pub(crate) struct PlanBook {
    /// The number of the vehicle's newest plan (0: none yet), and of the other's plan it was
    /// made against.
    pub revision: u32,
    pub answered: u32,
    /// The latest `committed_until_s` published: until then the vehicle flies the trajectory
    /// it has published, whatever it re-plans (a re-plan keeps those inputs).
    pub promised_until_s: f64,
    /// Something arrived from the other since the last step.
    pub heard: bool,
    /// The link's one-way delay [s]: the newest datagram's age when it arrived.
    pub link_delay_s: Option<f64>,
    /// Cascading: a plan solved now takes over c steps on, whatever the link's delay (the
    /// boat); otherwise after the frozen prefix when that is longer (the drone).
    pub hand_over_after_c: bool,
}

impl PlanBook {
    pub fn new() -> Self {
        Self {
            revision: 0,
            answered: 0,
            promised_until_s: f64::NEG_INFINITY,
            heard: false,
            link_delay_s: None,
            hand_over_after_c: false,
        }
    }

    /// A new own plan, made against the other's plan number `peer_revision`.
    pub fn commit(&mut self, peer_revision: u32) {
        self.revision = self.revision.wrapping_add(1).max(1);
        self.answered = peer_revision;
    }

    /// Takes a plan of the other's into `held`: a newer one replaces it; the same one sent
    /// again moves on its sending time and commitment; an older one (reordered) is dropped,
    /// as is one with no states or a non-finite number.
    pub fn receive(&mut self, held: &mut Option<TimedPlan>, plan: TimedPlan) {
        if plan.states.is_empty()
            || !plan.states.iter().all(PlanarState::is_finite)
            || !plan.sent_s.is_finite()
            || !plan.committed_until_s.is_finite()
        {
            return;
        }
        match held {
            Some(h) if h.t0_s == plan.t0_s && h.revision == plan.revision => {
                if plan.sent_s > h.sent_s {
                    h.sent_s = plan.sent_s;
                    h.committed_until_s = h.committed_until_s.max(plan.committed_until_s);
                    self.heard = true;
                }
            }
            Some(h) if plan.t0_s <= h.t0_s => {}
            _ => {
                self.heard = true;
                *held = Some(plan);
            }
        }
    }

    /// At the start of a step at `now_s`: when something arrived since the last, the link's
    /// delay is measured on it (`age_s`, the newest datagram's age now). Returns whether it did.
    pub fn on_step(&mut self, age_s: Option<f64>) -> bool {
        let heard = std::mem::take(&mut self.heard);
        if heard {
            self.link_delay_s = age_s.or(self.link_delay_s);
        }
        heard
    }

    /// How many steps a plan made at `now_s` keeps of the committed one: the link's delay,
    /// at least up to what was promised, at most `max_steps`.
    pub fn frozen_steps(&self, now_s: f64, ts: f64, max_steps: usize) -> usize {
        let link = self.link_delay_s.map_or(0, |a| age_steps(0.0, a, ts));
        let promised = ((self.promised_until_s - now_s) / ts).ceil();
        let promised = if promised.is_finite() && promised > 0.0 {
            promised as usize
        } else {
            0
        };
        link.max(promised).min(max_steps)
    }

    /// Cascading: how many steps after `now_s` an outer plan solved now takes over — c for
    /// the boat (`hand_over_after_c`); for the drone the frozen prefix when that is longer.
    pub fn hand_over_steps(&self, now_s: f64, p: &ControlParams) -> usize {
        if self.hand_over_after_c {
            p.cascading.c
        } else {
            self.frozen_steps(now_s, p.ts, p.max_frozen_steps)
                .max(p.cascading.c)
        }
    }

    /// Until when [s] a vehicle that publishes at `sent_s` is committed to its plan, given
    /// the hand-over time of a plan already waiting (`pending_t0_s`), and records the promise:
    /// the token exchange keeps the frozen prefix; cascading at least c steps (a solve
    /// started now takes over no sooner); the every-step algorithms promise nothing.
    pub fn promise(&mut self, p: &ControlParams, sent_s: f64, pending_t0_s: Option<f64>) -> f64 {
        let frozen = self.frozen_steps(sent_s, p.ts, p.max_frozen_steps);
        let until = match (p.algorithm, p.exchange) {
            (Algorithm::Distributed, Exchange::Token) => sent_s + frozen as f64 * p.ts,
            (Algorithm::Cascading, _) => {
                pending_t0_s.unwrap_or(sent_s + self.hand_over_steps(sent_s, p) as f64 * p.ts)
            }
            _ => sent_s,
        }
        .max(self.promised_until_s);
        self.promised_until_s = until;
        until
    }

    /// The committed plan as it goes on the link.
    pub fn message(
        &mut self,
        p: &ControlParams,
        t0_s: f64,
        states: Vec<PlanarState>,
        sent_s: f64,
        pending_t0_s: Option<f64>,
    ) -> PeerMessage {
        let committed_until_s = self.promise(p, sent_s, pending_t0_s);
        PeerMessage::Plan(TimedPlan {
            t0_s,
            states,
            revision: self.revision,
            answers: self.answered,
            sent_s,
            committed_until_s,
        })
    }
}
