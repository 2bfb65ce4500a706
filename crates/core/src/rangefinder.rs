//! Height above the deck from a downward rangefinder (MAVLink DISTANCE_SENSOR), as a
//! correction of the autopilot's own height estimate.
//!
//! The controller's vertical state is the autopilot's height (LOCAL_POSITION_NED) above the
//! deck. A barometric or GPS height can be off by most of a metre near the end of a descent
//! (the real PX4 SIH's EKF read 0.4–0.8 m high through its last metres, so a landing
//! planned to meet the deck at −0.15 m/s met it at −0.57 m/s); the last decimetres need
//! better. Over the deck a downward rangefinder measures exactly the height that matters.
//!
//! The correction is a bias, not a switch: `bias` follows (estimate − range·cos tilt) through
//! a first-order filter (time constant [`BIAS_TAU_S`]) while a fresh, in-range reading is
//! taken over the deck, and is held otherwise (the estimate's error drifts slowly). The
//! corrected height is `estimate − bias`: continuous.
//!
//! The climb rate is corrected too. PX4 SIH's estimated climb rate disagreed with the truth by
//! 0.15–0.45 m/s through the last metre (its height estimate, pulled toward the rangefinder,
//! moved at one rate and its velocity state at another), both ways: the daemon's own climb
//! loop, told −0.1 m/s while the drone fell at −0.3, met the deck at −0.35 to −0.41 m/s in 3
//! of 30 Monte Carlo landings (`docs/reliability.md`). A second-order observer takes the
//! reported climb rate (relative to the deck) as its input and the range as its measurement,
//! and estimates the rate's bias (bandwidth [`CLIMB_OMEGA_RAD_S`], critically damped); the
//! controller flies the rate less the bias. Replayed on those flights' logs, the corrected
//! rate was within 0.05–0.1 m/s of the truth where the estimate was 0.15–0.45 off. When the
//! readings stop the correction fades (time constant [`CLIMB_FADE_TAU_S`]): a velocity's
//! error does not last as a height's does.
//!
//! Off the deck the rangefinder sees the water (or, in a SITL, the ground) and is not used.
//! Without a rangefinder nothing changes.

use crate::observer::BiasObserver;

/// A reading older than this is not used [s].
pub const RANGE_FRESH_S: f64 = 0.2;
/// Time constant of the bias filter [s].
pub const BIAS_TAU_S: f64 = 0.3;
/// Readings are used below this height [m] (a rangefinder's useful range over a deck).
pub const USE_BELOW_M: f64 = 8.0;
/// ... and while the drone tilts less than this [rad] (the beam then hits near the nadir).
pub const MAX_TILT_RAD: f64 = 0.35;
/// Bandwidth ω of the climb-rate observer [rad/s]: its bias is followed within about
/// 2/ω ≈ 0.7 s (a step of bias 80 % within 1 s), about the time a landing takes over
/// its last 0.2 m.
pub const CLIMB_OMEGA_RAD_S: f64 = 3.0;
/// Once no reading is used, the climb-rate correction fades with this time constant [s].
pub const CLIMB_FADE_TAU_S: f64 = 1.0;
/// The largest climb-rate correction [m/s].
pub const CLIMB_BIAS_LIMIT_MPS: f64 = 1.0;
/// Readings used further apart than this [s] start the observer's height afresh.
const CLIMB_GAP_S: f64 = 0.5;

/// The correction's state.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DeckHeight {
    /// Last valid downward reading: time [s], distance [m].
    range: Option<(f64, f64)>,
    /// Estimate minus measured height [m], once a reading has been used.
    bias: Option<f64>,
    /// Time [s] of the last update of `bias`.
    updated_at: Option<f64>,
    /// Largest |bias| so far [m] (for the report).
    max_correction_m: f64,
    /// Readings used.
    used: u64,
    /// The climb-rate observer: the time [s] of the last reading it took, its predicted
    /// height there [m] and the reported climb rate then [m/s].
    climb: Option<(f64, f64, f64)>,
    /// The climb rate's estimated bias (reported − what the range shows) [m/s], and when it
    /// was last updated or faded [s].
    climb_bias: f64,
    climb_bias_at: Option<f64>,
    /// Largest |climb bias| so far [m/s].
    max_climb_correction_mps: f64,
}

