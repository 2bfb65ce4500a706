//! The thesis scenario in the local setup: each algorithm lands within the step limits,
//! safely, with no solver failure; and the effect of link delay, loss and sampling time.

use rendezvous_core::config::{Algorithm, Config};
use rendezvous_sitl::local::{self as sim, SimOptions, SimSummary, TraceRow};

/// The acceptance bound on entering the unsafe region.
const SAFE_M: f64 = 0.05;
/// Touchdown limits are soft; allow solver-tolerance noise only.
const TOUCHDOWN_TOL_MPS: f64 = 1e-3;

fn fly(config: &Config, options: &SimOptions) -> (SimSummary, Vec<TraceRow>) {
    let mut rows = Vec::new();
    let s = sim::run(config, options, |r| rows.push(r.clone())).unwrap();
    (s, rows)
}

fn thesis(algorithm: Algorithm, horizon: usize, max_steps: usize) -> (Config, SimOptions) {
    let mut c = Config::default();
    c.mpc.algorithm = algorithm;
    c.mpc.horizon.set(algorithm, horizon);
    c.validate().unwrap();
    let mut o = SimOptions::from_config(&c);
    o.max_steps = max_steps;
    (c, o)
}

fn assert_safe_landing(s: &SimSummary, rows: &[TraceRow], what: &str) {
    assert!(s.landed, "{what}: did not land in {} steps", s.steps);
    assert!(
        s.max_safety_violation_m <= SAFE_M,
        "{what}: safety violation {}",
        s.max_safety_violation_m
    );
    assert_eq!(s.solver_failures, 0, "{what}: solver failures");
    assert!(
        s.min_touchdown_speed_margin_mps >= -TOUCHDOWN_TOL_MPS,
        "{what}: touchdown speed margin {}",
        s.min_touchdown_speed_margin_mps
    );
    // On the deck, not beside it.
    assert!(
        s.touchdown_distance_m.unwrap() < 1.0,
        "{what}: touchdown {} m off",
        s.touchdown_distance_m.unwrap()
    );
    // The summary agrees with the trace it was computed beside.
    assert_eq!(rows.len(), s.steps, "{what}: one trace row per step");
    let worst = rows
        .iter()
        .map(|r| r.safety_violation_m)
        .fold(0.0, f64::max);
    assert!(worst <= s.max_safety_violation_m + 1e-12);
    // Every command is finite and within the input boxes.
    let amax = 5.0 / std::f64::consts::SQRT_2 + 1e-9;
    for r in rows {
        assert!(
            r.ax.abs() <= amax && r.ay.abs() <= amax,
            "{what}: input out of box at k={}",
            r.k
        );
        assert!(
            (-1.0 - 1e-9..=1.0 + 1e-9).contains(&r.w_des),
            "{what}: w_des {} at k={}",
            r.w_des,
            r.k
        );
    }
}

#[test]
fn centralised_lands_at_the_thesis_horizon() {
    let (c, o) = thesis(Algorithm::Centralised, 68, 500);
    let (s, rows) = fly(&c, &o);
    assert_safe_landing(&s, &rows, "centralised N=68");
    eprintln!(
        "centralised N=68: landed in {:.2} s (thesis Table 5.2: 15.64 s)",
        s.landing_time_s.unwrap()
    );
}

#[test]
fn distributed_lands_at_the_thesis_horizon() {
    let (c, o) = thesis(Algorithm::Distributed, 79, 500);
    let (s, rows) = fly(&c, &o);
    assert_safe_landing(&s, &rows, "distributed N=79");
    eprintln!(
        "distributed N=79: landed in {:.2} s (thesis: 15.41 s)",
        s.landing_time_s.unwrap()
    );
}

