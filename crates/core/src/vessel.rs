//! A vessel that does not cooperate (`[usv] cooperative = false`): a ship, a crewed boat or a
//! boat on its own mission, which keeps its course and speed whatever the drone does. The boat
//! daemon commands nothing; it reads the vessel's reports (position and velocity at a few
//! hertz: the built-in hull's, or a MAVLink system's GLOBAL_POSITION_INT), estimates its motion
//! with [`VesselTracker`] and sends the estimate ([`VesselEstimate`]) to the drone, which
//! plans against the course it predicts and keeps the estimate's uncertainty out of the
//! touchdown decision (docs/design.md, "A vessel that does not cooperate").
//!
//! **The model** is a constant speed and a constant turn rate (CTRV): the velocity turns at ω,
//! so the vessel runs a circle of radius v/ω (a straight line at ω = 0). Over a window of the
//! newest [`WINDOW_S`] of reports:
//! - the course χ(t) = atan2(vy, vx), unwrapped, is fitted by least squares to a line: its
//!   slope is ω (0 below [`MIN_COURSE_SPEED_MPS`], where a course means nothing, and over
//!   less than [`MIN_TURN_SPAN_S`] of reports), its value at the newest report the course
//!   now;
//! - the speed is the reports' mean speed;
//! - the position now is the mean of every report's position carried to now on the model, so
//!   the reports' noise averages out.
//!
//! **The uncertainty** is measured, not assumed, as the heave estimator's is: each estimate
//! predicts where the vessel will be [`CHECK_AHEAD_S`] later, and when a report for that time
//! arrives the error is folded into a running mean square. The position's spread τ seconds
//! ahead is taken as `σ(τ) = σ₀ + s₁·|τ|`, where σ₀ is the fit's own standard error now and s₁
//! the RMS one-second prediction error (measurement noise included, so it errs large). Until
//! the first prediction is checked, s₁ is [`UNCHECKED_SPREAD_RATE_MPS`].

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::plan::PlanarState;

/// How much of the newest reports the fit uses [s].
pub const WINDOW_S: f64 = 3.0;
/// Reports needed in the window before there is an estimate.
pub const MIN_REPORTS: usize = 4;
/// Below this mean speed [m/s] the course is not fitted: no turn, the mean velocity.
pub const MIN_COURSE_SPEED_MPS: f64 = 0.3;
/// The largest turn rate estimated [rad/s] (≈ 11 °/s; ships turn at a few °/s).
pub const MAX_TURN_RPS: f64 = crate::config::VESSEL_MAX_TURN_RPS;
/// The turn is fitted only over at least this span of reports [s]: over less, the course's
/// noise makes a turn of it (0.05 rad of noise over 0.6 s is ±0.1 rad/s).
pub const MIN_TURN_SPAN_S: f64 = 2.0;
/// How far ahead [s] each estimate's prediction is checked against a later report.
pub const CHECK_AHEAD_S: f64 = 1.0;
/// The spread's growth [m per s ahead] before any prediction has been checked.
pub const UNCHECKED_SPREAD_RATE_MPS: f64 = 0.5;
/// Reports older than this [s] give no estimate: the vessel's reports have stopped.
pub const REPORTS_STALE_AFTER_S: f64 = 2.0;
/// The weight of a new squared prediction error in the running mean.
const ERROR_SMOOTHING: f64 = 0.1;

/// One report of the vessel: its position [m] and velocity [m/s] in the shared frame (ENU)
/// at `t_s`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VesselReport {
    pub t_s: f64,
    pub state: PlanarState,
}

/// The vessel's estimated motion at `t_s`: its state, turn rate and the spread of the
/// position it predicts (see the module docs). What the boat sends the drone.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct VesselEstimate {
    pub t_s: f64,
    pub state: PlanarState,
    /// The velocity's turn rate [rad/s], counter-clockwise seen from above (ENU).
    pub turn_rps: f64,
    /// The position's standard error at `t_s` [m].
    pub sigma_m: f64,
    /// How fast the standard error grows with the time ahead [m/s].
    pub sigma_rate_mps: f64,
}

