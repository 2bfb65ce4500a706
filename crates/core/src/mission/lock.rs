//! One vehicle, locked: each daemon takes MAVLink input from one autopilot only.
//!
//! On a shared link (a MAVLink router, a radio with a ground station and a second vehicle on
//! it) any system can send HEARTBEAT, LOCAL_POSITION_NED or ATTITUDE. Taking them from
//! whoever spoke last would let a boat's autopilot rewrite the drone's mode, its armed state
//! and its position, and retarget the daemon's commands at the boat. So the daemon locks onto
//! the first HEARTBEAT from an autopilot component ([`AUTOPILOT_COMPONENT`]) whose autopilot
//! and vehicle type are its profile's ([`VehicleProfile::refusal`]: a multicopter flown by
//! ArduPilot for `--autopilot ardupilot`, by PX4 for `px4`), and from then on takes frames
//! from that system's autopilot component only. Everything else is dropped and counted by
//! reason. The boat daemon locks the same way onto an ArduPilot boat or rover
//! ([`crate::mavlink::ARDUROVER`]), so that it can never command the drone on a shared link.

use mavlink::dialects::ardupilotmega::{MavAutopilot, MavMessage};
use serde::Serialize;

use crate::mavlink::{AUTOPILOT_COMPONENT, VehicleProfile};
pub use crate::mavlink::{Refusal, VehicleClass};

/// Frames dropped, by reason (`--json`: `drone.vehicle_lock`).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct LockStats {
    /// The system id locked onto (`null`: no acceptable HEARTBEAT yet).
    pub system_id: Option<u8>,
    /// Frames from other systems or components once locked, or before any lock.
    pub foreign_frames: u64,
    /// HEARTBEATs from an autopilot component that could not be locked onto: not the
    /// daemon's kind of vehicle (a multicopter, a boat), or another autopilot than the
    /// profile's.
    pub refused_heartbeats: u64,
}

/// What to do with a frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Verdict {
    /// From the locked vehicle: take it in.
    Take,
    /// This HEARTBEAT locked the vehicle (take it in too).
    Locked(u8),
    /// Not from the locked vehicle (or nothing locked yet): drop it.
    Foreign,
    /// A HEARTBEAT from an autopilot the profile cannot fly: drop it.
    Refused(Refusal),
}

/// The lock itself: a pure filter, fed every frame with its header.
#[derive(Clone, Debug)]
pub struct VehicleLock {
    profile: &'static VehicleProfile,
    stats: LockStats,
}

impl VehicleLock {
    /// A lock onto a vehicle of `profile` (its autopilot, its class of MAV_TYPE).
    pub fn new(profile: &'static VehicleProfile) -> Self {
        Self {
            profile,
            stats: LockStats::default(),
        }
    }

    /// The verdict on a frame from `system_id`/`component_id`.
    pub fn check(&mut self, system_id: u32, component_id: u8, msg: &MavMessage) -> Verdict {
        let from_autopilot = component_id == AUTOPILOT_COMPONENT;
        match self.stats.system_id {
            Some(locked) => {
                if from_autopilot && system_id == u32::from(locked) {
                    Verdict::Take
                } else {
                    self.stats.foreign_frames += 1;
                    Verdict::Foreign
                }
            }
            None => {
                let (MavMessage::HEARTBEAT(h), true, Ok(id)) =
                    (msg, from_autopilot, u8::try_from(system_id))
                else {
                    self.stats.foreign_frames += 1;
                    return Verdict::Foreign;
                };
                // Ground stations and companions (MAV_AUTOPILOT_INVALID) are no vehicle.
                if h.autopilot == MavAutopilot::MAV_AUTOPILOT_INVALID {
                    self.stats.foreign_frames += 1;
                    return Verdict::Foreign;
                }
                match self.profile.refusal(h) {
                    Some(r) => {
                        self.stats.refused_heartbeats += 1;
                        Verdict::Refused(r)
                    }
                    None => {
                        self.stats.system_id = Some(id);
                        Verdict::Locked(id)
                    }
                }
            }
        }
    }

    pub fn system_id(&self) -> Option<u8> {
        self.stats.system_id
    }

    pub fn stats(&self) -> &LockStats {
        &self.stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mavlink::{ARDUCOPTER, ARDUROVER, PX4_MULTICOPTER};
    use mavlink::dialects::ardupilotmega::MavType;
    use mavlink::dialects::ardupilotmega::{
        ATTITUDE_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA, MavModeFlag, MavState,
    };

    fn heartbeat(mavtype: MavType, autopilot: MavAutopilot) -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 20,
            mavtype,
            autopilot,
            base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn position() -> MavMessage {
        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA::default())
    }

    const COPTER: MavType = MavType::MAV_TYPE_QUADROTOR;
    const APM: MavAutopilot = MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA;

