//! rendezvous-daemon — the daemons' I/O around the pure core: the drone's companion daemon
//! ([`drone`]) and the boat daemon ([`boat`]), which open what their mission
//! (`rendezvous_core::mission`) needs and hand it to the one driver loop ([`driver`]) that
//! owns the sockets and the clock and sleeps until the mission's next timer; the MAVLink
//! connection with its reader task and `.tlog` ([`mavio`]); the drone–boat link's socket
//! ([`peer`]); the flight folders and their writer threads ([`logs`]); key and config files
//! ([`keys`], [`files`]); systemd's readiness and watchdog ([`notify`]). What stops a daemon is a [`DaemonError`].

pub use error::{ConnectError, DaemonError};

pub mod boat;
pub mod clock;
pub mod driver;
pub mod drone;
pub mod error;
pub mod files;
pub mod keys;
pub mod logs;
pub mod mavio;
pub mod notify;
pub mod peer;
pub mod state;
