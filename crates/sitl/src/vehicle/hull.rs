//! The simulated hull the boat daemon drives when there is no boat autopilot
//! (`usv --simulated-hull`, the built-in SITL): the hull of [`super::plant`] integrated at 1 ms
//! between control steps, its deck published for the simulated drone autopilot, and its heave
//! reported as the boat's own telemetry would.

use crate::scenario::{Scenario, VesselMotion};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rendezvous_core::config::Config;
use rendezvous_core::heave::Heave;
use rendezvous_core::mavlink::{enu_to_ned, ned_to_enu, yaw_ned_enu};
use rendezvous_core::plan::PlanarState;
use rendezvous_core::vessel::VesselReport;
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
    /// A vessel that keeps its own course (`None`: the hull follows the daemon's commands).
    pub vessel: Option<VesselMotion>,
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
            vessel: None,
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
            vessel: scenario.boat.vessel(scenario.seed),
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
    /// A vessel's: when it next reports, and its noise.
    next_report_s: f64,
    rng: ChaCha8Rng,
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
            rng: ChaCha8Rng::seed_from_u64(start.vessel.map_or(0, |v| v.seed)),
            start,
            deck,
            last_t: 0.0,
            next_report_s: 0.0,
        }
    }

    /// A vessel's motion over `dt`: its velocity turned at its rate, its speed held (the
    /// hull's model is bypassed: nothing the daemon says moves it).
    fn run_course(&mut self, v: &VesselMotion, dt: f64) {
        // NED: a counter-clockwise turn seen from above is a negative yaw rate.
        let (s, c) = (-v.turn_rps * dt).sin_cos();
        let (n, e) = (self.hull.vel.x, self.hull.vel.y);
        self.hull.vel.x = c * n - s * e;
        self.hull.vel.y = s * n + c * e;
        self.hull.pos.x += self.hull.vel.x * dt;
        self.hull.pos.y += self.hull.vel.y * dt;
        self.hull.heading_rate = -v.turn_rps;
        if self.hull.vel.x.hypot(self.hull.vel.y) > 0.1 {
            self.hull.heading = self.hull.vel.y.atan2(self.hull.vel.x);
        }
    }

    /// A vessel's report at `t_s`, when one is due: its state with the report noise.
    fn report(&mut self, t_s: f64, state: PlanarState) -> Option<VesselReport> {
        let v = self.start.vessel?;
        if t_s + 1e-9 < self.next_report_s {
            return None;
        }
        while self.next_report_s <= t_s + 1e-9 {
            self.next_report_s += 1.0 / v.report_hz;
        }
        let rng = &mut self.rng;
        Some(v.report(|| crate::local::gaussian(rng), t_s, &state))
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
            match self.start.vessel {
                Some(v) => self.run_course(&v, dt),
                None => self.hull.step(&self.params, [a_ned[0], a_ned[1]], dt),
            }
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
        let state = PlanarState::new(p[0], p[1], v[0], v[1]);
        HullReading {
            state,
            heave,
            vessel: self.report(t_s, state),
        }
    }
}