impl VesselEstimate {
    /// Where the model puts the vessel at `t_s`: the velocity turned by ω·τ, the position
    /// along the arc (τ = `t_s` − the estimate's time; negative looks back).
    pub fn predict(&self, t_s: f64) -> PlanarState {
        let tau = t_s - self.t_s;
        let s = &self.state;
        let a = self.turn_rps * tau;
        let (sin, cos) = a.sin_cos();
        // ∫₀^τ R(ωt) dt = [sin a, −(1 − cos a); 1 − cos a, sin a] / ω, → τ·I as ω → 0.
        let (c1, c2) = if a.abs() < 1e-6 {
            (tau, 0.5 * a * tau)
        } else {
            (sin / self.turn_rps, (1.0 - cos) / self.turn_rps)
        };
        PlanarState::new(
            s.px + c1 * s.vx - c2 * s.vy,
            s.py + c2 * s.vx + c1 * s.vy,
            cos * s.vx - sin * s.vy,
            sin * s.vx + cos * s.vy,
        )
    }

    /// The predicted states at `t0_s + i·ts`, i = 0…n−1.
    pub fn course(&self, t0_s: f64, n: usize, ts: f64) -> Vec<PlanarState> {
        (0..n).map(|i| self.predict(t0_s + i as f64 * ts)).collect()
    }

    /// The position's standard error [m] predicted at `t_s`.
    pub fn spread_m(&self, t_s: f64) -> f64 {
        self.sigma_m + self.sigma_rate_mps * (t_s - self.t_s).abs()
    }

    /// The same estimate moved to `t_s`: its state predicted, its spread grown.
    pub fn at(&self, t_s: f64) -> Self {
        Self {
            t_s,
            state: self.predict(t_s),
            sigma_m: self.spread_m(t_s),
            ..*self
        }
    }

    /// `None` when every value is finite and in range, else the name of the first bad one.
    pub fn invalid_field(&self) -> Option<&'static str> {
        let s = &self.state;
        let finite = [
            ("t", self.t_s),
            ("px", s.px),
            ("py", s.py),
            ("vx", s.vx),
            ("vy", s.vy),
            ("turn", self.turn_rps),
            ("sigma", self.sigma_m),
            ("sigma_rate", self.sigma_rate_mps),
        ];
        if let Some((name, _)) = finite.iter().find(|(_, v)| !v.is_finite()) {
            Some(name)
        } else if self.turn_rps.abs() > MAX_TURN_RPS {
            Some("turn")
        } else if self.sigma_m < 0.0 {
            Some("sigma")
        } else if self.sigma_rate_mps < 0.0 {
            Some("sigma_rate")
        } else {
            None
        }
    }
}

/// Estimates the vessel's motion from its reports (see the module docs).
#[derive(Clone, Debug, Default)]
pub struct VesselTracker {
    reports: VecDeque<VesselReport>,
    /// Estimates waiting for a report [`CHECK_AHEAD_S`] after them, to check their
    /// prediction.
    checks: VecDeque<VesselEstimate>,
    /// Running mean of the squared one-second prediction error [m²].
    error2: Option<f64>,
    /// Reports refused (not finite, or not newer than the last).
    refused: u64,
}

impl VesselTracker {
    pub fn new() -> Self {
        Self::default()
    }

    /// Reports refused so far (not finite, or not after the newest).
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// The time of the newest report taken.
    pub fn newest_s(&self) -> Option<f64> {
        self.reports.back().map(|r| r.t_s)
    }

