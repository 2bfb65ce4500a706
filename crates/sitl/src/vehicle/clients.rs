//! The simulated autopilot's MAVLink face toward whoever talks to it: its clients (fixed
//! outputs named with `--out`, and every address that sends it a valid frame), each with its
//! own message intervals; and its parameter table.
//!
//! As on the real SITLs, every client gets the whole telemetry stream at the rates it asked
//! for (ArduPilot keeps rates per serial port and PX4 per MAVLink instance; here each client is
//! its own link), commands are answered to the client that sent them, and what every link must
//! know — a parameter that changed, a STATUSTEXT — goes to all.

use std::collections::BTreeMap;
use std::net::SocketAddr;

use mavlink::dialects::ardupilotmega::MavParamType;

use rendezvous_core::mavlink::Autopilot;

/// Messages the autopilot can stream, with their default interval [s] (`None`: off until
/// asked for).
pub fn default_streams(a: Autopilot) -> Vec<(u32, Option<f64>)> {
    let px4_home = match a {
        Autopilot::Px4 => Some(2.0),
        // ArduPilot sends HOME_POSITION when asked and when home changes.
        Autopilot::Ardupilot => None,
    };
    vec![
        (HEARTBEAT, Some(1.0)),
        (SYS_STATUS, Some(1.0)),
        (SYSTEM_TIME, Some(1.0)),
        (GPS_RAW_INT, Some(1.0)),
        (ATTITUDE, Some(0.25)),
        (ATTITUDE_QUATERNION, Some(0.25)),
        (LOCAL_POSITION_NED, Some(0.25)),
        (GLOBAL_POSITION_INT, Some(0.25)),
        (VFR_HUD, Some(0.25)),
        (BATTERY_STATUS, Some(1.0)),
        (HOME_POSITION, px4_home),
        (EXTENDED_SYS_STATE, Some(1.0)),
    ]
}

pub const HEARTBEAT: u32 = 0;
pub const SYS_STATUS: u32 = 1;
pub const SYSTEM_TIME: u32 = 2;
pub const GPS_RAW_INT: u32 = 24;
pub const ATTITUDE: u32 = 30;
pub const ATTITUDE_QUATERNION: u32 = 31;
pub const LOCAL_POSITION_NED: u32 = 32;
pub const GLOBAL_POSITION_INT: u32 = 33;
pub const GPS_GLOBAL_ORIGIN: u32 = 49;
pub const VFR_HUD: u32 = 74;
pub const AUTOPILOT_VERSION: u32 = 148;
pub const BATTERY_STATUS: u32 = 147;
pub const HOME_POSITION: u32 = 242;
pub const EXTENDED_SYS_STATE: u32 = 245;
pub const PROTOCOL_VERSION: u32 = 300;

/// The fastest stream there is: one message per simulation tick [s].
pub const MIN_INTERVAL_S: f64 = 0.002;

/// One stream of one client.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Stream {
    id: u32,
    interval_s: Option<f64>,
    default_s: Option<f64>,
    next_s: f64,
}

/// A client's message intervals.
#[derive(Clone, Debug, PartialEq)]
pub struct Streams {
    streams: Vec<Stream>,
}

impl Streams {
    /// The defaults of `a`, the first of each due at `t`.
    pub fn new(a: Autopilot, t: f64) -> Self {
        Self {
            streams: default_streams(a)
                .into_iter()
                .map(|(id, d)| Stream {
                    id,
                    interval_s: d,
                    default_s: d,
                    next_s: t,
                })
                .collect(),
        }
    }

    /// Whether `id` is a message this autopilot can stream.
    pub fn knows(&self, id: u32) -> bool {
        self.streams.iter().any(|s| s.id == id)
    }

    /// MAV_CMD_SET_MESSAGE_INTERVAL: `interval_us` −1 stops the stream, 0 restores its
    /// default, more sets it. `false` for a message that cannot be streamed or an interval
    /// shorter than a tick.
    pub fn set(&mut self, id: u32, interval_us: f32, t: f64) -> bool {
        let Some(s) = self.streams.iter_mut().find(|s| s.id == id) else {
            return false;
        };
        let us = f64::from(interval_us);
        let was_off = s.interval_s.is_none();
        s.interval_s = if us == -1.0 {
            None
        } else if us == 0.0 {
            s.default_s
        } else if us.is_finite() && us * 1e-6 >= MIN_INTERVAL_S {
            Some(us * 1e-6)
        } else {
            return false;
        };
        // A stream that was off starts now; one that was on keeps its next time (the
        // new interval applies from there).
        if was_off {
            s.next_s = t;
        }
        true
    }

    /// MESSAGE_INTERVAL's interval_us for `id`: −1 off, 0 not available.
    pub fn interval_us(&self, id: u32) -> i32 {
        match self.streams.iter().find(|s| s.id == id) {
            Some(Stream {
                interval_s: Some(i),
                ..
            }) => (i * 1e6).round() as i32,
            Some(_) => -1,
            None => 0,
        }
    }