#[test]
fn cascading_lands_at_the_thesis_horizon_and_beats_the_thesis_inner_law() {
    let (c, o) = thesis(Algorithm::Cascading, 260, 1000);
    let (ours, rows) = fly(&c, &o);
    assert_safe_landing(&ours, &rows, "cascading N=260 with feedforward");
    assert!(ours.max_outer_solve_ms.is_some());
    // The committed plan goes out every step each way (the receiver can tell the link's
    // age), and no more: with the wire's clock probes and their answers (2 each way every
    // 10 steps) and the outer plans sent as they arrive (one every c = 5 steps each way).
    assert!(
        ours.datagrams_sent
            <= 2 * ours.steps as u64
                + (ours.steps as u64 / 10) * 4
                + 2 * (ours.steps as u64 / 5)
                + 4,
        "sent {} in {} steps",
        ours.datagrams_sent,
        ours.steps
    );

    let mut thesis_variant = c.clone();
    thesis_variant.cascading.feedforward = false;
    thesis_variant.cascading.inner_poles = [0.5, -0.5];
    let (theirs, _) = fly(&thesis_variant, &o);
    eprintln!(
        "cascading N=260: ours (feedforward) landed={} in {:?} s, violation {:.3} m, touchdown margin {:.3} m/s; \
         thesis inner law landed={} in {:?} s, violation {:.3} m, touchdown margin {:.3} m/s (thesis: 36.43 s, unsafe)",
        ours.landed,
        ours.landing_time_s,
        ours.max_safety_violation_m,
        ours.min_touchdown_speed_margin_mps,
        theirs.landed,
        theirs.landing_time_s,
        theirs.max_safety_violation_m,
        theirs.min_touchdown_speed_margin_mps,
    );
    // Without feedforward the inner law lags its plan: it breaks a constraint ours keeps
    // (since the hand-over fix by less: −0.017 m/s at touchdown, before −0.19) and lands later.
    assert!(
        !theirs.landed
            || theirs.max_safety_violation_m > ours.max_safety_violation_m + 0.05
            || (theirs.min_touchdown_speed_margin_mps < -TOUCHDOWN_TOL_MPS
                && theirs.landing_time_s > ours.landing_time_s),
        "the thesis variant was expected to do worse"
    );
}

#[test]
fn distributed_with_a_five_step_delay_still_lands_safely() {
    let (c, o) = thesis(Algorithm::Distributed, 79, 500);
    let (base, _) = fly(&c, &o);
    let mut delayed = o.clone();
    delayed.delay_steps = 5;
    let (s, rows) = fly(&c, &delayed);
    assert_safe_landing(&s, &rows, "distributed N=79, delay 5 steps");
    let later = s.landing_time_s.unwrap() - base.landing_time_s.unwrap();
    eprintln!(
        "distributed N=79: delay 5 steps (250 ms) lands {later:+.2} s later ({:.2} s vs {:.2} s)",
        s.landing_time_s.unwrap(),
        base.landing_time_s.unwrap()
    );
    assert!(
        later >= 0.0,
        "a delay should not speed the landing up ({later:+.2} s)"
    );
    assert!(later < 2.0, "the delay costs {later:.2} s");
    // The drone sees the boat's plans at their true age: never younger than the delay, and
    // (token exchange: a round trip per turn) never older than three delays and a step.
    assert!(
        rows.iter()
            .skip(20)
            .all(|r| r.plan_age_steps.is_some_and(|l| (5..=16).contains(&l))),
        "{:?}",
        rows.iter().map(|r| r.plan_age_steps).collect::<Vec<_>>()
    );
}

#[test]
fn centralised_compensates_a_delay_and_survives_loss() {
    let (c, o) = thesis(Algorithm::Centralised, 68, 500);
    let mut delayed = o.clone();
    delayed.delay_steps = 5;
    let (s, rows) = fly(&c, &delayed);
    assert_safe_landing(&s, &rows, "centralised, delay 5 steps");

    let mut lossy = o.clone();
    lossy.loss = 0.2;
    lossy.seed = 7;
    let (s, rows) = fly(&c, &lossy);
    assert_safe_landing(&s, &rows, "centralised, 20 % loss");
    assert!(s.datagrams_lost > 0);
}

#[test]
fn the_same_seed_gives_the_same_flight() {
    let (c, mut o) = thesis(Algorithm::Distributed, 30, 500);
    o.loss = 0.1;
    o.accel_noise_mps2 = 0.2;
    o.seed = 42;
    let (a, ra) = fly(&c, &o);
    let (b, rb) = fly(&c, &o);
    assert_eq!(a.landing_time_s, b.landing_time_s);
    assert_eq!(a.datagrams_lost, b.datagrams_lost);
    let pos = |r: &[TraceRow]| {
        r.iter()
            .map(|r| (r.uav_px, r.uav_h, r.usv_px))
            .collect::<Vec<_>>()
    };
    assert_eq!(pos(&ra), pos(&rb));
    o.seed = 43;
    let (_, rc) = fly(&c, &o);
    assert_ne!(pos(&ra), pos(&rc), "the seed must matter");
}

