//! A landing in gusts waits over the deck for a lull ([`LullWait`]).
//!
//! Low over the deck, when the climb rate's unexplained downward part
//! (`control::gusts::ClimbDisturbance`) is more than the touchdown can absorb, the drone
//! stops descending and holds [`LullWait::hold_m`] above the deck on the landing's horizontal
//! commands (`Task::AwaitLull`), as a pilot holds over a pitching deck for a quiescent
//! period; it goes on down once the measure has fallen back. Waiting has no limit of its own:
//! the mission's time limit ends it like any landing that does not finish, with the
//! hand-over to the autopilot's position hold. The hold height is above
//! `failsafe.exit_land_below_m`, so that this hand-over is the hold and not the autopilot's
//! landing (ArduCopter's LAND descends at 0.5 m/s, gusts or not).
//!
//! The limit, 0.12 m/s, is 0.8 of the touchdown's margin (the touchdown limit less the
//! touchdown's own descent, 0.3 − 0.15 m/s). It lies between what calm flights on the real
//! autopilots showed (at most 0.07 m/s: ArduCopter 9 landings, PX4 SIH 6) and what the real
//! ArduCopter in 8 m/s of wind and 4 m/s of turbulence showed over its last 2.5 m (median
//! 0.137, tenth percentile 0.086). The wait ends below 0.08 m/s. The measure counts the
//! model's own mismatch as well: the built-in SITL's jerk-shaped climb response under a
//! landing's swinging commands reaches 0.11–0.18 m/s without any wind, and 4 of its 75 fault
//! rows wait once (`docs/reliability.md`).

use tracing::{info, warn};

use crate::control::tasks::Task;

/// Waiting starts above this measure [m/s] (`control::gusts::ClimbDisturbance`).
pub const LIMIT_MPS: f64 = 0.12;
/// ... and ends below this one [m/s].
pub const RESUME_MPS: f64 = 0.08;
/// The lowest hold height above the deck [m]; at least this far above
/// `failsafe.exit_land_below_m`.
pub const HOLD_HEIGHT_M: f64 = 1.5;
const HOLD_ABOVE_EXIT_LAND_M: f64 = 0.5;
/// A wait starts, and the hold is flown, at most this far above the hold height [m]:
/// higher up the landing flies on (the touchdown is far).
const ENGAGE_ABOVE_HOLD_M: f64 = 0.5;

/// What changed at a step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LullChange {
    /// A wait began, on this measure [m/s].
    Waiting(f64),
    /// The wait ended after this long [s]: the air calmed, or the landing left its active
    /// phase.
    Resumed(f64),
}

/// The wait's state and what it did.
#[derive(Clone, Debug)]
pub struct LullWait {
    hold_m: f64,
    since_s: Option<f64>,
    /// Waits begun.
    pub waits: u32,
    /// Time spent waiting [s], the current wait included.
    pub waited_s: f64,
    /// The largest measure while landing low enough for a wait [m/s].
    pub worst_mps: f64,
    last_s: Option<f64>,
}

impl LullWait {
    /// A wait holding above `exit_land_below_m` (`failsafe.exit_land_below_m`).
    pub fn new(exit_land_below_m: f64) -> Self {
        Self {
            hold_m: HOLD_HEIGHT_M.max(exit_land_below_m + HOLD_ABOVE_EXIT_LAND_M),
            since_s: None,
            waits: 0,
            waited_s: 0.0,
            worst_mps: 0.0,
            last_s: None,
        }
    }

    /// The height held above the deck while waiting [m].
    pub fn hold_m(&self) -> f64 {
        self.hold_m
    }

    pub fn waiting(&self) -> bool {
        self.since_s.is_some()
    }

