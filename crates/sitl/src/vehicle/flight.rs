//! The simulated autopilot's own flying: its flight modes (numbered as ArduCopter 4.6 and PX4
//! number them, in a table of the SITL's own, apart from the daemon's `mavlink::Mode`), and the
//! position, take-off, return and landing control those modes do.
//!
//! The controllers are deliberately plain — a position loop (P, speed-limited) around a
//! velocity loop (P, tilt-limited), and the plant's own climb-rate loop — since nothing here is
//! under test but the companion's behaviour: they are there so that a ground station's
//! take-off, hold, return and land fly instead of being acknowledged and ignored.

use nalgebra::Vector3;

use super::plant::{DroneCommand, DroneState, ThrustCommand};
use rendezvous_core::mavlink::Autopilot;

/// A flight mode of the simulated autopilot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FlightMode {
    /// Attitude targets from outside: ArduCopter GUIDED_NOGPS (20), PX4 OFFBOARD.
    Attitude,
    /// ArduCopter GUIDED (4): a position target (take-off, reposition; hover where entered),
    /// or attitude targets while they come.
    Guided,
    /// Position hold where entered: ArduCopter LOITER (5), PX4 AUTO.LOITER (Hold).
    Hold,
    /// ArduCopter POSHOLD (16) and PX4 POSCTL: with the sticks centred, a position hold.
    PosHold,
    /// ArduCopter BRAKE (17): stop and hold.
    Brake,
    /// PX4 AUTO.TAKEOFF: climb to the take-off altitude, then Hold.
    Takeoff,
    /// Return to launch: climb to the return altitude, fly home, land.
    Rtl,
    /// Descend where entered and disarm on touchdown: ArduCopter LAND (9), PX4 AUTO.LAND.
    Land,
}

const PX4_MAIN_POSCTL: u32 = 3;
const PX4_MAIN_AUTO: u32 = 4;
const PX4_MAIN_OFFBOARD: u32 = 6;
const PX4_AUTO_TAKEOFF: u32 = 2;
const PX4_AUTO_LOITER: u32 = 3;
const PX4_AUTO_RTL: u32 = 5;
const PX4_AUTO_LAND: u32 = 6;

/// Why a mode cannot be entered.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModeRefusal {
    /// No such mode on the real autopilot either.
    Unknown,
    /// A mode the real autopilot has but this simulation does not fly (STABILIZE, ACRO,
    /// AUTO missions, …).
    NotSimulated,
}

impl FlightMode {
    /// The HEARTBEAT custom_mode.
    pub fn custom_mode(self, a: Autopilot) -> u32 {
        let px4 = |main: u32, sub: u32| (main << 16) | (sub << 24);
        match (a, self) {
            (Autopilot::Ardupilot, Self::Attitude) => 20,
            (Autopilot::Ardupilot, Self::Guided) => 4,
            (Autopilot::Ardupilot, Self::Hold) => 5,
            (Autopilot::Ardupilot, Self::PosHold) => 16,
            (Autopilot::Ardupilot, Self::Brake) => 17,
            // ArduCopter has no take-off mode: NAV_TAKEOFF flies in GUIDED.
            (Autopilot::Ardupilot, Self::Takeoff) => 4,
            (Autopilot::Ardupilot, Self::Rtl) => 6,
            (Autopilot::Ardupilot, Self::Land) => 9,
            (Autopilot::Px4, Self::Attitude) => px4(PX4_MAIN_OFFBOARD, 0),
            (Autopilot::Px4, Self::Guided | Self::Hold | Self::Brake) => {
                px4(PX4_MAIN_AUTO, PX4_AUTO_LOITER)
            }
            (Autopilot::Px4, Self::PosHold) => px4(PX4_MAIN_POSCTL, 0),
            (Autopilot::Px4, Self::Takeoff) => px4(PX4_MAIN_AUTO, PX4_AUTO_TAKEOFF),
            (Autopilot::Px4, Self::Rtl) => px4(PX4_MAIN_AUTO, PX4_AUTO_RTL),
            (Autopilot::Px4, Self::Land) => px4(PX4_MAIN_AUTO, PX4_AUTO_LAND),
        }
    }

