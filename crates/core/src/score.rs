//! Scoring a landing from the truth: one scorer for every flight — the local simulation, the
//! built-in SITL and the real autopilots — fed the simulator's true states while the daemon
//! flies. What it tells: the deepest entry into the unsafe region (SPEC §3), the touchdown
//! (the first sample at the landed height: when, how fast, how far from the deck's centre),
//! the contact (the climb rate the instant before the vehicle met the deck), and the smallest
//! margin over the touchdown speed limits.
//!
//! The driver decides what a sample is: heights and climb rates relative to the deck (which
//! may heave), the distance to the deck's centre if it knows where the deck is, and whether
//! the vehicle touches it.

use serde::Serialize;

use crate::config::Config;
use crate::safety::{SAFE_VIOLATION_M, SafetyGeometry};

/// One true state of the drone relative to the deck.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruthSample {
    /// When [s], in the driver's time base.
    pub t_s: f64,
    /// Horizontal distance to the deck's centre [m] (`None`: the deck is not known yet).
    pub distance_m: Option<f64>,
    /// Height above the deck [m].
    pub height_m: f64,
    /// Climb rate relative to the deck [m/s] (positive up).
    pub climb_mps: f64,
    /// Climb rate in the shared frame [m/s] (the cruise-descent limit is absolute).
    pub absolute_climb_mps: f64,
    /// The vehicle is touching the deck (or the ground, or the water).
    pub in_contact: bool,
}

/// The first sample at the landed height.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Touchdown {
    pub t_s: f64,
    /// Climb rate relative to the deck [m/s].
    pub climb_mps: f64,
    /// Distance to the deck's centre [m].
    pub distance_m: f64,
}

/// The score so far.
#[derive(Clone, Debug)]
pub struct LandingScore {
    geometry: SafetyGeometry,
    landed_height_m: f64,
    landing_radius_m: f64,
    max_violation_m: f64,
    max_vertical_violation_m: f64,
    min_touchdown_margin_mps: f64,
    touchdown: Option<Touchdown>,
    contact_mps: Option<f64>,
    last_airborne_climb_mps: Option<f64>,
}

impl LandingScore {
    pub fn new(config: &Config) -> Self {
        Self {
            geometry: SafetyGeometry::new(config),
            landed_height_m: config.safety.landed_height_m,
            landing_radius_m: config.safety.dl_m,
            max_violation_m: 0.0,
            max_vertical_violation_m: 0.0,
            min_touchdown_margin_mps: f64::INFINITY,
            touchdown: None,
            contact_mps: None,
            last_airborne_climb_mps: None,
        }
    }

    /// Takes one true state. The contact is watched throughout; the safety figures and the
    /// touchdown up to the touchdown (what follows is the autopilot's landing).
    pub fn sample(&mut self, s: &TruthSample) {
        if self.contact_mps.is_none() {
            if s.in_contact {
                self.contact_mps = self.last_airborne_climb_mps;
            } else {
                self.last_airborne_climb_mps = Some(s.climb_mps);
            }
        }
        if self.touchdown.is_some() {
            return;
        }
        let Some(d) = s.distance_m else { return };
        let g = &self.geometry;
        self.max_violation_m = self.max_violation_m.max(g.penetration(d, s.height_m));
        self.max_vertical_violation_m = self
            .max_vertical_violation_m
            .max(g.violation(d, s.height_m));
        self.min_touchdown_margin_mps = self
            .min_touchdown_margin_mps
            .min(g.touchdown_margin_on_deck(s.height_m, s.climb_mps, s.absolute_climb_mps));
        if s.height_m <= self.landed_height_m {
            self.touchdown = Some(Touchdown {
                t_s: s.t_s,
                climb_mps: s.climb_mps,
                distance_m: d,
            });
        }
    }

    /// The deepest entry into the unsafe region [m]: the Euclidean distance to the safe set
    /// in the (distance, height) plane (0: never entered).
    pub fn max_violation_m(&self) -> f64 {
        self.max_violation_m
    }

    /// The same measured straight down (≥ the above).
    pub fn max_vertical_violation_m(&self) -> f64 {
        self.max_vertical_violation_m
    }

    /// The smallest margin of the climb rate over the touchdown limits [m/s] (negative:
    /// violated; infinite before any sample with a known deck).
    pub fn min_touchdown_margin_mps(&self) -> f64 {
        self.min_touchdown_margin_mps
    }

    pub fn touchdown(&self) -> Option<Touchdown> {
        self.touchdown
    }

    /// The climb rate relative to the deck the instant before contact [m/s].
    pub fn contact_mps(&self) -> Option<f64> {
        self.contact_mps
    }

    /// At the landed height within the landing radius of the deck's centre.
    pub fn landed(&self) -> bool {
        self.touchdown
            .is_some_and(|t| t.distance_m <= self.landing_radius_m)
    }

    /// Landed with no entry into the unsafe region beyond [`SAFE_VIOLATION_M`].
    pub fn landed_safely(&self) -> bool {
        self.landed() && self.max_violation_m <= SAFE_VIOLATION_M
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(t_s: f64, d: f64, h: f64, w: f64) -> TruthSample {
        TruthSample {
            t_s,
            distance_m: Some(d),
            height_m: h,
            climb_mps: w,
            absolute_climb_mps: w,
            in_contact: h <= 0.0,
        }
    }

    #[test]
    fn a_descent_inside_the_cone_touches_down_and_meets_the_deck() {
        let mut s = LandingScore::new(&Config::default());
        for (i, h) in [3.0, 1.0, 0.3, 0.05, 0.01, 0.0].iter().enumerate() {
            s.sample(&at(i as f64, 0.2, *h, -0.1 - 0.01 * i as f64));
        }
        let t = s.touchdown().expect("touched down");
        assert_eq!((t.t_s, t.distance_m), (3.0, 0.2));
        assert!((t.climb_mps + 0.13).abs() < 1e-12);
        // Contact: the sample before the deck, not the one at it.
        assert!((s.contact_mps().unwrap() + 0.14).abs() < 1e-12);
        assert_eq!(s.max_violation_m(), 0.0);
        assert!(s.landed_safely());
    }

    #[test]
    fn low_and_far_is_a_violation_and_off_the_deck_is_no_landing() {
        let mut s = LandingScore::new(&Config::default());
        // hs 5 m, ds 2 m: 1 m up at 10 m away is 4 m below the safe height (straight down).
        s.sample(&at(0.0, 10.0, 1.0, -0.5));
        assert!((s.max_vertical_violation_m() - 4.0).abs() < 1e-9);
        assert!(s.max_violation_m() > 0.0 && s.max_violation_m() <= 4.0);
        s.sample(&at(1.0, 10.0, 0.05, -0.5));
        assert!(s.touchdown().is_some());
        assert!(!s.landed(), "10 m from the deck's centre");
        assert!(s.min_touchdown_margin_mps() < 0.0, "−0.5 m/s at 5 cm");
    }

    #[test]
    fn an_unknown_deck_scores_only_the_contact() {
        let mut s = LandingScore::new(&Config::default());
        s.sample(&TruthSample {
            distance_m: None,
            ..at(0.0, 0.0, 0.05, -0.2)
        });
        assert_eq!(s.touchdown(), None);
        assert!(s.min_touchdown_margin_mps().is_infinite());
    }
}
