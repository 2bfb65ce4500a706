//! What the simulated autopilot sends: each message it can build from its state (with the
//! estimate's noise and the faults that corrupt it), and the streams due to each client.

use std::net::SocketAddr;

use mavlink::dialects::ardupilotmega::{
    ATTITUDE_DATA, ATTITUDE_QUATERNION_DATA, AUTOPILOT_VERSION_DATA, BATTERY_STATUS_DATA,
    EXTENDED_SYS_STATE_DATA, GLOBAL_POSITION_INT_DATA, GPS_RAW_INT_DATA, GpsFixType,
    HEARTBEAT_DATA, HOME_POSITION_DATA, LOCAL_POSITION_NED_DATA, MavAutopilot,
    MavBatteryChargeState, MavBatteryFunction, MavBatteryType, MavDataStream, MavLandedState,
    MavMessage, MavModeFlag, MavProtocolCapability, MavSeverity, MavState, MavSysStatusSensor,
    MavType, MavVtolState, PROTOCOL_VERSION_DATA, SYS_STATUS_DATA, SYSTEM_TIME_DATA, VFR_HUD_DATA,
};
use nalgebra::Vector3;

use super::{Sim, within};
use crate::vehicle::clients;
use crate::vehicle::flight::FlightMode;
use rendezvous_core::mavlink::{Autopilot, GeoOrigin};

impl Sim {
    pub(super) fn origin_alt_m(&self) -> f64 {
        f64::from(self.setup.origin.alt_mm) * 1e-3
    }

    /// A geodetic position [degE7, m AMSL] in the autopilot's NED frame.
    pub(super) fn local_of(&self, lat_e7: i32, lon_e7: i32, alt_m: f64) -> Vector3<f64> {
        let o = &self.setup.origin;
        let lat0 = (f64::from(o.lat_e7) * 1e-7).to_radians();
        let r = 6_371_000.0;
        let n = (f64::from(lat_e7 - o.lat_e7) * 1e-7).to_radians() * r;
        let e = (f64::from(lon_e7 - o.lon_e7) * 1e-7).to_radians() * r * lat0.cos();
        Vector3::new(n, e, self.origin_alt_m() - alt_m)
    }

    /// A NED position of the autopilot's frame as latitude, longitude [degE7] and altitude [mm].
    pub(super) fn geo_of(&self, ned: Vector3<f64>) -> GeoOrigin {
        self.setup.origin.offset_by([ned.y, ned.x, -ned.z])
    }

    pub(super) fn home_position(&self) -> MavMessage {
        let h = self.geo_of(self.home);
        MavMessage::HOME_POSITION(HOME_POSITION_DATA {
            latitude: h.lat_e7,
            longitude: h.lon_e7,
            altitude: h.alt_mm,
            x: self.home.x as f32,
            y: self.home.y as f32,
            z: self.home.z as f32,
            q: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        })
    }