    /// Takes one report: checks the predictions due at its time, then refits. Whether it was
    /// taken (false: not finite, or not after the newest; counted in [`Self::refused`]).
    pub fn observe(&mut self, report: VesselReport) -> bool {
        let newer = self.newest_s().is_none_or(|t| report.t_s > t);
        if !(report.t_s.is_finite() && report.state.is_finite() && newer) {
            self.refused += 1;
            return false;
        }
        self.check(&report);
        self.reports.push_back(report);
        while self
            .reports
            .front()
            .is_some_and(|r| report.t_s - r.t_s > WINDOW_S)
        {
            self.reports.pop_front();
        }
        if let Some(e) = self.fit() {
            self.checks.push_back(e);
        }
        true
    }

    /// The estimates made [`CHECK_AHEAD_S`] or more before this report: the newest of them
    /// predicts the report's time, and its error goes into the running mean; the older
    /// ones are dropped.
    fn check(&mut self, report: &VesselReport) {
        let mut due = None;
        while let Some(e) = self.checks.front() {
            if report.t_s - e.t_s < CHECK_AHEAD_S - 1e-6 {
                break;
            }
            due = self.checks.pop_front();
        }
        if let Some(e) = due {
            let p = e.predict(report.t_s);
            let e2 = (p.px - report.state.px).powi(2) + (p.py - report.state.py).powi(2);
            let m = self.error2.get_or_insert(e2);
            *m += ERROR_SMOOTHING * (e2 - *m);
        }
    }

    /// The estimate at `t_s`: the newest fit moved on to then (`None` with too few reports,
    /// or none for [`REPORTS_STALE_AFTER_S`]).
    pub fn estimate(&self, t_s: f64) -> Option<VesselEstimate> {
        let newest = self.newest_s()?;
        if t_s - newest > REPORTS_STALE_AFTER_S {
            return None;
        }
        Some(self.fit()?.at(t_s))
    }

    /// The fit at the newest report's time.
    fn fit(&self) -> Option<VesselEstimate> {
        let n = self.reports.len();
        let last = *self.reports.back()?;
        let first = self.reports.front()?;
        if n < MIN_REPORTS || last.t_s - first.t_s <= 0.0 {
            return None;
        }
        let nf = n as f64;
        let speed = self
            .reports
            .iter()
            .map(|r| r.state.vx.hypot(r.state.vy))
            .sum::<f64>()
            / nf;
        let (turn_rps, velocity) = if speed >= MIN_COURSE_SPEED_MPS {
            let (mut omega, course) = self.course_fit(last.t_s);
            if last.t_s - first.t_s < MIN_TURN_SPAN_S {
                omega = 0.0;
            }
            (omega, [speed * course.cos(), speed * course.sin()])
        } else {
            let mean = |f: fn(&PlanarState) -> f64| {
                self.reports.iter().map(|r| f(&r.state)).sum::<f64>() / nf
            };
            (0.0, [mean(|s| s.vx), mean(|s| s.vy)])
        };
        let model = VesselEstimate {
            t_s: last.t_s,
            state: PlanarState::new(0.0, 0.0, velocity[0], velocity[1]),
            turn_rps,
            sigma_m: 0.0,
            sigma_rate_mps: 0.0,
        };
        // Each report's position carried to now: the displacement the model gives from its
        // time to now (the origin moved back along the course).
        let carried: Vec<[f64; 2]> = self
            .reports
            .iter()
            .map(|r| {
                let back = model.predict(r.t_s);
                [r.state.px - back.px, r.state.py - back.py]
            })
            .collect();
        let px = carried.iter().map(|p| p[0]).sum::<f64>() / nf;
        let py = carried.iter().map(|p| p[1]).sum::<f64>() / nf;
        let residual2 = carried
            .iter()
            .map(|p| (p[0] - px).powi(2) + (p[1] - py).powi(2))
            .sum::<f64>()
            / (nf - 1.0);
        Some(VesselEstimate {
            state: PlanarState::new(px, py, velocity[0], velocity[1]),
            sigma_m: (residual2 / nf).sqrt(),
            sigma_rate_mps: self.error2.map_or(UNCHECKED_SPREAD_RATE_MPS, f64::sqrt),
            ..model
        })
    }

