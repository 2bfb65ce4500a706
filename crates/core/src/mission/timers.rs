//! A mission's timers, as an enum and a table of deadlines (quinn-proto's `TimerTable`).
//!
//! A mission owns every instant it has to act at: its control period, its housekeeping, its
//! exit hand-over's deadlines. The driver asks for the earliest ([`crate::mission::Mission::poll_timeout`]),
//! sleeps until then (or until something arrives), and hands the time back
//! ([`crate::mission::Mission::handle_timeout`]); it runs no tick of its own. Ties go to the
//! timer listed first in [`TimerKind::ALL`], one timer per call, so that the order in which
//! a step and the housekeeping due at the same instant run is the mission's to say.
//!
//! Periodic timers count their ticks ([`Periodic`]): tick `k` is due at exactly `k·period`
//! (no sum of periods drifting), and a tick handled more than [`LATE_AFTER_S`] late skips
//! the ticks it missed, as tokio's `MissedTickBehavior::Skip` does, instead of bursting to
//! catch up: a control step is only worth taking on fresh time.

use std::marker::PhantomData;

/// A deadline within this much after now [s] is due: the driver's clock counts whole
/// microseconds, while `k·period` in floating point can land a hair past the microsecond it
/// means (3 × 0.05 = 0.15000000000000002).
pub const RESOLUTION_S: f64 = 1e-6;

/// A tick handled this much after its deadline [s] is late: the next is the first one due
/// after now, not the one after it (tokio's interval uses the same 5 ms).
pub const LATE_AFTER_S: f64 = 0.005;

/// The timers of one mission, listed in the order ties are broken.
pub trait TimerKind: Copy + Eq + std::fmt::Debug + 'static {
    /// Every timer, first the one that goes first when two are due at once.
    const ALL: &'static [Self];
    /// Its place in [`Self::ALL`].
    fn index(self) -> usize;
}

/// At most one deadline [s] per timer.
#[derive(Clone, Debug)]
pub struct TimerTable<T: TimerKind> {
    deadlines: Vec<Option<f64>>,
    kind: PhantomData<T>,
}

impl<T: TimerKind> Default for TimerTable<T> {
    fn default() -> Self {
        Self {
            deadlines: vec![None; T::ALL.len()],
            kind: PhantomData,
        }
    }
}

impl<T: TimerKind> TimerTable<T> {
    /// Arms `timer` for `at_s` (replacing its deadline, if it had one).
    pub fn set(&mut self, timer: T, at_s: f64) {
        self.deadlines[timer.index()] = Some(at_s);
    }

    /// Disarms `timer`.
    pub fn stop(&mut self, timer: T) {
        self.deadlines[timer.index()] = None;
    }

    /// `timer`'s deadline, if armed.
    pub fn get(&self, timer: T) -> Option<f64> {
        self.deadlines[timer.index()]
    }

    /// The earliest deadline and its timer; ties to the first in [`TimerKind::ALL`].
    pub fn next(&self) -> Option<(T, f64)> {
        let mut best: Option<(T, f64)> = None;
        for (&timer, at) in T::ALL.iter().zip(&self.deadlines) {
            if let Some(at) = *at
                && best.is_none_or(|(_, b)| at < b)
            {
                best = Some((timer, at));
            }
        }
        best
    }

    /// The earliest timer due at `now_s` (to within [`RESOLUTION_S`]), disarmed: the caller
    /// handles it (and re-arms it if it repeats).
    pub fn expire(&mut self, now_s: f64) -> Option<T> {
        let (timer, at) = self.next()?;
        if at > now_s + RESOLUTION_S {
            return None;
        }
        self.stop(timer);
        Some(timer)
    }
}

/// A timer that repeats every `period_s` from time 0, counting its ticks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Periodic {
    period_s: f64,
    /// The next tick's number: it is due at `next · period_s`.
    next: u64,
}

impl Periodic {
    /// Ticks at 0, `period_s`, 2·`period_s`, …
    pub fn new(period_s: f64) -> Self {
        Self { period_s, next: 0 }
    }

    /// When the next tick is due [s].
    pub fn deadline_s(&self) -> f64 {
        self.next as f64 * self.period_s
    }

    /// The tick due was handled at `now_s`: `timer` armed for the next ([`Self::advance`]).
    pub fn rearm<T: TimerKind>(&mut self, timers: &mut TimerTable<T>, timer: T, now_s: f64) {
        self.advance(now_s);
        timers.set(timer, self.deadline_s());
    }

    /// The tick due has been handled at `now_s`: on to the next one, skipping those missed
    /// when it was handled late ([`LATE_AFTER_S`]).
    pub fn advance(&mut self, now_s: f64) {
        let due = self.deadline_s();
        self.next += 1;
        if now_s > due + LATE_AFTER_S {
            let first_after_now = (now_s / self.period_s).floor() as u64 + 1;
            self.next = self.next.max(first_after_now);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Clone, Copy, Debug, PartialEq, Eq)]
    enum T {
        A,
        B,
    }

    impl TimerKind for T {
        const ALL: &'static [Self] = &[T::A, T::B];
        fn index(self) -> usize {
            self as usize
        }
    }

    #[test]
    fn the_earliest_goes_first_and_ties_go_in_table_order() {
        let mut table = TimerTable::<T>::default();
        assert_eq!(table.next(), None);
        table.set(T::B, 1.0);
        table.set(T::A, 2.0);
        assert_eq!(table.next(), Some((T::B, 1.0)));
        assert_eq!(table.expire(0.5), None, "not due yet");
        assert_eq!(table.expire(1.0), Some(T::B));
        assert_eq!(table.get(T::B), None, "an expired timer is disarmed");
        table.set(T::B, 2.0);
        assert_eq!(table.expire(3.0), Some(T::A), "a tie: A is listed first");
        assert_eq!(table.expire(3.0), Some(T::B));
        assert_eq!(table.expire(3.0), None);
        // A deadline a hair past the microsecond the driver woke at is due.
        table.set(T::A, 3.0 * 0.05);
        assert_eq!(table.expire(0.15), Some(T::A));
    }

    #[test]
    fn periodic_ticks_fall_on_multiples_of_the_period_and_skip_when_late() {
        let mut p = Periodic::new(0.05);
        for k in 0..1000u64 {
            assert_eq!(p.deadline_s(), k as f64 * 0.05, "tick {k}: no drift");
            let now = p.deadline_s();
            p.advance(now);
        }
        let mut p = Periodic::new(0.05);
        p.advance(0.0);
        // Tick 1 (0.05 s) handled at 0.212 s: ticks 2–4 were missed, tick 5 (0.25 s) is next.
        p.advance(0.212);
        assert_eq!(p.deadline_s(), 5.0 * 0.05);
        // Handled a little late (within LATE_AFTER_S): the next tick as usual.
        p.advance(0.25 + 0.004);
        assert_eq!(p.deadline_s(), 6.0 * 0.05);
    }
}