    /// The messages due at `t`, each moved on by its interval (at least `floor_s(id)`); a
    /// message `held(id)` (a stalled sensor) is neither sent nor moved on: it goes as soon as
    /// the hold ends.
    pub fn due(
        &mut self,
        t: f64,
        floor_s: impl Fn(u32) -> f64,
        held: impl Fn(u32) -> bool,
    ) -> Vec<u32> {
        let mut out = Vec::new();
        for s in &mut self.streams {
            let Some(i) = s.interval_s else { continue };
            if t >= s.next_s && !held(s.id) {
                s.next_s = (s.next_s + i.max(floor_s(s.id))).max(t);
                out.push(s.id);
            }
        }
        out
    }
}

/// Someone the autopilot talks to.
#[derive(Clone, Debug, PartialEq)]
pub struct Client {
    pub addr: SocketAddr,
    /// Named with `--out`: sent to from the start, never dropped.
    pub fixed: bool,
    /// Last valid frame from it [s].
    pub heard_s: Option<f64>,
    pub streams: Streams,
}

/// A client that stays silent this long is dropped (unless fixed) [s].
pub const CLIENT_TIMEOUT_S: f64 = 30.0;
/// At most this many clients (the longest silent is dropped for a new one).
pub const MAX_CLIENTS: usize = 16;

/// Every client.
#[derive(Clone, Debug, Default)]
pub struct Clients {
    pub list: Vec<Client>,
}

impl Clients {
    /// The fixed outputs, sent to from `t`.
    pub fn new(a: Autopilot, outputs: &[SocketAddr], t: f64) -> Self {
        Self {
            list: outputs
                .iter()
                .map(|&addr| Client {
                    addr,
                    fixed: true,
                    heard_s: None,
                    streams: Streams::new(a, t),
                })
                .collect(),
        }
    }

    /// A valid frame from `addr` at `t`: its client (made if new).
    pub fn heard(&mut self, a: Autopilot, addr: SocketAddr, t: f64) -> &mut Client {
        self.list
            .retain(|c| c.fixed || c.heard_s.is_some_and(|h| t - h < CLIENT_TIMEOUT_S));
        let at = match self.list.iter().position(|c| c.addr == addr) {
            Some(i) => i,
            None => {
                if self.list.len() >= MAX_CLIENTS
                    && let Some(oldest) = self
                        .list
                        .iter()
                        .enumerate()
                        .filter(|(_, c)| !c.fixed)
                        .min_by(|x, y| x.1.heard_s.partial_cmp(&y.1.heard_s).unwrap())
                        .map(|(i, _)| i)
                {
                    self.list.remove(oldest);
                }
                tracing::debug!(%addr, t, "SITL: new MAVLink client");
                self.list.push(Client {
                    addr,
                    fixed: false,
                    heard_s: None,
                    streams: Streams::new(a, t),
                });
                self.list.len() - 1
            }
        };
        let c = &mut self.list[at];
        c.heard_s = Some(t);
        c
    }

    pub fn get_mut(&mut self, addr: SocketAddr) -> Option<&mut Client> {
        self.list.iter_mut().find(|c| c.addr == addr)
    }

    /// Every client's streams back to their defaults, due at `t` (an autopilot reboot).
    pub fn reset(&mut self, a: Autopilot, t: f64) {
        for c in &mut self.list {
            c.streams = Streams::new(a, t);
        }
    }
}

/// A parameter: its value and its MAVLink type.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Param {
    pub value: f32,
    pub kind: MavParamType,
}

/// The autopilot's parameters, by name (sorted, so that the index of a name is fixed).
#[derive(Clone, Debug, PartialEq)]
pub struct Params {
    pub autopilot: Autopilot,
    pub table: BTreeMap<String, Param>,
}

/// What PARAM_SET did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ParamSet {
    /// Set (or already that value): the parameter as it now is.
    Set,
    /// No such parameter: ignored, as both autopilots do.
    Unknown,
}

impl Params {
    /// `values` with the types of `types` (REAL32 for a name not in it).
    pub fn new(
        autopilot: Autopilot,
        values: &BTreeMap<String, f32>,
        types: &[(&str, MavParamType)],
    ) -> Self {
        let table = values
            .iter()
            .map(|(k, v)| {
                let kind = types
                    .iter()
                    .find(|(n, _)| n == k)
                    .map_or(MavParamType::MAV_PARAM_TYPE_REAL32, |(_, t)| *t);
                (k.clone(), Param { value: *v, kind })
            })
            .collect();
        Self { autopilot, table }
    }

    pub fn get(&self, name: &str) -> Option<f64> {
        self.table.get(name).map(|p| f64::from(p.value))
    }

    /// The values alone.
    pub fn values(&self) -> BTreeMap<String, f32> {
        self.table
            .iter()
            .map(|(k, p)| (k.clone(), p.value))
            .collect()
    }

