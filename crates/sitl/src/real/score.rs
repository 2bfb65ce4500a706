//! The landing scored from a real autopilot's truth (the simulator's state on the truth link),
//! from the end of the daemon's own take-off: the whole flight, and the part the daemon
//! commanded (until the vehicle first left the external mode, by whoever's doing).

use tracing::info;

use super::ardupilot::VehicleTruth;
use crate::summary::ReleaseReport;
use crate::vehicle::autopilot::StreamStats;
use rendezvous_core::config::Config;
use rendezvous_core::mavlink::{Autopilot, Mode, copter_mode};
use rendezvous_core::score::{LandingScore, TruthSample};

/// Below this height above the ground [m] (truth) the copter is on it. The scorer's, from
/// the simulator's truth; the daemon's own `mission::phase::CONTACT_HEIGHT_M` (0.03 m) is
/// about its estimate, which is noisier.
const TRUTH_ON_GROUND_BELOW_M: f64 = 0.02;
/// The copter's take-off counts as done, for scoring, this far below its target [m] ...
const ACTIVE_BELOW_TARGET_M: f64 = 0.3;
/// ... or, once the climb has stopped (below `CLIMB_STOPPED_MPS`), this far below [m]: the
/// daemon climbs to its target by the autopilot's estimate, which on PX4 SIH was up to
/// 0.8 m high (the truth then topped out at 6.2-6.4 m for a 7 m target, and the scorer never
/// saw the take-off end).
const ACTIVE_BELOW_TARGET_STOPPED_M: f64 = 1.0;
const CLIMB_STOPPED_MPS: f64 = 0.2;

/// The landing scored from the copter's truth (`rendezvous_core::score`), from the end of
/// the daemon's own take-off: the deck is the ground at the boat's position.
pub(crate) struct Score {
    pub(crate) autopilot: Autopilot,
    /// The whole landing, whoever commanded.
    pub(crate) score: LandingScore,
    /// The landing while the daemon commanded: until the vehicle first left the external
    /// mode after the take-off.
    pub(crate) commanded: LandingScore,
    takeoff_target_m: f64,
    /// Altitude [mm] of the drone on the ground before it armed (the ground's, for it).
    ground_alt_mm: i32,
    took_off_at: Option<f64>,
    pub(crate) active_since: Option<f64>,
    /// When and to which mode the vehicle first left the external mode after the take-off.
    pub(crate) released: Option<Release>,
    /// The last height above the ground [m] (truth), once the drone has armed.
    pub(crate) height_m: Option<f64>,
    /// The fastest descent at any contact with the ground, deck or not, whoever commanded
    /// [m/s] (negative: descending).
    pub(crate) hardest_contact_mps: Option<f64>,
    airborne_climb_mps: Option<f64>,
}

/// The vehicle's first mode change out of the external mode after the take-off.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Release {
    /// When [s, the truth link's clock] ...
    pub(crate) t_s: f64,
    /// ... and on the wall clock (the setpoint relay's clock too).
    pub(crate) at: std::time::Instant,
    /// The autopilot's custom mode it went to.
    pub(crate) mode: u32,
}

impl Score {
    /// `home_alt_mm`: the altitude the vehicle was started at, the ground's until the truth
    /// shows the vehicle standing disarmed (the truth can arrive only after the daemon has
    /// armed: PX4 is ready in seconds, and its truth stream starts on request).
    pub(crate) fn new(
        config: &Config,
        autopilot: Autopilot,
        takeoff_target_m: f64,
        home_alt_mm: i32,
    ) -> Self {
        Self {
            autopilot,
            score: LandingScore::new(config),
            commanded: LandingScore::new(config),
            takeoff_target_m,
            ground_alt_mm: home_alt_mm,
            took_off_at: None,
            active_since: None,
            released: None,
            height_m: None,
            hardest_contact_mps: None,
            airborne_climb_mps: None,
        }
    }

    /// The part the daemon commanded.
    pub(crate) fn commanded_report(&self) -> crate::summary::CommandedScore {
        let c = &self.commanded;
        crate::summary::CommandedScore {
            landed: c.landed(),
            max_safety_violation_m: c.max_violation_m(),
            contact_speed_mps: c.contact_mps(),
            touchdown_distance_m: c.touchdown().map(|t| t.distance_m),
        }
    }

