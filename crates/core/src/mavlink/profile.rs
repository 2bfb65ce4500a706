//! What the daemons know about each autopilot they fly, in one place: one [`VehicleProfile`]
//! per (autopilot, vehicle) with its mode table (number, name and what the daemon means by
//! it), the parameters the daemon reads, the loss-of-setpoint timeout it checks, and the
//! MAVLink identity (MAV_AUTOPILOT, the MAV_TYPE class) its vehicle lock accepts.
//!
//! The mode tables follow the firmware: ArduCopter's and ArduRover's `Mode::Number`
//! (ArduPilot 4.6) and PX4's `px4_custom_mode.h` (main mode in bits 16..24 of the
//! HEARTBEAT's custom_mode, the AUTO sub-mode in bits 24..32). The built-in SITL numbers its
//! modes in a table of its own (`rendezvous_sitl`), so that a wrong number here shows up as
//! a refused or misread mode there rather than agreeing with itself.

use mavlink::dialects::ardupilotmega::{
    HEARTBEAT_DATA, MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavType,
};
use serde::Serialize;

use super::messages::command;
pub use crate::config::Autopilot;

/// What the daemon means by a flight mode; everything it does not use is `Other`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// The mode that takes the daemon's setpoints: ArduCopter GUIDED_NOGPS, PX4 OFFBOARD,
    /// ArduRover GUIDED.
    External,
    /// The autopilot's own landing: ArduCopter LAND, PX4 AUTO.LAND.
    Land,
    /// Holding position and height by itself, without a pilot: ArduCopter BRAKE, PX4
    /// AUTO.LOITER (Hold), ArduRover HOLD.
    Hold,
    /// Any other mode (the pilot's choice), by its custom_mode.
    Other(u32),
}

/// The kinds of vehicle a daemon locks onto, by MAV_TYPE.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VehicleClass {
    /// The drone daemon's: multicopters and helicopters.
    Multicopter,
    /// The boat daemon's: ArduRover's boat and rover frames.
    SurfaceVehicle,
}

impl VehicleClass {
    /// Whether a HEARTBEAT's MAV_TYPE is of this class.
    pub fn accepts(self, t: MavType) -> bool {
        match self {
            Self::Multicopter => matches!(
                t,
                MavType::MAV_TYPE_QUADROTOR
                    | MavType::MAV_TYPE_HEXAROTOR
                    | MavType::MAV_TYPE_OCTOROTOR
                    | MavType::MAV_TYPE_TRICOPTER
                    | MavType::MAV_TYPE_COAXIAL
                    | MavType::MAV_TYPE_HELICOPTER
                    | MavType::MAV_TYPE_DECAROTOR
                    | MavType::MAV_TYPE_DODECAROTOR
            ),
            Self::SurfaceVehicle => matches!(
                t,
                MavType::MAV_TYPE_SURFACE_BOAT | MavType::MAV_TYPE_GROUND_ROVER
            ),
        }
    }
}

/// One mode of a firmware: its HEARTBEAT custom_mode, the name its ground stations show,
/// and what the daemon means by it (`None`: a mode the daemon never asks for).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ModeRow {
    pub custom_mode: u32,
    pub name: &'static str,
    pub means: Option<Mode>,
}

/// Everything the daemons know about one autopilot on one kind of vehicle.
#[derive(Debug, PartialEq, Eq)]
pub struct VehicleProfile {
    pub autopilot: Autopilot,
    pub class: VehicleClass,
    /// Every mode of the firmware: the daemon's three marked, the others named.
    pub modes: &'static [ModeRow],
    /// The parameters the daemon reads before it takes control (PARAM_REQUEST_READ): the
    /// thrust mapping and the failsafes depend on them.
    pub params: &'static [&'static str],
    /// The parameter after which the autopilot gives up on a silent setpoint stream.
    pub setpoint_timeout_param: Option<&'static str>,
}

const fn row(custom_mode: u32, name: &'static str) -> ModeRow {
    ModeRow {
        custom_mode,
        name,
        means: None,
    }
}

const fn used(custom_mode: u32, name: &'static str, means: Mode) -> ModeRow {
    ModeRow {
        custom_mode,
        name,
        means: Some(means),
    }
}

