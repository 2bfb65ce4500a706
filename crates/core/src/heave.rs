//! A heaving deck: its true motion in a simulation, the boat's estimate of it, and the
//! drone's prediction of it over the horizon.
//!
//! The thesis lands on a flat deck at a constant height. At sea the deck heaves, close to a
//! harmonic oscillation of a few seconds' period. Heights here are above the deck's nominal
//! (calm-water) height, the frame of the controller's vertical state: a deck displacement
//! `z` of +0.3 m is a deck 0.3 m above where the drone's height estimate puts it.
//!
//! - [`Heave`] is the truth a simulator imposes: `z(t) = A sin(2πt/T + φ)`.
//! - [`HeaveEstimator`] runs on the boat. From its own height and vertical-speed telemetry
//!   it keeps exponentially weighted moments: the mean height, the variances of height
//!   and vertical speed, whose ratio is ω² for a harmonic motion (`E[ż²] = ω²·E[z²]`), and
//!   the error of its own one-second-ahead predictions, σ. No differentiation, no fit.
//! - [`DeckMotion`] is the estimate the boat sends (wire body `Deck`): time, mean, the
//!   displacement about the mean and its rate then, ω, σ. The drone predicts the
//!   displacement forward by the message age plus the horizon ([`DeckMotion::predict`]) as
//!   a free oscillation about zero, with a margin `ε(τ) = 2σ·(1 + τ)` that grows with the
//!   prediction time τ [s]. The mean is the boat's own height in its own frame (its
//!   autopilot's altitude datum is not the drone's): it is reported, not used — the deck's
//!   mean height is the drone's configured deck height.

use serde::{Deserialize, Serialize};

/// The true deck motion of a simulation: `z(t) = A sin(2πt/T + φ)` [m] above nominal.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Heave {
    pub amplitude_m: f64,
    pub period_s: f64,
    pub phase_rad: f64,
}

impl Heave {
    /// Displacement [m] and vertical velocity [m/s] at time `t_s`.
    pub fn at(&self, t_s: f64) -> (f64, f64) {
        if self.amplitude_m == 0.0 || self.period_s <= 0.0 {
            return (0.0, 0.0);
        }
        let w = std::f64::consts::TAU / self.period_s;
        let a = w * t_s + self.phase_rad;
        (self.amplitude_m * a.sin(), self.amplitude_m * w * a.cos())
    }

    /// `None` when the values are usable, else the name of the first bad one.
    pub fn invalid_field(&self) -> Option<&'static str> {
        if !(self.amplitude_m.is_finite() && self.amplitude_m >= 0.0) {
            Some("heave_amplitude_m")
        } else if !(self.period_s.is_finite() && self.period_s > 0.0) {
            Some("heave_period_s")
        } else if !self.phase_rad.is_finite() {
            Some("heave_phase_rad")
        } else {
            None
        }
    }
}

/// The deck predicted at one instant: displacement [m], vertical velocity [m/s] and the
/// margin [m] the prediction's uncertainty asks for.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct DeckPoint {
    pub z_m: f64,
    pub vz_mps: f64,
    pub margin_m: f64,
}

/// The boat's estimate of its deck motion at `t_s` (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DeckMotion {
    pub t_s: f64,
    /// Mean deck height above nominal [m].
    pub mean_m: f64,
    /// Displacement from the mean [m] and its rate [m/s] at `t_s`.
    pub z_m: f64,
    pub vz_mps: f64,
    /// Heave angular frequency [rad/s] (0: no oscillation estimated; the deck is held).
    pub omega_rps: f64,
    /// RMS error [m] of the estimator's own one-second-ahead predictions.
    pub sigma_m: f64,
}

/// Prediction margin per unit σ: ε(τ) = MARGIN_SIGMAS·σ·(1 + τ/1 s).
pub const MARGIN_SIGMAS: f64 = 2.0;

impl DeckMotion {
    /// The oscillation's amplitude [m] about the mean.
    pub fn amplitude_m(&self) -> f64 {
        if self.omega_rps > 0.0 {
            self.z_m.hypot(self.vz_mps / self.omega_rps)
        } else {
            self.z_m.abs()
        }
    }

