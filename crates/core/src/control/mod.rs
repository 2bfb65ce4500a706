//! The landing algorithms of SPEC §6 as steppable, clock-free state machines.
//!
//! Each vehicle's controller ([`drone::UavController`], [`boat::UsvController`]) is its own
//! value with its own inputs and outputs — exactly what runs in two processes on two
//! machines. Inside each, one type per algorithm (centralised, distributed with the
//! thesis's every-step exchange or the token exchange, cascading) behind a trait over a
//! shared core; [`tasks`] holds the drone's setpoint tasks besides the landing (take-off,
//! touchdown, the level holds, the wait for a lull), which the mission chooses between, and
//! [`gusts`] the measure of the climb rate its model does not explain. Call order, every
//! control period Ts:
//!
//! 1. [`handle_peer`](drone::UavController::handle_peer) for each message that arrived,
//! 2. [`handle_job_result`](drone::UavController::handle_job_result) for a finished outer
//!    solve (cascading only),
//! 3. [`step`](drone::UavController::step) with the time and measured state: returns the
//!    command,
//! 4. drain [`poll_transmit`](drone::UavController::poll_transmit) (messages for the peer)
//!    and [`poll_job`](drone::UavController::poll_job) (an outer solve to run off the loop).
//!
//! Time is an argument (`now_s`, seconds in the time base the two vehicles share); nothing
//! here reads a clock, spawns a thread or touches a socket.

pub mod boat;
pub mod drone;
pub(crate) mod exchange;
pub mod gusts;
pub(crate) mod laws;
pub mod params;
pub mod planner;
pub mod tasks;

pub use params::{CascadingParams, ControlParams, DriverOptions};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::feedback::FeedbackError;
use crate::plan::{PlanarState, TimedPlan};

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
    /// Boat → drone, with a vessel that does not cooperate (`usv.cooperative = false`): its
    /// estimated motion, from which the drone predicts its course (`crate::vessel`).
    Vessel(crate::vessel::VesselEstimate),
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