    pub(super) fn autopilot_version(&self) -> MavMessage {
        let (version, encoding) = match self.setup.autopilot {
            // ArduCopter 4.6.0-dev; PX4 1.16.0-dev (FIRMWARE_VERSION_TYPE_DEV = 0).
            Autopilot::Ardupilot => (
                (4 << 24) | (6 << 16),
                MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
            ),
            Autopilot::Px4 => (
                (1 << 24) | (16 << 16),
                MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
            ),
        };
        #[allow(deprecated)]
        let capabilities = MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | encoding;
        MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
            capabilities,
            uid: 0x5244_5653_0000_0000 | u64::from(self.setup.system_id),
            flight_sw_version: version,
            flight_custom_version: *b"rdvsitl\0",
            ..Default::default()
        })
    }

    /// The message `id` now, for MAV_CMD_REQUEST_MESSAGE and the streams; `None` for one
    /// this autopilot does not have.
    pub(super) fn message(&mut self, id: u32, t: f64) -> Option<MavMessage> {
        let now = self.estimate(t);
        Some(match id {
            clients::HEARTBEAT => self.heartbeat(),
            clients::EXTENDED_SYS_STATE => self.extended_sys_state(),
            clients::LOCAL_POSITION_NED => self.local_position(t, now.boot_ms),
            clients::ATTITUDE => self.attitude(t, now.boot_ms),
            clients::ATTITUDE_QUATERNION => self.attitude_quaternion(now.boot_ms),
            clients::GLOBAL_POSITION_INT => self.global_position(&now),
            clients::GPS_RAW_INT => gps_raw(t - self.boot_t, &now),
            clients::VFR_HUD => MavMessage::VFR_HUD(VFR_HUD_DATA {
                airspeed: (now.vel - self.setup.wind_ned).xy().norm() as f32,
                groundspeed: now.vel.xy().norm() as f32,
                alt: (f64::from(now.geo.alt_mm) * 1e-3) as f32,
                climb: -now.vel.z as f32,
                heading: (now.yaw_cd / 100) as i16,
                throttle: if self.armed { 50 } else { 0 },
            }),
            clients::SYS_STATUS => self.sys_status(),
            clients::BATTERY_STATUS => self.battery_status(),
            clients::SYSTEM_TIME => MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                time_unix_usec: std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_micros() as u64),
                time_boot_ms: now.boot_ms,
            }),
            clients::HOME_POSITION => self.home_position(),
            clients::GPS_GLOBAL_ORIGIN => origin_message(&self.setup.origin, t),
            clients::AUTOPILOT_VERSION => self.autopilot_version(),
            clients::PROTOCOL_VERSION => protocol_version(),
            _ => return None,
        })
    }

    /// The autopilot's estimate at `t`: the true state plus the last LOCAL_POSITION_NED's
    /// error (the GPS and HUD messages report the same estimate).
    fn estimate(&self, t: f64) -> Estimate {
        let s = &self.state;
        let pos = s.pos + Vector3::new(self.noise[0], self.noise[1], self.noise[2]);
        Estimate {
            boot_ms: ((t - self.boot_t).max(0.0) * 1e3) as u32,
            pos,
            vel: s.vel + Vector3::new(self.noise[3], self.noise[4], self.noise[5]),
            geo: self.geo_of(pos),
            yaw_cd: (s.angles.z.to_degrees().rem_euclid(360.0) * 100.0) as u16,
        }
    }

    fn heartbeat(&self) -> MavMessage {
        let a = self.setup.autopilot;
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if self.armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: self.guidance.mode.custom_mode(a),
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: match a {
                Autopilot::Ardupilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                Autopilot::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
            },
            base_mode: base,
            system_status: if self.armed {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        })
    }

    fn extended_sys_state(&self) -> MavMessage {
        MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
            vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
            landed_state: if self.state.on_surface {
                MavLandedState::MAV_LANDED_STATE_ON_GROUND
            } else if self.guidance.mode == FlightMode::Takeoff {
                MavLandedState::MAV_LANDED_STATE_TAKEOFF
            } else if self.guidance.landing() {
                MavLandedState::MAV_LANDED_STATE_LANDING
            } else {
                MavLandedState::MAV_LANDED_STATE_IN_AIR
            },
        })
    }

    /// LOCAL_POSITION_NED with a fresh estimate error (the draws in the order the simulation
    /// has always drawn them), NaN or absurd in the faults' windows.
    fn local_position(&mut self, t: f64, boot_ms: u32) -> MavMessage {
        let s = self.state;
        let f = &self.setup.faults;
        let (nan, absurd) = (
            within(f.nan_telemetry_s, t),
            within(f.absurd_telemetry_s, t),
        );
        let pn = self.setup.position_noise_m;
        let vn = self.setup.velocity_noise_mps;
        let rng = &mut self.rng;
        let x = if nan {
            f32::NAN
        } else if absurd {
            (s.pos.x + 10_000.0) as f32
        } else {
            self.noise[0] = pn * crate::local::gaussian(rng);
            (s.pos.x + self.noise[0]) as f32
        };
        self.noise[1] = pn * crate::local::gaussian(rng);
        self.noise[2] = pn * crate::local::gaussian(rng);
        self.noise[3] = vn * crate::local::gaussian(rng);
        self.noise[4] = vn * crate::local::gaussian(rng);
        self.noise[5] = vn * crate::local::gaussian(rng);
        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: boot_ms,
            x,
            y: (s.pos.y + self.noise[1]) as f32,
            z: (s.pos.z + self.noise[2]) as f32,
            vx: (s.vel.x + self.noise[3]) as f32,
            vy: (s.vel.y + self.noise[4]) as f32,
            vz: (s.vel.z + self.noise[5]) as f32,
        })
    }

    fn attitude(&self, t: f64, boot_ms: u32) -> MavMessage {
        let s = &self.state;
        let nan = within(self.setup.faults.nan_telemetry_s, t);
        MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: boot_ms,
            roll: if nan { f32::NAN } else { s.angles.x as f32 },
            pitch: s.angles.y as f32,
            yaw: s.angles.z as f32,
            rollspeed: s.rates.x as f32,
            pitchspeed: s.rates.y as f32,
            yawspeed: s.rates.z as f32,
        })
    }

    fn attitude_quaternion(&self, boot_ms: u32) -> MavMessage {
        let s = &self.state;
        let q = nalgebra::UnitQuaternion::from_euler_angles(s.angles.x, s.angles.y, s.angles.z);
        MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
            time_boot_ms: boot_ms,
            q1: q.w as f32,
            q2: q.i as f32,
            q3: q.j as f32,
            q4: q.k as f32,
            rollspeed: s.rates.x as f32,
            pitchspeed: s.rates.y as f32,
            yawspeed: s.rates.z as f32,
            repr_offset_q: [0.0; 4],
        })
    }

    fn global_position(&self, now: &Estimate) -> MavMessage {
        MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: now.boot_ms,
            lat: now.geo.lat_e7,
            lon: now.geo.lon_e7,
            alt: now.geo.alt_mm,
            relative_alt: ((self.home.z - now.pos.z) * 1e3) as i32,
            vx: (now.vel.x * 100.0) as i16,
            vy: (now.vel.y * 100.0) as i16,
            vz: (now.vel.z * 100.0) as i16,
            hdg: now.yaw_cd,
        })
    }

    fn sys_status(&self) -> MavMessage {
        let (volts, amps, remaining) = self.battery();
        let sensors = sensors();
        MavMessage::SYS_STATUS(SYS_STATUS_DATA {
            onboard_control_sensors_present: sensors,
            onboard_control_sensors_enabled: sensors,
            onboard_control_sensors_health: sensors,
            load: 200,
            voltage_battery: (volts * 1e3) as u16,
            current_battery: (amps * 100.0) as i16,
            battery_remaining: remaining,
            ..Default::default()
        })
    }

    fn battery_status(&self) -> MavMessage {
        let (volts, amps, remaining) = self.battery();
        let mut voltages = [u16::MAX; 10];
        for v in voltages.iter_mut().take(4) {
            *v = (volts / 4.0 * 1e3) as u16;
        }
        MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
            current_consumed: self.battery_used_mah as i32,
            energy_consumed: -1,
            temperature: i16::MAX,
            voltages,
            current_battery: (amps * 100.0) as i16,
            id: 0,
            battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
            mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
            battery_remaining: remaining,
            time_remaining: 0,
            charge_state: MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK,
            ..Default::default()
        })
    }

    /// The telemetry due now for every client: (to, message, from the fault's second vehicle).
    pub(super) fn telemetry(&mut self, t: f64) -> Vec<(SocketAddr, MavMessage, bool)> {
        let f = &self.setup.faults;
        let stalled = within(f.telemetry_stall_s, t);
        let second = within(f.second_vehicle_s, t);
        let min_interval = f.telemetry_rate_hz.map_or(0.0, |hz| 1.0 / hz);
        let state_message = |id: u32| {
            matches!(
                id,
                clients::LOCAL_POSITION_NED
                    | clients::ATTITUDE
                    | clients::GLOBAL_POSITION_INT
                    | clients::ATTITUDE_QUATERNION
            )
        };
        let floor = |id: u32| if state_message(id) { min_interval } else { 0.0 };
        let mut out = Vec::new();
        // Built once a tick, whoever asks: one estimate, one noise draw.
        let mut built: Vec<(u32, MavMessage)> = Vec::new();
        for i in 0..self.clients.list.len() {
            let due = self.clients.list[i]
                .streams
                .due(t, floor, |id| stalled && state_message(id));
            let to = self.clients.list[i].addr;
            for id in due {
                let msg = match built.iter().find(|(b, _)| *b == id) {
                    Some((_, m)) => m.clone(),
                    None => {
                        let Some(m) = self.message(id, t) else {
                            continue;
                        };
                        built.push((id, m.clone()));
                        m
                    }
                };
                if second && let Some(other) = second_vehicle(&msg, self.setup.autopilot) {
                    out.push((to, msg.clone(), false));
                    out.push((to, other, true));
                    continue;
                }
                out.push((to, msg, false));
            }
        }
        out
    }
}

