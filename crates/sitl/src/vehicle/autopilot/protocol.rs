//! The simulated autopilot's side of the protocol: what it does with each message — setpoints,
//! parameters, stream requests, modes, commands — and what it answers, as the real ones
//! answer (`tests/data/command_results.json`).

use std::net::SocketAddr;

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::{
    AttitudeTargetTypemask, COMMAND_ACK_DATA, FILE_TRANSFER_PROTOCOL_DATA, MESSAGE_INTERVAL_DATA,
    MavCmd, MavMessage, MavResult, MavSeverity, PARAM_VALUE_DATA, SET_ATTITUDE_TARGET_DATA,
    TIMESYNC_DATA,
};
use tracing::info;

use super::params::thrust_of;
use super::telemetry::{protocol_version, stream_group, text};
use super::{Command, Dest, FORCE_DISARM, FTP_ERR_UNKNOWN_COMMAND, FTP_NAK, Held, Setpoint, Sim};
use crate::vehicle::clients;
use crate::vehicle::flight::{FlightMode, ModeRefusal};
use crate::vehicle::plant::ThrustCommand;
use rendezvous_core::mavlink::{Autopilot, euler_of};

impl Sim {
    pub(super) fn handle(
        &mut self,
        header: MavHeader,
        msg: MavMessage,
        from: SocketAddr,
        t: f64,
    ) -> Vec<(Dest, MavMessage)> {
        let ours = |target: u8| target == self.setup.system_id || target == 0;
        let a = self.setup.autopilot;
        match msg {
            MavMessage::STATUSTEXT(st) => {
                if self.stats.statustext.len() < 200 {
                    self.stats
                        .statustext
                        .push(rendezvous_core::mavlink::statustext_text(&st));
                }
                Vec::new()
            }
            // A time-sync request: answered with this autopilot's clock, the requester's
            // time mirrored (ArduPilot's and PX4's answer; the requester takes the round trip).
            MavMessage::TIMESYNC(sync) if sync.tc1 == 0 && ours(sync.target_system) => {
                vec![(
                    Dest::Sender,
                    MavMessage::TIMESYNC(TIMESYNC_DATA {
                        tc1: ((t * 1e9) as i64).max(1),
                        ts1: sync.ts1,
                        target_system: u8::try_from(header.system_id).unwrap_or(0),
                        target_component: header.component_id,
                    }),
                )]
            }
            MavMessage::SET_ATTITUDE_TARGET(sp) if ours(sp.target_system) => {
                self.take_setpoint(t, &sp);
                Vec::new()
            }
            MavMessage::PARAM_REQUEST_READ(r) if ours(r.target_system) => {
                let name = if r.param_index >= 0 {
                    self.params.name_at(r.param_index).map(str::to_string)
                } else {
                    Some(rendezvous_core::mavlink::param_name(&r.param_id.to_vec()))
                };
                name.and_then(|n| self.param_value(&n))
                    .map(|m| vec![(Dest::Sender, m)])
                    .unwrap_or_default()
            }
            MavMessage::PARAM_REQUEST_LIST(r) if ours(r.target_system) => {
                let names: Vec<String> = self.params.table.keys().cloned().collect();
                names
                    .iter()
                    .filter_map(|n| self.param_value(n))
                    .map(|m| (Dest::Sender, m))
                    .collect()
            }
            MavMessage::PARAM_SET(p) if ours(p.target_system) => {
                let name = rendezvous_core::mavlink::param_name(&p.param_id.to_vec());
                match self.params.set(&name, p.param_value, p.param_type) {
                    clients::ParamSet::Unknown => Vec::new(),
                    clients::ParamSet::Set => {
                        info!(%name, value = ?self.params.get(&name), "SITL: parameter set");
                        self.params_changed();
                        self.param_value(&name)
                            .map(|m| vec![(Dest::All, m)])
                            .unwrap_or_default()
                    }
                }
            }
            MavMessage::REQUEST_DATA_STREAM(r) if ours(r.target_system) => {
                // ArduPilot's stream groups; PX4 ignores the (deprecated) message.
                if a == Autopilot::Ardupilot
                    && let Some(c) = self.clients.get_mut(from)
                {
                    let interval_us = if r.start_stop == 0 || r.req_message_rate == 0 {
                        -1.0
                    } else {
                        1e6 / f32::from(r.req_message_rate)
                    };
                    for id in stream_group(r.req_stream_id) {
                        c.streams.set(*id, interval_us, t);
                    }
                }
                Vec::new()
            }
            MavMessage::FILE_TRANSFER_PROTOCOL(f) if ours(f.target_system) => {
                // No MAVFTP here: every request gets a NAK (UnknownCommand), so that a ground
                // station falls back to the parameter protocol at once instead of timing out.
                let req = &f.payload;
                let mut payload = [0u8; 251];
                let seq = u16::from_le_bytes([req[0], req[1]]).wrapping_add(1);
                payload[0..2].copy_from_slice(&seq.to_le_bytes());
                payload[2] = req[2]; // session
                payload[3] = FTP_NAK;
                payload[4] = 1; // size: the error code
                payload[5] = req[3]; // the request's opcode
                payload[12] = FTP_ERR_UNKNOWN_COMMAND;
                vec![(
                    Dest::Sender,
                    MavMessage::FILE_TRANSFER_PROTOCOL(FILE_TRANSFER_PROTOCOL_DATA {
                        target_network: 0,
                        target_system: u8::try_from(header.system_id).unwrap_or(0),
                        target_component: header.component_id,
                        payload,
                    }),
                )]
            }
            MavMessage::SET_MODE(m) if ours(m.target_system) => {
                let (p2, p3) = match a {
                    Autopilot::Ardupilot => (m.custom_mode as f32, 0.0),
                    Autopilot::Px4 => (
                        ((m.custom_mode >> 16) & 0xff) as f32,
                        ((m.custom_mode >> 24) & 0xff) as f32,
                    ),
                };
                let result = self.mode_command(p2, p3, t);
                vec![(
                    Dest::Sender,
                    ack(MavCmd::MAV_CMD_DO_SET_MODE, result, header),
                )]
            }
            MavMessage::COMMAND_LONG(c)
                if ours(c.target_system) && component_ours(c.target_component) =>
            {
                let cmd = Command {
                    command: c.command,
                    p: [
                        c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                    ],
                    xy_e7: None,
                    frame: None,
                };
                self.command_reply(cmd, header, from, t)
            }
            MavMessage::COMMAND_INT(c)
                if ours(c.target_system) && component_ours(c.target_component) =>
            {
                let cmd = Command {
                    command: c.command,
                    p: [
                        c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                    ],
                    xy_e7: Some((c.x, c.y)),
                    frame: Some(c.frame),
                };
                self.command_reply(cmd, header, from, t)
            }
            _ => Vec::new(),
        }
    }

