//! What stops a daemon before or instead of its mission: one error type for the daemons'
//! layer, each variant naming what was wrong.

use std::path::PathBuf;

use rendezvous_core::control::ControlError;

/// Why a daemon could not run.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    /// The controller could not be built from the configuration.
    #[error(transparent)]
    Control(#[from] ControlError),
    /// The MAVLink connection string could not be opened.
    #[error(transparent)]
    Connect(#[from] ConnectError),
    /// A flight log could not be created in the flight folder.
    #[error("cannot create the log {path}: {source}")]
    Log {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The operating system gave no randomness for the link's handshake nonces.
    #[error("no randomness from the operating system for the link's handshake nonces: {0}")]
    Randomness(#[source] std::io::Error),
    /// The boat daemon was given neither a boat autopilot nor a simulated hull.
    #[error("the boat daemon needs a boat autopilot (--mavlink) or a simulated hull")]
    NoPlant,
    /// The boat daemon was given both.
    #[error("the boat daemon drives a boat autopilot or a simulated hull, not both")]
    TwoPlants,
}

/// A MAVLink connection string that could not be opened (or opened again).
#[derive(Debug, thiserror::Error)]
#[error("cannot open MAVLink connection {address}: {reason}")]
pub struct ConnectError {
    pub address: String,
    /// What the `mavlink` crate said (its error is not kept: it names the OS error).
    pub reason: String,
}

/// The [`DaemonError::Log`] of the log `name` in the flight folder `dir`.
pub(crate) fn log_error(
    dir: Option<&std::path::Path>,
    name: &str,
) -> impl FnOnce(std::io::Error) -> DaemonError {
    let path = dir.map_or_else(|| PathBuf::from(name), |d| d.join(name));
    move |source| DaemonError::Log { path, source }
}