    /// Whether the estimate is an oscillation (ω > 0), not a deck held at its mean.
    pub fn heaves(&self) -> bool {
        self.omega_rps > 0.0
    }

    /// The highest the deck gets [m] above its mean, with the estimate's margin.
    pub fn crest_m(&self) -> f64 {
        self.amplitude_m() + MARGIN_SIGMAS * self.sigma_m
    }

    /// The deck's displacement about its mean at `t_s`, predicted as a free oscillation.
    pub fn predict(&self, t_s: f64) -> DeckPoint {
        let tau = t_s - self.t_s;
        let margin_m = (MARGIN_SIGMAS * self.sigma_m * (1.0 + tau.abs()))
            .min(2.0 * self.amplitude_m() + MARGIN_SIGMAS * self.sigma_m);
        let w = self.omega_rps;
        if w <= 0.0 {
            return DeckPoint {
                z_m: self.z_m,
                vz_mps: 0.0,
                margin_m,
            };
        }
        let (s, c) = (w * tau).sin_cos();
        DeckPoint {
            z_m: self.z_m * c + self.vz_mps / w * s,
            vz_mps: -self.z_m * w * s + self.vz_mps * c,
            margin_m,
        }
    }

    /// `None` when every value is finite and in range, else the name of the first bad one.
    pub fn invalid_field(&self) -> Option<&'static str> {
        let fields = [
            ("t", self.t_s),
            ("mean", self.mean_m),
            ("z", self.z_m),
            ("vz", self.vz_mps),
            ("omega", self.omega_rps),
            ("sigma", self.sigma_m),
        ];
        if let Some((name, _)) = fields.iter().find(|(_, v)| !v.is_finite()) {
            return Some(name);
        }
        if self.omega_rps < 0.0 {
            Some("omega")
        } else if self.sigma_m < 0.0 {
            Some("sigma")
        } else {
            None
        }
    }
}

/// Forgetting time constant [s] of the estimator's regression (a few heave periods).
pub const MOMENT_TAU_S: f64 = 20.0;
/// Time constant [s] of σ's average.
pub const SIGMA_TAU_S: f64 = 2.0;
/// The estimator publishes once it has watched this long [s] (more than a heave period).
pub const MIN_OBSERVED_S: f64 = 10.0;
/// Below this RMS displacement [m] the deck is taken as still (ω is not observable).
pub const STILL_RMS_M: f64 = 0.01;
/// The lead [s] of the predictions σ is measured on, and the regression's lag.
const CHECK_AHEAD_S: f64 = 1.0;

/// The boat's heave estimator (see the module docs). Feed it every height sample with
/// [`HeaveEstimator::observe`]; [`HeaveEstimator::estimate`] is `None` until it has watched
/// for [`MIN_OBSERVED_S`].
///
/// A harmonic heave about a mean c obeys `z̈ = −ω²(z − c)`; integrated over a lag L,
/// `ż(t) − ż(t−L) = −ω²·∫(z − c)dt`. With `y = Δż`, `x = ∫z dt` (trapezoids) the samples
/// satisfy `y = a·x + b·L` exactly, `a = −ω²`, `b = ω²c`: a linear least-squares problem
/// in (a, b) with exponentially forgotten sums. No differentiation, exact for any window,
/// and the mean comes with it.
#[derive(Clone, Debug, Default)]
pub struct HeaveEstimator {
    first_s: Option<f64>,
    last: Option<(f64, f64, f64)>,
    /// Samples of the last CHECK_AHEAD_S: time, rate and the running integral of z.
    window: std::collections::VecDeque<(f64, f64, f64)>,
    integral: f64,
    /// Forgotten sums Σxx, Σxl, Σll, Σxy, Σly of the regression, and Σz, Σz², Σ1 for the
    /// RMS displacement.
    sums: [f64; 5],
    moments: [f64; 3],
    /// Estimates made about CHECK_AHEAD_S ago, oldest first, to score against the truth.
    pending: std::collections::VecDeque<DeckMotion>,
    sigma2: Option<f64>,
    scored_s: Option<f64>,
    /// Lowest and highest height seen [m].
    range: Option<(f64, f64)>,
}

impl HeaveEstimator {
    pub fn new() -> Self {
        Self::default()
    }