/// PX4's custom_mode of a main mode and AUTO sub-mode.
const fn px4(main: u32, sub: u32) -> u32 {
    (main << 16) | (sub << 24)
}

const PX4_MAIN_AUTO: u32 = 4;

/// ArduCopter 4.6 (`ArduCopter/mode.h`, `Mode::Number`).
pub static ARDUCOPTER: VehicleProfile = VehicleProfile {
    autopilot: Autopilot::Ardupilot,
    class: VehicleClass::Multicopter,
    modes: &[
        row(0, "STABILIZE"),
        row(1, "ACRO"),
        row(2, "ALT_HOLD"),
        row(3, "AUTO"),
        row(4, "GUIDED"),
        // The daemon's hold is BRAKE, not LOITER: LOITER flies the pilot's throttle stick,
        // and with the stick low or no RC (an unattended hand-over) it descends — the real
        // ArduCopter SITL hit the ground at 2.32 m/s handed over to LOITER with its throttle
        // at rest. BRAKE stops and holds position and height and takes no pilot input; the
        // pilot leaves it by switching mode (docs/deploy.md).
        row(5, "LOITER"),
        row(6, "RTL"),
        row(7, "CIRCLE"),
        used(9, "LAND", Mode::Land),
        row(11, "DRIFT"),
        row(13, "SPORT"),
        row(14, "FLIP"),
        row(15, "AUTOTUNE"),
        row(16, "POSHOLD"),
        used(17, "BRAKE", Mode::Hold),
        row(18, "THROW"),
        row(19, "AVOID_ADSB"),
        used(20, "GUIDED_NOGPS", Mode::External),
        row(21, "SMART_RTL"),
        row(22, "FLOWHOLD"),
        row(23, "FOLLOW"),
        row(24, "ZIGZAG"),
        row(25, "SYSTEMID"),
        row(26, "AUTOROTATE"),
        row(27, "AUTO_RTL"),
        row(28, "TURTLE"),
    ],
    params: &[
        "WPNAV_SPEED_UP",
        "WPNAV_SPEED_DN",
        "WPNAV_ACCEL_Z",
        "PSC_JERK_Z",
        "GUID_OPTIONS",
        "GUID_TIMEOUT",
    ],
    setpoint_timeout_param: Some("GUID_TIMEOUT"),
};

/// PX4 on a multicopter (`src/modules/commander/px4_custom_mode.h`); names as the daemon's
/// logs and QGroundControl's mode list spell them.
pub static PX4_MULTICOPTER: VehicleProfile = VehicleProfile {
    autopilot: Autopilot::Px4,
    class: VehicleClass::Multicopter,
    modes: &[
        row(px4(1, 0), "MANUAL"),
        row(px4(2, 0), "ALTCTL"),
        row(px4(3, 0), "POSCTL"),
        row(px4(PX4_MAIN_AUTO, 1), "READY"),
        row(px4(PX4_MAIN_AUTO, 2), "TAKEOFF"),
        used(px4(PX4_MAIN_AUTO, 3), "HOLD", Mode::Hold),
        row(px4(PX4_MAIN_AUTO, 4), "MISSION"),
        row(px4(PX4_MAIN_AUTO, 5), "RTL"),
        used(px4(PX4_MAIN_AUTO, 6), "LAND", Mode::Land),
        row(px4(PX4_MAIN_AUTO, 8), "FOLLOW_TARGET"),
        row(px4(PX4_MAIN_AUTO, 9), "PRECLAND"),
        row(px4(PX4_MAIN_AUTO, 10), "VTOL_TAKEOFF"),
        row(px4(5, 0), "ACRO"),
        used(px4(6, 0), "OFFBOARD", Mode::External),
        row(px4(7, 0), "STABILIZED"),
        row(px4(8, 0), "RATTITUDE"),
        row(px4(9, 0), "SIMPLE"),
        row(px4(10, 0), "TERMINATION"),
    ],
    params: &["MPC_THR_HOVER", "COM_OF_LOSS_T", "COM_OBL_RC_ACT"],
    setpoint_timeout_param: Some("COM_OF_LOSS_T"),
};

