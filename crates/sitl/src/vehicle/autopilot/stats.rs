//! What the simulated autopilot tells about the flight: its truth (for scoring), and the
//! setpoint stream as it received it.

use mavlink::dialects::ardupilotmega::{AttitudeTargetTypemask, SET_ATTITUDE_TARGET_DATA};
use serde::Serialize;

use crate::vehicle::flight::FlightMode;
use crate::vehicle::plant::DroneState;
use rendezvous_core::mavlink::signing::SigningStats;

/// What the autopilot knows, shared with the orchestrator for scoring.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Truth {
    pub t_s: f64,
    pub drone: DroneState,
    /// The simulated autopilot's own mode (its own table, not the daemon's).
    pub mode: FlightMode,
    pub armed: bool,
}

/// The setpoint stream as the autopilot received it.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct StreamStats {
    pub setpoints: u64,
    /// Arrival times [s] since start of every SET_ATTITUDE_TARGET.
    #[serde(skip)]
    pub arrivals: Vec<f64>,
    /// When the autopilot started (the zero of `arrivals`), on the wall clock.
    #[serde(skip)]
    pub started: Option<std::time::Instant>,
    pub max_quaternion_norm_error: f64,
    pub min_thrust: f32,
    pub max_thrust: f32,
    pub wrong_type_mask: u64,
    /// Setpoints with a non-finite quaternion or thrust, or a quaternion far from unit
    /// norm: ignored, as an autopilot would.
    pub unusable_setpoints: u64,
    pub parse_errors: u64,
    /// Unsigned LOCAL_POSITION_NED frames the intruder fault sent.
    pub spoofed_frames: u64,
    /// Frames the second vehicle (fault `second_vehicle_s`) sent.
    pub second_vehicle_frames: u64,
    /// STATUSTEXT the companion sent, as the autopilot would show them (the first 200).
    pub statustext: Vec<String>,
    /// With signing: what the autopilot signed, accepted and refused.
    pub signing: Option<SigningStats>,
    /// Every command received, by name (REQUEST_MESSAGE and SET_MESSAGE_INTERVAL with the
    /// message id, e.g. `MAV_CMD_REQUEST_MESSAGE(148)`): how often a client asked.
    pub commands: std::collections::BTreeMap<String, u64>,
    /// MAVLink 1 frames taken.
    pub mavlink1_frames: u64,
}

impl StreamStats {
    /// Counts one SET_ATTITUDE_TARGET that arrived at `t` [s]; whether an autopilot could use
    /// it (finite, quaternion near unit norm).
    pub fn record_setpoint(&mut self, t: f64, sp: &SET_ATTITUDE_TARGET_DATA) -> bool {
        self.setpoints += 1;
        self.arrivals.push(t);
        let norm =
            sp.q.iter()
                .map(|v| f64::from(*v).powi(2))
                .sum::<f64>()
                .sqrt();
        self.max_quaternion_norm_error = self.max_quaternion_norm_error.max((norm - 1.0).abs());
        self.min_thrust = self.min_thrust.min(sp.thrust);
        self.max_thrust = self.max_thrust.max(sp.thrust);
        if sp.type_mask != rendezvous_core::mavlink::setpoint_type_mask() {
            self.wrong_type_mask += 1;
        }
        let mask = sp.type_mask;
        let attitude_ok = mask
            .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
            || (sp.q.iter().all(|v| v.is_finite()) && norm >= 0.5);
        let thrust_ok = mask
            .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
            || sp.thrust.is_finite();
        let rates_ok = [sp.body_roll_rate, sp.body_pitch_rate, sp.body_yaw_rate]
            .iter()
            .all(|r| r.is_finite());
        let usable = attitude_ok && thrust_ok && rates_ok;
        if !usable {
            self.unusable_setpoints += 1;
        }
        usable
    }

    /// Mean rate [Hz] and largest gap [ms] between setpoints.
    pub fn rate_and_gap(&self) -> (f64, f64) {
        let a = &self.arrivals;
        if a.len() < 2 {
            return (0.0, 0.0);
        }
        let span = a[a.len() - 1] - a[0];
        let gap = a.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
        ((a.len() - 1) as f64 / span, gap * 1e3)
    }

    /// Control steps whose setpoint never arrived, from the first setpoint to the last: a
    /// gap of more than 1.5 periods counts as `round(gap / period) − 1` missed steps.
    pub fn missed_setpoints(&self, period_s: f64) -> u64 {
        self.gaps(period_s).iter().map(|g| g.missed).sum()
    }

    /// Every gap of more than 1.5 periods between setpoints, in order.
    pub fn gaps(&self, period_s: f64) -> Vec<SetpointGap> {
        self.arrivals
            .windows(2)
            .filter(|w| w[1] - w[0] > 1.5 * period_s)
            .map(|w| SetpointGap {
                at_s: w[1],
                gap_ms: (w[1] - w[0]) * 1e3,
                missed: (((w[1] - w[0]) / period_s).round() as u64).saturating_sub(1),
            })
            .collect()
    }
}

/// A gap in the setpoint stream as the autopilot received it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SetpointGap {
    /// Arrival of the setpoint that ended the gap [s since the autopilot started].
    pub at_s: f64,
    pub gap_ms: f64,
    /// Control steps without a setpoint in it (`round(gap / Ts) − 1`).
    pub missed: u64,
}
