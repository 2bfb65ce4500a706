//! The simulated autopilot's parameters: the ones its simulated behaviour obeys, with the
//! real autopilots' defaults and types, and how it reads the thrust field from them.

use mavlink::dialects::ardupilotmega::MavParamType;
use rendezvous_core::mavlink::Autopilot;

/// This simulated autopilot's own parameter values (ArduCopter 4.6's and PX4's defaults),
/// kept apart from the daemon's assumptions (`rendezvous_core::mavlink::ThrustMapping::new`) so that a mismatch
/// between the two can fail a test.
pub fn default_params(a: Autopilot) -> std::collections::BTreeMap<String, f32> {
    param_table(a)
        .iter()
        .map(|(k, v, _)| (k.to_string(), *v))
        .collect()
}

/// Name, default and MAVLink type of each parameter: those the profile's simulated
/// behaviour obeys (thrust semantics, setpoint timeouts, climb shaping, take-off, return and
/// landing speeds and heights), with the real autopilots' defaults and types.
fn param_table(a: Autopilot) -> &'static [(&'static str, f32, MavParamType)] {
    const R: MavParamType = MavParamType::MAV_PARAM_TYPE_REAL32;
    const I32: MavParamType = MavParamType::MAV_PARAM_TYPE_INT32;
    const I16: MavParamType = MavParamType::MAV_PARAM_TYPE_INT16;
    match a {
        Autopilot::Ardupilot => &[
            ("WPNAV_SPEED_UP", 250.0, R),
            ("WPNAV_SPEED_DN", 150.0, R),
            ("WPNAV_ACCEL_Z", 100.0, R),
            ("WPNAV_SPEED", 1000.0, R),
            ("PSC_JERK_Z", 5.0, R),
            ("GUID_OPTIONS", 0.0, I32),
            ("GUID_TIMEOUT", 3.0, R),
            ("RTL_ALT", 1500.0, I32),
            ("LAND_SPEED", 50.0, I16),
        ],
        Autopilot::Px4 => &[
            ("MPC_THR_HOVER", 0.5, R),
            ("COM_OF_LOSS_T", 1.0, R),
            ("COM_OBL_RC_ACT", 0.0, I32),
            ("COM_DISARM_LAND", 2.0, R),
            ("MIS_TAKEOFF_ALT", 2.5, R),
            ("MPC_TKO_SPEED", 1.5, R),
            ("MPC_LAND_SPEED", 0.7, R),
            ("MPC_XY_CRUISE", 5.0, R),
            ("MPC_Z_VEL_MAX_UP", 3.0, R),
            ("MPC_Z_VEL_MAX_DN", 1.5, R),
            ("RTL_RETURN_ALT", 60.0, R),
        ],
    }
}

/// The MAVLink types of `a`'s parameters.
pub(super) fn param_types(a: Autopilot) -> Vec<(&'static str, MavParamType)> {
    param_table(a).iter().map(|(k, _, t)| (*k, *t)).collect()
}

/// How this autopilot reads SET_ATTITUDE_TARGET's thrust field, from its own parameters:
/// the simulation's reading, written from the autopilots' documentation and apart from the
/// daemon's mapping (`rendezvous_core::mavlink::ThrustMapping`), so that a wrong mapping
/// shows up as a wrong climb here. ArduCopter in GUIDED_NOGPS reads 0.5 as "hold height",
/// 1 as a climb at WPNAV_SPEED_UP and 0 as a descent at WPNAV_SPEED_DN; PX4 reads normalised
/// collective thrust, hovering at MPC_THR_HOVER.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ThrustReading {
    pub autopilot: Autopilot,
    /// WPNAV_SPEED_UP and WPNAV_SPEED_DN [m/s].
    pub speed_up_mps: f64,
    pub speed_dn_mps: f64,
    /// MPC_THR_HOVER.
    pub hover_thrust: f64,
}

impl ThrustReading {
    /// The climb rate [m/s] ArduCopter's thrust field asks for.
    pub fn climb_rate_of(&self, thrust: f32) -> f64 {
        let t = f64::from(thrust).clamp(0.0, 1.0);
        if t >= 0.5 {
            (t - 0.5) * 2.0 * self.speed_up_mps
        } else {
            (t - 0.5) * 2.0 * self.speed_dn_mps
        }
    }
}

/// How this autopilot reads the thrust field, from its parameters.
pub fn thrust_of(a: Autopilot, params: &std::collections::BTreeMap<String, f32>) -> ThrustReading {
    let get = |n: &str, default: f64| params.get(n).map_or(default, |v| f64::from(*v));
    ThrustReading {
        autopilot: a,
        speed_up_mps: get("WPNAV_SPEED_UP", 250.0) / 100.0,
        speed_dn_mps: get("WPNAV_SPEED_DN", 150.0) / 100.0,
        hover_thrust: get("MPC_THR_HOVER", 0.5),
    }
}