    /// One sample: time [s], deck height above nominal [m] (up positive) and its rate [m/s].
    /// Non-finite or out-of-order samples are ignored.
    pub fn observe(&mut self, t_s: f64, z_m: f64, vz_mps: f64) {
        if !(t_s.is_finite() && z_m.is_finite() && vz_mps.is_finite()) {
            return;
        }
        let dt = match self.last {
            Some((t, _, _)) if t_s <= t => return,
            Some((t, z, _)) => {
                self.integral += 0.5 * (z + z_m) * (t_s - t);
                t_s - t
            }
            None => 0.0,
        };
        self.first_s.get_or_insert(t_s);
        self.last = Some((t_s, z_m, vz_mps));
        let (lo, hi) = self.range.get_or_insert((z_m, z_m));
        *lo = lo.min(z_m);
        *hi = hi.max(z_m);
        let forget = (-dt / MOMENT_TAU_S).exp();
        for m in &mut self.moments {
            *m *= forget;
        }
        self.moments[0] += 1.0;
        self.moments[1] += z_m;
        self.moments[2] += z_m * z_m;
        self.window.push_back((t_s, vz_mps, self.integral));
        while self.window.len() > 1 && t_s - self.window[1].0 >= CHECK_AHEAD_S {
            self.window.pop_front();
        }
        if let Some(&(t0, v0, i0)) = self.window.front()
            && t_s - t0 >= CHECK_AHEAD_S
        {
            let (x, l, y) = (self.integral - i0, t_s - t0, vz_mps - v0);
            for s in &mut self.sums {
                *s *= forget;
            }
            self.sums[0] += x * x;
            self.sums[1] += x * l;
            self.sums[2] += l * l;
            self.sums[3] += x * y;
            self.sums[4] += l * y;
        }

        // Score the estimates made a second ago against this sample.
        while let Some(old) = self.pending.front() {
            if t_s - old.t_s < CHECK_AHEAD_S {
                break;
            }
            let err = z_m - old.predict(t_s).z_m;
            let since = self.scored_s.map_or(0.0, |s| t_s - s);
            self.scored_s = Some(t_s);
            let a = (since / SIGMA_TAU_S).clamp(0.0, 1.0);
            let s2 = self.sigma2.get_or_insert(err * err);
            *s2 += a * (err * err - *s2);
            self.pending.pop_front();
        }
        if let Some(now) = self.current() {
            let spaced = self
                .pending
                .back()
                .is_none_or(|p| t_s - p.t_s >= 0.25 * CHECK_AHEAD_S);
            if spaced {
                self.pending.push_back(now);
            }
        }
    }

    /// The estimate from the regression at the last sample (σ not yet included).
    fn current(&self) -> Option<DeckMotion> {
        let (t, z, vz) = self.last?;
        let [n, sz, szz] = self.moments;
        let mean = sz / n;
        let rms = (szz / n - mean * mean).max(0.0).sqrt();
        let [xx, xl, ll, xy, ly] = self.sums;
        let det = xx * ll - xl * xl;
        // ω² and the mean from the regression, when it is determined and the deck moves.
        let solved = (rms >= STILL_RMS_M && det > 1e-12 * xx * ll)
            .then(|| ((xy * ll - xl * ly) / det, (xx * ly - xl * xy) / det))
            .filter(|&(a, _)| a < 0.0);
        Some(match solved {
            Some((a, b)) => {
                let w2 = -a;
                let c = b / w2;
                DeckMotion {
                    t_s: t,
                    mean_m: c,
                    z_m: z - c,
                    vz_mps: vz,
                    omega_rps: w2.sqrt(),
                    sigma_m: self.sigma2.map_or(0.0, f64::sqrt),
                }
            }
            // A deck that does not oscillate is held at its mean: what it does is noise,
            // covered by σ.
            None => DeckMotion {
                t_s: t,
                mean_m: mean,
                z_m: 0.0,
                vz_mps: 0.0,
                omega_rps: 0.0,
                sigma_m: self.sigma2.map_or(0.0, f64::sqrt),
            },
        })
    }

