//! The autopilot parameters the daemon reads before it takes control: what it makes of
//! them (the thrust mapping's scales), what makes it refuse (a mapping that cannot work, a
//! loss-of-setpoint timeout one late step would trip), and what it flies but names (climb
//! shaping other than the identified model's).

use serde::Serialize;

use super::profile::{Autopilot, VehicleProfile};
use super::thrust::ThrustMapping;

/// What the daemon read of the autopilot's parameters.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct AutopilotParams {
    pub values: std::collections::BTreeMap<String, f32>,
}

impl AutopilotParams {
    /// The parameters `profile` reads that have not been read yet.
    pub fn missing(&self, profile: &VehicleProfile) -> Vec<&'static str> {
        profile
            .params
            .iter()
            .copied()
            .filter(|n| !self.values.contains_key(*n))
            .collect()
    }

    /// Records a PARAM_VALUE (only finite values; any name).
    pub fn record(&mut self, name: String, value: f32) {
        if value.is_finite() {
            self.values.insert(name, value);
        }
    }

    /// `profile` with what was read in place of the defaults (ArduPilot's speeds are in
    /// cm/s; values that cannot be right — zero, negative — are left at the default).
    pub fn apply(&self, profile: &mut ThrustMapping) {
        let get = |n: &str| self.values.get(n).map(|v| f64::from(*v));
        match profile.autopilot {
            Autopilot::Ardupilot => {
                if let Some(v) = get("WPNAV_SPEED_UP").filter(|v| *v > 0.0) {
                    profile.speed_up_mps = v / 100.0;
                }
                if let Some(v) = get("WPNAV_SPEED_DN").filter(|v| *v > 0.0) {
                    profile.speed_dn_mps = v / 100.0;
                }
            }
            Autopilot::Px4 => {
                if let Some(v) = get("MPC_THR_HOVER").filter(|v| *v > 0.0 && *v < 1.0) {
                    profile.hover_thrust = v;
                }
            }
        }
    }

    /// Why the daemon must not take control with these values, if it must not: a thrust
    /// mapping that cannot work with the profile, or a loss-of-setpoint timeout (GUID_TIMEOUT,
    /// COM_OF_LOSS_T) shorter than [`MIN_SETPOINT_TIMEOUT_PERIODS`] setpoint periods of `ts_s`,
    /// which one late step would trip.
    pub fn refusal(&self, profile: &VehicleProfile, ts_s: f64) -> Option<String> {
        let get = |n: &str| self.values.get(n).copied();
        let shortest = MIN_SETPOINT_TIMEOUT_PERIODS * ts_s;
        if let Some(timeout) = profile.setpoint_timeout_param
            && let Some(v) = get(timeout).filter(|v| f64::from(*v) < shortest)
        {
            return Some(format!(
                "{timeout} = {v} s: the autopilot would drop the external mode after less than {MIN_SETPOINT_TIMEOUT_PERIODS} setpoint periods ({shortest:.2} s) without one; set it to at least {shortest:.2} s (ArduPilot's default 3 s, PX4's 1 s)"
            ));
        }
        match profile.autopilot {
            Autopilot::Ardupilot => {
                if let Some(v) = get("GUID_OPTIONS")
                    && (v as u32) & GUID_OPTIONS_RAW_THRUST != 0
                {
                    return Some(format!(
                        "GUID_OPTIONS = {v}: bit 3 (SetAttitudeTarget_ThrustAsThrust) makes the thrust field a raw thrust, but the ardupilot profile sends a climb-rate demand; clear bit 3 on the autopilot"
                    ));
                }
                for n in ["WPNAV_SPEED_UP", "WPNAV_SPEED_DN"] {
                    if let Some(v) = get(n).filter(|v| *v <= 0.0) {
                        return Some(format!(
                            "{n} = {v}: the climb-rate demand is scaled by it and must be positive"
                        ));
                    }
                }
                None
            }
            Autopilot::Px4 => get("MPC_THR_HOVER")
                .filter(|v| !(*v > 0.0 && *v < 1.0))
                .map(|v| format!("MPC_THR_HOVER = {v}: the hover thrust must be in (0, 1)")),
        }
    }

    /// What the controller's climb model cannot know from these values: ArduCopter shapes
    /// the climb demand with WPNAV_ACCEL_Z and PSC_JERK_Z, and `[profile.ardupilot]`'s
    /// identified response (tau_w_s, climb_delay_s) holds for the values it was identified
    /// at ([`IDENTIFIED_ARDUCOPTER_SHAPING`]). One line per parameter that differs by more
    /// than 1 %, naming it; the daemon logs them, reports them and flies on.
    pub fn model_warnings(&self, a: Autopilot) -> Vec<String> {
        if a != Autopilot::Ardupilot {
            return Vec::new();
        }
        IDENTIFIED_ARDUCOPTER_SHAPING
            .iter()
            .filter_map(|&(name, identified, unit)| {
                let v = f64::from(*self.values.get(name)?);
                ((v - identified).abs() > 0.01 * identified).then(|| {
                    format!(
                        "{name} = {v} {unit}: [profile.ardupilot]'s climb model was identified at {identified} {unit}; a different climb-demand shaping changes the response the controller predicts: fly `rendezvous identify` on a flight of this vehicle and set tau_w_s and climb_delay_s"
                    )
                })
            })
            .collect()
    }
}

