//! The built-in SITL: simulated vehicles that speak MAVLink like an autopilot does.
//!
//! [`plant`] is the physics (pure). [`autopilot`] is the MAVLink endpoint around it.

pub mod ardupilot;
pub mod autopilot;
pub mod flight;
pub mod gcs;
pub mod plant;
pub mod px4;
pub mod rover;
pub mod tcp;