/// ArduRover 4.6 as the boat (`Rover/mode.h`, `Mode::Number`): GUIDED takes the boat daemon's
/// velocity targets, HOLD is where it leaves the boat.
pub static ARDUROVER: VehicleProfile = VehicleProfile {
    autopilot: Autopilot::Ardupilot,
    class: VehicleClass::SurfaceVehicle,
    modes: &[
        row(0, "MANUAL"),
        row(1, "ACRO"),
        row(3, "STEERING"),
        used(4, "HOLD", Mode::Hold),
        row(5, "LOITER"),
        row(6, "FOLLOW"),
        row(7, "SIMPLE"),
        row(8, "DOCK"),
        row(9, "CIRCLE"),
        row(10, "AUTO"),
        row(11, "RTL"),
        row(12, "SMART_RTL"),
        used(15, "GUIDED", Mode::External),
        row(16, "INITIALISING"),
    ],
    params: &[],
    setpoint_timeout_param: None,
};

impl Autopilot {
    /// The profile of this autopilot's multicopter (what the drone daemon flies).
    pub fn copter(self) -> &'static VehicleProfile {
        match self {
            Self::Ardupilot => &ARDUCOPTER,
            Self::Px4 => &PX4_MULTICOPTER,
        }
    }
}

/// The custom_mode of one of the daemon's modes on `autopilot`'s multicopter: every copter
/// profile has all three (the tests check it), so the fallback never applies.
pub fn copter_mode(autopilot: Autopilot, mode: Mode) -> u32 {
    autopilot.copter().custom_mode(mode).unwrap_or(u32::MAX)
}

impl VehicleProfile {
    /// The HEARTBEAT custom_mode of `mode`; `None` for a meaning the firmware has no mode
    /// for here (a rover does not land).
    pub fn custom_mode(&self, mode: Mode) -> Option<u32> {
        match mode {
            Mode::Other(m) => Some(m),
            m => self
                .modes
                .iter()
                .find(|r| r.means == Some(m))
                .map(|r| r.custom_mode),
        }
    }

    /// The row of a HEARTBEAT custom_mode. PX4 carries an AUTO sub-mode only in AUTO: any
    /// other main mode is read whatever its sub-mode bits say.
    fn row(&self, custom_mode: u32) -> Option<&'static ModeRow> {
        let key = match self.autopilot {
            Autopilot::Px4 if (custom_mode >> 16) & 0xff != PX4_MAIN_AUTO => {
                custom_mode & 0x00ff_0000
            }
            Autopilot::Px4 => custom_mode & 0xffff_0000,
            Autopilot::Ardupilot => custom_mode,
        };
        self.modes.iter().find(|r| r.custom_mode == key)
    }

    /// What the daemon makes of a HEARTBEAT custom_mode.
    pub fn mode(&self, custom_mode: u32) -> Mode {
        self.row(custom_mode)
            .and_then(|r| r.means)
            .unwrap_or(Mode::Other(custom_mode))
    }

    /// The firmware's name of a custom_mode (`OTHER` for a number it does not have).
    pub fn mode_name(&self, custom_mode: u32) -> &'static str {
        self.row(custom_mode).map_or("OTHER", |r| r.name)
    }

    /// The firmware's name of what the daemon means by `mode`.
    pub fn name_of(&self, mode: Mode) -> &'static str {
        self.custom_mode(mode)
            .map_or("OTHER", |custom| self.mode_name(custom))
    }

    /// MAV_CMD_DO_SET_MODE asking `target_system` for `mode` (ArduPilot: the custom mode in
    /// param2; PX4: the main mode in param2, the AUTO sub-mode in param3); `None` when the
    /// firmware has no such mode.
    pub fn mode_request(&self, mode: Mode, target_system: u8) -> Option<MavMessage> {
        let custom = self.custom_mode(mode)?;
        let (p2, p3) = match self.autopilot {
            Autopilot::Ardupilot => (custom as f32, 0.0),
            Autopilot::Px4 => (
                ((custom >> 16) & 0xff) as f32,
                ((custom >> 24) & 0xff) as f32,
            ),
        };
        Some(command(
            target_system,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [
                MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
                p2,
                p3,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
        ))
    }

    /// The HEARTBEAT `autopilot` field of this firmware.
    pub fn mav_autopilot(&self) -> MavAutopilot {
        match self.autopilot {
            Autopilot::Ardupilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            Autopilot::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
        }
    }

    /// Why a vehicle's HEARTBEAT is not one this profile can fly, if it is not.
    pub fn refusal(&self, h: &HEARTBEAT_DATA) -> Option<Refusal> {
        if h.autopilot != self.mav_autopilot() {
            Some(Refusal::OtherAutopilot(h.autopilot))
        } else if !self.class.accepts(h.mavtype) {
            Some(Refusal::WrongVehicle(h.mavtype))
        } else {
            None
        }
    }
}

