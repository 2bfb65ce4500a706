//! The simulated autopilot's flying: the physics stepped at 1 ms under its modes' commands or
//! the companion's setpoints (with the profile's loss-of-setpoint failsafe), arming, mode
//! changes, take-off and reposition, the wind, and the battery.

use mavlink::dialects::ardupilotmega::{MavFrame, MavMessage, MavResult, MavSeverity};
use nalgebra::Vector3;
use rand_chacha::ChaCha8Rng;
use tracing::{info, warn};

use super::protocol::refused;
use super::telemetry::text;
use super::{AutopilotSetup, BATTERY_MAH, Command, Dest, Sim};
use crate::vehicle::flight::{FlightMode, Guidance, Limits};
use crate::vehicle::plant::{DroneCommand, Surface, ThrustCommand};
use rendezvous_core::mavlink::Autopilot;

impl Sim {
    /// Flies the physics up to `t` (1 ms steps from `sim_t`); STATUSTEXTs of what happened.
    pub(super) fn fly(&mut self, t: f64, sim_t: &mut f64, deck: &Surface) -> Vec<MavMessage> {
        let mut texts = Vec::new();
        let a = self.setup.autopilot;
        let timeout = self.setpoint_timeout_s();
        let fresh = self.last_setpoint.filter(|(ts, _)| t - ts <= timeout);
        // Loss of setpoints while in the external mode: the profile's failsafe.
        if self.guidance.mode == FlightMode::Attitude
            && fresh.is_none()
            && self.last_setpoint.is_some()
            && a == Autopilot::Px4
        {
            warn!("SITL(PX4): offboard setpoints lost for {timeout} s, switching to Hold");
            self.guidance = Guidance::enter(FlightMode::Hold, &self.state);
            texts.push(text(
                MavSeverity::MAV_SEVERITY_WARNING,
                "Failsafe: offboard lost, Hold",
            ));
        }
        let limits = self.limits();
        while *sim_t + 1e-3 <= t {
            let mut cmd = self.command(fresh.is_some(), &limits);
            // ArduCopter's position controller between the climb demand and the vehicle,
            // when the scenario asks for it.
            if let (true, ThrustCommand::ClimbRate(w)) = (self.setup.arducopter_climb, cmd.thrust) {
                cmd.thrust = ThrustCommand::ClimbRate(self.climb_shaper.step(w, 1e-3));
            }
            let w = wind(&self.setup, &mut self.gust, &mut self.rng);
            self.state.step(&self.setup.params, &cmd, w, deck, 1e-3);
            *sim_t += 1e-3;
            self.battery_used_mah += self.current_a() * 1e3 / 3600.0 * 1e-3;
        }
        if self.state.on_surface {
            let since = *self.on_surface_since.get_or_insert(t);
            let delay = match a {
                Autopilot::Ardupilot => 1.0,
                Autopilot::Px4 => self.param("COM_DISARM_LAND", 2.0),
            };
            if self.armed && self.guidance.landing() && t - since > delay {
                info!("SITL: landed, disarming");
                self.armed = false;
                texts.push(text(MavSeverity::MAV_SEVERITY_INFO, "Landed, disarmed"));
            }
        } else {
            self.on_surface_since = None;
        }
        texts
    }

    /// The autopilot's own flying for its mode, this 1 ms step.
    pub(super) fn command(&mut self, fresh: bool, limits: &Limits) -> DroneCommand {
        let s = self.state;
        if !self.armed {
            return DroneCommand {
                roll: 0.0,
                pitch: 0.0,
                yaw: s.angles.z,
                thrust: ThrustCommand::Normalised {
                    thrust: 0.0,
                    hover: 0.5,
                },
            };
        }
        let a = self.setup.autopilot;
        let external = self.guidance.mode.takes_attitude(a)
            && (self.guidance.mode == FlightMode::Attitude || self.guidance.guided_angle);
        if external {
            return match (fresh, self.last_setpoint, self.held.as_mut()) {
                (true, Some((_, sp)), Some(held)) => {
                    for (i, r) in sp.rates.iter().enumerate() {
                        // Rates move an axis the attitude does not give (the yaw, when the
                        // yaw rate is given beside an attitude).
                        let given = sp.attitude.is_some() && i < 2;
                        if let (Some(r), false) = (r, given) {
                            held.angles[i] += r * 1e-3;
                        }
                    }
                    DroneCommand {
                        roll: held.angles.x,
                        pitch: held.angles.y,
                        yaw: held.angles.z,
                        thrust: held.thrust,
                    }
                }
                // ArduPilot after GUID_TIMEOUT (PX4 has left for Hold): level, hold altitude.
                _ => DroneCommand {
                    roll: 0.0,
                    pitch: 0.0,
                    yaw: s.angles.z,
                    thrust: ThrustCommand::ClimbRate(0.0),
                },
            };
        }
        let (cmd, next) = self
            .guidance
            .command(&s, self.home, limits, self.setup.params.g);
        if let Some(m) = next {
            self.guidance = Guidance::enter(m, &s);
        }
        cmd
    }

    /// Arms or disarms; `Err` with the profile's result when refused.
    pub(super) fn arm(
        &mut self,
        arm: bool,
        force: bool,
    ) -> Result<Vec<(Dest, MavMessage)>, MavResult> {
        let a = self.setup.autopilot;
        if arm == self.armed {
            return Ok(Vec::new());
        }
        if arm {
            if matches!(self.guidance.mode, FlightMode::Land | FlightMode::Rtl) && !force {
                return Err(refused(a));
            }
            self.armed = true;
            self.home = self.state.pos;
            info!("SITL: armed");
            return Ok(vec![
                (Dest::All, text(MavSeverity::MAV_SEVERITY_INFO, "Armed")),
                (Dest::All, self.home_position()),
            ]);
        }
        if !self.state.on_surface && !force {
            return Err(refused(a));
        }
        self.armed = false;
        info!("SITL: disarmed");
        Ok(vec![(
            Dest::All,
            text(MavSeverity::MAV_SEVERITY_INFO, "Disarmed"),
        )])
    }