/// The height and climb rate above the deck, corrected.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Corrected {
    pub height_m: f64,
    pub climb_mps: f64,
}

/// What the downward rangefinder did to the height estimate.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct RangefinderReport {
    /// Readings used over the deck.
    pub readings_used: u64,
    /// Largest correction (estimate − measured) [m], and the last.
    pub max_correction_m: f64,
    pub last_correction_m: f64,
    /// Largest climb-rate correction (reported − what the range shows) [m/s], and the last.
    pub max_climb_correction_mps: f64,
    pub last_climb_correction_mps: f64,
}

impl DeckHeight {
    /// One DISTANCE_SENSOR reading [cm] with its limits [cm]; only downward sensors
    /// (`downward`) and readings inside the limits count.
    pub fn on_reading(
        &mut self,
        t: f64,
        distance_cm: u16,
        min_cm: u16,
        max_cm: u16,
        downward: bool,
    ) {
        if downward && distance_cm >= min_cm && distance_cm <= max_cm && max_cm > 0 {
            self.range = Some((t, f64::from(distance_cm) * 1e-2));
        }
    }

    /// The height and climb rate above the deck at `t`: the autopilot's `estimate_m` and
    /// `climb_mps` (both relative to the deck) corrected by their biases, updated first if a
    /// fresh reading is there and the drone is `over_deck` and nearly level (`roll`,
    /// `pitch` [rad]).
    pub fn correct(
        &mut self,
        t: f64,
        estimate_m: f64,
        climb_mps: f64,
        roll: f64,
        pitch: f64,
        over_deck: bool,
    ) -> Corrected {
        let tilt_cos = roll.cos() * pitch.cos();
        let fresh = self
            .range
            .filter(|(at, _)| t - at <= RANGE_FRESH_S && t >= *at);
        match fresh {
            Some((at, range))
                if over_deck
                    && tilt_cos >= MAX_TILT_RAD.cos()
                    && range * tilt_cos <= USE_BELOW_M
                    && estimate_m.is_finite() =>
            {
                let measured = range * tilt_cos;
                let innovation = estimate_m - measured;
                let dt = self.updated_at.map_or(0.0, |u| (t - u).max(0.0));
                // The first reading starts the filter at zero: the height never jumps.
                let (bias, alpha) = match self.bias {
                    None => (0.0, 0.0),
                    Some(b) => (b, dt / (BIAS_TAU_S + dt)),
                };
                let next = bias + alpha * (innovation - bias);
                self.bias = Some(next);
                self.updated_at = Some(t);
                self.used += 1;
                self.max_correction_m = self.max_correction_m.max(next.abs());
                if climb_mps.is_finite() {
                    self.observe_climb(at, measured, climb_mps);
                    self.climb_bias_at = Some(t);
                }
            }
            _ => self.fade_climb(t),
        }
        Corrected {
            height_m: estimate_m - self.bias.unwrap_or(0.0),
            climb_mps: climb_mps - self.climb_bias,
        }
    }

    /// One reading (taken at `at` [s], `measured` [m]) into the climb-rate observer
    /// (`crate::observer`), with the reported climb rate now. The same reading again changes
    /// nothing.
    fn observe_climb(&mut self, at: f64, measured: f64, climb_mps: f64) {
        const OBSERVER: BiasObserver = BiasObserver {
            omega_rad_s: CLIMB_OMEGA_RAD_S,
            limit: CLIMB_BIAS_LIMIT_MPS,
        };
        self.climb = match self.climb {
            Some((last, _, _)) if at == last => return,
            Some((last, predicted, climb_last)) if at > last && at - last <= CLIMB_GAP_S => {
                let next;
                (next, self.climb_bias) = OBSERVER.step(
                    predicted,
                    (climb_last, climb_mps),
                    self.climb_bias,
                    measured,
                    at - last,
                );
                self.max_climb_correction_mps =
                    self.max_climb_correction_mps.max(self.climb_bias.abs());
                Some((at, next, climb_mps))
            }
            // The first reading, or after a gap: the height starts afresh, the bias stays.
            _ => Some((at, measured, climb_mps)),
        };
    }

