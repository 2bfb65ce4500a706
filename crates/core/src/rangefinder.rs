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
//! corrected height is `estimate − bias`: continuous, with the autopilot's own climb rate.
//! Off the deck the rangefinder sees the water (or, in a SITL, the ground) and is not used.
//! Without a rangefinder nothing changes.

/// A reading older than this is not used [s].
pub const RANGE_FRESH_S: f64 = 0.2;
/// Time constant of the bias filter [s].
pub const BIAS_TAU_S: f64 = 0.3;
/// Readings are used below this height [m] (a rangefinder's useful range over a deck).
pub const USE_BELOW_M: f64 = 8.0;
/// ... and while the drone tilts less than this [rad] (the beam then hits near the nadir).
pub const MAX_TILT_RAD: f64 = 0.35;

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
}

/// What the downward rangefinder did to the height estimate.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct RangefinderReport {
    /// Readings used over the deck.
    pub readings_used: u64,
    /// Largest correction (estimate − measured) [m], and the last.
    pub max_correction_m: f64,
    pub last_correction_m: f64,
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

    /// The height above the deck at `t`: the autopilot's `estimate_m` corrected by the
    /// bias, updated first if a fresh reading is there and the drone is `over_deck` and
    /// nearly level (`roll`, `pitch` [rad]).
    pub fn correct(
        &mut self,
        t: f64,
        estimate_m: f64,
        roll: f64,
        pitch: f64,
        over_deck: bool,
    ) -> f64 {
        let tilt_cos = roll.cos() * pitch.cos();
        let fresh = self
            .range
            .filter(|(at, _)| t - at <= RANGE_FRESH_S && t >= *at);
        if let Some((_, range)) = fresh
            && over_deck
            && tilt_cos >= MAX_TILT_RAD.cos()
            && range * tilt_cos <= USE_BELOW_M
            && estimate_m.is_finite()
        {
            let innovation = estimate_m - range * tilt_cos;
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
        }
        estimate_m - self.bias.unwrap_or(0.0)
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
            let h = d.correct(t, truth + 0.7, 0.05, -0.05, true);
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
        assert_eq!(d.correct(0.0, 1.7, 0.0, 0.0, false), 1.7, "off the deck");
        assert_eq!(d.correct(0.5, 1.7, 0.0, 0.0, true), 1.7, "stale");
        d.on_reading(1.0, 100, 10, 4000, true);
        assert_eq!(d.correct(1.0, 1.7, 0.6, 0.0, true), 1.7, "tilted");
        d.on_reading(2.0, 65_532, 10, 4000, true);
        assert_eq!(
            d.correct(2.0, 1.7, 0.0, 0.0, true),
            1.7,
            "beyond its maximum"
        );
        d.on_reading(3.0, 100, 10, 4000, false);
        assert_eq!(d.correct(3.0, 1.7, 0.0, 0.0, true), 1.7, "not downward");
        assert_eq!(d.used, 0);
    }

    #[test]
    fn the_bias_is_held_when_the_readings_stop() {
        let mut d = DeckHeight::default();
        for k in 0..100 {
            let t = k as f64 * 0.05;
            d.on_reading(t, 100, 10, 4000, true);
            d.correct(t, 1.5, 0.0, 0.0, true);
        }
        let b = d.bias_m().unwrap();
        assert!((b - 0.5).abs() < 0.01, "{b}");
        // No readings for 2 s: the same bias.
        assert!((d.correct(7.0, 1.2, 0.0, 0.0, true) - (1.2 - b)).abs() < 1e-12);
    }
}
