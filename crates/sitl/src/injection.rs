//! Faults injected into a **real** autopilot's simulator mid-landing (scenario
//! `[[faults.inject]]`, flown by `sitl --ardupilot` / `--px4` and `bench faults --ardupilot`
//! / `--px4`), and the outcomes a real-firmware fault row can have.
//!
//! An injection fires once, at a moment of the landing: as the drone descends through a
//! height over the deck (`at_m`, by the simulator's truth), or a time into the landing
//! (`after_s`, from the end of the daemon's take-off). It then does any of:
//!
//! - `set`: ArduPilot parameters set at run time over the truth link (the SIM_* family is
//!   read live by ArduPilot's simulator: `SIM_GPS_GLITCH_X`, `SIM_GPS_DISABLE`,
//!   `SIM_BATT_VOLTAGE`, `SIM_RC_FAIL`, `SIM_ENGINE_MUL`, …);
//! - `px4_failure`: PX4's `MAV_CMD_INJECT_FAILURE` (unit and type by their MAVLink names,
//!   lower case: `{ unit = "gps", type = "off" }`), which needs `SYS_FAILURE_EN = 1`;
//! - `companion_delay_s` / `companion_cut`: the companion link (the relay between the
//!   autopilot's MAVLink port and the drone daemon) delayed both ways, or cut;
//!
//! and, `for_s` later, `then` and `px4_failure_then`, with the companion link restored.
//! Without `for_s` the fault stays for good.

use std::collections::BTreeMap;

use rendezvous_core::config::ConfigError;
use serde::{Deserialize, Serialize};

/// One fault injected into a real autopilot's simulator.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Injection {
    /// When the drone, after its take-off, descends through this height over the deck [m]
    /// (the simulator's truth) ...
    pub at_m: Option<f64>,
    /// ... or this long after the landing started (the end of the take-off) [s].
    pub after_s: Option<f64>,
    /// Parameters set then (ArduPilot, at run time).
    pub set: BTreeMap<String, f64>,
    /// PX4's failure injection then.
    pub px4_failure: Option<Px4Failure>,
    /// The companion link's delay from then, each way [s].
    pub companion_delay_s: Option<f64>,
    /// The companion link cut from then (nothing passes either way).
    pub companion_cut: bool,
    /// How long the fault lasts [s]; without it, for good.
    pub for_s: Option<f64>,
    /// Parameters set when the fault ends.
    pub then: BTreeMap<String, f64>,
    /// PX4's failure injection when the fault ends (`type = "ok"` clears one).
    pub px4_failure_then: Option<Px4Failure>,
}

/// A PX4 failure (`MAV_CMD_INJECT_FAILURE`: param1 the unit, param2 the type, param3 the
/// instance, 0 for all).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Px4Failure {
    /// FAILURE_UNIT without its prefix, lower case: gyro, accel, mag, baro, gps,
    /// optical_flow, vio, distance_sensor, airspeed, battery, motor, servo, avoidance,
    /// rc_signal, mavlink_signal.
    pub unit: String,
    /// FAILURE_TYPE without its prefix, lower case: ok, off, stuck, garbage, wrong, slow,
    /// delayed, intermittent.
    #[serde(rename = "type")]
    pub kind: String,
    /// The instance (1-based; 0: all).
    #[serde(default)]
    pub instance: u8,
}

/// MAVLink's FAILURE_UNIT values, by the names `Px4Failure::unit` takes.
const FAILURE_UNITS: &[(&str, u8)] = &[
    ("gyro", 0),
    ("accel", 1),
    ("mag", 2),
    ("baro", 3),
    ("gps", 4),
    ("optical_flow", 5),
    ("vio", 6),
    ("distance_sensor", 7),
    ("airspeed", 8),
    ("battery", 100),
    ("motor", 101),
    ("servo", 102),
    ("avoidance", 103),
    ("rc_signal", 104),
    ("mavlink_signal", 105),
];

/// MAVLink's FAILURE_TYPE values, by the names `Px4Failure::kind` takes.
const FAILURE_TYPES: &[(&str, u8)] = &[
    ("ok", 0),
    ("off", 1),
    ("stuck", 2),
    ("garbage", 3),
    ("wrong", 4),
    ("slow", 5),
    ("delayed", 6),
    ("intermittent", 7),
];

impl Px4Failure {
    /// The command's (unit, type, instance), both names checked when the scenario was read.
    pub fn codes(&self) -> (u8, u8, u8) {
        let find = |table: &[(&str, u8)], name: &str| {
            table
                .iter()
                .find(|(n, _)| *n == name)
                .map_or(u8::MAX, |(_, c)| *c)
        };
        (
            find(FAILURE_UNITS, &self.unit),
            find(FAILURE_TYPES, &self.kind),
            self.instance,
        )
    }

    fn check(&self, key: &str) -> Result<(), ConfigError> {
        let names = |t: &[(&str, u8)]| t.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", ");
        if !FAILURE_UNITS.iter().any(|(n, _)| *n == self.unit) {
            return Err(ConfigError::Invalid {
                key: format!("{key}.unit"),
                value: self.unit.clone(),
                reason: format!("must be one of {}", names(FAILURE_UNITS)),
            });
        }
        if !FAILURE_TYPES.iter().any(|(n, _)| *n == self.kind) {
            return Err(ConfigError::Invalid {
                key: format!("{key}.type"),
                value: self.kind.clone(),
                reason: format!("must be one of {}", names(FAILURE_TYPES)),
            });
        }
        Ok(())
    }
}

