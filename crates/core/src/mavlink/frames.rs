//! Frames: NED/FRD ↔ ENU/FLU (the only place the conversion happens), telemetry → the
//! controller's measurement, and the vehicles' geodetic origins.

use mavlink::dialects::ardupilotmega::{ATTITUDE_DATA, LOCAL_POSITION_NED_DATA};
use nalgebra::UnitQuaternion;
use serde::{Deserialize, Serialize};

use crate::plan::{PlanarState, UavMeasurement, VerticalState};

/// NED vector → ENU.
pub fn ned_to_enu(v: [f64; 3]) -> [f64; 3] {
    [v[1], v[0], -v[2]]
}

/// ENU vector → NED (the same swap; it is its own inverse).
pub fn enu_to_ned(v: [f64; 3]) -> [f64; 3] {
    [v[1], v[0], -v[2]]
}

/// NED yaw (from north, clockwise) ↔ ENU yaw (from east, counter-clockwise), in (−π, π].
pub fn yaw_ned_enu(yaw: f64) -> f64 {
    wrap_pi(std::f64::consts::FRAC_PI_2 - yaw)
}

fn wrap_pi(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let r = a.rem_euclid(t);
    if r > std::f64::consts::PI { r - t } else { r }
}

/// Unit quaternion `[w, x, y, z]` rotating body FRD into local NED, from aerospace angles.
pub fn quaternion_ned_frd(roll: f64, pitch: f64, yaw_ned: f64) -> [f32; 4] {
    let q = UnitQuaternion::from_euler_angles(roll, pitch, yaw_ned);
    [q.w as f32, q.i as f32, q.j as f32, q.k as f32]
}

/// Aerospace angles (roll, pitch, yaw NED) of a `[w, x, y, z]` quaternion.
pub fn euler_of(q: [f32; 4]) -> (f64, f64, f64) {
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        f64::from(q[0]),
        f64::from(q[1]),
        f64::from(q[2]),
        f64::from(q[3]),
    ));
    q.euler_angles()
}

/// Where the drone's local NED origin sits in the shared frame, and the deck's height.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Frames {
    /// The autopilot's EKF origin in the shared ENU frame [m].
    pub origin_enu_m: [f64; 3],
    /// Deck height above the shared frame's zero [m].
    pub deck_height_m: f64,
}

/// Telemetry → the controller's measurement (ENU, height above the deck). Both messages are
/// needed: without ATTITUDE the heading is unknown (not 0), and the measurement is none.
pub fn measurement(
    pos: &LOCAL_POSITION_NED_DATA,
    att: &ATTITUDE_DATA,
    frames: &Frames,
) -> Option<UavMeasurement> {
    let p = ned_to_enu([pos.x.into(), pos.y.into(), pos.z.into()]);
    let v = ned_to_enu([pos.vx.into(), pos.vy.into(), pos.vz.into()]);
    let heading = yaw_ned_enu(att.yaw.into());
    let m = UavMeasurement {
        planar: PlanarState::new(
            p[0] + frames.origin_enu_m[0],
            p[1] + frames.origin_enu_m[1],
            v[0],
            v[1],
        ),
        vertical: VerticalState {
            h: p[2] + frames.origin_enu_m[2] - frames.deck_height_m,
            w: v[2],
        },
        heading_enu_rad: heading,
    };
    (m.planar.is_finite() && m.vertical.is_finite() && heading.is_finite()).then_some(m)
}

/// A vehicle's local-frame origin (its EKF origin, GPS_GLOBAL_ORIGIN).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GeoOrigin {
    /// Latitude and longitude [degE7], altitude [mm], as in GPS_GLOBAL_ORIGIN.
    pub lat_e7: i32,
    pub lon_e7: i32,
    pub alt_mm: i32,
}

/// Mean Earth radius [m] (the local tangent plane approximation needs no more).
const EARTH_RADIUS_M: f64 = 6_371_000.0;

