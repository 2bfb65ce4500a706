//! Whether the autopilot's telemetry can be flown on: what the autopilot has said and when
//! ([`Telemetry`]), whether a sample is plausible ([`TelemetryGate`]: no jump a vehicle
//! cannot make, an estimator reset followed once it lasts), how a sample is moved on by its
//! age ([`dead_reckoned`]), and what a control step does without usable telemetry
//! ([`TelemetryWatch`]: hold, then hand over).

use mavlink::dialects::ardupilotmega::{
    ATTITUDE_DATA, LOCAL_POSITION_NED_DATA, MavAutopilot, MavLandedState, MavMessage, MavModeFlag,
    MavSensorOrientation,
};
use tracing::info;

use crate::mavlink::{self as mav, GeoOrigin, Mode, VehicleProfile};
use crate::plan::UavMeasurement;

/// Telemetry older than this stops the descent [s] (the slowest stream a fault scenario
/// flies is 5 Hz, 0.2 s).
pub const TELEMETRY_LATE_AFTER_S: f64 = 0.25;
/// Telemetry older than this stops the setpoint stream [s].
pub const TELEMETRY_STALE_AFTER_S: f64 = 0.5;

/// What the autopilot has said, and when.
#[derive(Default)]
pub struct Telemetry {
    pub position: Option<(f64, LOCAL_POSITION_NED_DATA)>,
    /// The last ATTITUDE and when it came: stale like the position after
    /// [`TELEMETRY_STALE_AFTER_S`].
    pub attitude: Option<(f64, ATTITUDE_DATA)>,
    pub mode: Option<Mode>,
    pub armed: bool,
    pub on_ground: bool,
    pub system_id: Option<u8>,
    /// The autopilot's local-frame origin, sent to the boat as the shared frame's.
    pub origin: Option<GeoOrigin>,
    pub params: mav::AutopilotParams,
    /// The downward rangefinder's correction of the height estimate, if there is one.
    pub deck_height: crate::rangefinder::DeckHeight,
    /// What the autopilot's estimator says of its own horizontal position.
    pub estimator: EstimatorHealth,
    /// When the autopilot's last HEARTBEAT came (its mode is as old as this).
    pub heartbeat_at: Option<f64>,
}

/// A HEARTBEAT older than this leaves the autopilot's mode unknown [s]: ArduPilot sends one
/// a second, so this is one missed.
pub const HEARTBEAT_STALE_S: f64 = 1.5;

/// An innovation test ratio of the autopilot's horizontal position at or over this doubts
/// the position (ArduPilot's EKF_STATUS_REPORT `pos_horiz_variance`, PX4's ESTIMATOR_STATUS
/// `pos_horiz_ratio`; 1 is the estimator's own gate). Measured on the real ArduCopter 4.6
/// (docs/reliability.md): ≤ 0.02 hovering and landing, 0.48 half a second into a 2 m GPS
/// glitch, which the EKF then takes in over 4 s, walking the estimate to the false
/// position while the ratio falls back under 0.02.
pub const POSITION_SUSPECT_RATIO: f32 = 0.2;

/// The autopilot estimator's own doubt about its horizontal position.
#[derive(Clone, Debug, Default)]
pub struct EstimatorHealth {
    /// The last report: when, and the position's test ratio.
    pub last: Option<(f64, f32)>,
    /// The highest ratio reported.
    pub worst: f32,
    /// When a report first doubted the position (at or over [`POSITION_SUSPECT_RATIO`], or
    /// not finite).
    pub doubted_at: Option<f64>,
}

impl EstimatorHealth {
    fn on_report(&mut self, t: f64, ratio: f32) {
        self.last = Some((t, ratio));
        let doubt = !ratio.is_finite() || ratio >= POSITION_SUSPECT_RATIO;
        if ratio.is_finite() {
            self.worst = self.worst.max(ratio);
        }
        if doubt && self.doubted_at.is_none() {
            info!(ratio, "the autopilot's estimator doubts its position");
            self.doubted_at = Some(t);
        }
    }

    /// The last report doubts the position.
    pub fn doubts(&self) -> bool {
        self.last
            .is_some_and(|(_, r)| !r.is_finite() || r >= POSITION_SUSPECT_RATIO)
    }
}

impl Telemetry {
    /// No HEARTBEAT within [`HEARTBEAT_STALE_S`] of `t` (or none yet): the mode is unknown.
    pub fn heartbeat_stale(&self, t: f64) -> bool {
        self.heartbeat_at.is_none_or(|h| t - h > HEARTBEAT_STALE_S)
    }

