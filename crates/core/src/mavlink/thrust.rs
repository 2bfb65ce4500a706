//! The thrust field of SET_ATTITUDE_TARGET, per autopilot: ArduCopter reads it as a climb
//! rate around 0.5 (GUIDED_NOGPS, scaled by WPNAV_SPEED_UP/DN), PX4 as normalised collective
//! thrust (hover at MPC_THR_HOVER, tilt-compensated here).

use crate::attitude::AttitudeCommand;
use crate::config::Autopilot;

/// Profile constants the thrust mapping needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ThrustMapping {
    pub autopilot: Autopilot,
    /// ArduPilot WPNAV_SPEED_UP and WPNAV_SPEED_DN [m/s]: thrust 1 and 0 mean these climb rates.
    pub speed_up_mps: f64,
    pub speed_dn_mps: f64,
    /// PX4 MPC_THR_HOVER: normalised thrust that holds altitude level.
    pub hover_thrust: f64,
    pub g: f64,
}

impl ThrustMapping {
    /// Defaults of each autopilot (ArduCopter 2.5 / 1.5 m/s; PX4 hover thrust 0.5).
    pub fn new(autopilot: Autopilot, g: f64) -> Self {
        Self {
            autopilot,
            speed_up_mps: 2.5,
            speed_dn_mps: 1.5,
            hover_thrust: 0.5,
            g,
        }
    }

    /// The SET_ATTITUDE_TARGET thrust field for a command.
    pub fn thrust(&self, c: &AttitudeCommand) -> f32 {
        let t = match self.autopilot {
            Autopilot::Ardupilot => {
                let w = c.climb_rate_mps;
                let scale = if w >= 0.0 {
                    self.speed_up_mps
                } else {
                    self.speed_dn_mps
                };
                0.5 + 0.5 * w / scale
            }
            Autopilot::Px4 => {
                let tilt = (c.roll_rad.cos() * c.pitch_rad.cos()).max(0.5);
                self.hover_thrust * c.specific_thrust_mps2 / (self.g * tilt)
            }
        };
        if t.is_finite() {
            t.clamp(0.0, 1.0) as f32
        } else {
            0.5
        }
    }

    /// The climb rate [m/s] an ArduPilot-profile thrust value asks for (SITL side).
    pub fn climb_rate_of(&self, thrust: f32) -> f64 {
        let t = f64::from(thrust).clamp(0.0, 1.0);
        if t >= 0.5 {
            (t - 0.5) * 2.0 * self.speed_up_mps
        } else {
            (t - 0.5) * 2.0 * self.speed_dn_mps
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ardupilot_thrust_is_a_climb_rate_around_half() {
        let p = ThrustMapping::new(Autopilot::Ardupilot, 9.8);
        let mut c = AttitudeCommand::default();
        assert_eq!(p.thrust(&c), 0.5);
        c.climb_rate_mps = -1.5;
        assert_eq!(p.thrust(&c), 0.0);
        c.climb_rate_mps = 1.0;
        assert!((p.thrust(&c) - 0.7).abs() < 1e-6);
        assert!((p.climb_rate_of(0.7) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn px4_thrust_is_hover_scaled_and_tilt_compensated() {
        let p = ThrustMapping::new(Autopilot::Px4, 9.8);
        let mut c = AttitudeCommand {
            specific_thrust_mps2: 9.8,
            ..Default::default()
        };
        assert!((p.thrust(&c) - 0.5).abs() < 1e-6);
        c.roll_rad = 0.3;
        assert!(p.thrust(&c) > 0.5);
    }
}