    /// The release, with the setpoints the relay saw from the daemon after it.
    pub(crate) fn release_report(&self, stream: &StreamStats) -> Option<ReleaseReport> {
        let r = self.released?;
        let active = self.active_since?;
        // A setpoint's delivery from the release, signed (negative: before it).
        let after = |arrival: f64| {
            stream.started.map(|s| {
                let at = s + std::time::Duration::from_secs_f64(arrival);
                match at.checked_duration_since(r.at) {
                    Some(d) => d.as_secs_f64(),
                    None => -(r.at - at).as_secs_f64(),
                }
            })
        };
        let offsets: Vec<f64> = stream.arrivals.iter().filter_map(|a| after(*a)).collect();
        Some(ReleaseReport {
            after_s: r.t_s - active,
            mode: self.autopilot.copter().mode_name(r.mode).to_string(),
            setpoints_after: offsets.iter().filter(|o| **o > 0.0).count() as u64,
            last_setpoint_after_s: offsets.last().copied(),
        })
    }

    pub(crate) fn takeoff_s(&self) -> Option<f64> {
        self.took_off_at.zip(self.active_since).map(|(a, b)| b - a)
    }

    pub(crate) fn sample(&mut self, t: &VehicleTruth, deck_enu: Option<[f64; 3]>) {
        let Some(pos) = t.position else {
            return;
        };
        if !t.armed && self.took_off_at.is_none() {
            self.ground_alt_mm = pos.alt_mm;
            return;
        }
        let Some(origin) = t.origin else {
            return;
        };
        let ground = self.ground_alt_mm;
        let h = f64::from(pos.alt_mm - ground) * 1e-3;
        let w = -t.velocity_ned_mps[2];
        self.height_m = Some(h);
        if h <= TRUTH_ON_GROUND_BELOW_M {
            if let Some(before) = self.airborne_climb_mps.take() {
                self.hardest_contact_mps =
                    Some(self.hardest_contact_mps.map_or(before, |w0| w0.min(before)));
            }
        } else {
            self.airborne_climb_mps = Some(w);
        }
        if self.took_off_at.is_none() && h > TRUTH_ON_GROUND_BELOW_M {
            info!(
                t_s = t.t_s,
                ground_alt_mm = ground,
                alt_mm = pos.alt_mm,
                "truth: the drone left the ground"
            );
            self.took_off_at = Some(t.t_s);
        }
        let external = t.custom_mode == Some(copter_mode(self.autopilot, Mode::External));
        if self.active_since.is_none() {
            let done = h >= self.takeoff_target_m - ACTIVE_BELOW_TARGET_M
                || (h >= self.takeoff_target_m - ACTIVE_BELOW_TARGET_STOPPED_M
                    && w < CLIMB_STOPPED_MPS);
            if external && done {
                info!(
                    t_s = t.t_s,
                    h_m = h,
                    "truth: take-off done in the external mode"
                );
                self.active_since = Some(t.t_s);
            } else {
                return;
            }
        }
        if self.released.is_none()
            && !external
            && let Some(mode) = t.custom_mode
        {
            info!(
                t_s = t.t_s,
                h_m = h,
                mode = self.autopilot.copter().mode_name(mode),
                "truth: the vehicle left the external mode"
            );
            self.released = Some(Release {
                t_s: t.t_s,
                at: std::time::Instant::now(),
                mode,
            });
        }
        let distance_m = deck_enu.map(|deck| {
            let p = origin.enu_of(&pos);
            (p[0] - deck[0]).hypot(p[1] - deck[1])
        });
        let sample = TruthSample {
            t_s: t.t_s,
            distance_m,
            height_m: h,
            climb_mps: w,
            absolute_climb_mps: w,
            in_contact: h <= TRUTH_ON_GROUND_BELOW_M,
        };
        self.score.sample(&sample);
        if self.released.is_none() {
            self.commanded.sample(&sample);
        }
    }
}