/// Why a HEARTBEAT was not locked onto.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Refusal {
    /// Not the daemon's kind of vehicle.
    WrongVehicle(MavType),
    /// Another autopilot than the profile's.
    OtherAutopilot(MavAutopilot),
}

#[cfg(test)]
mod tests {
    use super::*;

    const PROFILES: [&VehicleProfile; 3] = [&ARDUCOPTER, &PX4_MULTICOPTER, &ARDUROVER];

    #[test]
    fn every_table_is_unique_in_numbers_names_and_meanings() {
        for p in PROFILES {
            for (i, a) in p.modes.iter().enumerate() {
                for b in &p.modes[i + 1..] {
                    assert_ne!(a.custom_mode, b.custom_mode, "{:?} {}", p.autopilot, a.name);
                    assert_ne!(a.name, b.name, "{:?}", p.autopilot);
                    assert!(a.means.is_none() || a.means != b.means, "{}", a.name);
                }
            }
        }
    }

    #[test]
    fn the_daemons_modes_round_trip_with_their_firmware_names() {
        for (p, names) in [
            (&ARDUCOPTER, ["GUIDED_NOGPS", "LAND", "BRAKE"]),
            (&PX4_MULTICOPTER, ["OFFBOARD", "LAND", "HOLD"]),
        ] {
            for (m, name) in [Mode::External, Mode::Land, Mode::Hold]
                .into_iter()
                .zip(names)
            {
                let custom = p.custom_mode(m).unwrap();
                assert_eq!(p.mode(custom), m);
                assert_eq!(p.mode_name(custom), name);
                assert_eq!(p.name_of(m), name);
            }
        }
        assert_eq!(ARDUROVER.name_of(Mode::Hold), "HOLD");
        assert_eq!(ARDUROVER.custom_mode(Mode::External), Some(15));
        assert_eq!(ARDUROVER.custom_mode(Mode::Land), None);
        assert_eq!(ARDUCOPTER.mode(3), Mode::Other(3));
        assert_eq!(ARDUCOPTER.mode_name(3), "AUTO");
        assert_eq!(ARDUCOPTER.mode_name(99), "OTHER");
    }

    #[test]
    fn px4_modes_decode_as_its_ground_stations_do() {
        // The numbers the real PX4 SITL's HEARTBEAT carried (docs/autopilots.md).
        assert_eq!(PX4_MULTICOPTER.mode_name(50_593_792), "HOLD");
        assert_eq!(PX4_MULTICOPTER.mode(6 << 16), Mode::External);
        // A sub-mode means something only in AUTO.
        assert_eq!(PX4_MULTICOPTER.mode((6 << 16) | (3 << 24)), Mode::External);
        assert_eq!(PX4_MULTICOPTER.mode_name(px4(3, 0)), "POSCTL");
        assert_eq!(PX4_MULTICOPTER.mode_name(px4(4, 7)), "OTHER");
    }

    #[test]
    fn a_mode_request_carries_each_firmwares_numbers() {
        let MavMessage::COMMAND_LONG(c) = ARDUCOPTER.mode_request(Mode::Hold, 7).unwrap() else {
            panic!("not a command");
        };
        assert_eq!(
            (c.command, c.target_system, c.param2, c.param3),
            (MavCmd::MAV_CMD_DO_SET_MODE, 7, 17.0, 0.0)
        );
        let MavMessage::COMMAND_LONG(c) = PX4_MULTICOPTER.mode_request(Mode::Land, 1).unwrap()
        else {
            panic!("not a command");
        };
        assert_eq!((c.param1, c.param2, c.param3), (1.0, 4.0, 6.0));
        assert!(ARDUROVER.mode_request(Mode::Land, 1).is_none());
    }
}
