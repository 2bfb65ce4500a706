//! The descent guard's two rules, on hand-made paths: the coasting rule (no plan followed)
//! and the path rule (a plan followed, [`DroneCore::guard_path`]).

use super::UavCommand;
use super::core::DroneCore;
use crate::config::Config;
use crate::control::planner::UavPlanner;
use crate::control::{ControlParams, DriverOptions};
use crate::plan::{PlanarState, UavMeasurement, VerticalState};

fn core() -> DroneCore {
    let mut c = Config::default();
    c.mpc.algorithm = crate::config::Algorithm::Cascading;
    let p = ControlParams::new(&c, DriverOptions::default()).unwrap();
    let planner = UavPlanner::new(&p).unwrap();
    DroneCore::new(p, Box::new(planner))
}

fn at(planar: PlanarState, h: f64, w: f64) -> UavMeasurement {
    UavMeasurement {
        planar,
        vertical: VerticalState { h, w },
        heading_enu_rad: 0.0,
    }
}

/// The drone's path over the guard horizon at constant velocity `v` east from `x0`.
fn path(core: &DroneCore, x0: f64, v: f64) -> Vec<PlanarState> {
    let ts = core.p.ts;
    let steps = (core.guard_horizon_s() / ts).round() as usize;
    (1..=steps)
        .map(|i| PlanarState::new(x0 + v * i as f64 * ts, 0.0, v, 0.0))
        .collect()
}

/// The floor the guard puts under a full-speed descent command.
fn floor(
    core: &DroneCore,
    m: &UavMeasurement,
    boat: &PlanarState,
    p: Option<&[PlanarState]>,
) -> f64 {
    let mut c = UavCommand {
        ax: 0.0,
        ay: 0.0,
        w_des: core.p.wmin,
    };
    core.guard_descent(&mut c, m, boat, 0.0, p);
    c.w_des
}

#[test]
fn against_a_boundary_that_stays_the_drone_stops_on_it_at_the_horizon() {
    let core = core();
    let hs = core.p.geometry.hs;
    let boat = PlanarState::new(0.0, 0.0, 0.0, 0.0);
    // Far from the boat, hovering over the same spot: the boundary is hs throughout.
    let hover = vec![PlanarState::new(20.0, 0.0, 0.0, 0.0); path(&core, 20.0, 0.0).len()];
    let level = at(PlanarState::new(20.0, 0.0, 0.0, 0.0), hs + 0.5, 0.0);
    let with_path = floor(&core, &level, &boat, Some(&hover));
    let coasting = floor(&core, &level, &boat, None);
    // At rest, the path rule is the coasting rule: −margin / horizon.
    assert!(
        (with_path - coasting).abs() < 1e-12,
        "{with_path} vs {coasting}"
    );
    assert!((with_path + 0.5 / core.guard_horizon_s()).abs() < 1e-12);
    // Descending already, its momentum counts: the stop height at the horizon is hs.
    let falling = at(PlanarState::new(20.0, 0.0, 0.0, 0.0), hs + 0.5, -0.3);
    let f = floor(&core, &falling, &boat, Some(&hover));
    let lag = core.p.climb_delay_steps as f64 * core.p.ts + core.p.attitude.tau_w;
    let stop_at_horizon = hs + 0.5 - 0.3 * lag + f * core.guard_horizon_s();
    assert!(
        f > coasting,
        "momentum tightens the floor: {f} vs {coasting}"
    );
    assert!((stop_at_horizon - hs).abs() < 1e-9, "{stop_at_horizon}");
}

#[test]
fn a_plan_entering_ds_lets_the_drone_reach_hs_as_the_boundary_falls_away() {
    let core = core();
    let g = core.p.geometry;
    let boat = PlanarState::new(0.0, 0.0, 0.0, 0.0);
    // 0.3 m from ds and closing at 3 m/s, braking to stop over the deck (the thesis
    // landing's approach): the plan is inside ds in 0.1 s.
    let x0 = g.ds + 0.3;
    let steps = path(&core, x0, 0.0).len();
    let ts = core.p.ts;
    let braking: Vec<PlanarState> = (1..=steps)
        .map(|i| {
            let t = i as f64 * ts;
            let v = (3.0 - 3.0 * t).max(0.0);
            let x = x0 - (3.0 * t - 1.5 * t * t).min(1.5);
            PlanarState::new(x, 0.0, -v, 0.0)
        })
        .collect();
    let m = at(PlanarState::new(x0, 0.0, -3.0, 0.0), g.hs + 0.6, -0.8);
    let with_path = floor(&core, &m, &boat, Some(&braking));
    let coasting = floor(&core, &m, &boat, None);
    assert_eq!(with_path, core.p.wmin, "the plan's descent goes through");
    // On the distance now (hs), the coasting rule held the descent to −margin / horizon.
    assert!(
        (coasting + 0.6 / core.guard_horizon_s()).abs() < 1e-12,
        "{coasting}"
    );
}

#[test]
fn a_path_that_leaves_the_cone_holds_the_descent() {
    let core = core();
    let g = core.p.geometry;
    let boat = PlanarState::new(0.0, 0.0, 0.0, 0.0);
    // Over the deck's edge, 0.5 m above the cone, drifting off at 1 m/s (the plan's error
    // coasted): the cone rises 5 m per metre.
    let d = g.dl + 0.2;
    let m = at(
        PlanarState::new(d, 0.0, 1.0, 0.0),
        g.min_height(d) + 0.5,
        0.0,
    );
    let p = path(&core, d, 1.0);
    let f = floor(&core, &m, &boat, Some(&p));
    // Whichever step binds, the drone commanding f could stop above the cone there.
    let ts = core.p.ts;
    for (i, s) in p.iter().enumerate() {
        let t = (i + 1) as f64 * ts;
        let stop = m.vertical.h + f * t;
        let bound = g.min_height(s.distance(&boat));
        assert!(
            stop >= bound - 1e-9 || f == core.p.wmax,
            "step {i}: {stop} < {bound}"
        );
    }
    assert!(f > 0.0, "the drone must climb: {f}");
}

#[test]
fn inside_the_region_the_drone_climbs_out_whatever_the_plan() {
    let core = core();
    let g = core.p.geometry;
    let boat = PlanarState::new(0.0, 0.0, 0.0, 0.0);
    let m = at(
        PlanarState::new(g.ds + 1.0, 0.0, -3.0, 0.0),
        g.hs - 0.2,
        -0.5,
    );
    let p = path(&core, 0.0, 0.0);
    let f = floor(&core, &m, &boat, Some(&p));
    assert!(f > 0.0, "{f}");
    assert_eq!(f, floor(&core, &m, &boat, None));
}