impl GeoOrigin {
    /// Where `other` lies from `self`: ENU [m] on the tangent plane at `self` (equirectangular;
    /// under 1 cm error per km of separation at mid latitudes).
    pub fn enu_of(&self, other: &GeoOrigin) -> [f64; 3] {
        let lat0 = f64::from(self.lat_e7) * 1e-7;
        let dlat = f64::from(other.lat_e7 - self.lat_e7) * 1e-7;
        let mut dlon = f64::from(other.lon_e7) * 1e-7 - f64::from(self.lon_e7) * 1e-7;
        if dlon > 180.0 {
            dlon -= 360.0;
        } else if dlon < -180.0 {
            dlon += 360.0;
        }
        let mid = (lat0 + 0.5 * dlat).to_radians();
        [
            dlon.to_radians() * EARTH_RADIUS_M * mid.cos(),
            dlat.to_radians() * EARTH_RADIUS_M,
            f64::from(other.alt_mm - self.alt_mm) * 1e-3,
        ]
    }

    /// The origin `enu` metres from `self` (inverse of [`Self::enu_of`]).
    pub fn offset_by(&self, enu: [f64; 3]) -> GeoOrigin {
        let lat0 = f64::from(self.lat_e7) * 1e-7;
        let dlat = (enu[1] / EARTH_RADIUS_M).to_degrees();
        let mid = (lat0 + 0.5 * dlat).to_radians();
        let dlon = (enu[0] / (EARTH_RADIUS_M * mid.cos())).to_degrees();
        GeoOrigin {
            lat_e7: self.lat_e7 + (dlat * 1e7).round() as i32,
            lon_e7: self.lon_e7 + (dlon * 1e7).round() as i32,
            alt_mm: self.alt_mm + (enu[2] * 1e3).round() as i32,
        }
    }

    /// Whether this is a plausible position on Earth.
    pub fn is_valid(&self) -> bool {
        self.lat_e7.abs() <= 900_000_000 && self.lon_e7.abs() <= 1_800_000_000
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ned_enu_round_trip_and_axes() {
        let ned = [1.0, 2.0, -3.0]; // 1 m north, 2 m east, 3 m up
        assert_eq!(ned_to_enu(ned), [2.0, 1.0, 3.0]);
        assert_eq!(enu_to_ned(ned_to_enu(ned)), ned);
    }

    #[test]
    fn yaw_conversion_both_ways() {
        use std::f64::consts::FRAC_PI_2;
        assert!(
            (yaw_ned_enu(0.0) - FRAC_PI_2).abs() < 1e-12,
            "facing north is ENU 90°"
        );
        assert!(
            yaw_ned_enu(FRAC_PI_2).abs() < 1e-12,
            "facing east is ENU 0°"
        );
        for y in [-3.0, -1.0, 0.3, 2.9] {
            assert!((yaw_ned_enu(yaw_ned_enu(y)) - y).abs() < 1e-12);
        }
    }

    #[test]
    fn quaternion_round_trip() {
        let q = quaternion_ned_frd(0.1, -0.2, 1.0);
        let n: f32 = q.iter().map(|v| v * v).sum::<f32>().sqrt();
        assert!((n - 1.0).abs() < 1e-6);
        let (r, p, y) = euler_of(q);
        assert!((r - 0.1).abs() < 1e-6 && (p + 0.2).abs() < 1e-6 && (y - 1.0).abs() < 1e-6);
    }

    #[test]
    fn geodetic_offsets_round_trip() {
        let a = GeoOrigin {
            lat_e7: 593_293_000,
            lon_e7: 180_686_000,
            alt_mm: 10_000,
        };
        let b = a.offset_by([120.0, -45.0, 2.0]);
        let e = a.enu_of(&b);
        assert!(
            (e[0] - 120.0).abs() < 0.02 && (e[1] + 45.0).abs() < 0.02,
            "{e:?}"
        );
        assert!((e[2] - 2.0).abs() < 1e-9);
        let back = b.enu_of(&a);
        assert!(
            (back[0] + 120.0).abs() < 0.05 && (back[1] - 45.0).abs() < 0.02,
            "{back:?}"
        );
    }
}