    /// Takes in a frame from the locked autopilot (`sys` its system id) at `t`.
    pub fn take(&mut self, sys: u32, msg: &MavMessage, t: f64, profile: &VehicleProfile) {
        let tel = self;
        match msg {
            MavMessage::HEARTBEAT(h) => {
                // Only autopilots: our own kind (onboard controllers, GCS) carry no vehicle state.
                if h.autopilot == MavAutopilot::MAV_AUTOPILOT_INVALID {
                    return;
                }
                if tel.system_id.is_none() {
                    info!("autopilot heartbeat received");
                }
                match u8::try_from(sys) {
                    Ok(id) => tel.system_id = Some(id),
                    Err(_) => return,
                }
                tel.mode = Some(profile.mode(h.custom_mode));
                tel.heartbeat_at = Some(t);
                tel.armed = h
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
            }
            MavMessage::LOCAL_POSITION_NED(p) => tel.position = Some((t, p.clone())),
            MavMessage::ATTITUDE(a) => tel.attitude = Some((t, a.clone())),
            MavMessage::GPS_GLOBAL_ORIGIN(o) => {
                let origin = GeoOrigin {
                    lat_e7: o.latitude,
                    lon_e7: o.longitude,
                    alt_mm: o.altitude,
                };
                if origin.is_valid() && tel.origin != Some(origin) {
                    info!(?origin, "autopilot frame origin");
                    tel.origin = Some(origin);
                }
            }
            MavMessage::PARAM_VALUE(p) => {
                // Only what the daemon asked for (autopilots also send others unasked).
                let name = mav::param_name(&p.param_id.to_vec());
                if profile.params.contains(&name.as_str()) {
                    let value = crate::mavlink::params::decoded(
                        profile.autopilot,
                        p.param_type,
                        p.param_value,
                    );
                    tel.params.record(name, value);
                }
            }
            MavMessage::EKF_STATUS_REPORT(e) => tel.estimator.on_report(t, e.pos_horiz_variance),
            MavMessage::ESTIMATOR_STATUS(e) => tel.estimator.on_report(t, e.pos_horiz_ratio),
            MavMessage::EXTENDED_SYS_STATE(e) => {
                tel.on_ground = e.landed_state == MavLandedState::MAV_LANDED_STATE_ON_GROUND;
            }
            MavMessage::DISTANCE_SENSOR(d) => tel.deck_height.on_reading(
                t,
                d.current_distance,
                d.min_distance,
                d.max_distance,
                d.orientation == MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
            ),
            _ => {}
        }
    }
}

/// `m` moved on by `age_s` (at most the stale limit) with its own velocity: telemetry is a
/// sample from the past, and at 5 Hz (or during a short stall) the difference matters.
pub fn dead_reckoned(m: UavMeasurement, age_s: f64) -> UavMeasurement {
    moved_on(m, age_s.clamp(0.0, TELEMETRY_STALE_AFTER_S))
}

/// `m` moved on by `dt` with its own velocity.
fn moved_on(mut m: UavMeasurement, dt: f64) -> UavMeasurement {
    m.planar.px += m.planar.vx * dt;
    m.planar.py += m.planar.vy * dt;
    m.vertical.h += m.vertical.w * dt;
    m
}

/// What the telemetry gate makes of a sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GateVerdict {
    Plausible,
    /// Implausible at first, but consistent with itself for [`RESET_AFTER_S`]: the
    /// estimator's origin moved (an EKF reset), and the controller must follow.
    Reset,
    Implausible,
}

/// Rejects telemetry that jumps further from the last accepted sample than the vehicle could
/// have flown (its velocity plus 10 m/s² either way, and 2 m of noise).
#[derive(Default)]
pub struct TelemetryGate {
    last: Option<(f64, UavMeasurement)>,
    /// Since when samples have been refused, and the first refused one.
    refusing: Option<(f64, UavMeasurement)>,
}

/// Refused samples that agree with one another this long are a reset [s].
const RESET_AFTER_S: f64 = 1.0;

