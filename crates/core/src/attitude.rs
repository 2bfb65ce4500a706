//! From virtual accelerations to attitude commands (SPEC §5, thesis §4.1.4).
//!
//! The MPC plans horizontal accelerations (ax, ay) in ENU and a climb-rate command w_des.
//! This module turns them into roll/pitch angles for a vehicle holding any constant heading,
//! inverting the drone model of SPEC §2.1 exactly (not only to first order), with the total
//! tilt capped by the configured limit (direction kept, magnitude cut).
//!
//! Sign conventions (docs/design.md): the thesis's φ tilts toward −y and θ toward +x at
//! ψ = 0. The command carries aerospace angles of the body Forward-Right-Down frame:
//! `roll_rad = φ` (right side down is positive, accelerating to the right) and
//! `pitch_rad = −θ` (nose up is positive, so a nose-down command accelerates forward).

use serde::Serialize;

use crate::config::Config;

/// What the conversion needs from the drone's parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AttitudeParams {
    pub g: f64,
    pub kw: f64,
    pub tau_w: f64,
    /// Largest tilt from vertical [rad], in (0, π/2).
    pub tilt_limit_rad: f64,
}

impl AttitudeParams {
    pub fn new(config: &Config) -> Self {
        Self {
            g: config.uav.g_mps2,
            kw: config.uav.kw,
            tau_w: config.uav.tau_w_s,
            tilt_limit_rad: config.uav.tilt_limit_deg.to_radians(),
        }
    }
}

/// An attitude setpoint in aerospace angles (body FRD), with the vertical command.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct AttitudeCommand {
    /// Roll [rad], positive right side down; equals the thesis's φ_des.
    pub roll_rad: f64,
    /// Pitch [rad], positive nose up; equals −θ_des of the thesis.
    pub pitch_rad: f64,
    /// Heading [rad] held, ENU convention (0 = east, counter-clockwise positive).
    pub heading_enu_rad: f64,
    /// Climb-rate command w_des [m/s].
    pub climb_rate_mps: f64,
    /// Specific thrust the model expects [m/s²]: T = g + (kw·w_des − w)/τw.
    pub specific_thrust_mps2: f64,
    /// Whether the tilt limit cut the requested acceleration.
    pub tilt_limited: bool,
}

impl AttitudeCommand {
    /// Level, holding `heading_enu_rad`, climbing at `climb_mps` (0: hover) with hover
    /// thrust (`g_mps2`): what the drone is told while its telemetry cannot be trusted —
    /// higher is never less safe over the deck.
    pub fn level_climb(heading_enu_rad: f64, climb_mps: f64, g_mps2: f64) -> Self {
        Self {
            roll_rad: 0.0,
            pitch_rad: 0.0,
            heading_enu_rad,
            climb_rate_mps: climb_mps,
            specific_thrust_mps2: g_mps2,
            tilt_limited: false,
        }
    }

    /// The thesis's φ_des [rad].
    pub fn phi(&self) -> f64 {
        self.roll_rad
    }
    /// The thesis's θ_des [rad].
    pub fn theta(&self) -> f64 {
        -self.pitch_rad
    }
    /// Tilt of the body's up axis from vertical [rad].
    pub fn tilt_rad(&self) -> f64 {
        (self.roll_rad.cos() * self.pitch_rad.cos())
            .clamp(-1.0, 1.0)
            .acos()
    }
}

/// Converts the planned accelerations `ax`, `ay` [m/s², ENU] and climb command `w_des`
/// [m/s], at measured climb rate `w` [m/s] and heading `heading_enu_rad`, to attitude angles.
/// Non-finite inputs give a level attitude holding the climb rate at zero.
pub fn command_angles(
    ax: f64,
    ay: f64,
    w_des: f64,
    w: f64,
    heading_enu_rad: f64,
    p: &AttitudeParams,
) -> AttitudeCommand {
    if ![ax, ay, w_des, w, heading_enu_rad]
        .iter()
        .all(|v| v.is_finite())
    {
        return AttitudeCommand {
            heading_enu_rad: if heading_enu_rad.is_finite() {
                heading_enu_rad
            } else {
                0.0
            },
            specific_thrust_mps2: p.g,
            ..AttitudeCommand::default()
        };
    }
    // A thrust below half of gravity would make the angles meaningless (and the drone fall);
    // the vertical limits keep T well above it with the default parameters.
    let t = (p.g + (p.kw * w_des - w) / p.tau_w).max(0.5 * p.g);
    let (s, c) = heading_enu_rad.sin_cos();
    let mut forward = c * ax + s * ay;
    let mut left = -s * ax + c * ay;
    let horizontal = forward.hypot(left);
    let max_horizontal = p.tilt_limit_rad.tan() * t;
    let tilt_limited = horizontal > max_horizontal;
    if tilt_limited {
        let k = max_horizontal / horizontal;
        forward *= k;
        left *= k;
    }
    // Model: forward = T·tanθ, left = −T·tanφ / cosθ.
    let theta = (forward / t).atan();
    let phi = (-left * theta.cos() / t).atan();
    AttitudeCommand {
        roll_rad: phi,
        pitch_rad: -theta,
        heading_enu_rad,
        climb_rate_mps: w_des,
        specific_thrust_mps2: t,
        tilt_limited,
    }
}
