//! States and predicted trajectories, and how a received plan is aged and extended.
//!
//! All positions are ENU metres in the frame the two vehicles share; heights are above the
//! boat's deck. A [`TimedPlan`] is what crosses the link: the states of a trajectory and
//! the time of its first state, from which the receiver computes its age l in steps.

use serde::{Deserialize, Serialize};

use crate::config::Extrapolation;

/// Horizontal state of either vehicle: position [m] and velocity [m/s], east and north.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PlanarState {
    pub px: f64,
    pub py: f64,
    pub vx: f64,
    pub vy: f64,
}

impl PlanarState {
    pub fn new(px: f64, py: f64, vx: f64, vy: f64) -> Self {
        Self { px, py, vx, vy }
    }

    /// `[position, velocity]` along axis 0 (east) or 1 (north).
    pub fn axis(&self, axis: usize) -> [f64; 2] {
        if axis == 0 {
            [self.px, self.vx]
        } else {
            [self.py, self.vy]
        }
    }

    /// Reassembles a state from its two axes.
    pub fn from_axes(x: [f64; 2], y: [f64; 2]) -> Self {
        Self::new(x[0], y[0], x[1], y[1])
    }

    /// Horizontal distance [m] to `other`.
    pub fn distance(&self, other: &PlanarState) -> f64 {
        (self.px - other.px).hypot(self.py - other.py)
    }

    /// Speed [m/s].
    pub fn speed(&self) -> f64 {
        self.vx.hypot(self.vy)
    }

    pub fn is_finite(&self) -> bool {
        self.px.is_finite() && self.py.is_finite() && self.vx.is_finite() && self.vy.is_finite()
    }

    /// The component-wise difference `self − other`.
    pub fn minus(&self, other: &PlanarState) -> Self {
        Self::new(
            self.px - other.px,
            self.py - other.py,
            self.vx - other.vx,
            self.vy - other.vy,
        )
    }

    /// The component-wise sum `self + other`.
    pub fn plus(&self, other: &PlanarState) -> Self {
        Self::new(
            self.px + other.px,
            self.py + other.py,
            self.vx + other.vx,
            self.vy + other.vy,
        )
    }

    /// This state advanced by `dt` [s] at constant velocity.
    pub fn coast(&self, dt: f64) -> Self {
        Self::new(
            self.px + self.vx * dt,
            self.py + self.vy * dt,
            self.vx,
            self.vy,
        )
    }
}

/// Vertical state of the drone: height above the deck [m] and climb rate [m/s].
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct VerticalState {
    pub h: f64,
    pub w: f64,
}

impl VerticalState {
    pub fn as_array(&self) -> [f64; 2] {
        [self.h, self.w]
    }

    pub fn is_finite(&self) -> bool {
        self.h.is_finite() && self.w.is_finite()
    }
}

/// What the drone measures of itself each step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct UavMeasurement {
    pub planar: PlanarState,
    pub vertical: VerticalState,
    /// Heading held [rad], ENU (0 = east).
    pub heading_enu_rad: f64,
}

/// A predicted horizontal trajectory: N+1 states and N inputs `[ax, ay]` [m/s²].
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PlanarTrajectory {
    pub states: Vec<PlanarState>,
    pub inputs: Vec<[f64; 2]>,
}

/// A predicted vertical trajectory: N+1 states and N commands w_des [m/s].
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct VerticalTrajectory {
    pub states: Vec<VerticalState>,
    pub inputs: Vec<f64>,
}

/// A horizontal trajectory stamped with the time [s] of its first state, in the shared time
/// base of the two vehicles, with what the plan exchange needs to order the two vehicles'
/// updates (docs/design.md, "The plan exchange").
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TimedPlan {
    pub t0_s: f64,
    pub states: Vec<PlanarState>,
    /// The sender's plan number: 0 for a one-point announcement of its state, then 1, 2, …
    /// for each new plan. A plan sent again (every step) keeps its number.
    pub revision: u32,
    /// The revision of the receiver's plan that this one was made against (0: none).
    pub answers: u32,
    /// When this copy was sent [s]: the link's age is measured from it, the plan's from
    /// `t0_s`.
    pub sent_s: f64,
    /// Until when [s] the sender will fly this plan whatever it decides next (its frozen
    /// prefix): the receiver's copy of the sender's future is exact up to then.
    pub committed_until_s: f64,
}