impl TelemetryGate {
    fn consistent(a: (f64, UavMeasurement), t: f64, m: &UavMeasurement) -> bool {
        let (t0, p) = a;
        let dt = (t - t0).max(0.0);
        let predicted = moved_on(p, dt);
        let dp = ((m.planar.px - predicted.planar.px).powi(2)
            + (m.planar.py - predicted.planar.py).powi(2)
            + (m.vertical.h - predicted.vertical.h).powi(2))
        .sqrt();
        let dv = ((m.planar.vx - p.planar.vx).powi(2)
            + (m.planar.vy - p.planar.vy).powi(2)
            + (m.vertical.w - p.vertical.w).powi(2))
        .sqrt();
        dp <= 2.0 + 5.0 * dt * dt + 2.0 * dt && dv <= 2.0 + 10.0 * dt
    }

    /// The verdict on sample `m` at `t`.
    pub fn check(&mut self, t: f64, m: UavMeasurement) -> GateVerdict {
        let Some(last) = self.last else {
            self.last = Some((t, m));
            return GateVerdict::Plausible;
        };
        if Self::consistent(last, t, &m) {
            self.last = Some((t, m));
            self.refusing = None;
            return GateVerdict::Plausible;
        }
        match self.refusing {
            Some(first) if Self::consistent(first, t, &m) => {
                if t - first.0 >= RESET_AFTER_S {
                    self.last = Some((t, m));
                    self.refusing = None;
                    GateVerdict::Reset
                } else {
                    GateVerdict::Implausible
                }
            }
            _ => {
                self.refusing = Some((t, m));
                GateVerdict::Implausible
            }
        }
    }
}

/// Telemetry stale (or unusable) this long while the daemon commands: exit, handing the
/// vehicle to the autopilot's position hold [s].
pub const TELEMETRY_LOST_HANDOVER_S: f64 = 3.0;

/// What to do at a control step, given whether its telemetry is usable.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TelemetryAction {
    /// Usable: fly on.
    Fly,
    /// Not usable, nothing is commanded yet (waiting for telemetry, or streaming before the
    /// autopilot is in the external mode): send nothing.
    Wait,
    /// Not usable while commanding: a level hold setpoint that brakes and climbs slowly (the
    /// autopilot would otherwise fly on with the last setpoint, which may be a descent).
    Hold,
    /// Not usable for [`TELEMETRY_LOST_HANDOVER_S`] while commanding: exit
    /// (`telemetry_lost`), the exit hand-over asks for the autopilot's position hold.
    HandOver,
}

/// The stale-telemetry timer.
#[derive(Clone, Debug, Default)]
pub struct TelemetryWatch {
    bad_since: Option<f64>,
}

impl TelemetryWatch {
    /// At a control step at `now_s` in `phase`, the vehicle in `mode`, `armed`: what to do,
    /// `usable` telemetry or not. Streaming counts as commanding once the autopilot is in the
    /// external mode and armed (the pilot switched while telemetry was stale): otherwise the
    /// daemon would stream hold setpoints until the mission timeout.
    pub fn on_step(
        &mut self,
        now_s: f64,
        phase: crate::mission::phase::Phase,
        usable: bool,
        mode: Option<crate::mavlink::Mode>,
        armed: bool,
    ) -> TelemetryAction {
        use crate::mission::phase::Phase;
        if usable {
            self.bad_since = None;
            return TelemetryAction::Fly;
        }
        let holding = phase == Phase::Streaming || phase.commanding();
        if !holding {
            return TelemetryAction::Wait;
        }
        let since = *self.bad_since.get_or_insert(now_s);
        let commanded =
            phase != Phase::Streaming || (mode == Some(crate::mavlink::Mode::External) && armed);
        if commanded && now_s - since >= TELEMETRY_LOST_HANDOVER_S {
            TelemetryAction::HandOver
        } else {
            TelemetryAction::Hold
        }
    }

    /// Since when telemetry has been unusable (`None`: usable at the last step).
    pub fn bad_since(&self) -> Option<f64> {
        self.bad_since
    }