    /// The mode MAV_CMD_DO_SET_MODE asks for: ArduPilot's custom mode in param2; PX4's main
    /// mode in param2 and its auto sub-mode in param3.
    pub fn requested(a: Autopilot, param2: f32, param3: f32) -> Result<Self, ModeRefusal> {
        match a {
            Autopilot::Ardupilot => match param2 as u32 {
                20 => Ok(Self::Attitude),
                4 => Ok(Self::Guided),
                5 => Ok(Self::Hold),
                16 => Ok(Self::PosHold),
                17 => Ok(Self::Brake),
                6 => Ok(Self::Rtl),
                9 => Ok(Self::Land),
                // ArduCopter 4.6's other modes.
                0..=3 | 7 | 11 | 13..=15 | 18 | 19 | 21..=28 => Err(ModeRefusal::NotSimulated),
                _ => Err(ModeRefusal::Unknown),
            },
            Autopilot::Px4 => match (param2 as u32, param3 as u32) {
                (PX4_MAIN_OFFBOARD, _) => Ok(Self::Attitude),
                (PX4_MAIN_POSCTL, _) => Ok(Self::PosHold),
                (PX4_MAIN_AUTO, PX4_AUTO_LOITER) => Ok(Self::Hold),
                (PX4_MAIN_AUTO, PX4_AUTO_TAKEOFF) => Ok(Self::Takeoff),
                (PX4_MAIN_AUTO, PX4_AUTO_RTL) => Ok(Self::Rtl),
                (PX4_MAIN_AUTO, PX4_AUTO_LAND) => Ok(Self::Land),
                // MANUAL, ALTCTL, ACRO, STABILIZED; AUTO's READY, MISSION, RTGS, FOLLOW,
                // PRECLAND, VTOL take-off, ORBIT.
                (1 | 2 | 5 | 7 | 8 | 10, _) => Err(ModeRefusal::NotSimulated),
                (PX4_MAIN_AUTO, 1 | 4 | 7..=11) => Err(ModeRefusal::NotSimulated),
                _ => Err(ModeRefusal::Unknown),
            },
        }
    }

    /// The name a ground station shows.
    pub fn name(self, a: Autopilot) -> &'static str {
        match (a, self) {
            (Autopilot::Ardupilot, Self::Attitude) => "GUIDED_NOGPS",
            (Autopilot::Ardupilot, Self::Guided | Self::Takeoff) => "GUIDED",
            (Autopilot::Ardupilot, Self::Hold) => "LOITER",
            (Autopilot::Ardupilot, Self::PosHold) => "POSHOLD",
            (Autopilot::Ardupilot, Self::Brake) => "BRAKE",
            (Autopilot::Ardupilot, Self::Rtl) => "RTL",
            (Autopilot::Ardupilot, Self::Land) => "LAND",
            (Autopilot::Px4, Self::Attitude) => "OFFBOARD",
            (Autopilot::Px4, Self::Guided | Self::Hold | Self::Brake) => "HOLD",
            (Autopilot::Px4, Self::PosHold) => "POSCTL",
            (Autopilot::Px4, Self::Takeoff) => "TAKEOFF",
            (Autopilot::Px4, Self::Rtl) => "RTL",
            (Autopilot::Px4, Self::Land) => "LAND",
        }
    }

    /// Whether the vehicle holds itself where it is in this mode, as ArduCopter's LOITER
    /// (with a pilot's centred sticks) and BRAKE and PX4's Hold do (PX4 shows its Hold for
    /// the simulation's Guided and Brake too).
    pub fn holds(self, a: Autopilot) -> bool {
        matches!(
            (a, self),
            (_, Self::Hold | Self::Brake) | (Autopilot::Px4, Self::Guided)
        )
    }

    /// Whether attitude targets are flown in this mode.
    pub fn takes_attitude(self, a: Autopilot) -> bool {
        matches!(
            (a, self),
            (_, Self::Attitude) | (Autopilot::Ardupilot, Self::Guided)
        )
    }
}

/// Speeds and heights the modes fly with, from the autopilot's parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    pub speed_xy_mps: f64,
    pub speed_up_mps: f64,
    pub speed_dn_mps: f64,
    pub land_mps: f64,
    pub takeoff_mps: f64,
    /// Return altitude above home [m].
    pub rtl_alt_m: f64,
}

/// Where the position-controlled modes are going.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RtlPhase {
    Climb,
    Return,
    Descend,
}

/// The mode's state: what it holds or flies to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Guidance {
    pub mode: FlightMode,
    /// The position target, NED [m].
    pub target: Vector3<f64>,
    pub yaw: f64,
    pub rtl: RtlPhase,
    /// ArduCopter GUIDED: flying attitude targets (angle sub-mode) rather than a position.
    pub guided_angle: bool,
    /// Whether the position target is held; `false` only for the scenario's start, where
    /// the hover only brakes (level, climb rate 0, no pull back against the wind): the drift
    /// before the daemon takes over that every landing figure was measured with.
    pub hold_position: bool,
}