#[test]
fn another_sampling_time_lands_too() {
    // 10 Hz with a horizon covering the same 3.4 s: the matrices are recomputed, not fixed.
    let mut c = Config::default();
    c.timing.ts_s = 0.1;
    c.mpc.horizon.centralised = 34;
    c.validate().unwrap();
    let mut o = SimOptions::from_config(&c);
    o.max_steps = 300;
    let (s, rows) = fly(&c, &o);
    assert_safe_landing(&s, &rows, "centralised at 10 Hz");
    assert!((rows[1].t_s - 0.1).abs() < 1e-12);
}

#[test]
fn a_moving_boat_is_caught() {
    let mut c = Config::default();
    c.mpc.algorithm = Algorithm::Distributed;
    c.scenario.usv_velocity_mps = [1.0, 0.0];
    let mut o = SimOptions::from_config(&c);
    o.max_steps = 600;
    let (s, rows) = fly(&c, &o);
    assert_safe_landing(&s, &rows, "distributed, boat at 1 m/s");
}

#[test]
fn every_algorithm_rides_out_the_authors_dropout_from_step_80_to_130() {
    for (a, n, max_steps) in [
        (Algorithm::Centralised, 68, 500),
        (Algorithm::Distributed, 79, 500),
        (Algorithm::Cascading, 260, 1000),
    ] {
        let (c, o) = thesis(a, n, max_steps);
        let (base, _) = fly(&c, &o);
        let mut out = o.clone();
        out.dropout_steps = Some((80, 130));
        let (s, rows) = fly(&c, &out);
        assert_safe_landing(&s, &rows, &format!("{a}, dropout 80-130"));
        assert!(s.datagrams_lost > 0);
        eprintln!(
            "{a}: dropout 80-130 lands in {:.2} s ({:+.2} s), {} lost-link steps",
            s.landing_time_s.unwrap(),
            s.landing_time_s.unwrap() - base.landing_time_s.unwrap(),
            s.peer_lost_steps
        );
    }
}

/// Issue 14 §1: with a one-way delay of 1 s (20 steps) the thesis's exchange never lands (the
/// plan-exchange mode δ(k) = −δ(k−L)), and the token exchange lands safely within 25 % of its
/// zero-delay landing time, the drone re-planning only on the boat's answers.
#[test]
fn the_token_exchange_lands_through_a_one_second_delay_and_the_thesis_exchange_does_not() {
    use rendezvous_core::config::Exchange;
    let (mut c, o) = thesis(Algorithm::Distributed, 79, 1000);
    c.distributed.exchange = Exchange::Token;
    let (base, rows) = fly(&c, &o);
    assert_safe_landing(&base, &rows, "token, no delay");
    let mut delayed = o.clone();
    delayed.delay_steps = 20;
    let (s, rows) = fly(&c, &delayed);
    assert_safe_landing(&s, &rows, "token, delay 20 steps");
    let ratio = s.landing_time_s.unwrap() / base.landing_time_s.unwrap();
    eprintln!(
        "token exchange: {:.2} s at 1 s delay, {:.2} s without ({ratio:.3})",
        s.landing_time_s.unwrap(),
        base.landing_time_s.unwrap()
    );
    assert!(
        ratio <= 1.25,
        "1 s of delay costs {ratio:.3}× the landing time"
    );
    assert!(s.touchdown_distance_m.unwrap() < 0.05);
    // Between turns the drone tracks its committed plan: it does not re-plan every step.
    let planned = rows
        .iter()
        .filter(|r| r.uav_mode == rendezvous_core::control::drone::UavMode::Planned)
        .count();
    assert!(
        planned * 10 < rows.len(),
        "{planned} of {} steps re-planned",
        rows.len()
    );

    c.distributed.exchange = Exchange::EveryStep;
    let (thesis_exchange, _) = fly(&c, &delayed);
    assert!(
        !thesis_exchange.landed,
        "the every-step exchange was expected not to land at 1 s (it did at {:?})",
        thesis_exchange.landing_time_s
    );
    assert!(thesis_exchange.max_safety_violation_m <= SAFE_M);
}