    /// How long telemetry has been unusable [s] (0 when usable).
    pub fn stale_for_s(&self, now_s: f64) -> f64 {
        self.bad_since.map_or(0.0, |t| now_s - t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::{PlanarState, VerticalState};

    fn at(px: f64, vx: f64, h: f64, w: f64) -> UavMeasurement {
        UavMeasurement {
            planar: PlanarState::new(px, 0.0, vx, 0.0),
            vertical: VerticalState { h, w },
            heading_enu_rad: 0.0,
        }
    }

    #[test]
    fn telemetry_is_moved_on_by_its_age_but_no_further_than_the_stale_limit() {
        let m = dead_reckoned(at(10.0, 2.0, 5.0, -0.5), 0.1);
        assert!((m.planar.px - 10.2).abs() < 1e-12);
        assert!((m.vertical.h - 4.95).abs() < 1e-12);
        let far = dead_reckoned(at(10.0, 2.0, 5.0, -0.5), 60.0);
        assert!((far.planar.px - (10.0 + 2.0 * TELEMETRY_STALE_AFTER_S)).abs() < 1e-12);
        assert_eq!(
            dead_reckoned(at(1.0, 1.0, 1.0, 1.0), -1.0),
            at(1.0, 1.0, 1.0, 1.0)
        );
    }

    #[test]
    fn the_gate_passes_flight_refuses_jumps_and_follows_a_lasting_reset() {
        let mut g = TelemetryGate::default();
        // Flying east at 5 m/s, sampled at 20 Hz.
        for k in 0..40 {
            let t = k as f64 * 0.05;
            assert_eq!(
                g.check(t, at(5.0 * t, 5.0, 5.0, 0.0)),
                GateVerdict::Plausible,
                "k {k}"
            );
        }
        // A 10 km jump for half a second: refused, then the old track is accepted again.
        for k in 40..50 {
            let t = k as f64 * 0.05;
            assert_eq!(
                g.check(t, at(10_000.0, 5.0, 5.0, 0.0)),
                GateVerdict::Implausible
            );
        }
        assert_eq!(
            g.check(2.5, at(12.5, 5.0, 5.0, 0.0)),
            GateVerdict::Plausible
        );
        // A 30 m jump that stays (an estimator reset): refused for a second, then followed.
        let mut verdicts = Vec::new();
        for k in 51..90 {
            let t = k as f64 * 0.05;
            verdicts.push(g.check(t, at(30.0 + 5.0 * t, 5.0, 5.0, 0.0)));
        }
        assert_eq!(verdicts[0], GateVerdict::Implausible);
        assert_eq!(
            verdicts
                .iter()
                .filter(|v| **v == GateVerdict::Reset)
                .count(),
            1
        );
        assert_eq!(*verdicts.last().unwrap(), GateVerdict::Plausible);
        let first_accepted = verdicts
            .iter()
            .position(|v| *v != GateVerdict::Implausible)
            .unwrap();
        assert_eq!(
            first_accepted, 20,
            "accepted after {first_accepted} samples"
        );
        // Velocity that jumps by 50 m/s is refused too.
        assert_eq!(
            g.check(4.55, at(30.0 + 5.0 * 4.55, 55.0, 5.0, 0.0)),
            GateVerdict::Implausible
        );
    }

    /// Phase × mode × armed × how long telemetry has been unusable: hold while commanding,
    /// hand over after 3 s, never a hand-over before the daemon commands, and a usable
    /// sample resets the timer.
    #[test]
    fn stale_telemetry_holds_then_hands_over_only_while_commanding() {
        use crate::mavlink::Mode;
        use crate::mission::phase::Phase;
        for phase in Phase::ALL {
            for mode in [None, Some(Mode::External), Some(Mode::Hold)] {
                for armed in [false, true] {
                    for stale_s in [0.0, 1.0, 2.95, 3.0, 10.0] {
                        let mut w = TelemetryWatch::default();
                        assert_eq!(
                            w.on_step(0.0, phase, true, mode, armed),
                            TelemetryAction::Fly
                        );
                        let _ = w.on_step(1.0, phase, false, mode, armed);
                        let got = w.on_step(1.0 + stale_s, phase, false, mode, armed);
                        let holding = matches!(
                            phase,
                            Phase::Streaming | Phase::Takeoff | Phase::Active | Phase::Touchdown
                        );
                        let commanded =
                            phase != Phase::Streaming || (mode == Some(Mode::External) && armed);
                        let want = if !holding {
                            TelemetryAction::Wait
                        } else if commanded && stale_s >= 3.0 {
                            TelemetryAction::HandOver
                        } else {
                            TelemetryAction::Hold
                        };
                        assert_eq!(
                            got, want,
                            "{phase:?} {mode:?} armed {armed}, stale {stale_s} s"
                        );
                        // Telemetry back: fly, and the timer starts again.
                        assert_eq!(
                            w.on_step(20.0, phase, true, mode, armed),
                            TelemetryAction::Fly
                        );
                        assert_eq!(w.stale_for_s(20.0), 0.0);
                        if holding {
                            assert_eq!(
                                w.on_step(20.05, phase, false, mode, armed),
                                TelemetryAction::Hold
                            );
                        }
                    }
                }
            }
        }
    }
}