    /// The course's least-squares line over the window: its slope ω [rad/s] (clamped to
    /// ±[`MAX_TURN_RPS`]) and its value [rad] at `t_s`.
    fn course_fit(&self, t_s: f64) -> (f64, f64) {
        let mut unwrapped = Vec::with_capacity(self.reports.len());
        let mut prev: Option<f64> = None;
        for r in &self.reports {
            let raw = r.state.vy.atan2(r.state.vx);
            let chi = match prev {
                Some(p) => p + wrap_pi(raw - p),
                None => raw,
            };
            prev = Some(chi);
            unwrapped.push((r.t_s, chi));
        }
        let nf = unwrapped.len() as f64;
        let tm = unwrapped.iter().map(|(t, _)| t).sum::<f64>() / nf;
        let cm = unwrapped.iter().map(|(_, c)| c).sum::<f64>() / nf;
        let stt: f64 = unwrapped.iter().map(|(t, _)| (t - tm).powi(2)).sum();
        let stc: f64 = unwrapped.iter().map(|(t, c)| (t - tm) * (c - cm)).sum();
        let omega = if stt > 0.0 { stc / stt } else { 0.0 }.clamp(-MAX_TURN_RPS, MAX_TURN_RPS);
        (omega, cm + omega * (t_s - tm))
    }
}