    /// Every (system, component) × message before and after the lock: only the locked
    /// system's autopilot component gets through once locked, and nothing but an acceptable
    /// HEARTBEAT before.
    #[test]
    fn only_the_locked_autopilot_gets_through() {
        let mut lock = VehicleLock::new(&ARDUCOPTER);
        // Before any lock: positions from anyone, a GCS heartbeat, a companion's, a rover's.
        assert_eq!(lock.check(1, 1, &position()), Verdict::Foreign);
        let gcs = heartbeat(MavType::MAV_TYPE_GCS, MavAutopilot::MAV_AUTOPILOT_INVALID);
        assert_eq!(lock.check(255, 190, &gcs), Verdict::Foreign);
        assert_eq!(lock.check(255, 1, &gcs), Verdict::Foreign);
        let rover = heartbeat(MavType::MAV_TYPE_GROUND_ROVER, APM);
        assert_eq!(
            lock.check(2, 1, &rover),
            Verdict::Refused(Refusal::WrongVehicle(MavType::MAV_TYPE_GROUND_ROVER))
        );
        // A copter's heartbeat from a component other than the autopilot does not lock.
        assert_eq!(
            lock.check(1, 191, &heartbeat(COPTER, APM)),
            Verdict::Foreign
        );
        assert_eq!(lock.system_id(), None);
        assert_eq!(
            lock.check(1, 1, &heartbeat(COPTER, APM)),
            Verdict::Locked(1)
        );
        let messages = [
            heartbeat(COPTER, APM),
            position(),
            MavMessage::ATTITUDE(ATTITUDE_DATA::default()),
        ];
        for (sys, comp) in [(1u32, 1u8), (1, 191), (1, 0), (2, 1), (255, 1), (300, 1)] {
            for m in &messages {
                let want = if (sys, comp) == (1, 1) {
                    Verdict::Take
                } else {
                    Verdict::Foreign
                };
                assert_eq!(lock.check(sys, comp, m), want, "{sys}/{comp} {m:?}");
            }
        }
        // Another copter on the link does not take the lock over.
        assert_eq!(lock.check(3, 1, &heartbeat(COPTER, APM)), Verdict::Foreign);
        assert_eq!(lock.system_id(), Some(1));
        let s = lock.stats();
        assert_eq!(s.refused_heartbeats, 1);
        assert_eq!(s.foreign_frames, 4 + 15 + 1);
    }

    /// ArduPilot's SIM_SHIP, on an instance-0 copter, reaches the copter's links as system
    /// 17, component 34, a SURFACE_BOAT with MAV_AUTOPILOT_INVALID, at 5 Hz with positions:
    /// before the copter's heartbeat and after, none of it is the copter's.
    #[test]
    fn ardupilots_ship_is_never_taken_for_the_copter() {
        let mut lock = VehicleLock::new(&ARDUCOPTER);
        let ship = heartbeat(
            MavType::MAV_TYPE_SURFACE_BOAT,
            MavAutopilot::MAV_AUTOPILOT_INVALID,
        );
        let ship_position = MavMessage::GLOBAL_POSITION_INT(Default::default());
        assert_eq!(lock.check(17, 34, &ship), Verdict::Foreign);
        assert_eq!(lock.check(17, 34, &ship_position), Verdict::Foreign);
        assert_eq!(
            lock.check(1, 1, &heartbeat(COPTER, APM)),
            Verdict::Locked(1)
        );
        assert_eq!(lock.check(17, 34, &ship), Verdict::Foreign);
        assert_eq!(lock.check(17, 34, &ship_position), Verdict::Foreign);
        assert_eq!(lock.check(1, 1, &position()), Verdict::Take);
        assert_eq!(lock.stats().refused_heartbeats, 0);
    }

    #[test]
    fn the_profiles_autopilot_only() {
        let mut px4 = VehicleLock::new(&PX4_MULTICOPTER);
        assert_eq!(
            px4.check(1, 1, &heartbeat(COPTER, APM)),
            Verdict::Refused(Refusal::OtherAutopilot(APM))
        );
        assert_eq!(
            px4.check(1, 1, &heartbeat(COPTER, MavAutopilot::MAV_AUTOPILOT_PX4)),
            Verdict::Locked(1)
        );
        let mut apm = VehicleLock::new(&ARDUCOPTER);
        assert!(matches!(
            apm.check(1, 1, &heartbeat(COPTER, MavAutopilot::MAV_AUTOPILOT_PX4)),
            Verdict::Refused(Refusal::OtherAutopilot(_))
        ));
        let copters = VehicleClass::Multicopter;
        for t in [MavType::MAV_TYPE_HEXAROTOR, MavType::MAV_TYPE_OCTOROTOR] {
            assert!(copters.accepts(t));
        }
        assert!(!copters.accepts(MavType::MAV_TYPE_FIXED_WING));
        assert!(!copters.accepts(MavType::MAV_TYPE_SURFACE_BOAT));
        // The boat daemon's lock never takes the drone.
        let mut boat = VehicleLock::new(&ARDUROVER);
        assert_eq!(
            boat.check(1, 1, &heartbeat(COPTER, APM)),
            Verdict::Refused(Refusal::WrongVehicle(COPTER))
        );
        assert_eq!(
            boat.check(2, 1, &heartbeat(MavType::MAV_TYPE_SURFACE_BOAT, APM)),
            Verdict::Locked(2)
        );
    }
}
