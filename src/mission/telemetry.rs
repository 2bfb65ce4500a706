//! One vehicle, locked: each daemon takes MAVLink input from one autopilot only.
//!
//! On a shared link (a MAVLink router, a radio with a ground station and a second vehicle on
//! it) any system can send HEARTBEAT, LOCAL_POSITION_NED or ATTITUDE. Taking them from
//! whoever spoke last would let a boat's autopilot rewrite the drone's mode, its armed state
//! and its position, and retarget the daemon's commands at the boat. So the daemon locks onto
//! the first HEARTBEAT from an autopilot component ([`AUTOPILOT_COMPONENT`]) whose vehicle type
//! is a multicopter and whose autopilot is the profile's (ArduPilot for `--autopilot
//! ardupilot`, PX4 for `px4`), and from then on takes frames from that system's autopilot
//! component only. Everything else is dropped and counted by reason. The boat daemon locks
//! the same way onto an ArduPilot boat or rover ([`VehicleClass::SurfaceVehicle`]), so that it
//! can never command the drone on a shared link.

use mavlink::dialects::ardupilotmega::{MavAutopilot, MavMessage, MavType};
use serde::Serialize;

use crate::mav::Autopilot;

/// The component id of a vehicle's autopilot (MAV_COMP_ID_AUTOPILOT1).
pub const AUTOPILOT_COMPONENT: u8 = 1;

/// Vehicle types the drone daemon can fly (MAV_TYPE): multicopters.
pub fn is_multicopter(t: MavType) -> bool {
    matches!(
        t,
        MavType::MAV_TYPE_QUADROTOR
            | MavType::MAV_TYPE_HEXAROTOR
            | MavType::MAV_TYPE_OCTOROTOR
            | MavType::MAV_TYPE_TRICOPTER
            | MavType::MAV_TYPE_COAXIAL
            | MavType::MAV_TYPE_HELICOPTER
            | MavType::MAV_TYPE_DECAROTOR
            | MavType::MAV_TYPE_DODECAROTOR
    )
}

/// Vehicle types the boat daemon can drive (MAV_TYPE): ArduRover's boat and rover frames.
pub fn is_surface_vehicle(t: MavType) -> bool {
    matches!(
        t,
        MavType::MAV_TYPE_SURFACE_BOAT | MavType::MAV_TYPE_GROUND_ROVER
    )
}

/// What kind of vehicle a daemon locks onto.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VehicleClass {
    /// The drone daemon: [`is_multicopter`].
    Multicopter,
    /// The boat daemon: [`is_surface_vehicle`].
    SurfaceVehicle,
}

impl VehicleClass {
    pub fn accepts(self, t: MavType) -> bool {
        match self {
            Self::Multicopter => is_multicopter(t),
            Self::SurfaceVehicle => is_surface_vehicle(t),
        }
    }
}

/// The HEARTBEAT `autopilot` field of a profile.
pub fn mav_autopilot(a: Autopilot) -> MavAutopilot {
    match a {
        Autopilot::Ardupilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        Autopilot::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
    }
}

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

/// Why a HEARTBEAT was not locked onto (logged once by the driver).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Refusal {
    /// Not the daemon's kind of vehicle.
    WrongVehicle(MavType),
    OtherAutopilot(MavAutopilot),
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
    autopilot: Autopilot,
    class: VehicleClass,
    stats: LockStats,
}

impl VehicleLock {
    /// The drone daemon's lock: a multicopter flown by `autopilot`.
    pub fn new(autopilot: Autopilot) -> Self {
        Self::for_class(autopilot, VehicleClass::Multicopter)
    }

