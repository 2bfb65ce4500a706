//! The safe region and touchdown limits of SPEC §3, as plain functions of (d, h, w).
//!
//! The MPC uses [`SafetyGeometry::min_height`] as a per-stage lower bound on h; the
//! simulators and log review use the same functions to score true trajectories.

use crate::config::Config;
use serde::Serialize;

/// Largest entry into the unsafe region [m] that still counts as safe: the one pass/fail
/// bound of every verdict (`sitl`, `simulate`, `review`, `bench`).
pub const SAFE_VIOLATION_M: f64 = 0.05;
/// A setpoint gap longer than this while the drone is under control fails the stream [ms].
pub const MAX_SAFE_GAP_MS: f64 = 100.0;
/// The setpoint rate must be within this of the control rate 1/Ts [Hz].
pub const RATE_TOLERANCE_HZ: f64 = 1.0;

/// Whether a setpoint stream of `rate_hz` with its longest gap `gap_ms` is good for the
/// sampling time `ts_s`: the control rate ± [`RATE_TOLERANCE_HZ`], no gap over
/// [`MAX_SAFE_GAP_MS`].
pub fn stream_ok(rate_hz: f64, gap_ms: f64, ts_s: f64) -> bool {
    (rate_hz - 1.0 / ts_s).abs() <= RATE_TOLERANCE_HZ && gap_ms <= MAX_SAFE_GAP_MS
}

/// The landing geometry and touchdown limits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SafetyGeometry {
    /// Safe height away from the boat [m].
    pub hs: f64,
    /// Safe landing distance [m]: inside it (b = 1) the drone may descend.
    pub ds: f64,
    /// Landing-platform radius [m], `dl < ds`.
    pub dl: f64,
    /// Lowest vertical velocity [m/s], < 0.
    pub wmin: f64,
    /// Descent speed allowed at touchdown [m/s], < 0.
    pub wmin_land: f64,
    /// Touchdown cone slope [1/s].
    pub k1: f64,
    /// How far above the lowest safe height the vertical plan keeps [m] (constraint back-off).
    pub plan_margin: f64,
}

impl SafetyGeometry {
    pub fn new(config: &Config) -> Self {
        Self {
            hs: config.safety.hs_m,
            ds: config.safety.ds_m,
            dl: config.safety.dl_m,
            wmin: config.uav.wmin_mps,
            wmin_land: config.uav.wmin_land_mps,
            k1: config.uav.k1_per_s,
            plan_margin: config.safety.plan_margin_m,
        }
    }

    /// The binary b of (3.11): whether a horizontal distance `d` is inside the safe landing distance.
    pub fn in_landing_zone(&self, d: f64) -> bool {
        d < self.ds
    }

    /// The lowest safe height above the deck at horizontal distance `d` (constraint 3.11):
    /// `hs` outside ds, the cone `hs (d - dl)/(ds - dl)` inside. Continuous at d = ds, and
    /// negative (no bound above the deck) inside the platform radius dl.
    pub fn min_height(&self, d: f64) -> f64 {
        if self.in_landing_zone(d) {
            self.hs * (d - self.dl) / (self.ds - self.dl)
        } else {
            self.hs
        }
    }

    /// How far [m] below the lowest safe height the point (d, h) is; 0 when safe.
    /// This is the vertical depth into the unsafe region, an upper bound on the distance
    /// to the safe set.
    pub fn violation(&self, d: f64, h: f64) -> f64 {
        (self.min_height(d) - h).max(0.0)
    }

    /// How far [m] the point (d, h) lies inside the unsafe region: its Euclidean distance
    /// to the safe set in the (distance, height) half-plane; 0 when safe. Inside the cone
    /// this is the vertical depth shrunk by the cone's steepness (slope hs/(ds − dl) = 5 with
    /// the defaults), since moving toward the deck is as good a way out as climbing.
    pub fn penetration(&self, d: f64, h: f64) -> f64 {
        if self.violation(d, h) == 0.0 {
            return 0.0;
        }
        // The boundary is the polyline (dl', …) → (ds, hs) → (∞, hs), with the cone
        // continued below the deck down to d = 0. Distance to each piece; take the nearest.
        let seg = |a: (f64, f64), b: (f64, f64)| {
            let (vx, vy) = (b.0 - a.0, b.1 - a.1);
            let t = (((d - a.0) * vx + (h - a.1) * vy) / (vx * vx + vy * vy)).clamp(0.0, 1.0);
            (d - a.0 - t * vx).hypot(h - a.1 - t * vy)
        };
        let cone_start = (0.0, self.min_height(0.0));
        let corner = (self.ds, self.hs);
        let far = (d.max(self.ds) + 1.0, self.hs);
        seg(cone_start, corner).min(seg(corner, far))
    }