    /// The name at `index`.
    pub fn name_at(&self, index: i16) -> Option<&str> {
        let i = usize::try_from(index).ok()?;
        self.table.keys().nth(i).map(String::as_str)
    }

    /// PARAM_VALUE's param_value for `p`: ArduPilot sends every type as a float (C cast),
    /// PX4 puts an integer's bytes into the float (bytewise), as their AUTOPILOT_VERSION
    /// capabilities say.
    pub fn encode(&self, p: &Param) -> f32 {
        match (self.autopilot, p.kind) {
            (Autopilot::Px4, MavParamType::MAV_PARAM_TYPE_INT32) => {
                f32::from_bits((p.value as i32) as u32)
            }
            _ => p.value,
        }
    }

    fn decode(&self, kind: MavParamType, raw: f32) -> f32 {
        match (self.autopilot, kind) {
            (Autopilot::Px4, MavParamType::MAV_PARAM_TYPE_INT32) => raw.to_bits() as i32 as f32,
            _ => raw,
        }
    }

    /// PARAM_SET of `name` to the (encoded) `raw` value: integers are rounded, a
    /// non-finite value refused (the parameter keeps its value and is reported as it is).
    pub fn set(&mut self, name: &str, raw: f32, kind: MavParamType) -> ParamSet {
        let Some(current) = self.table.get(name).copied() else {
            return ParamSet::Unknown;
        };
        let mut value = self.decode(kind, raw);
        if !value.is_finite() {
            return ParamSet::Set;
        }
        if current.kind != MavParamType::MAV_PARAM_TYPE_REAL32 {
            value = value.round();
        }
        self.table
            .insert(name.to_string(), Param { value, ..current });
        ParamSet::Set
    }

    /// Index and count for PARAM_VALUE.
    pub fn index_of(&self, name: &str) -> Option<u16> {
        self.table
            .keys()
            .position(|k| k == name)
            .and_then(|i| u16::try_from(i).ok())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn addr(port: u16) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], port))
    }

    #[test]
    fn each_client_keeps_its_own_intervals() {
        let a = Autopilot::Ardupilot;
        let mut c = Clients::new(a, &[addr(14550)], 0.0);
        c.heard(a, addr(40000), 0.0)
            .streams
            .set(LOCAL_POSITION_NED, 20_000.0, 0.0);
        assert_eq!(c.list.len(), 2);
        assert_eq!(c.list[0].streams.interval_us(LOCAL_POSITION_NED), 250_000);
        assert_eq!(c.list[1].streams.interval_us(LOCAL_POSITION_NED), 20_000);
        // Silent listeners go; fixed outputs stay.
        c.heard(a, addr(40001), CLIENT_TIMEOUT_S + 1.0);
        let ports: Vec<u16> = c.list.iter().map(|c| c.addr.port()).collect();
        assert_eq!(ports, vec![14550, 40001]);
    }

    #[test]
    fn intervals_disable_restore_and_refuse() {
        let mut s = Streams::new(Autopilot::Px4, 0.0);
        assert!(s.set(GLOBAL_POSITION_INT, -1.0, 0.0));
        assert_eq!(s.interval_us(GLOBAL_POSITION_INT), -1);
        assert!(
            !s.due(1.0, |_| 0.0, |_| false)
                .contains(&GLOBAL_POSITION_INT)
        );
        assert!(s.set(GLOBAL_POSITION_INT, 0.0, 0.0));
        assert_eq!(s.interval_us(GLOBAL_POSITION_INT), 250_000);
        assert!(!s.set(60_000, 100_000.0, 0.0), "no such message");
        assert!(!s.set(ATTITUDE, 100.0, 0.0), "faster than a tick");
        assert_eq!(s.interval_us(60_000), 0);
    }

    #[test]
    fn px4_integers_travel_bytewise_ardupilot_as_floats() {
        let values = BTreeMap::from([("N".to_string(), 7.0f32), ("F".to_string(), 0.5)]);
        let types = [("N", MavParamType::MAV_PARAM_TYPE_INT32)];
        let mut px4 = Params::new(Autopilot::Px4, &values, &types);
        let n = px4.table["N"];
        assert_eq!(px4.encode(&n).to_bits(), 7);
        assert_eq!(
            px4.set("N", f32::from_bits(9), MavParamType::MAV_PARAM_TYPE_INT32),
            ParamSet::Set
        );
        assert_eq!(px4.get("N"), Some(9.0));
        assert_eq!(
            px4.set("NOPE", 1.0, MavParamType::MAV_PARAM_TYPE_REAL32),
            ParamSet::Unknown
        );
        let ap = Params::new(Autopilot::Ardupilot, &values, &types);
        assert_eq!(ap.encode(&ap.table["N"]), 7.0);
        assert_eq!(ap.name_at(0), Some("F"));
    }
}
