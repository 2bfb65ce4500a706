//! The MAVLink edge, pure: what the daemons know about each autopilot ([`profile`]), the
//! frame conversions ([`frames`], the only place NED/FRD meets ENU/FLU), the messages they
//! send ([`messages`]), the thrust field's meaning per autopilot ([`thrust`]), the
//! parameters they read and check ([`params`]), and MAVLink 2 signing ([`signing`]).
//!
//! It builds and reads `mavlink` message values and raw frames; the connections are the
//! daemons' (`rendezvous_daemon::mavio`).

pub mod budget;
pub mod frames;
pub mod messages;
pub mod params;
pub mod profile;
pub mod signing;
pub mod thrust;

pub use frames::{
    Frames, GeoOrigin, enu_to_ned, euler_of, measurement, ned_to_enu, quaternion_ned_frd,
    yaw_ned_enu,
};
pub use messages::*;
pub use params::{
    AutopilotParams, GUID_OPTIONS_RAW_THRUST, IDENTIFIED_ARDUCOPTER_SHAPING,
    MIN_SETPOINT_TIMEOUT_PERIODS,
};
pub use profile::{
    ARDUCOPTER, ARDUROVER, Autopilot, Mode, ModeRow, PX4_MULTICOPTER, Refusal, VehicleClass,
    VehicleProfile, copter_mode,
};
pub use thrust::ThrustMapping;