    /// One control step at `t`: `landing` (the active phase, the MPC flying), the drone
    /// `above_deck_m`, and the measure (`None` until its window is full).
    pub fn on_step(
        &mut self,
        t: f64,
        landing: bool,
        above_deck_m: f64,
        measure_mps: Option<f64>,
    ) -> Option<LullChange> {
        if let (Some(_), Some(last)) = (self.since_s, self.last_s) {
            self.waited_s += (t - last).max(0.0);
        }
        self.last_s = Some(t);
        let low = landing && above_deck_m <= self.hold_m + ENGAGE_ABOVE_HOLD_M;
        if low && let Some(m) = measure_mps {
            self.worst_mps = self.worst_mps.max(m);
        }
        match self.since_s {
            None if low && measure_mps.is_some_and(|m| m > LIMIT_MPS) => {
                self.since_s = Some(t);
                self.waits += 1;
                let m = measure_mps.unwrap_or(f64::NAN);
                warn!(
                    climb_disturbance_mps = m,
                    hold_m = self.hold_m,
                    "gusts beyond the touchdown's margin: holding over the deck for a lull"
                );
                Some(LullChange::Waiting(m))
            }
            Some(since) if !landing || measure_mps.is_none_or(|m| m < RESUME_MPS) => {
                self.since_s = None;
                info!(waited_s = t - since, "a lull: landing");
                Some(LullChange::Resumed(t - since))
            }
            _ => None,
        }
    }

    /// The task while waiting and low enough for the hold (`None`: the landing flies).
    pub fn task(&self, above_deck_m: f64) -> Option<Task> {
        (self.waiting() && above_deck_m <= self.hold_m + ENGAGE_ABOVE_HOLD_M).then_some(
            Task::AwaitLull {
                hold_m: self.hold_m,
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wait_starts_low_over_the_deck_in_gusts_and_ends_in_a_lull() {
        let mut l = LullWait::new(1.0);
        assert_eq!(l.hold_m(), 1.5);
        // High up, gusty: the landing flies on.
        assert_eq!(l.on_step(0.0, true, 4.0, Some(0.2)), None);
        assert_eq!(l.task(4.0), None);
        // Calm, low: nothing.
        assert_eq!(l.on_step(0.05, true, 1.2, Some(0.05)), None);
        // Not yet measured: nothing.
        assert_eq!(l.on_step(0.1, true, 1.2, None), None);
        // Gusty, low: the wait.
        assert_eq!(
            l.on_step(0.15, true, 1.2, Some(0.15)),
            Some(LullChange::Waiting(0.15))
        );
        assert_eq!(l.task(1.2), Some(Task::AwaitLull { hold_m: 1.5 }));
        // Between the limits: still waiting (hysteresis), and above the hold it holds too.
        assert_eq!(l.on_step(0.2, true, 1.9, Some(0.09)), None);
        assert_eq!(l.task(1.9), Some(Task::AwaitLull { hold_m: 1.5 }));
        // Calm again.
        let Some(LullChange::Resumed(s)) = l.on_step(0.25, true, 1.5, Some(0.07)) else {
            panic!("no lull");
        };
        assert!((s - 0.1).abs() < 1e-9);
        assert!((l.waited_s - 0.1).abs() < 1e-9, "{}", l.waited_s);
        assert_eq!(l.worst_mps, 0.15, "high up is not counted");
        assert_eq!(l.task(1.5), None);
        assert_eq!(l.waits, 1);
    }

    #[test]
    fn a_wait_ends_when_the_landing_does_and_holds_above_the_exits_land_height() {
        let mut l = LullWait::new(2.0);
        assert_eq!(l.hold_m(), 2.5);
        assert!(matches!(
            l.on_step(0.0, true, 2.0, Some(0.3)),
            Some(LullChange::Waiting(_))
        ));
        // The touchdown, a hand-over: no longer the landing's active phase.
        assert!(matches!(
            l.on_step(0.05, false, 2.0, Some(0.3)),
            Some(LullChange::Resumed(_))
        ));
        assert!(!l.waiting());
        assert_eq!(l.on_step(0.1, false, 2.0, Some(0.3)), None);
    }
}