    /// The estimate at the last sample. Until the estimator has watched for
    /// [`MIN_OBSERVED_S`] and scored its predictions it is provisional: the deck held at
    /// its mean, with σ the whole height range seen so far, so that the drone keeps above
    /// twice that (at least the amplitude, even from a quarter period) and its margin keeps
    /// it off the deck. `None` before the first sample.
    pub fn estimate(&self) -> Option<DeckMotion> {
        if self.converged() {
            return self.current();
        }
        let (t, _, _) = self.last?;
        let (lo, hi) = self.range?;
        let [n, sz, _] = self.moments;
        Some(DeckMotion {
            t_s: t,
            mean_m: sz / n,
            z_m: 0.0,
            vz_mps: 0.0,
            omega_rps: 0.0,
            sigma_m: hi - lo,
        })
    }

    /// Whether the estimate is past its provisional start.
    pub fn converged(&self) -> bool {
        match (self.last, self.first_s) {
            (Some((t, _, _)), Some(first)) => t - first >= MIN_OBSERVED_S && self.sigma2.is_some(),
            _ => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_estimate_of_a_clean_heave_predicts_it() {
        let truth = Heave {
            amplitude_m: 0.5,
            period_s: 8.0,
            phase_rad: 1.0,
        };
        let mut e = HeaveEstimator::new();
        let mut t = 0.0;
        while t < 60.0 {
            let (z, v) = truth.at(t);
            e.observe(t, z, v);
            t += 0.05;
        }
        let est = e.estimate().unwrap();
        let w = std::f64::consts::TAU / 8.0;
        assert!((est.omega_rps - w).abs() < 0.02 * w, "{est:?}");
        assert!((est.amplitude_m() - 0.5).abs() < 0.03, "{est:?}");
        for tau in [0.0, 1.0, 2.0, 3.0] {
            let p = est.predict(est.t_s + tau);
            let (z, v) = truth.at(est.t_s + tau);
            assert!((p.z_m - z).abs() < 0.05, "tau {tau}: {p:?} vs {z}");
            assert!((p.vz_mps - v).abs() < 0.05, "tau {tau}: {p:?} vs {v}");
        }
        assert!(est.sigma_m < 0.03, "{est:?}");
    }

    #[test]
    fn a_still_deck_is_held_and_nothing_is_published_too_early() {
        let mut e = HeaveEstimator::new();
        for i in 0..100 {
            e.observe(i as f64 * 0.05, 0.2, 0.0);
        }
        assert!(!e.converged(), "5 s is too early");
        let early = e.estimate().unwrap();
        assert_eq!((early.z_m, early.omega_rps, early.sigma_m), (0.0, 0.0, 0.0));
        for i in 100..400 {
            e.observe(i as f64 * 0.05, 0.2, 0.0);
        }
        let est = e.estimate().unwrap();
        assert_eq!(est.omega_rps, 0.0);
        assert!((est.mean_m - 0.2).abs() < 1e-9, "{est:?}");
        let p = est.predict(est.t_s + 2.0);
        assert!(p.z_m.abs() < 1e-9 && p.vz_mps == 0.0, "{p:?}");
    }

    #[test]
    fn a_provisional_estimate_covers_the_heave_seen_so_far() {
        let truth = Heave {
            amplitude_m: 0.5,
            period_s: 8.0,
            phase_rad: 0.0,
        };
        let mut e = HeaveEstimator::new();
        // A quarter period: from the mean up to the crest.
        for i in 0..=40 {
            let t = i as f64 * 0.05;
            let (z, v) = truth.at(t);
            e.observe(t, z, v);
        }
        assert!(!e.converged());
        let est = e.estimate().unwrap();
        assert!(est.crest_m() >= 0.5, "{est:?}");
        assert!(est.predict(est.t_s + 1.0).margin_m >= 0.5, "{est:?}");
    }

    #[test]
    fn bad_samples_are_ignored() {
        let mut e = HeaveEstimator::new();
        e.observe(0.0, 0.0, 0.0);
        e.observe(f64::NAN, 1.0, 0.0);
        e.observe(0.05, f64::INFINITY, 0.0);
        e.observe(-1.0, 0.0, 0.0);
        assert_eq!(e.last, Some((0.0, 0.0, 0.0)));
    }
}
