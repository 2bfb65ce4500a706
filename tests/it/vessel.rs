//! A vessel that does not cooperate (issue 29): the boat daemon commands nothing and tracks
//! the vessel, the drone lands on the course the tracker predicts.
//!
//! - In the built-in SITL (simulated clock), the default algorithm lands on the vessels of
//!   `sitl/vessel-*.toml`: 1, 3 and 5 m/s, straight and turning at 2 °/s, with
//!   `config/vessel.toml`. The boat daemon took the vessel's reports and sent no command.
//! - In the local simulation the vessel keeps its course whatever the drone does, and the
//!   landing is within the limits for every algorithm.
//! - The estimate's uncertainty is in the touchdown decision: an uncertain vessel keeps the
//!   drone's planned descent above the unsafe region its spread could put it in.

use rendezvous_core::config::{Algorithm, Config};
use rendezvous_core::control::drone::{UavController, UavMeasurement};
use rendezvous_core::control::{ControlParams, DriverOptions, PeerMessage};
use rendezvous_core::plan::{PlanarState, VerticalState};
use rendezvous_core::vessel::VesselEstimate;
use rendezvous_sitl::local::{self as sim, SimOptions};

use crate::sitl::{assert_good, scenario};

fn vessel_config() -> Config {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/vessel.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    Config::from_toml_str(&text, "config/vessel.toml").unwrap()
}

#[test]
fn the_default_algorithm_lands_on_a_vessel_at_1_3_and_5_mps_straight_and_turning() {
    let config = vessel_config();
    assert_eq!(config.mpc.algorithm, Config::default().mpc.algorithm);
    for speed in [1, 3, 5] {
        for kind in ["straight", "turn"] {
            let name = format!("vessel-{speed}ms-{kind}.toml");
            let s = rendezvous_sitl::fly(
                config.clone(),
                scenario(&name),
                rendezvous_sitl::SitlOptions {
                    clock: rendezvous_sitl::Clock::Sim,
                    log_dir: None,
                    peer_flood_hz: None,
                    notify: None,
                },
            )
            .unwrap();
            assert_good(&s, &name);
            // At 5 Hz for the whole flight, none refused; not one command.
            let flight_s = s.boat.steps as f64 * config.ts();
            assert!(
                s.boat.vessel_reports as f64 >= 4.0 * flight_s,
                "{name}: {} reports in {flight_s:.1} s",
                s.boat.vessel_reports
            );
            assert_eq!(s.boat.vessel_reports_refused, 0, "{name}");
            assert_eq!(s.boat.targets_sent, 0, "{name}");
            assert_eq!(s.boat.solver_failures, 0, "{name}");
        }
    }
}

/// The local simulation's vessel at 3 m/s turning at 2 °/s: every algorithm lands within
/// the limits, and the vessel's trace is its own course — the speed held, the course turning
/// at its rate — whatever the drone did.
#[test]
fn the_vessel_keeps_its_course_and_every_algorithm_lands_on_it() {
    let mut config = vessel_config();
    config.scenario.usv_velocity_mps = [3.0, 0.0];
    config.scenario.vessel_turn_rate_deg_s = 2.0;
    config.scenario.max_steps = 2000;
    for a in Algorithm::ALL {
        config.mpc.algorithm = a;
        let mut rows = Vec::new();
        let s = sim::run(&config, &SimOptions::from_config(&config), |r| {
            rows.push(r.clone())
        })
        .unwrap();
        assert!(s.passes(), "{a}: {s:?}");
        let t = s.landing_time_s.unwrap();
        eprintln!("{a}: landed in {t:.2} s");
        for w in rows.windows(2) {
            let speed = w[1].usv_vx.hypot(w[1].usv_vy);
            assert!(
                (speed - 3.0).abs() < 1e-9,
                "{a}: {speed} m/s at {}",
                w[1].t_s
            );
            let turn =
                (w[1].usv_vy.atan2(w[1].usv_vx) - w[0].usv_vy.atan2(w[0].usv_vx)) / config.ts();
            assert!((turn - 2f64.to_radians()).abs() < 1e-6, "{a}: {turn} rad/s");
            // The vessel's commands are nobody's: the boat daemon sent none.
            assert_eq!([w[0].axb, w[0].ayb], [0.0, 0.0]);
        }
    }
}

/// The drone 0.5 m from the vessel at 2 m, inside the deck's radius: with a certain
/// estimate it descends at once; with one whose standard error is 0.5 m the vessel may be
/// 1.5 m away, where the lowest safe height is 2.5 m, so it climbs first.
#[test]
fn an_uncertain_vessel_keeps_the_planned_descent_above_its_spread() {
    let first = |sigma_m: f64| {
        let config = vessel_config();
        let p = ControlParams::new(&config, DriverOptions::default()).unwrap();
        let mut uav = UavController::new(p).unwrap();
        let vessel = VesselEstimate {
            t_s: 0.0,
            state: PlanarState::new(10.5, 0.0, 0.0, 0.0),
            turn_rps: 0.0,
            sigma_m,
            sigma_rate_mps: 0.0,
        };
        uav.handle_peer(PeerMessage::Vessel(vessel));
        let m = UavMeasurement {
            planar: PlanarState::new(10.0, 0.0, 0.0, 0.0),
            vertical: VerticalState { h: 2.0, w: 0.0 },
            heading_enu_rad: 0.0,
        };
        let step = uav.step(0.0, &m);
        assert!(step.report.failure.is_none(), "{:?}", step.report);
        let plan = uav.plan().expect("a plan");
        let h_1s = plan.vertical.states[20].h;
        (step.command.w_des, h_1s)
    };
    let (w_certain, h_certain) = first(0.0);
    let (w_uncertain, h_uncertain) = first(0.5);
    eprintln!(
        "climb command, height planned 1 s on: {w_certain:.3} m/s, {h_certain:.3} m certain; \
         {w_uncertain:.3} m/s, {h_uncertain:.3} m with σ = 0.5 m"
    );
    assert!(
        w_certain < 0.0 && h_certain < 2.0,
        "a certain vessel: descend"
    );
    assert!(
        w_uncertain > 0.0 && h_uncertain > 2.0,
        "an uncertain one: climb"
    );
}