    /// Enters `mode`, or says why not.
    pub(super) fn set_mode(&mut self, mode: FlightMode, t: f64) -> Result<(), MavResult> {
        let a = self.setup.autopilot;
        let streaming = self.last_setpoint.is_some_and(|(ts, _)| t - ts < 0.5);
        // PX4 refuses OFFBOARD without a setpoint stream.
        if mode == FlightMode::Attitude && a == Autopilot::Px4 && !streaming {
            return Err(MavResult::MAV_RESULT_DENIED);
        }
        if mode == self.guidance.mode {
            return Ok(());
        }
        info!(mode = mode.name(a), "SITL: mode change");
        self.guidance = Guidance::enter(mode, &self.state);
        if mode == FlightMode::Takeoff {
            self.guidance.target.z = self.state.pos.z - self.param("MIS_TAKEOFF_ALT", 2.5);
        }
        Ok(())
    }

    /// MAV_CMD_NAV_TAKEOFF to `alt` [m] (ArduCopter: above home; PX4: AMSL, or NaN for
    /// MIS_TAKEOFF_ALT above home).
    pub(super) fn takeoff(&mut self, alt: f32, out: &mut Vec<(Dest, MavMessage)>) -> MavResult {
        let a = self.setup.autopilot;
        match a {
            Autopilot::Ardupilot => {
                if !self.armed || self.guidance.mode != FlightMode::Guided || !self.state.on_surface
                {
                    return MavResult::MAV_RESULT_FAILED;
                }
                let alt = f64::from(alt);
                if !(alt.is_finite() && alt > 0.0) {
                    return MavResult::MAV_RESULT_FAILED;
                }
                self.guidance.guided_angle = false;
                self.guidance.target =
                    Vector3::new(self.state.pos.x, self.state.pos.y, self.home.z - alt);
            }
            Autopilot::Px4 => {
                // PX4 takes the command disarmed too: it waits in TAKEOFF for the arming.
                let above_home = if alt.is_finite() {
                    f64::from(alt) - (self.origin_alt_m() - self.home.z)
                } else {
                    self.param("MIS_TAKEOFF_ALT", 2.5)
                };
                self.guidance = Guidance::enter(FlightMode::Takeoff, &self.state);
                self.guidance.target.z = self.home.z - above_home.max(1.0);
            }
        }
        out.push((
            Dest::All,
            text(
                MavSeverity::MAV_SEVERITY_INFO,
                &format!("Takeoff to {:.1} m", self.home.z - self.guidance.target.z),
            ),
        ));
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// MAV_CMD_DO_REPOSITION: fly to a place and hold there (PX4: in Hold; ArduCopter: in
    /// GUIDED, switching to it if param2's bit 0 says so).
    pub(super) fn reposition(&mut self, c: &Command, t: f64) -> MavResult {
        let a = self.setup.autopilot;
        if !self.armed || self.state.on_surface {
            return refused(a);
        }
        let mode = match a {
            Autopilot::Ardupilot if self.guidance.mode == FlightMode::Guided => FlightMode::Guided,
            Autopilot::Ardupilot if (c.p[1] as u32) & 1 != 0 => FlightMode::Guided,
            Autopilot::Ardupilot => return MavResult::MAV_RESULT_FAILED,
            Autopilot::Px4 => FlightMode::Hold,
        };
        if let Err(r) = self.set_mode(mode, t) {
            return r;
        }
        let mut target = self.state.pos;
        if let Some((lat, lon)) = c.lat_lon_e7() {
            let p = self.local_of(lat, lon, 0.0);
            target.x = p.x;
            target.y = p.y;
        }
        if c.p[6].is_finite() {
            let relative = matches!(
                c.frame,
                Some(
                    MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
                        | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
                )
            );
            target.z = if relative {
                self.home.z - f64::from(c.p[6])
            } else {
                self.origin_alt_m() - f64::from(c.p[6])
            };
        }
        self.guidance.guided_angle = false;
        self.guidance.target = target;
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// The battery current [A]: idle disarmed, motors at idle on the ground, hover aloft.
    pub(super) fn current_a(&self) -> f64 {
        match (self.armed, self.state.on_surface) {
            (false, _) => 0.5,
            (true, true) => 3.0,
            (true, false) => 18.0,
        }
    }

    /// Voltage [V], current [A] and charge left [%].
    pub(super) fn battery(&self) -> (f64, f64, i8) {
        let left = (1.0 - self.battery_used_mah / BATTERY_MAH).clamp(0.0, 1.0);
        let amps = self.current_a();
        (
            14.0 + 2.8 * left - 0.01 * amps,
            amps,
            (left * 100.0).round() as i8,
        )
    }
}

fn wind(setup: &AutopilotSetup, gust: &mut Vector3<f64>, rng: &mut ChaCha8Rng) -> Vector3<f64> {
    if setup.gust_std_mps > 0.0 {
        // First-order Gauss–Markov gusts, 2 s correlation, at the 1 ms physics step.
        let (tau, dt): (f64, f64) = (2.0, 1e-3);
        let k = (2.0 * dt / tau).sqrt() * setup.gust_std_mps;
        for i in 0..2 {
            gust[i] += -gust[i] * dt / tau + k * crate::local::gaussian(rng);
        }
    }
    setup.wind_ned + *gust
}
