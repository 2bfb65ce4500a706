//! The simulated hull the boat daemon drives when there is no boat autopilot
//! (`usv --simulated-hull`, the built-in SITL): the hull of [`super::plant`] integrated at 1 ms
//! between control steps, its deck published for the simulated drone autopilot, and its heave
//! reported as the boat's own telemetry would.

use crate::scenario::Scenario;
use nalgebra::Vector3;
use rendezvous_core::config::Config;
use rendezvous_core::heave::Heave;
use rendezvous_core::mavlink::{enu_to_ned, ned_to_enu, yaw_ned_enu};
use rendezvous_core::plan::PlanarState;
use rendezvous_daemon::boat::{HullReading, SimulatedHull};
use tokio::sync::watch;

use super::plant::{HullParams, HullState, Surface};

/// Where a hull starts, and its deck (ENU, metres; heights above the shared frame's zero).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HullStart {
    pub position_m: [f64; 2],
    pub velocity_mps: [f64; 2],
    /// ENU yaw [rad].
    pub heading_enu_rad: f64,
    pub deck_height_m: f64,
    pub deck_radius_m: f64,
    /// The deck's true heave (`None`: flat).
    pub heave: Option<Heave>,
    /// Whether the boat measures its heave and feeds it to its estimator (false: the drone
    /// plans for a flat deck, for comparison).
    pub heave_measured: bool,
}

impl HullStart {
    /// At rest at `position_m` heading east, a flat 1 m deck at the shared frame's zero
    /// (`usv --simulated-hull`).
    pub fn resting_at(position_m: [f64; 2]) -> Self {
        Self {
            position_m,
            velocity_mps: [0.0, 0.0],
            heading_enu_rad: 0.0,
            deck_height_m: 0.0,
            deck_radius_m: 1.0,
            heave: None,
            heave_measured: true,
        }
    }

    /// The built-in hull's start for a scenario (the boat daemon drives it).
    pub fn for_scenario(scenario: &Scenario) -> Self {
        Self {
            position_m: scenario.boat.position_m,
            velocity_mps: scenario.boat.velocity_mps,
            heading_enu_rad: scenario.boat.heading_deg.to_radians(),
            deck_height_m: scenario.deck_height_m,
            deck_radius_m: scenario.deck_radius_m,
            heave: scenario.boat.heave(),
            heave_measured: scenario.boat.heave_estimate,
        }
    }
}

/// A hull under the boat daemon's commands.
pub struct Hull {
    hull: HullState,
    params: HullParams,
    start: HullStart,
    /// The deck as the simulated drone autopilot sees it (`None`: nobody watches).
    deck: Option<watch::Sender<Surface>>,
    last_t: f64,
}

impl Hull {
    pub fn new(config: &Config, start: HullStart, deck: Option<watch::Sender<Surface>>) -> Self {
        let pos = enu_to_ned([start.position_m[0], start.position_m[1], 0.0]);
        let vel = enu_to_ned([start.velocity_mps[0], start.velocity_mps[1], 0.0]);
        Self {
            hull: HullState {
                pos: Vector3::from(pos),
                vel: Vector3::from(vel),
                heading: yaw_ned_enu(start.heading_enu_rad),
                heading_rate: 0.0,
            },
            params: HullParams::new(config),
            start,
            deck,
            last_t: 0.0,
        }
    }

    /// Publishes the deck at time `t` [s] (heaving, if it does).
    fn publish(&self, t: f64) {
        if let Some(tx) = &self.deck {
            let (z, vz) = self.start.heave.map_or((0.0, 0.0), |h| h.at(t));
            tx.send_replace(Surface {
                deck_ned: Vector3::new(
                    self.hull.pos.x,
                    self.hull.pos.y,
                    -(self.start.deck_height_m + z),
                ),
                deck_vel: Vector3::new(self.hull.vel.x, self.hull.vel.y, -vz),
                radius_m: self.start.deck_radius_m,
            });
        }
    }
}

impl SimulatedHull for Hull {
    fn advance(&mut self, t_s: f64, command: [f64; 2]) -> HullReading {
        let mut left = t_s - self.last_t;
        self.last_t = t_s;
        let a_ned = enu_to_ned([command[0], command[1], 0.0]);
        while left > 0.0 {
            let dt = left.min(1e-3);
            self.hull.step(&self.params, [a_ned[0], a_ned[1]], dt);
            left -= dt;
        }
        self.publish(t_s);
        let p = ned_to_enu([self.hull.pos.x, self.hull.pos.y, 0.0]);
        let v = ned_to_enu([self.hull.vel.x, self.hull.vel.y, 0.0]);
        let heave = self
            .start
            .heave
            .filter(|_| self.start.heave_measured)
            .map(|h| h.at(t_s));
        HullReading {
            state: PlanarState::new(p[0], p[1], v[0], v[1]),
            heave,
        }
    }
}
