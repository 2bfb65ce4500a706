//! The simulated autopilots on their own (`rendezvous autopilot`): a copter (ArduCopter or
//! PX4 by the scenario's profile) or an ArduRover boat on a UDP socket until `shutdown`, for
//! MAVLink peers that are not this project's daemons run by a test (MAVSDK, MAVProxy,
//! pymavlink) or for the daemons run by hand.

use std::net::SocketAddr;

use tokio::net::UdpSocket;
use tokio_util::sync::CancellationToken;

use crate::scenario::Scenario;
use crate::vehicle::autopilot::{self, AutopilotSetup, StreamStats, Truth};
use crate::vehicle::plant::Surface;
use crate::vehicle::rover::{self, RoverSetup, RoverStats};
use rendezvous_core::config::Config;
use rendezvous_core::mavlink::signing::LinkSigning;

/// How a standalone autopilot starts.
#[derive(Clone, Debug)]
pub struct Standalone {
    /// The start, wind, noise and faults (the drone's for a copter, the boat's for a rover).
    pub scenario: Scenario,
    /// MAVLink 2 signing of its link; `None`: unsigned.
    pub signing: Option<LinkSigning>,
    /// Addresses it sends to from the start, before they say anything (`--out`).
    pub outputs: Vec<SocketAddr>,
    /// Start on the ground, disarmed, instead of hovering armed at the start height.
    pub on_ground: bool,
}

/// The simulated copter on `socket` until `shutdown`: what it saw of the setpoint stream.
pub async fn copter(
    socket: UdpSocket,
    config: &Config,
    s: &Standalone,
    shutdown: CancellationToken,
) -> std::io::Result<StreamStats> {
    let (mut setup, deck) = AutopilotSetup::for_scenario(config, &s.scenario);
    setup.signing = s.signing.clone();
    setup.outputs = s.outputs.clone();
    if s.on_ground {
        setup.start.pos.z = 0.0;
        setup.start.on_surface = true;
        setup.armed = false;
    }
    let (_deck_tx, deck_rx) = tokio::sync::watch::channel(deck);
    let (truth_tx, _truth_rx) = tokio::sync::watch::channel(Truth {
        t_s: 0.0,
        drone: setup.start,
        mode: setup.start_mode,
        armed: setup.armed,
    });
    autopilot::run(socket, setup, deck_rx, truth_tx, shutdown).await
}

/// The simulated ArduRover on `socket` until `shutdown`, at the scenario's boat start: what
/// it saw of the velocity targets and its mode changes.
pub async fn boat(
    socket: UdpSocket,
    config: &Config,
    s: &Standalone,
    shutdown: CancellationToken,
) -> std::io::Result<RoverStats> {
    let mut setup = RoverSetup::for_scenario(config, &s.scenario);
    setup.signing = s.signing.clone();
    let (deck_tx, _deck_rx) =
        tokio::sync::watch::channel(Surface::at_origin(s.scenario.deck_radius_m));
    rover::run(socket, setup, deck_tx, shutdown).await
}