/// The second vehicle's version of one of the autopilot's frames (fault `second_vehicle_s`).
fn second_vehicle(msg: &MavMessage, a: Autopilot) -> Option<MavMessage> {
    match msg {
        MavMessage::HEARTBEAT(h) => Some(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: FlightMode::Hold.custom_mode(a),
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            ..*h
        })),
        MavMessage::LOCAL_POSITION_NED(p) => {
            Some(MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                y: p.y + 10.0,
                vx: 0.0,
                vy: 0.0,
                vz: 0.0,
                ..*p
            }))
        }
        MavMessage::ATTITUDE(at) => Some(MavMessage::ATTITUDE(ATTITUDE_DATA {
            yaw: at.yaw + 1.0,
            ..*at
        })),
        _ => None,
    }
}

pub(super) fn text(severity: MavSeverity, s: &str) -> MavMessage {
    rendezvous_core::mavlink::statustext(severity, s)
}

pub(super) fn protocol_version() -> MavMessage {
    MavMessage::PROTOCOL_VERSION(PROTOCOL_VERSION_DATA {
        version: 200,
        min_version: 100,
        max_version: 200,
        ..Default::default()
    })
}

/// SYS_STATUS's sensors: all present, enabled and healthy, pre-arm checks passing.
fn sensors() -> MavSysStatusSensor {
    MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_GYRO
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_MAG
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_YAW_POSITION
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        | MavSysStatusSensor::MAV_SYS_STATUS_AHRS
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_BATTERY
        | MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK
}