/// Issue 14 §2: cascading lands through 0.5 s and 1 s of one-way delay, the boat taking turns
/// (it starts an outer solve only on a drone plan that answers its own newest): far fewer
/// boat solves than one every c steps, no lost-link step, within 25 % of its zero-delay
/// landing time; also in randomised scenarios with a drifting boat and a disturbance at 1 s,
/// where both vehicles re-planning every c steps swung into the unsafe region. And the
/// randomised landing that used to cycle for good (`bench landing`, seed 0, k = 10) lands.
#[test]
fn cascading_takes_turns_through_one_second_of_delay_and_the_cycling_case_lands() {
    let (c, o) = thesis(Algorithm::Cascading, 260, 1000);
    let (base, _) = fly(&c, &o);
    for steps in [10, 20] {
        let mut delayed = o.clone();
        delayed.delay_steps = steps;
        let (s, rows) = fly(&c, &delayed);
        let what = format!("cascading, delay {steps} steps");
        assert_safe_landing(&s, &rows, &what);
        assert_eq!(
            s.peer_lost_steps, 0,
            "{what}: a steady delay is not a lost link"
        );
        let ratio = s.landing_time_s.unwrap() / base.landing_time_s.unwrap();
        assert!(
            ratio <= 1.25,
            "{what}: {ratio:.3}× the zero-delay landing time"
        );
        let boat_solves = rows.iter().filter(|r| r.usv_solve_ms > 0.0).count();
        let every_c = rows.len() / c.cascading.c;
        assert!(
            boat_solves * 2 < every_c,
            "{what}: the boat solved {boat_solves} times in {} steps (every c: {every_c})",
            rows.len()
        );
    }
    for k in 0..6 {
        let r = rendezvous_bench::randomised(&c, 0, k);
        let mut o = SimOptions::from_config(&r);
        o.max_steps = 1000;
        o.delay_steps = 20;
        let (s, _) = fly(&r, &o);
        let what = format!("cascading, 1 s delay, randomised k {k}");
        assert!(s.landed, "{what}: did not land");
        assert!(s.max_safety_violation_m <= SAFE_M, "{what}: {s:?}");
        // The touchdown cone is a soft constraint of plans 1 s behind a disturbed boat:
        // `bench landing --delay-s 1.0` measures −0.054 m/s at worst over 100 runs.
        assert!(s.min_touchdown_speed_margin_mps >= -0.06, "{what}: {s:?}");
        assert!(s.touchdown_distance_m.unwrap() < 0.5, "{what}: {s:?}");
    }

    let r = rendezvous_bench::randomised(&c, 0, 10);
    let mut o = SimOptions::from_config(&r);
    o.max_steps = 1000;
    let (s, rows) = fly(&r, &o);
    assert_safe_landing(&s, &rows, "cascading, randomised seed 0 k 10");
    assert!(s.landing_time_s.unwrap() < 20.0, "{:?}", s.landing_time_s);
}

/// A deck heaving 0.5 m with an 8 s period, from 8 phases: with the boat's heave estimate
/// every algorithm meets the deck within the touchdown limit, relative to the deck; the
/// thesis's flat-deck design breaks it in most phases (the test can fail).
#[test]
fn a_heaving_deck_is_met_within_the_limit_in_every_phase() {
    let c = Config::default();
    let rows = rendezvous_bench::heave(&c, &Algorithm::ALL, 8, 0.5, 8.0, 0.0, &|| {}).unwrap();
    let limit = c.uav.wmin_land_mps;
    for r in &rows {
        let what = format!("{} {:?} phase {:.2}", r.algorithm, r.design, r.phase_rad);
        match r.design {
            rendezvous_bench::DeckDesign::HeaveAware => {
                assert!(r.landed, "{what}: did not land");
                assert!(
                    r.max_safety_violation_m <= SAFE_M,
                    "{what}: violation {}",
                    r.max_safety_violation_m
                );
                let w = r.contact_speed_mps.expect("a contact");
                assert!((limit..=0.0).contains(&w), "{what}: contact at {w:+.3} m/s");
                assert!(r.within_limits, "{what}");
                assert!(
                    r.touchdown_distance_m.is_some_and(|d| d <= 0.05),
                    "{what}: {:?} m off",
                    r.touchdown_distance_m
                );
            }
            rendezvous_bench::DeckDesign::FlatDeck => {}
        }
    }
    for a in Algorithm::ALL {
        let broken = rows
            .iter()
            .filter(|r| r.algorithm == a && r.design == rendezvous_bench::DeckDesign::FlatDeck)
            .filter(|r| !r.within_limits)
            .count();
        assert!(
            broken >= 5,
            "{a}: the flat-deck design broke the limit in only {broken} of 8 phases"
        );
    }
    // The same with the drone told a heave frequency 5 % off either way (issue 14 §4: "ω off
    // by 5 %"): still within the limit in every phase.
    for omega_error in [0.05, -0.05] {
        let rows =
            rendezvous_bench::heave(&c, &Algorithm::ALL, 8, 0.5, 8.0, omega_error, &|| {}).unwrap();
        for r in rows
            .iter()
            .filter(|r| r.design == rendezvous_bench::DeckDesign::HeaveAware)
        {
            assert!(
                r.within_limits && r.max_safety_violation_m <= SAFE_M,
                "ω off by {omega_error}: {r:?}"
            );
        }
    }
}

