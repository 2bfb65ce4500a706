//! The async shell: one driver loop per daemon owning its sockets and timers, driving the
//! pure core. Graceful shutdown through a `CancellationToken`.

pub mod ardupilot;
pub mod boat;
pub mod drone;
pub mod flightlog;
pub mod mavio;
pub mod peer;
pub mod sitl;
