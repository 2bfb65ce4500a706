//! `bench bound` (issue 32): the time-optimal landing under the controllers' own models,
//! boxes, safety rule and touchdown cone, against the figures computed when the issue was
//! filed — each to the step, and infeasible one step shorter.

use rendezvous_bench::bound::{DistanceRule, bound};
use rendezvous_core::config::Config;

fn check(config: &Config, rule: DistanceRule, margin: bool, expect_s: f64, what: &str) {
    let b = bound(config, rule, margin).unwrap();
    eprintln!("{what}: {b}");
    let ts = config.ts();
    assert!(
        (b.time_optimal_s - expect_s).abs() <= ts + 1e-9,
        "{what}: {} s, expected {expect_s} s within a step",
        b.time_optimal_s
    );
    assert!(
        b.one_step_shorter_infeasible,
        "{what}: one step shorter was feasible"
    );
}

#[test]
fn the_thesis_bound_is_12_70_s_with_a_disc_12_80_with_boxes_and_12_90_with_the_margin() {
    let c = Config::default();
    check(&c, DistanceRule::Disc, false, 12.70, "disc");
    check(&c, DistanceRule::Boxes, false, 12.80, "boxes");
    check(&c, DistanceRule::Disc, true, 12.90, "disc, 0.2 m margin");
    check(&c, DistanceRule::Boxes, true, 13.00, "boxes, 0.2 m margin");
}

/// The bound's trajectory is a landing: from the start, in the bound's time, never inside
/// the unsafe region (by the safety rule itself, not the SOCP's form of it), landed within
/// dl at the landed height.
#[test]
fn the_bounds_trajectory_is_a_safe_landing() {
    let c = Config::default();
    let b = bound(&c, DistanceRule::Disc, false).unwrap();
    let g = rendezvous_core::safety::SafetyGeometry::new(&c);
    assert_eq!(b.trajectory.len(), b.steps + 1);
    let first = b.trajectory[0];
    assert!((first.uav_h - 7.0).abs() < 1e-6 && (first.d_m - 33.541).abs() < 1e-3);
    for s in &b.trajectory {
        let v = g.violation(s.d_m, s.uav_h);
        assert!(v < 1e-4, "unsafe by {v} m at {} s: {s:?}", s.t_s);
    }
    let last = b.trajectory[b.steps];
    assert!(
        last.uav_h <= c.safety.landed_height_m + 1e-6 && last.d_m <= g.dl + 1e-6,
        "{last:?}"
    );
}

#[test]
fn a_boat_under_way_at_1_mps_bounds_12_85_s_cooperating_and_18_95_s_keeping_its_course() {
    let mut c = Config::default();
    c.scenario.usv_velocity_mps = [1.0, 0.0];
    check(
        &c,
        DistanceRule::Disc,
        false,
        12.85,
        "cooperating, 1 m/s east",
    );
    c.usv.cooperative = false;
    check(
        &c,
        DistanceRule::Disc,
        false,
        18.95,
        "keeping its course, 1 m/s east",
    );
}

/// No controller beats the bound: every algorithm's `simulate` landing on the thesis start
/// and on a vessel turning away is at least as long.
#[test]
fn no_algorithm_lands_faster_than_the_bound() {
    use rendezvous_sitl::local::{self as sim, SimOptions};
    let mut vessel = Config::default();
    vessel.usv.cooperative = false;
    vessel.scenario.usv_velocity_mps = [1.0, 0.5];
    vessel.scenario.vessel_turn_rate_deg_s = 2.0;
    vessel.scenario.max_steps = 2000;
    for mut c in [Config::default(), vessel] {
        let b = bound(&c, DistanceRule::Disc, false).unwrap().time_optimal_s;
        for a in rendezvous_core::config::Algorithm::ALL {
            c.mpc.algorithm = a;
            let s = sim::run(&c, &SimOptions::from_config(&c), |_| {}).unwrap();
            let t = s.landing_time_s.expect("landed");
            eprintln!("{a}: {t:.2} s against {b:.2} s");
            assert!(t >= b - 1e-9, "{a} landed in {t} s, under the bound {b} s");
        }
    }
}
