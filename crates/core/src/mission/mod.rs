//! The mission layer: what the daemons decide about the vehicle beyond the control law —
//! modes, hand-overs, exits — as sans-IO state machines. Time is passed in, actions come
//! out (`poll_action`), and the next instant that matters is `poll_timeout`; no sockets, no
//! tokio, no files, so every path is a table test (the quinn-proto shape, `../shared/STYLE.md`).
//!
//! - [`boat`]: the boat daemon's supervisor (its autopilot's modes, the exit to HOLD).
//! - [`drone`]: the drone daemon's supervisor, which the pieces below make up.
//! - [`phase`]: the mission phases and the rules that move between them.
//! - [`exit`]: on every way out while the daemon commands the vehicle, the mode the autopilot
//!   is left in and the requests that get it there.
//! - [`lock`]: which MAVLink frames are the vehicle's (one autopilot, locked).
//! - [`telemetry`]: whether the autopilot's telemetry can be flown on (fresh, plausible), and
//!   what a step does when it cannot.
//! - [`record`]: the decision records the daemons log.
//! - [`status`]: what the operator is told (STATUSTEXT), rate-limited.
//! - [`request`]: asking for the external mode, and when the pilot's "no" stops it.

pub mod boat;
pub mod drone;
pub mod exit;
pub mod lock;
pub mod phase;
pub mod record;
pub mod request;
pub mod status;
pub mod telemetry;