impl Guidance {
    /// Entering `mode` now, from `s`.
    pub fn enter(mode: FlightMode, s: &DroneState) -> Self {
        Self {
            mode,
            target: s.pos,
            yaw: s.angles.z,
            rtl: RtlPhase::Climb,
            guided_angle: false,
            hold_position: true,
        }
    }

    /// The scenario's start in `mode`: a brake, not a position hold (see `hold_position`).
    pub fn start(mode: FlightMode, s: &DroneState) -> Self {
        Self {
            hold_position: false,
            ..Self::enter(mode, s)
        }
    }

    /// The command of the position-controlled modes this step; `home` is NED [m]. Returns
    /// the command and, for PX4's take-off once at altitude, the mode to go on in.
    pub fn command(
        &mut self,
        s: &DroneState,
        home: Vector3<f64>,
        l: &Limits,
        g: f64,
    ) -> (DroneCommand, Option<FlightMode>) {
        let mut next = None;
        let (climb_up, climb_dn) = (l.speed_up_mps, l.speed_dn_mps);
        let cmd = match self.mode {
            FlightMode::Land => descend(s, self.target, self.yaw, l, g),
            FlightMode::Takeoff => {
                let reached = s.pos.z <= self.target.z + 0.1;
                if reached {
                    next = Some(FlightMode::Hold);
                }
                position(
                    s,
                    self.target,
                    self.yaw,
                    l.speed_xy_mps,
                    l.takeoff_mps,
                    climb_dn,
                    g,
                )
            }
            FlightMode::Rtl => {
                let return_z = (home.z - l.rtl_alt_m).min(s.pos.z.min(self.target.z));
                if self.rtl == RtlPhase::Climb {
                    self.target = Vector3::new(s.pos.x, s.pos.y, return_z);
                    if s.pos.z <= return_z + 0.2 {
                        self.rtl = RtlPhase::Return;
                        self.target = Vector3::new(home.x, home.y, return_z);
                    }
                } else if self.rtl == RtlPhase::Return
                    && (s.pos.xy() - home.xy()).norm() < 0.5
                    && s.vel.xy().norm() < 0.3
                {
                    self.rtl = RtlPhase::Descend;
                }
                if self.rtl == RtlPhase::Descend {
                    descend(s, self.target, self.yaw, l, g)
                } else {
                    position(
                        s,
                        self.target,
                        self.yaw,
                        l.speed_xy_mps,
                        climb_up,
                        climb_dn,
                        g,
                    )
                }
            }
            // A brake: no speed wanted anywhere, climb rate 0.
            _ if !self.hold_position => hold_xy(s, s.pos, self.yaw, l.speed_xy_mps, g),
            _ => position(
                s,
                self.target,
                self.yaw,
                l.speed_xy_mps,
                climb_up,
                climb_dn,
                g,
            ),
        };
        (cmd, next)
    }

    /// Whether this mode is descending to land (for the landed state and the disarm).
    pub fn landing(&self) -> bool {
        self.mode == FlightMode::Land
            || (self.mode == FlightMode::Rtl && self.rtl == RtlPhase::Descend)
    }
}

/// Position gain [1/s] and velocity gain [1/s]: a damping ratio of 0.71.
const KP_POS: f64 = 0.5;
const KV: f64 = 1.0;
const KP_Z: f64 = 1.0;
/// The tilt the position-controlled modes use at most [rad].
const MAX_TILT: f64 = 0.3;

fn position(
    s: &DroneState,
    target: Vector3<f64>,
    yaw: f64,
    speed_xy: f64,
    up: f64,
    dn: f64,
    g: f64,
) -> DroneCommand {
    let mut c = hold_xy(s, target, yaw, speed_xy, g);
    let climb = (KP_Z * (s.pos.z - target.z)).clamp(-dn, up);
    c.thrust = ThrustCommand::ClimbRate(climb);
    c
}

/// Holding `target` horizontally, descending at the landing speed.
fn descend(s: &DroneState, target: Vector3<f64>, yaw: f64, l: &Limits, g: f64) -> DroneCommand {
    DroneCommand {
        thrust: ThrustCommand::ClimbRate(-l.land_mps),
        ..hold_xy(s, target, yaw, l.speed_xy_mps, g)
    }
}