    /// The lowest vertical velocity allowed at height `h` (3.12, 3.13).
    pub fn min_climb(&self, h: f64) -> f64 {
        self.wmin.max(-self.k1 * h + self.wmin_land)
    }

    /// Margin [m/s] of the vertical velocity `w` over the touchdown limits at height `h`;
    /// negative when the drone descends faster than allowed.
    pub fn touchdown_margin(&self, h: f64, w: f64) -> f64 {
        w - self.min_climb(h)
    }

    /// The same over a moving deck: the descent limit `wmin` bounds the drone's own climb
    /// rate `w`, the touchdown cone its height `h_rel` and climb rate `w_rel` relative to
    /// the deck. Equal to [`Self::touchdown_margin`] on a still deck.
    pub fn touchdown_margin_on_deck(&self, h_rel: f64, w_rel: f64, w: f64) -> f64 {
        (w - self.wmin).min(w_rel - (-self.k1 * h_rel + self.wmin_land))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geometry() -> SafetyGeometry {
        SafetyGeometry::new(&Config::default())
    }

    #[test]
    fn safe_height_is_continuous_at_the_landing_distance() {
        let g = geometry();
        assert!((g.min_height(g.ds - 1e-9) - g.hs).abs() < 1e-6);
        assert_eq!(g.min_height(g.ds), g.hs);
        assert_eq!(g.min_height(g.dl), 0.0);
        assert!(g.min_height(0.0) < 0.0);
    }

    #[test]
    fn violation_is_depth_below_the_bound() {
        let g = geometry();
        assert_eq!(g.violation(10.0, 6.0), 0.0);
        assert!((g.violation(10.0, 4.0) - 1.0).abs() < 1e-12);
        // Halfway between dl and ds the cone is at hs/2.
        let mid = 0.5 * (g.dl + g.ds);
        assert!((g.violation(mid, 0.0) - g.hs / 2.0).abs() < 1e-12);
        assert_eq!(g.violation(0.5 * g.dl, 0.0), 0.0);
    }

    #[test]
    fn penetration_is_the_distance_to_the_safe_set() {
        let g = geometry();
        assert_eq!(g.penetration(10.0, 6.0), 0.0);
        // Far out, below hs: straight up is nearest.
        assert!((g.penetration(10.0, 4.0) - 1.0).abs() < 1e-12);
        // Inside the cone: the nearest boundary point is on the cone, not above.
        let mid = 0.5 * (g.dl + g.ds);
        let slope = g.hs / (g.ds - g.dl);
        let vertical = g.violation(mid, 0.0);
        let p = g.penetration(mid, 0.0);
        assert!(
            (p - vertical / (1.0 + slope * slope).sqrt()).abs() < 1e-9,
            "{p} vs {vertical}"
        );
        assert!(p < vertical);
    }

    #[test]
    fn touchdown_limit_tightens_near_the_deck() {
        let g = geometry();
        assert_eq!(g.min_climb(100.0), g.wmin);
        assert!((g.min_climb(0.0) - g.wmin_land).abs() < 1e-12);
        assert!(g.touchdown_margin(0.0, -0.35) < 0.0);
        assert!(g.touchdown_margin(0.0, -0.25) > 0.0);
    }
}

/// What a dead daemon's last command can do: the autopilot flies the last setpoint for its
/// loss-of-setpoint timeout (ArduCopter's GUID_TIMEOUT, PX4's COM_OF_LOSS_T) before it
/// levels and holds its height. The last command is a descent no faster than the touchdown
/// cone allows at the height it was sent, `d(h) = min(|wmin|, k1·h + |wmin_land|)`, so the
/// drone reaches the deck before the timeout — at up to d(h), faster than the touchdown
/// limit |wmin_land| — when `d(h)·T ≥ h`. That is every height up to
/// `h* = |wmin_land|·T / (1 − k1·T)` (on the cone's slope; at `|wmin|·T` where the descent
/// is capped), and above it the timeout levels the drone first.
///
/// The largest safe timeout keeps `h*` at the landed height (`safety.landed_height_m`),
/// below which the daemon has stopped descending by the MPC: `T = h/(k1·h + |wmin_land|)`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CrashBound {
    /// The autopilot's timeout read [s].
    pub timeout_s: f64,
    /// The largest timeout that keeps a crash above the landed height from touching down too
    /// fast [s].
    pub largest_safe_s: f64,
    /// Below this height above the deck [m], a crash touches down faster than the limit.
    pub unsafe_below_m: f64,
    /// The touchdown speed such a crash reaches at most [m/s, up positive].
    pub touchdown_up_to_mps: f64,
}