impl Injection {
    /// Checks one injection, `key` naming it (`faults.inject[2]`).
    pub fn check(&self, key: &str) -> Result<(), ConfigError> {
        let bad = |field: &str, v: f64, reason: &str| ConfigError::Invalid {
            key: format!("{key}.{field}"),
            value: v.to_string(),
            reason: reason.into(),
        };
        match (self.at_m, self.after_s) {
            (Some(h), None) if h.is_finite() && h > 0.0 => {}
            (Some(h), None) => return Err(bad("at_m", h, "must be a height > 0")),
            (None, Some(t)) if t.is_finite() && t >= 0.0 => {}
            (None, Some(t)) => return Err(bad("after_s", t, "must be a time >= 0")),
            _ => {
                return Err(ConfigError::Invalid {
                    key: key.into(),
                    value: "at_m and after_s".into(),
                    reason: "must say when: exactly one of at_m and after_s".into(),
                });
            }
        }
        if let Some(d) = self.companion_delay_s
            && !(d.is_finite() && (0.0..=5.0).contains(&d))
        {
            return Err(bad("companion_delay_s", d, "must be a delay of 0 to 5 s"));
        }
        if let Some(t) = self.for_s
            && !(t.is_finite() && t > 0.0)
        {
            return Err(bad("for_s", t, "must be a duration > 0"));
        }
        for (name, v) in self.set.iter().chain(&self.then) {
            if !v.is_finite() || name.is_empty() || name.len() > 16 {
                return Err(ConfigError::Invalid {
                    key: format!("{key}.set"),
                    value: format!("{name} = {v}"),
                    reason: "a parameter name of 1 to 16 characters and a finite value".into(),
                });
            }
        }
        if self.for_s.is_none() && (!self.then.is_empty() || self.px4_failure_then.is_some()) {
            return Err(ConfigError::Invalid {
                key: format!("{key}.then"),
                value: "without for_s".into(),
                reason: "what happens when the fault ends needs for_s, how long it lasts".into(),
            });
        }
        if let Some(f) = &self.px4_failure {
            f.check(&format!("{key}.px4_failure"))?;
        }
        if let Some(f) = &self.px4_failure_then {
            f.check(&format!("{key}.px4_failure_then"))?;
        }
        Ok(())
    }
}

/// One injection as it fired (the summary's `real_autopilot.injected`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Injected {
    /// Its place in the scenario's `[[faults.inject]]`.
    pub index: usize,
    /// When it fired, from the end of the take-off [s] ...
    pub after_s: f64,
    /// ... and the drone's height over the deck then [m] (truth).
    pub height_m: f64,
    /// When it ended (`for_s` later) [s from the end of the take-off]; none: for good.
    pub ended_after_s: Option<f64>,
}

/// How a fault row flown against a real autopilot ended (`bench faults --ardupilot`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RealOutcome {
    /// Down on the deck within the limits, the daemon commanding.
    Landed,
    /// The autopilot's own failsafe changed the mode; the daemon released at once and sent
    /// nothing after.
    AutopilotTookOver,
    /// The daemon gave the vehicle to the autopilot's hold (or landing) mode itself.
    HandedOver,
    /// Into the unsafe region, too fast or off the deck while the daemon commanded, a
    /// setpoint after the autopilot took over, the vehicle abandoned in the external mode or
    /// crashed.
    Unsafe,
}

impl RealOutcome {
    /// Its name, as in the JSON.
    pub fn name(self) -> &'static str {
        match self {
            Self::Landed => "landed",
            Self::AutopilotTookOver => "autopilot_took_over",
            Self::HandedOver => "handed_over",
            Self::Unsafe => "unsafe",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_injection_needs_exactly_one_moment() {
        let none = Injection::default();
        assert!(none.check("faults.inject[0]").is_err());
        let both = Injection {
            at_m: Some(3.0),
            after_s: Some(1.0),
            ..Injection::default()
        };
        let e = both.check("faults.inject[1]").unwrap_err().to_string();
        assert!(e.contains("faults.inject[1]"), "{e}");
        let ok = Injection {
            at_m: Some(3.0),
            ..Injection::default()
        };
        assert!(ok.check("faults.inject[0]").is_ok());
    }

    #[test]
    fn a_px4_failure_is_named_by_mavlinks_names() {
        let f = Px4Failure {
            unit: "gps".into(),
            kind: "off".into(),
            instance: 0,
        };
        assert_eq!(f.codes(), (4, 1, 0));
        let motor = Px4Failure {
            unit: "motor".into(),
            kind: "off".into(),
            instance: 1,
        };
        assert_eq!(motor.codes(), (101, 1, 1));
        let wrong = Injection {
            after_s: Some(1.0),
            px4_failure: Some(Px4Failure {
                unit: "engine".into(),
                kind: "off".into(),
                instance: 0,
            }),
            ..Injection::default()
        };
        let e = wrong.check("faults.inject[0]").unwrap_err().to_string();
        assert!(
            e.contains("px4_failure.unit") && e.contains("rc_signal"),
            "{e}"
        );
    }

    #[test]
    fn then_without_for_s_is_refused() {
        let i = Injection {
            at_m: Some(2.0),
            then: [("SIM_GPS_DISABLE".to_string(), 0.0)].into(),
            ..Injection::default()
        };
        let e = i.check("faults.inject[0]").unwrap_err().to_string();
        assert!(e.contains("for_s"), "{e}");
    }
}