/// Level flight toward `target` horizontally, holding `yaw`; climb rate 0.
fn hold_xy(s: &DroneState, target: Vector3<f64>, yaw: f64, speed_xy: f64, g: f64) -> DroneCommand {
    let mut v_des = KP_POS * (target.xy() - s.pos.xy());
    let n = v_des.norm();
    if n > speed_xy {
        v_des *= speed_xy / n;
    }
    let a = KV * (v_des - s.vel.xy());
    let (sy, cy) = yaw.sin_cos();
    let fwd = cy * a.x + sy * a.y;
    let right = -sy * a.x + cy * a.y;
    DroneCommand {
        roll: (right / g).atan().clamp(-MAX_TILT, MAX_TILT),
        pitch: (-fwd / g).atan().clamp(-MAX_TILT, MAX_TILT),
        yaw,
        thrust: ThrustCommand::ClimbRate(0.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::plant::{DroneParams, Surface};

    fn limits() -> Limits {
        Limits {
            speed_xy_mps: 5.0,
            speed_up_mps: 2.5,
            speed_dn_mps: 1.5,
            land_mps: 0.5,
            takeoff_mps: 1.5,
            rtl_alt_m: 15.0,
        }
    }

    fn fly(g: &mut Guidance, s: &mut DroneState, home: Vector3<f64>, seconds: f64) {
        let p = DroneParams::new(&rendezvous_core::config::Config::default());
        let ground = Surface {
            deck_ned: Vector3::new(1e6, 0.0, 0.0),
            deck_vel: Vector3::zeros(),
            radius_m: 0.0,
        };
        for _ in 0..(seconds * 1e3) as usize {
            let (c, next) = g.command(s, home, &limits(), p.g);
            if let Some(m) = next {
                *g = Guidance::enter(m, s);
            }
            s.step(&p, &c, Vector3::zeros(), &ground, 1e-3);
        }
    }

    #[test]
    fn every_mode_number_reads_back_as_itself() {
        for a in [Autopilot::Ardupilot, Autopilot::Px4] {
            for m in [
                FlightMode::Attitude,
                FlightMode::Hold,
                FlightMode::PosHold,
                FlightMode::Rtl,
                FlightMode::Land,
            ] {
                let c = m.custom_mode(a);
                let (p2, p3) = match a {
                    Autopilot::Ardupilot => (c as f32, 0.0),
                    Autopilot::Px4 => (((c >> 16) & 0xff) as f32, ((c >> 24) & 0xff) as f32),
                };
                assert_eq!(FlightMode::requested(a, p2, p3), Ok(m), "{a:?} {m:?}");
            }
        }
        assert_eq!(
            FlightMode::requested(Autopilot::Ardupilot, 99.0, 0.0),
            Err(ModeRefusal::Unknown)
        );
        assert_eq!(
            FlightMode::requested(Autopilot::Px4, 13.0, 0.0),
            Err(ModeRefusal::Unknown)
        );
        assert_eq!(
            FlightMode::requested(Autopilot::Ardupilot, 0.0, 0.0),
            Err(ModeRefusal::NotSimulated)
        );
    }

    #[test]
    fn a_takeoff_climbs_to_its_target_then_holds() {
        let mut s = DroneState::at_rest(Vector3::zeros(), 0.0);
        s.on_surface = true;
        let mut g = Guidance::enter(FlightMode::Takeoff, &s);
        g.target.z = -5.0;
        fly(&mut g, &mut s, Vector3::zeros(), 12.0);
        assert_eq!(g.mode, FlightMode::Hold);
        assert!((s.pos.z + 5.0).abs() < 0.3, "{:?}", s.pos);
        assert!(s.pos.xy().norm() < 0.2, "{:?}", s.pos);
    }

    #[test]
    fn a_return_climbs_flies_home_and_lands() {
        let mut s = DroneState::at_rest(Vector3::new(20.0, -10.0, -5.0), 0.0);
        let mut g = Guidance::enter(FlightMode::Rtl, &s);
        fly(&mut g, &mut s, Vector3::zeros(), 60.0);
        assert!(s.on_surface, "{:?}", s.pos);
        assert!(s.pos.xy().norm() < 0.5, "{:?}", s.pos);
    }

    #[test]
    fn a_hold_pulls_back_to_where_it_was_entered() {
        let mut s = DroneState::at_rest(Vector3::new(0.0, 0.0, -10.0), 0.0);
        let mut g = Guidance::enter(FlightMode::Hold, &s);
        s.vel = Vector3::new(3.0, 0.0, 0.0);
        fly(&mut g, &mut s, Vector3::zeros(), 20.0);
        assert!(
            (s.pos - Vector3::new(0.0, 0.0, -10.0)).norm() < 0.2,
            "{:?}",
            s.pos
        );
    }
}