/// The touchdown cone's numbers a [`CrashBound`] needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DescentCone {
    pub k1_per_s: f64,
    /// |wmin_land| [m/s].
    pub land_mps: f64,
    /// |wmin| [m/s].
    pub cap_mps: f64,
    pub landed_height_m: f64,
}

impl DescentCone {
    pub fn new(config: &Config) -> Self {
        Self {
            k1_per_s: config.uav.k1_per_s,
            land_mps: config.uav.wmin_land_mps.abs(),
            cap_mps: config.uav.wmin_mps.abs(),
            landed_height_m: config.safety.landed_height_m,
        }
    }
}

impl CrashBound {
    pub fn new(config: &Config, timeout_s: f64) -> Self {
        Self::of(DescentCone::new(config), timeout_s)
    }

    pub fn of(cone: DescentCone, timeout_s: f64) -> Self {
        let (k1, land, wmin) = (cone.k1_per_s, cone.land_mps, cone.cap_mps);
        let descent = |h: f64| (k1 * h + land).min(wmin);
        // The cone's slope: h* solves h = (k1·h + land)·T where that descent is under the cap.
        let on_slope = if k1 * timeout_s < 1.0 {
            land * timeout_s / (1.0 - k1 * timeout_s)
        } else {
            f64::INFINITY
        };
        let unsafe_below_m = if descent(on_slope) < wmin {
            on_slope
        } else {
            wmin * timeout_s
        };
        let h = cone.landed_height_m;
        Self {
            timeout_s,
            largest_safe_s: h / descent(h),
            unsafe_below_m,
            touchdown_up_to_mps: -descent(unsafe_below_m),
        }
    }

    /// Whether the timeout is longer than the largest safe one.
    pub fn unsafe_timeout(&self) -> bool {
        self.timeout_s > self.largest_safe_s
    }
}

#[cfg(test)]
mod crash_tests {
    use super::*;

    #[test]
    fn the_default_guid_timeout_lets_a_crash_below_2_25_m_touch_down_at_0_75_m_s() {
        let c = Config::default();
        let b = CrashBound::new(&c, 3.0);
        // k1 = 0.2, |wmin_land| = 0.3: h* = 0.9 / 0.4.
        assert!((b.unsafe_below_m - 2.25).abs() < 1e-12, "{b:?}");
        assert!((b.touchdown_up_to_mps + 0.75).abs() < 1e-12, "{b:?}");
        // landed height 0.1 m: 0.1 / 0.32.
        assert!((b.largest_safe_s - 0.3125).abs() < 1e-12, "{b:?}");
        assert!(b.unsafe_timeout());
        // At the largest safe value, the unsafe band is the landed height itself.
        let safe = CrashBound::new(&c, b.largest_safe_s);
        assert!(!safe.unsafe_timeout());
        assert!((safe.unsafe_below_m - c.safety.landed_height_m).abs() < 1e-12);
        // A long timeout reaches the descent cap |wmin| = 1 m/s: 5 s → 5 m.
        let long = CrashBound::new(&c, 5.0);
        assert_eq!((long.unsafe_below_m, long.touchdown_up_to_mps), (5.0, -1.0));
    }
}