/// `a` wrapped into (−π, π].
fn wrap_pi(a: f64) -> f64 {
    let w = a.rem_euclid(std::f64::consts::TAU);
    if w > std::f64::consts::PI {
        w - std::f64::consts::TAU
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A vessel at `speed` on course `course_rad` turning at `turn` from (10, 20) at t = 0.
    fn truth(speed: f64, course_rad: f64, turn: f64) -> VesselEstimate {
        VesselEstimate {
            t_s: 0.0,
            state: PlanarState::new(
                10.0,
                20.0,
                speed * course_rad.cos(),
                speed * course_rad.sin(),
            ),
            turn_rps: turn,
            sigma_m: 0.0,
            sigma_rate_mps: 0.0,
        }
    }

    /// A tiny deterministic noise in [−a, a].
    fn noise(i: usize, k: u64, a: f64) -> f64 {
        let x = ((i as u64 * 2_654_435_761 + k * 40_503) % 1000) as f64 / 1000.0;
        a * (2.0 * x - 1.0)
    }

    fn track(v: &VesselEstimate, seconds: f64, hz: f64, noise_m: f64) -> VesselTracker {
        let mut tracker = VesselTracker::new();
        let n = (seconds * hz) as usize;
        for i in 0..=n {
            let t = i as f64 / hz;
            let s = v.predict(t);
            tracker.observe(VesselReport {
                t_s: t,
                state: PlanarState::new(
                    s.px + noise(i, 1, noise_m),
                    s.py + noise(i, 2, noise_m),
                    s.vx + noise(i, 3, noise_m),
                    s.vy + noise(i, 4, noise_m),
                ),
            });
        }
        tracker
    }

    #[test]
    fn the_model_runs_a_circle_of_radius_speed_over_turn_rate() {
        let v = truth(3.0, 0.0, 0.1);
        // Half a turn later: 2·r north of the start, heading west.
        let half = v.predict(std::f64::consts::PI / 0.1);
        assert!((half.px - 10.0).abs() < 1e-9, "{half:?}");
        assert!((half.py - (20.0 + 2.0 * 30.0)).abs() < 1e-9, "{half:?}");
        assert!((half.vx + 3.0).abs() < 1e-9 && half.vy.abs() < 1e-9);
        // No turn: a straight line, the same as the limit.
        let straight = truth(3.0, 0.5, 0.0).predict(4.0);
        let nearly = truth(3.0, 0.5, 1e-9).predict(4.0);
        assert!(straight.distance(&nearly) < 1e-6);
        assert!((straight.px - (10.0 + 12.0 * 0.5f64.cos())).abs() < 1e-9);
    }

    #[test]
    fn a_straight_course_and_a_turn_are_found_from_noisy_reports() {
        for (speed, turn) in [(1.0, 0.0), (3.0, 0.0), (5.0, 0.0), (3.0, 2f64.to_radians())] {
            let v = truth(speed, 0.7, turn);
            let tracker = track(&v, 10.0, 5.0, 0.05);
            let e = tracker.estimate(10.0).expect("an estimate");
            assert!(
                (e.turn_rps - turn).abs() < 0.01,
                "{speed} m/s, {turn} rad/s: {e:?}"
            );
            // Five seconds ahead the prediction stays within a few decimetres, and within
            // the spread the estimate claims.
            let ahead = e.predict(15.0).distance(&v.predict(15.0));
            assert!(ahead < 0.3, "{speed} m/s, {turn} rad/s: {ahead} m off");
            assert!(
                ahead < 2.0 * e.spread_m(15.0),
                "{ahead} m off, spread {}",
                e.spread_m(15.0)
            );
            assert!(e.sigma_rate_mps < UNCHECKED_SPREAD_RATE_MPS, "{e:?}");
            assert_eq!(e.invalid_field(), None);
        }
    }

    #[test]
    fn a_vessel_at_rest_has_no_course_and_no_turn() {
        let tracker = track(&truth(0.0, 0.0, 0.0), 5.0, 5.0, 0.05);
        let e = tracker.estimate(5.0).unwrap();
        assert_eq!(e.turn_rps, 0.0);
        assert!(e.state.vx.hypot(e.state.vy) < 0.06, "{e:?}");
        assert!(e.state.distance(&truth(0.0, 0.0, 0.0).state) < 0.05);
    }

    #[test]
    fn too_few_stale_or_bad_reports_give_no_estimate() {
        let mut tracker = VesselTracker::new();
        assert_eq!(tracker.estimate(0.0), None);
        let v = truth(2.0, 0.0, 0.0);
        for i in 0..MIN_REPORTS - 1 {
            let t = i as f64 * 0.2;
            tracker.observe(VesselReport {
                t_s: t,
                state: v.predict(t),
            });
        }
        assert_eq!(tracker.estimate(1.0), None, "too few");
        tracker.observe(VesselReport {
            t_s: f64::NAN,
            state: v.state,
        });
        tracker.observe(VesselReport {
            t_s: 0.1,
            state: v.state,
        });
        let mut bad = v.state;
        bad.vx = f64::INFINITY;
        tracker.observe(VesselReport {
            t_s: 5.0,
            state: bad,
        });
        assert_eq!(tracker.refused(), 3);
        let t = MIN_REPORTS as f64 * 0.2;
        tracker.observe(VesselReport {
            t_s: t,
            state: v.predict(t),
        });
        let e = tracker.estimate(t).expect("enough reports");
        assert_eq!(
            e.sigma_rate_mps, UNCHECKED_SPREAD_RATE_MPS,
            "nothing checked yet"
        );
        assert_eq!(tracker.estimate(t + REPORTS_STALE_AFTER_S + 0.1), None);
    }

    #[test]
    fn the_spread_grows_with_the_time_ahead_and_bad_fields_are_named() {
        let e = VesselEstimate {
            sigma_m: 0.1,
            sigma_rate_mps: 0.2,
            ..truth(1.0, 0.0, 0.0)
        };
        assert!((e.spread_m(2.0) - 0.5).abs() < 1e-12);
        assert!((e.at(2.0).sigma_m - 0.5).abs() < 1e-12);
        assert_eq!(
            VesselEstimate { turn_rps: 1.0, ..e }.invalid_field(),
            Some("turn")
        );
        assert_eq!(
            VesselEstimate {
                sigma_rate_mps: -1.0,
                ..e
            }
            .invalid_field(),
            Some("sigma_rate")
        );
        let mut nan = e;
        nan.state.py = f64::NAN;
        assert_eq!(nan.invalid_field(), Some("py"));
    }
}