    pub fn for_class(autopilot: Autopilot, class: VehicleClass) -> Self {
        Self {
            autopilot,
            class,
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
                let refusal = if h.autopilot != mav_autopilot(self.autopilot) {
                    Some(Refusal::OtherAutopilot(h.autopilot))
                } else if !self.class.accepts(h.mavtype) {
                    Some(Refusal::WrongVehicle(h.mavtype))
                } else {
                    None
                };
                match refusal {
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

/// Telemetry stale (or unusable) this long while the daemon commands: exit, handing the
/// vehicle to the autopilot's position hold [s].
pub const TELEMETRY_LOST_HANDOVER_S: f64 = 3.0;

/// What to do at a control step, given whether its telemetry is usable.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TelemetryAction {
    /// Usable: fly on.
    Fly,
    /// Not usable, nothing is commanded yet (waiting for telemetry, or streaming before the
    /// autopilot is in the external mode): send nothing.
    Wait,
    /// Not usable while commanding: a level hold setpoint that brakes and climbs slowly (the
    /// autopilot would otherwise fly on with the last setpoint, which may be a descent).
    Hold,
    /// Not usable for [`TELEMETRY_LOST_HANDOVER_S`] while commanding: exit
    /// (`telemetry_lost`), the exit hand-over asks for the autopilot's position hold.
    HandOver,
}

/// The stale-telemetry timer.
#[derive(Clone, Debug, Default)]
pub struct TelemetryWatch {
    bad_since: Option<f64>,
}

impl TelemetryWatch {
    /// At a control step at `now_s` in `phase`, the vehicle in `mode`, `armed`: what to do,
    /// `usable` telemetry or not. Streaming counts as commanding once the autopilot is in the
    /// external mode and armed (the pilot switched while telemetry was stale): otherwise the
    /// daemon would stream hold setpoints until the mission timeout.
    pub fn on_step(
        &mut self,
        now_s: f64,
        phase: crate::mission::phase::Phase,
        usable: bool,
        mode: Option<crate::mav::Mode>,
        armed: bool,
    ) -> TelemetryAction {
        use crate::mission::phase::Phase;
        if usable {
            self.bad_since = None;
            return TelemetryAction::Fly;
        }
        let holding = phase == Phase::Streaming || phase.commanding();
        if !holding {
            return TelemetryAction::Wait;
        }
        let since = *self.bad_since.get_or_insert(now_s);
        let commanded =
            phase != Phase::Streaming || (mode == Some(crate::mav::Mode::External) && armed);
        if commanded && now_s - since >= TELEMETRY_LOST_HANDOVER_S {
            TelemetryAction::HandOver
        } else {
            TelemetryAction::Hold
        }
    }

    /// How long telemetry has been unusable [s] (0 when usable).
    pub fn stale_for_s(&self, now_s: f64) -> f64 {
        self.bad_since.map_or(0.0, |t| now_s - t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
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
        let mut lock = VehicleLock::new(Autopilot::Ardupilot);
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

    /// Phase × mode × armed × how long telemetry has been unusable: hold while commanding,
    /// hand over after 3 s, never a hand-over before the daemon commands, and a usable
    /// sample resets the timer.
    #[test]
    fn stale_telemetry_holds_then_hands_over_only_while_commanding() {
        use crate::mav::Mode;
        use crate::mission::phase::Phase;
        for phase in Phase::ALL {
            for mode in [None, Some(Mode::External), Some(Mode::Hold)] {
                for armed in [false, true] {
                    for stale_s in [0.0, 1.0, 2.95, 3.0, 10.0] {
                        let mut w = TelemetryWatch::default();
                        assert_eq!(
                            w.on_step(0.0, phase, true, mode, armed),
                            TelemetryAction::Fly
                        );
                        let _ = w.on_step(1.0, phase, false, mode, armed);
                        let got = w.on_step(1.0 + stale_s, phase, false, mode, armed);
                        let holding = matches!(
                            phase,
                            Phase::Streaming | Phase::Takeoff | Phase::Active | Phase::Touchdown
                        );
                        let commanded =
                            phase != Phase::Streaming || (mode == Some(Mode::External) && armed);
                        let want = if !holding {
                            TelemetryAction::Wait
                        } else if commanded && stale_s >= 3.0 {
                            TelemetryAction::HandOver
                        } else {
                            TelemetryAction::Hold
                        };
                        assert_eq!(
                            got, want,
                            "{phase:?} {mode:?} armed {armed}, stale {stale_s} s"
                        );
                        // Telemetry back: fly, and the timer starts again.
                        assert_eq!(
                            w.on_step(20.0, phase, true, mode, armed),
                            TelemetryAction::Fly
                        );
                        assert_eq!(w.stale_for_s(20.0), 0.0);
                        if holding {
                            assert_eq!(
                                w.on_step(20.05, phase, false, mode, armed),
                                TelemetryAction::Hold
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn the_profiles_autopilot_only() {
        let mut px4 = VehicleLock::new(Autopilot::Px4);
        assert_eq!(
            px4.check(1, 1, &heartbeat(COPTER, APM)),
            Verdict::Refused(Refusal::OtherAutopilot(APM))
        );
        assert_eq!(
            px4.check(1, 1, &heartbeat(COPTER, MavAutopilot::MAV_AUTOPILOT_PX4)),
            Verdict::Locked(1)
        );
        let mut apm = VehicleLock::new(Autopilot::Ardupilot);
        assert!(matches!(
            apm.check(1, 1, &heartbeat(COPTER, MavAutopilot::MAV_AUTOPILOT_PX4)),
            Verdict::Refused(Refusal::OtherAutopilot(_))
        ));
        for t in [MavType::MAV_TYPE_HEXAROTOR, MavType::MAV_TYPE_OCTOROTOR] {
            assert!(is_multicopter(t));
        }
        assert!(!is_multicopter(MavType::MAV_TYPE_FIXED_WING));
        assert!(!is_multicopter(MavType::MAV_TYPE_SURFACE_BOAT));
    }
}
