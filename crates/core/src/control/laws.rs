//! The feedback laws every algorithm shares: brake to rest, and the cascading inner law
//! that tracks a plan (`u = u_ff + K (x_plan − x)`).

use nalgebra::RowVector2;

use crate::config::Extrapolation;
use crate::plan::{PlanarState, PlanarTrajectory, state_at};
use crate::qp::horizontal::PlanarVehicle;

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