/// The loss-of-setpoint timeout the daemon needs, in setpoint periods: shorter, one late
/// step (a slow solve, a scheduling hiccup) drops the autopilot out of the external mode.
pub const MIN_SETPOINT_TIMEOUT_PERIODS: f64 = 4.0;

/// ArduCopter's climb-shaping parameters at which `[profile.ardupilot]`'s response was
/// identified (ArduCopter 4.6's defaults, docs/autopilots.md): name, value, unit.
pub const IDENTIFIED_ARDUCOPTER_SHAPING: [(&str, f64, &str); 2] = [
    ("WPNAV_ACCEL_Z", 100.0, "cm/s²"),
    ("PSC_JERK_Z", 5.0, "m/s³"),
];

/// GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET thrust is thrust, not a climb rate.
pub const GUID_OPTIONS_RAW_THRUST: u32 = 1 << 3;

/// A PARAM_VALUE's value as a number. ArduPilot casts an integer parameter to the float
/// field; PX4 copies its bytes in (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), so an
/// INT32 of 4 arrives as the float whose bits are 4 (6e-45) and is read back from the bits.
pub fn decoded(
    autopilot: Autopilot,
    kind: mavlink::dialects::ardupilotmega::MavParamType,
    value: f32,
) -> f32 {
    use mavlink::dialects::ardupilotmega::MavParamType as T;
    if autopilot != Autopilot::Px4 {
        return value;
    }
    let bits = value.to_bits();
    match kind {
        T::MAV_PARAM_TYPE_INT32 => bits as i32 as f32,
        T::MAV_PARAM_TYPE_UINT32 => bits as f32,
        T::MAV_PARAM_TYPE_INT16 => bits as u16 as i16 as f32,
        T::MAV_PARAM_TYPE_UINT16 => bits as u16 as f32,
        T::MAV_PARAM_TYPE_INT8 => bits as u8 as i8 as f32,
        T::MAV_PARAM_TYPE_UINT8 => bits as u8 as f32,
        _ => value,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mavlink::{ARDUCOPTER, PX4_MULTICOPTER, param_name};

    #[test]
    fn parameters_read_replace_the_defaults_and_a_raw_thrust_option_is_refused() {
        let mut p = AutopilotParams::default();
        assert_eq!(p.missing(&ARDUCOPTER).len(), 6);
        p.record("WPNAV_SPEED_UP".into(), 500.0);
        p.record("WPNAV_SPEED_DN".into(), 100.0);
        p.record("GUID_OPTIONS".into(), 0.0);
        p.record("GUID_TIMEOUT".into(), f32::NAN);
        assert_eq!(
            p.missing(&ARDUCOPTER),
            vec!["WPNAV_ACCEL_Z", "PSC_JERK_Z", "GUID_TIMEOUT"]
        );
        let mut profile = ThrustMapping::new(Autopilot::Ardupilot, 9.8);
        p.apply(&mut profile);
        assert_eq!((profile.speed_up_mps, profile.speed_dn_mps), (5.0, 1.0));
        assert_eq!(p.refusal(&ARDUCOPTER, 0.05), None);
        p.record("GUID_OPTIONS".into(), 8.0);
        let why = p.refusal(&ARDUCOPTER, 0.05).unwrap();
        assert!(
            why.contains("GUID_OPTIONS = 8") && why.contains("bit 3"),
            "{why}"
        );
        let mut px4 = AutopilotParams::default();
        px4.record("MPC_THR_HOVER".into(), 0.62);
        let mut profile = ThrustMapping::new(Autopilot::Px4, 9.8);
        px4.apply(&mut profile);
        assert!((profile.hover_thrust - 0.62).abs() < 1e-6);
        px4.record("MPC_THR_HOVER".into(), 1.5);
        assert!(
            px4.refusal(&PX4_MULTICOPTER, 0.05)
                .unwrap()
                .contains("MPC_THR_HOVER = 1.5")
        );
        assert_eq!(param_name(b"GUID_OPTIONS\0\0\0\0"), "GUID_OPTIONS");
    }

    #[test]
    fn px4_integers_come_bytewise_and_ardupilots_cast() {
        use mavlink::dialects::ardupilotmega::MavParamType as T;
        let four = f32::from_bits(4);
        assert_eq!(decoded(Autopilot::Px4, T::MAV_PARAM_TYPE_INT32, four), 4.0);
        assert_eq!(
            decoded(
                Autopilot::Px4,
                T::MAV_PARAM_TYPE_INT32,
                f32::from_bits(-1i32 as u32)
            ),
            -1.0
        );
        assert_eq!(decoded(Autopilot::Px4, T::MAV_PARAM_TYPE_REAL32, 0.5), 0.5);
        assert_eq!(
            decoded(Autopilot::Ardupilot, T::MAV_PARAM_TYPE_INT32, 8.0),
            8.0
        );
    }

    #[test]
    fn a_setpoint_timeout_shorter_than_four_periods_is_refused() {
        for (a, name) in [
            (Autopilot::Ardupilot, "GUID_TIMEOUT"),
            (Autopilot::Px4, "COM_OF_LOSS_T"),
        ] {
            let mut p = AutopilotParams::default();
            p.record(name.into(), 0.2);
            assert_eq!(p.refusal(a.copter(), 0.05), None, "{name} 0.2 s at 20 Hz");
            p.record(name.into(), 0.15);
            let why = p.refusal(a.copter(), 0.05).unwrap();
            assert!(why.contains(&format!("{name} = 0.15")), "{why}");
            // The limit follows the sampling time.
            p.record(name.into(), 1.0);
            assert_eq!(p.refusal(a.copter(), 0.2), None);
            assert!(p.refusal(a.copter(), 0.3).is_some());
        }
    }

    #[test]
    fn climb_shaping_other_than_identified_is_named() {
        let mut p = AutopilotParams::default();
        p.record("WPNAV_ACCEL_Z".into(), 100.0);
        p.record("PSC_JERK_Z".into(), 5.0);
        assert!(p.model_warnings(Autopilot::Ardupilot).is_empty());
        p.record("WPNAV_ACCEL_Z".into(), 250.0);
        let w = p.model_warnings(Autopilot::Ardupilot);
        assert_eq!(w.len(), 1);
        assert!(w[0].starts_with("WPNAV_ACCEL_Z = 250 cm/s²"), "{}", w[0]);
        assert!(w[0].contains("rendezvous identify"), "{}", w[0]);
        p.record("PSC_JERK_Z".into(), 2.0);
        assert_eq!(p.model_warnings(Autopilot::Ardupilot).len(), 2);
        assert!(p.model_warnings(Autopilot::Px4).is_empty());
    }
}
