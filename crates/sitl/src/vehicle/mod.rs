//! The built-in SITL's vehicles: simulated autopilots that speak MAVLink like the real ones.
//!
//! [`plant`] is the physics (pure), [`flight`] the modes the simulated autopilot flies,
//! [`autopilot`] its MAVLink endpoint, [`clients`] the MAVLink peers it serves, [`rover`] a
//! simulated ArduRover, [`hull`] the hull the boat daemon drives without an autopilot, and
//! [`tcp`] a TCP endpoint in front of them that can hang up.

pub mod autopilot;
pub mod clients;
pub mod flight;
pub mod hull;
pub mod plant;
pub mod rover;
pub mod serial;
pub mod signing;
pub mod tcp;