/// The messages of one of ArduPilot's REQUEST_DATA_STREAM groups (of those simulated).
pub(super) fn stream_group(s: MavDataStream) -> &'static [u32] {
    match s {
        MavDataStream::MAV_DATA_STREAM_ALL => &[
            clients::SYS_STATUS,
            clients::GPS_RAW_INT,
            clients::GLOBAL_POSITION_INT,
            clients::LOCAL_POSITION_NED,
            clients::ATTITUDE,
            clients::VFR_HUD,
            clients::SYSTEM_TIME,
            clients::BATTERY_STATUS,
            clients::EXTENDED_SYS_STATE,
        ],
        MavDataStream::MAV_DATA_STREAM_EXTENDED_STATUS => &[
            clients::SYS_STATUS,
            clients::GPS_RAW_INT,
            clients::EXTENDED_SYS_STATE,
        ],
        MavDataStream::MAV_DATA_STREAM_POSITION => {
            &[clients::GLOBAL_POSITION_INT, clients::LOCAL_POSITION_NED]
        }
        MavDataStream::MAV_DATA_STREAM_EXTRA1 => &[clients::ATTITUDE],
        MavDataStream::MAV_DATA_STREAM_EXTRA2 => &[clients::VFR_HUD],
        MavDataStream::MAV_DATA_STREAM_EXTRA3 => &[clients::SYSTEM_TIME, clients::BATTERY_STATUS],
        _ => &[],
    }
}

/// GPS_GLOBAL_ORIGIN for `origin`.
pub(crate) fn origin_message(origin: &GeoOrigin, t: f64) -> MavMessage {
    MavMessage::GPS_GLOBAL_ORIGIN(mavlink::dialects::ardupilotmega::GPS_GLOBAL_ORIGIN_DATA {
        latitude: origin.lat_e7,
        longitude: origin.lon_e7,
        altitude: origin.alt_mm,
        time_usec: (t * 1e6) as u64,
    })
}

/// The autopilot's estimate at one instant, as its position messages report it.
struct Estimate {
    /// Milliseconds since boot.
    boot_ms: u32,
    /// Position and velocity (NED) [m, m/s].
    pos: Vector3<f64>,
    vel: Vector3<f64>,
    geo: GeoOrigin,
    /// Heading [cdeg].
    yaw_cd: u16,
}

/// GPS_RAW_INT of the estimate, `since_boot_s` after boot.
fn gps_raw(since_boot_s: f64, now: &Estimate) -> MavMessage {
    let ground = now.vel.xy().norm();
    MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
        time_usec: (since_boot_s.max(0.0) * 1e6) as u64,
        lat: now.geo.lat_e7,
        lon: now.geo.lon_e7,
        alt: now.geo.alt_mm,
        eph: 80,
        epv: 120,
        vel: (ground * 100.0) as u16,
        cog: (now.vel.y.atan2(now.vel.x).to_degrees().rem_euclid(360.0) * 100.0) as u16,
        fix_type: GpsFixType::GPS_FIX_TYPE_3D_FIX,
        satellites_visible: 12,
        alt_ellipsoid: now.geo.alt_mm,
        h_acc: 300,
        v_acc: 500,
        ..Default::default()
    })
}