    pub(super) fn take_setpoint(&mut self, t: f64, sp: &SET_ATTITUDE_TARGET_DATA) {
        if !self.stats.record_setpoint(t, sp) {
            return;
        }
        let mask = sp.type_mask;
        let attitude = (!mask
            .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE))
        .then(|| euler_of(sp.q));
        let rate_bits = [
            (
                AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE,
                sp.body_roll_rate,
            ),
            (
                AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
                sp.body_pitch_rate,
            ),
            (
                AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
                sp.body_yaw_rate,
            ),
        ];
        let rates = rate_bits.map(|(bit, r)| (!mask.contains(bit)).then_some(f64::from(r)));
        let raw_thrust = self
            .params
            .get("GUID_OPTIONS")
            .is_some_and(|v| (v as u32) & rendezvous_core::mavlink::GUID_OPTIONS_RAW_THRUST != 0);
        let thrust = (!mask
            .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE))
        .then(|| match self.setup.autopilot {
            // GUID_OPTIONS bit 3: the thrust field is thrust (hover at 0.5).
            Autopilot::Ardupilot if raw_thrust => ThrustCommand::Normalised {
                thrust: f64::from(sp.thrust),
                hover: 0.5,
            },
            Autopilot::Ardupilot => ThrustCommand::ClimbRate(self.thrust.climb_rate_of(sp.thrust)),
            Autopilot::Px4 => ThrustCommand::Normalised {
                thrust: f64::from(sp.thrust),
                hover: self.thrust.hover_thrust,
            },
        });
        let setpoint = Setpoint {
            attitude,
            rates,
            thrust,
        };
        let fresh = self
            .last_setpoint
            .is_some_and(|(ts, _)| t - ts <= self.setpoint_timeout_s());
        let mut held = match (self.held, fresh) {
            (Some(h), true) => h,
            _ => Held {
                angles: self.state.angles,
                thrust: ThrustCommand::ClimbRate(0.0),
            },
        };
        if let Some((r, p, y)) = attitude {
            held.angles.x = r;
            held.angles.y = p;
            if rates[2].is_none() {
                held.angles.z = y;
            }
        }
        if let Some(th) = thrust {
            held.thrust = th;
        }
        self.held = Some(held);
        self.last_setpoint = Some((t, setpoint));
        if self.guidance.mode == FlightMode::Guided {
            self.guidance.guided_angle = true;
        }
    }

    /// A DO_SET_MODE's answer.
    pub(super) fn mode_command(&mut self, p2: f32, p3: f32, t: f64) -> MavResult {
        let a = self.setup.autopilot;
        match FlightMode::requested(a, p2, p3) {
            Ok(mode) => match self.set_mode(mode, t) {
                Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
                Err(r) => r,
            },
            Err(ModeRefusal::NotSimulated) => MavResult::MAV_RESULT_UNSUPPORTED,
            // What the real ones answered (tests/data/command_results.json): ArduCopter
            // FAILED; PX4 accepts an unknown main mode and stays where it is — here refused,
            // as PX4 refuses a mode it cannot enter.
            Err(ModeRefusal::Unknown) => match a {
                Autopilot::Ardupilot => MavResult::MAV_RESULT_FAILED,
                Autopilot::Px4 => MavResult::MAV_RESULT_DENIED,
            },
        }
    }

    /// COMMAND_ACK (and whatever the command asks for) for a command to this autopilot.
    pub(super) fn command_reply(
        &mut self,
        c: Command,
        header: MavHeader,
        from: SocketAddr,
        t: f64,
    ) -> Vec<(Dest, MavMessage)> {
        let a = self.setup.autopilot;
        let name = match c.command {
            MavCmd::MAV_CMD_REQUEST_MESSAGE | MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                format!("{:?}({})", c.command, c.p[0] as u32)
            }
            other => format!("{other:?}"),
        };
        *self.stats.commands.entry(name).or_default() += 1;
        let mut out = Vec::new();
        let result = match c.command {
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = c.p[0] as u32;
                // PX4 keeps its HEARTBEAT at 1 Hz and refuses an interval for it
                // (MAV_RESULT_FAILED, the PX4 SITL in ../shared/px4/); ArduPilot takes one.
                let fixed = a == Autopilot::Px4 && id == clients::HEARTBEAT;
                let ok = !fixed
                    && self
                        .clients
                        .get_mut(from)
                        .is_some_and(|cl| cl.streams.set(id, c.p[1], t));
                match (ok, a) {
                    (true, _) => MavResult::MAV_RESULT_ACCEPTED,
                    (false, Autopilot::Ardupilot) => MavResult::MAV_RESULT_DENIED,
                    (false, Autopilot::Px4) => MavResult::MAV_RESULT_FAILED,
                }
            }
            MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL => {
                let id = c.p[0] as u32;
                let interval_us = self
                    .clients
                    .get_mut(from)
                    .map_or(0, |cl| cl.streams.interval_us(id));
                out.push((
                    Dest::Sender,
                    MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
                        interval_us,
                        message_id: id as u16,
                    }),
                ));
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => match self.message(c.p[0] as u32, t) {
                Some(m) => {
                    out.push((Dest::Sender, m));
                    MavResult::MAV_RESULT_ACCEPTED
                }
                None => match a {
                    Autopilot::Ardupilot => MavResult::MAV_RESULT_FAILED,
                    Autopilot::Px4 => MavResult::MAV_RESULT_DENIED,
                },
            },
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                out.push((Dest::Sender, self.autopilot_version()));
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_REQUEST_PROTOCOL_VERSION => {
                out.push((Dest::Sender, protocol_version()));
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_DO_SET_MODE => self.mode_command(c.p[1], c.p[2], t),
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                match self.arm(c.p[0] > 0.5, c.p[1] == FORCE_DISARM) {
                    Ok(msgs) => {
                        out.extend(msgs);
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    Err(r) => {
                        let what = if c.p[0] > 0.5 { "Arming" } else { "Disarming" };
                        out.push((
                            Dest::Sender,
                            text(
                                MavSeverity::MAV_SEVERITY_CRITICAL,
                                &format!("{what} refused"),
                            ),
                        ));
                        r
                    }
                }
            }
            MavCmd::MAV_CMD_NAV_TAKEOFF => self.takeoff(c.p[6], &mut out),
            MavCmd::MAV_CMD_NAV_LAND => match self.set_mode(FlightMode::Land, t) {
                Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
                Err(r) => r,
            },
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => {
                if !self.armed || self.state.on_surface {
                    refused(a)
                } else {
                    match self.set_mode(FlightMode::Rtl, t) {
                        Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
                        Err(r) => r,
                    }
                }
            }
            MavCmd::MAV_CMD_DO_REPOSITION => self.reposition(&c, t),
            MavCmd::MAV_CMD_DO_SET_HOME => {
                if c.p[0] >= 0.5 {
                    self.home = self.state.pos;
                } else if let Some((lat, lon)) = c.lat_lon_e7() {
                    let alt = if c.p[6].is_finite() {
                        f64::from(c.p[6])
                    } else {
                        self.origin_alt_m() - self.home.z
                    };
                    self.home = self.local_of(lat, lon, alt);
                } else {
                    return vec![(
                        Dest::Sender,
                        ack(c.command, MavResult::MAV_RESULT_DENIED, header),
                    )];
                }
                out.push((Dest::All, self.home_position()));
                MavResult::MAV_RESULT_ACCEPTED
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        };
        // The ACK first, then what was asked for (as ArduPilot orders them).
        let mut replies = vec![(Dest::Sender, ack(c.command, result, header))];
        replies.extend(out);
        replies
    }

    /// Parameters changed: what depends on them.
    pub(super) fn params_changed(&mut self) {
        self.setup.autopilot_params = self.params.values();
        self.thrust = thrust_of(self.setup.autopilot, &self.setup.autopilot_params);
        self.climb_shaper.set_limits(
            self.param("WPNAV_ACCEL_Z", 100.0) / 100.0,
            self.param(
                "PSC_JERK_Z",
                crate::vehicle::plant::ArducopterClimb::JERK_MAX_MPS3,
            ),
        );
    }

    pub(super) fn param_value(&self, name: &str) -> Option<MavMessage> {
        let p = self.params.table.get(name)?;
        Some(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: self.params.encode(p),
            param_count: self.params.table.len() as u16,
            param_index: self.params.index_of(name)?,
            param_id: name.into(),
            param_type: p.kind,
        }))
    }
}

/// What both profiles answer to an arm, disarm or command refused for the vehicle's state
/// (tests/data/command_results.json: ArduCopter FAILED, PX4 TEMPORARILY_REJECTED).
pub(super) fn refused(a: Autopilot) -> MavResult {
    match a {
        Autopilot::Ardupilot => MavResult::MAV_RESULT_FAILED,
        Autopilot::Px4 => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
    }
}

/// Commands for component 0 (all) or 1 (the autopilot) are ours.
pub(super) fn component_ours(c: u8) -> bool {
    c == 0 || c == 1
}

/// COMMAND_ACK addressed to the sender of `header`.
pub(super) fn ack(command: MavCmd, result: MavResult, header: MavHeader) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command,
        result,
        target_system: u8::try_from(header.system_id).unwrap_or(0),
        target_component: header.component_id,
        ..Default::default()
    })
}