    /// No reading used at `t`: the climb-rate correction fades toward none.
    fn fade_climb(&mut self, t: f64) {
        if let Some(at) = self.climb_bias_at {
            let dt = (t - at).max(0.0);
            self.climb_bias *= (-dt / CLIMB_FADE_TAU_S).exp();
            self.climb_bias_at = Some(t);
        }
    }

    /// The bias now [m] (estimate − measured), if a reading has been used.
    pub fn bias_m(&self) -> Option<f64> {
        self.bias
    }

    /// What the correction did, once a reading has been used.
    pub fn report(&self) -> Option<RangefinderReport> {
        self.bias.map(|last| RangefinderReport {
            readings_used: self.used,
            max_correction_m: self.max_correction_m,
            last_correction_m: last,
            max_climb_correction_mps: self.max_climb_correction_mps,
            last_climb_correction_mps: self.climb_bias,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An estimate 0.7 m high, a rangefinder reading the truth: the corrected height
    /// converges on the truth within a second, and moves continuously.
    #[test]
    fn a_biased_estimate_converges_on_the_rangefinder_over_the_deck() {
        let mut d = DeckHeight::default();
        let (ts, mut truth) = (0.05, 3.0);
        let mut last: Option<f64> = None;
        for k in 0..40 {
            let t = k as f64 * ts;
            truth -= 0.3 * ts;
            d.on_reading(t, (truth * 100.0) as u16, 10, 4000, true);
            let h = d.correct(t, truth + 0.7, -0.3, 0.05, -0.05, true).height_m;
            if let Some(prev) = last {
                assert!((h - prev).abs() < 0.15, "step {k}: jumped {prev} -> {h}");
            }
            last = Some(h);
        }
        let h = last.unwrap();
        assert!((h - truth).abs() < 0.05, "corrected {h}, truth {truth}");
        assert!((d.bias_m().unwrap() - 0.7).abs() < 0.05);
    }

    #[test]
    fn off_the_deck_stale_out_of_range_or_tilted_readings_are_not_used() {
        let mut d = DeckHeight::default();
        d.on_reading(0.0, 100, 10, 4000, true);
        assert_eq!(
            d.correct(0.0, 1.7, 0.0, 0.0, 0.0, false).height_m,
            1.7,
            "off the deck"
        );
        assert_eq!(
            d.correct(0.5, 1.7, 0.0, 0.0, 0.0, true).height_m,
            1.7,
            "stale"
        );
        d.on_reading(1.0, 100, 10, 4000, true);
        assert_eq!(
            d.correct(1.0, 1.7, 0.0, 0.6, 0.0, true).height_m,
            1.7,
            "tilted"
        );
        d.on_reading(2.0, 65_532, 10, 4000, true);
        assert_eq!(
            d.correct(2.0, 1.7, 0.0, 0.0, 0.0, true).height_m,
            1.7,
            "beyond its maximum"
        );
        d.on_reading(3.0, 100, 10, 4000, false);
        assert_eq!(
            d.correct(3.0, 1.7, 0.0, 0.0, 0.0, true).height_m,
            1.7,
            "not downward"
        );
        assert_eq!(d.used, 0);
    }

    #[test]
    fn the_bias_is_held_when_the_readings_stop() {
        let mut d = DeckHeight::default();
        for k in 0..100 {
            let t = k as f64 * 0.05;
            d.on_reading(t, 100, 10, 4000, true);
            d.correct(t, 1.5, 0.0, 0.0, 0.0, true);
        }
        let b = d.bias_m().unwrap();
        assert!((b - 0.5).abs() < 0.01, "{b}");
        // No readings for 2 s: the same bias.
        assert!((d.correct(7.0, 1.2, 0.0, 0.0, 0.0, true).height_m - (1.2 - b)).abs() < 1e-12);
    }

    /// Flies `for_s` at 20 Hz from `h0` at the true climb rate `w_true(t)`, the rangefinder
    /// reading the truth at 50 Hz in whole centimetres (as DISTANCE_SENSOR carries it), the
    /// autopilot reporting `w_true + bias`; the corrected climb rates, one per step.
    fn descend(
        d: &mut DeckHeight,
        from_s: f64,
        for_s: f64,
        h0: f64,
        w_true: impl Fn(f64) -> f64,
        bias: f64,
    ) -> Vec<(f64, f64, f64)> {
        let (mut h, mut out) = (h0, Vec::new());
        let dt = 0.01;
        for k in 1..=(for_s / dt).round() as usize {
            let t = from_s + k as f64 * dt;
            h += w_true(t) * dt;
            if k % 2 == 0 {
                d.on_reading(t, (h * 100.0).round() as u16, 10, 4000, true);
            }
            if k % 5 == 0 {
                let c = d.correct(t, h + 0.4, w_true(t) + bias, 0.0, 0.0, true);
                out.push((t, w_true(t), c.climb_mps));
            }
        }
        out
    }

    #[test]
    fn a_climb_rate_that_disagrees_with_the_range_is_flown_as_the_range_shows() {
        // PX4 SIH's last metre: the drone falls at 0.3 m/s, the autopilot says 0.1.
        let mut d = DeckHeight::default();
        let out = descend(&mut d, 0.0, 2.0, 1.0, |_| -0.3, 0.2);
        let after = |s: f64| out.iter().filter(move |(t, _, _)| *t >= s);
        for &(t, truth, flown) in after(1.5) {
            assert!(
                (flown - truth).abs() < 0.03,
                "{t:.2} s: flown {flown}, truth {truth}"
            );
        }
        // A step of bias is 80 % followed after 1 s (1 − (1 + ωt)·e^(−ωt), ω = 3 rad/s).
        let (_, _, at_1) = *after(1.0).next().unwrap();
        assert!(at_1 < -0.25, "{at_1}");
        let r = d.report().unwrap();
        assert!((r.last_climb_correction_mps - 0.2).abs() < 0.04, "{r:?}");
        // The other way round: reported faster than it is.
        let mut d = DeckHeight::default();
        let out = descend(&mut d, 0.0, 2.0, 1.0, |_| -0.1, -0.4);
        let (_, truth, flown) = *out.last().unwrap();
        assert!((flown - truth).abs() < 0.04, "flown {flown}, truth {truth}");
    }

    #[test]
    fn an_agreeing_climb_rate_passes_through_unchanged() {
        // A descent that slows from 0.8 to 0.15 m/s and wobbles: reported exactly.
        let mut d = DeckHeight::default();
        let w = |t: f64| -0.15 - 0.65 * (-t).exp() + 0.1 * (4.0 * t).sin();
        let out = descend(&mut d, 0.0, 3.0, 2.0, w, 0.0);
        for &(t, truth, flown) in &out {
            // A reported change passes straight through; only the centimetre steps show.
            assert!(
                (flown - truth).abs() < 0.03,
                "{t:.2} s: flown {flown}, truth {truth}"
            );
        }
        assert!(d.report().unwrap().max_climb_correction_mps < 0.03);
    }

    #[test]
    fn the_climb_correction_fades_when_the_readings_stop() {
        let mut d = DeckHeight::default();
        descend(&mut d, 0.0, 2.0, 1.0, |_| -0.3, 0.2);
        let b = d.report().unwrap().last_climb_correction_mps;
        assert!(b > 0.15, "{b}");
        // Off the deck for 3 s (1 s time constant): a twentieth of it is left.
        let mut left = 0.0;
        for k in 1..=60 {
            let t = 2.0 + f64::from(k) * 0.05;
            left = -0.1 - d.correct(t, 0.5, -0.1, 0.0, 0.0, false).climb_mps;
        }
        assert!(
            left.abs() < 0.06 * b && left.abs() > 0.03 * b,
            "{left} of {b}"
        );
        // Back over the deck after the gap: the height starts afresh, no jump in the rate.
        d.on_reading(5.05, 50, 10, 4000, true);
        let c = d.correct(5.05, 0.9, -0.1, 0.0, 0.0, true);
        assert!((c.climb_mps + 0.1 + left).abs() < 0.01, "{c:?}");
    }
}
