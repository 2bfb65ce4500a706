//! rendezvous-daemon — the daemons' I/O around the pure core: the drone's companion daemon
//! ([`drone`]) and the boat daemon ([`boat`]), each one driver loop that owns its sockets and
//! timers and hands what it reads to its mission (`rendezvous_core::mission`); the MAVLink
//! connection with its reader task and `.tlog` ([`mavio`]); the drone–boat link's socket
//! ([`peer`]); the flight folders and their writer threads ([`logs`]); key and config files
//! ([`keys`], [`files`]).

pub mod boat;
pub mod clock;
pub mod drone;
pub mod files;
pub mod keys;
pub mod logs;
pub mod mavio;
pub mod peer;