impl TimedPlan {
    /// A plan with no exchange bookkeeping: revision 0, sent at `t0_s`.
    pub fn new(t0_s: f64, states: Vec<PlanarState>) -> Self {
        Self {
            t0_s,
            states,
            revision: 0,
            answers: 0,
            sent_s: t0_s,
            committed_until_s: t0_s,
        }
    }

    /// Age of the plan at `now` in whole steps of `ts`, never negative.
    pub fn age_steps(&self, now_s: f64, ts: f64) -> usize {
        age_steps(self.t0_s, now_s, ts)
    }

    /// The plan's state at index `i` (time t0 + i·ts), continued past its end by `extrapolation`.
    /// An empty plan has no states to give and returns `None`.
    pub fn state_at(&self, i: usize, ts: f64, extrapolation: Extrapolation) -> Option<PlanarState> {
        state_at(&self.states, i, ts, extrapolation)
    }

    /// The shifted trajectory `x̄^(l)`: `len` states starting at index `l`.
    pub fn window(
        &self,
        l: usize,
        len: usize,
        ts: f64,
        extrapolation: Extrapolation,
    ) -> Option<Vec<PlanarState>> {
        (l..l + len)
            .map(|i| self.state_at(i, ts, extrapolation))
            .collect()
    }
}

/// State `i` of a trajectory sampled every `ts`, continued past its end by `extrapolation`;
/// `None` for an empty trajectory.
pub fn state_at(
    states: &[PlanarState],
    i: usize,
    ts: f64,
    extrapolation: Extrapolation,
) -> Option<PlanarState> {
    let last_index = states.len().checked_sub(1)?;
    if i <= last_index {
        return Some(states[i]);
    }
    let last = states[last_index];
    Some(match extrapolation {
        Extrapolation::Hold => last,
        Extrapolation::ConstantVelocity => last.coast((i - last_index) as f64 * ts),
    })
}

/// Whole steps of `ts` from `t0` to `now`, rounded to nearest and clamped at 0.
pub fn age_steps(t0_s: f64, now_s: f64, ts: f64) -> usize {
    let steps = ((now_s - t0_s) / ts).round();
    if steps.is_finite() && steps > 0.0 {
        steps as usize
    } else {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan() -> TimedPlan {
        TimedPlan::new(
            1.0,
            vec![
                PlanarState::new(0.0, 0.0, 1.0, 0.0),
                PlanarState::new(0.1, 0.0, 1.0, -2.0),
            ],
        )
    }

    #[test]
    fn age_rounds_and_clamps() {
        assert_eq!(age_steps(1.0, 1.0, 0.05), 0);
        assert_eq!(age_steps(1.0, 1.149, 0.05), 3);
        assert_eq!(age_steps(1.0, 0.5, 0.05), 0);
        assert_eq!(age_steps(1.0, f64::NAN, 0.05), 0);
    }

    #[test]
    fn window_shifts_then_extrapolates() {
        let p = plan();
        let w = p
            .window(1, 3, 0.1, Extrapolation::ConstantVelocity)
            .unwrap();
        assert_eq!(w[0], p.states[1]);
        assert!((w[1].px - 0.2).abs() < 1e-12 && (w[1].py + 0.2).abs() < 1e-12);
        assert!((w[2].px - 0.3).abs() < 1e-12 && (w[2].py + 0.4).abs() < 1e-12);
        let h = p.window(1, 3, 0.1, Extrapolation::Hold).unwrap();
        assert!(h.iter().all(|s| *s == p.states[1]));
    }

    #[test]
    fn empty_plan_gives_nothing() {
        let p = TimedPlan::new(0.0, vec![]);
        assert!(p.window(0, 2, 0.1, Extrapolation::Hold).is_none());
    }
}