/// The boat's own objective (issue 14 §5): the more the boat weights its course, the less it
/// leaves it and the longer the drone takes; every landing stays safe.
#[test]
fn the_boats_course_trades_landing_time_for_staying_on_course() {
    let c = Config::default();
    let rows = rendezvous_bench::course(&c, &Algorithm::ALL, &[0.0, 1000.0], [1.0, 0.0], &|| {})
        .unwrap()
        .rows;
    for a in Algorithm::ALL {
        let of = |w: f64| {
            rows.iter()
                .find(|r| r.algorithm == a && r.course_weight == w)
                .unwrap()
        };
        let (free, keen) = (of(0.0), of(1000.0));
        for r in [free, keen] {
            assert!(r.landed, "{a} weight {}: did not land", r.course_weight);
            assert!(
                r.max_safety_violation_m <= SAFE_M,
                "{a}: violation {}",
                r.max_safety_violation_m
            );
            assert!(
                r.touchdown_distance_m.is_some_and(|d| d <= 0.1),
                "{a}: {:?}",
                r.touchdown_distance_m
            );
        }
        assert!(
            keen.course_position_error_m < 0.5 * free.course_position_error_m,
            "{a}: off course {:.2} m keen vs {:.2} m free",
            keen.course_position_error_m,
            free.course_position_error_m
        );
        assert!(
            keen.course_speed_error_rms_mps < free.course_speed_error_rms_mps,
            "{a}: speed error {:.3} vs {:.3}",
            keen.course_speed_error_rms_mps,
            free.course_speed_error_rms_mps
        );
    }
}

/// Cascading's descent guard follows its plan (issue 32): on the thesis start the drone is
/// below hs within 0.5 s of coming within ds, where the guard on the distance now (or after
/// both coasted) held it above hs for a second (within ds at 6.40 s, below hs at 7.40 s, a
/// 14.75 s landing). What is left over the bound is the boat's course weight
/// (docs/performance.md, "Where cascading's 2.05 s went").
#[test]
fn cascadings_guard_lets_the_drone_reach_hs_as_its_plan_enters_ds() {
    let (c, o) = thesis(Algorithm::Cascading, 260, 500);
    let (s, rows) = fly(&c, &o);
    assert_safe_landing(&s, &rows, "cascading N=260");
    let g = &c.safety;
    let within = rows
        .iter()
        .find(|r| r.d_m <= g.ds_m)
        .expect("within ds")
        .t_s;
    let below = rows
        .iter()
        .find(|r| r.uav_h < g.hs_m)
        .expect("below hs")
        .t_s;
    eprintln!(
        "cascading: within ds at {within:.2} s, below hs at {below:.2} s, landed in {:.2} s",
        s.landing_time_s.unwrap()
    );
    assert!(
        below - within <= 0.5,
        "held above hs for {:.2} s",
        below - within
    );
    // The bound is 12.70 s; 1.161× before the guard's path rule, 1.102× with it.
    assert!(
        s.landing_time_s.unwrap() <= 1.11 * 12.70,
        "{:?}",
        s.landing_time_s
    );
    // The guard still acts: on the approach to hs outside ds.
    assert!(rows.iter().any(|r| r.uav_guarded && r.d_m > g.ds_m));
}
