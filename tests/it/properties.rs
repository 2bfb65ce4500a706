//! Property tests (proptest): configuration and scenario parsing, and the QPs' in-place data
//! updates.
//!
//! - Any value of any type at any key of the configuration (or of a SITL scenario) is either
//!   accepted — and then it is what the parsed configuration holds — or refused with an
//!   error that names the key; arbitrary text never panics the parser.
//! - A QP object that has solved other problems before, updated in place (clarabel: `b`,
//!   `q` and P's values pushed; Riccati: its data and, with warm starts, the previous
//!   solution), gives the solution a freshly built object gives; data with a NaN is refused
//!   with an error and does not poison the next solve.
//! - Cheaper, so they run by the ten million: after any sequence of in-place loads (some
//!   refused for NaN, infinity or a wrong length), a QP object of any horizon holds bit for
//!   bit the data a freshly built object holds after only the last good load, and a load
//!   refused for its length changes nothing. These check the update code itself — every
//!   entry a solve reads is rewritten, none is left over from an earlier problem — without
//!   paying for a solve.

use proptest::prelude::*;
use proptest::test_runner::Config as ProptestConfig;
use rendezvous_core::config::{Config, ConfigError};
use rendezvous_core::control::{ControlParams, DriverOptions};
use rendezvous_core::plan::VerticalState;
use rendezvous_core::qp::horizontal::{CentralisedAxisQp, TrackingAxisQp};
use rendezvous_core::qp::vertical::VerticalQp;
use rendezvous_core::qp::{DataSnapshot, QpError, QpSettings, SolveStatus, SolverKind};
use rendezvous_sitl::Scenario;

/// Cases per property: `default`, or `RENDEZVOUS_PROPTEST_CASES` for long runs
/// (docs/reliability.md records them).
fn cases(default: u32) -> u32 {
    std::env::var("RENDEZVOUS_PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

const DEFAULT_TOML: &str = include_str!("../../config/default.toml");
const THESIS_SCENARIO: &str = include_str!("../../sitl/thesis.toml");

/// Dotted paths of every non-table value in a TOML document.
fn leaf_paths(text: &str) -> Vec<String> {
    fn walk(prefix: &str, t: &toml::Table, out: &mut Vec<String>) {
        for (k, v) in t {
            let path = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            match v {
                toml::Value::Table(inner) => walk(&path, inner, out),
                _ => out.push(path),
            }
        }
    }
    let mut out = Vec::new();
    walk("", &toml::from_str(text).unwrap(), &mut out);
    out
}

/// A TOML value of any type, weighted toward numbers (NaN, infinities and extremes included).
fn any_value() -> impl Strategy<Value = toml::Value> {
    let float = prop_oneof![
        any::<f64>(),
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(0.0),
        Just(-1.0),
        -1e3..1e3f64,
    ];
    let leaf = prop_oneof![
        4 => float.prop_map(toml::Value::Float),
        2 => any::<i64>().prop_map(toml::Value::Integer),
        1 => (-5i64..5000).prop_map(toml::Value::Integer),
        1 => any::<bool>().prop_map(toml::Value::Boolean),
        1 => "[a-z_]{0,12}".prop_map(toml::Value::String),
    ];
    leaf.prop_recursive(2, 16, 4, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..5).prop_map(toml::Value::Array),
            prop::collection::btree_map("[a-z]{1,4}", inner, 0..3)
                .prop_map(|m| toml::Value::Table(m.into_iter().collect())),
        ]
    })
}

/// `{path = value}` as TOML text, the path's tables nested.
fn overlay(path: &str, value: toml::Value) -> String {
    let mut parts: Vec<&str> = path.split('.').collect();
    let last = parts.pop().unwrap();
    let mut v = toml::Table::new();
    v.insert(last.to_string(), value);
    while let Some(p) = parts.pop() {
        let mut outer = toml::Table::new();
        outer.insert(p.to_string(), toml::Value::Table(v));
        v = outer;
    }
    toml::to_string(&v).unwrap()
}

fn non_finite(v: &toml::Value) -> bool {
    match v {
        toml::Value::Float(x) => !x.is_finite(),
        toml::Value::Array(a) => a.iter().any(non_finite),
        toml::Value::Table(t) => t.values().any(non_finite),
        _ => false,
    }
}

fn lookup<'a>(v: &'a toml::Value, path: &str) -> Option<&'a toml::Value> {
    path.split('.').try_fold(v, |v, k| v.get(k))
}

/// Equal as numbers where both are numbers (an integer written for a float is fine).
fn same(a: &toml::Value, b: &toml::Value) -> bool {
    match (a, b) {
        (toml::Value::Array(x), toml::Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(a, b)| same(a, b))
        }
        _ => match (
            a.as_float().or(a.as_integer().map(|i| i as f64)),
            b.as_float().or(b.as_integer().map(|i| i as f64)),
        ) {
            (Some(x), Some(y)) => x == y || (x.is_nan() && y.is_nan()),
            _ => a == b,
        },
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(512), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn any_value_at_any_config_key_is_taken_or_refused_by_name(
        index in any::<prop::sample::Index>(),
        value in any_value(),
    ) {
        static PATHS: std::sync::OnceLock<Vec<String>> = std::sync::OnceLock::new();
        let path = index.get(PATHS.get_or_init(|| leaf_paths(DEFAULT_TOML))).clone();
        let text = overlay(&path, value.clone());
        match Config::from_toml_str(&text, "prop.toml") {
            Ok(c) => {
                prop_assert!(!non_finite(&value), "{path} = {value} accepted");
                let back = toml::Value::try_from(&c).unwrap();
                let held = lookup(&back, &path);
                prop_assert!(
                    held.is_some_and(|h| same(h, &value)),
                    "{path} = {value} accepted, but the configuration holds {held:?}"
                );
                prop_assert!(c.validate().is_ok());
            }
            Err(ConfigError::Schema { message, .. }) => {
                prop_assert!(
                    message.contains(&format!("`{path}")),
                    "{path} = {value}: the message does not name the key: {message}"
                );
            }
            Err(ConfigError::Invalid { key, reason, .. }) => {
                // Either the key itself, or the other half of a relation it broke: in the
                // same table (dl < ds, …) or naming it in the reason (the lost-telemetry
                // climb rate must not exceed uav.wmax_mps, …).
                let table = path.rsplit_once('.').map_or("", |(t, _)| t);
                prop_assert!(
                    key == path
                        || key.starts_with(&format!("{path}["))
                        || key.starts_with(table)
                        || reason.contains(&path),
                    "{path} = {value}: refused naming `{key}` ({reason})"
                );
            }
            Err(other) => prop_assert!(false, "{path} = {value}: unexpected error {other}"),
        }
    }

    #[test]
    fn any_value_at_any_scenario_key_is_taken_or_refused_by_name(
        index in any::<prop::sample::Index>(),
        value in any_value(),
    ) {
        static PATHS: std::sync::OnceLock<Vec<String>> = std::sync::OnceLock::new();
        let path = index.get(PATHS.get_or_init(|| leaf_paths(THESIS_SCENARIO))).clone();
        let mut doc: toml::Table = toml::from_str(THESIS_SCENARIO).unwrap();
        let mut parts: Vec<&str> = path.split('.').collect();
        let last = parts.pop().unwrap();
        let mut t = &mut doc;
        for p in parts {
            t = t.get_mut(p).and_then(toml::Value::as_table_mut).unwrap();
        }
        t.insert(last.to_string(), value.clone());
        let text = toml::to_string(&doc).unwrap();
        match Scenario::from_toml_str(&text, "prop.toml") {
            Ok(s) => {
                prop_assert!(!non_finite(&value), "{path} = {value} accepted");
                let back = toml::Value::try_from(&s).unwrap();
                let held = lookup(&back, &path);
                prop_assert!(
                    held.is_some_and(|h| same(h, &value)),
                    "{path} = {value} accepted, but the scenario holds {held:?}"
                );
            }
            Err(ConfigError::Schema { message, .. }) => {
                prop_assert!(
                    message.contains(&format!("`{path}")),
                    "{path} = {value}: the message does not name the key: {message}"
                );
            }
            Err(ConfigError::Invalid { key, .. }) => {
                prop_assert!(key.starts_with(&path), "{path} = {value}: refused naming `{key}`");
            }
            Err(other) => prop_assert!(false, "{path} = {value}: unexpected error {other}"),
        }
    }

    #[test]
    fn arbitrary_text_never_panics_the_parsers(text in "(\\PC|\\n|\\[|\\]|=|\"){0,200}") {
        let _ = Config::from_toml_str(&text, "prop.toml");
        let _ = Scenario::from_toml_str(&text, "prop.toml");
        let _ = Config::from_toml_str(&format!("[mpc]\n{text}"), "prop.toml");
    }
}

fn params() -> &'static ControlParams {
    static PARAMS: std::sync::OnceLock<ControlParams> = std::sync::OnceLock::new();
    PARAMS.get_or_init(|| {
        ControlParams::new(
            &Config::default(),
            DriverOptions {
                solver_time_limit: false,
                stopwatch: None,
            },
        )
        .unwrap()
    })
}

fn settings(p: &ControlParams, kind: SolverKind, warm_start: bool) -> QpSettings {
    QpSettings {
        kind,
        warm_start,
        max_iterations: 200,
        ..p.solver
    }
}

/// The three ways a problem is solved: cold Riccati, warm Riccati, clarabel; and how close
/// a reused object's first input must be to a fresh one's when it repeats the fresh one's
/// arithmetic (cold Riccati, clarabel; relative). Warm starts: [`input_tolerance`].
const KINDS: [(SolverKind, bool, f64); 3] = [
    (SolverKind::Riccati, false, 1e-9),
    (SolverKind::Riccati, true, 1e-4),
    (SolverKind::Clarabel, false, 1e-5),
];

/// Relative agreement of a reused object's optimal cost with a fresh one's.
const COST_TOLERANCE: f64 = 1e-8;

/// How far a reused object's first input may be from a fresh one's. A warm start takes
/// another path to the optimum and stops when its gap is within tolerance, which bounds the
/// distance to the optimum only through the cost's curvature: with input weight `r` the cost
/// is at least 2r-strongly convex in the inputs, so two input sequences whose costs are both
/// within ε of the optimum are within 2·√(ε/r) of each other, ε = COST_TOLERANCE·(1 + |cost|).
/// On the large costs of vehicles far apart (10⁵) that allows 0.1 m/s² and more; the
/// differences measured were 1e-3 (the costs then agree to 1e-10).
fn input_tolerance(warm: bool, tol: f64, fresh: f64, cost: f64, r: f64) -> f64 {
    let exact = tol * (1.0 + fresh.abs());
    if warm {
        exact.max(2.0 * (COST_TOLERANCE * (1.0 + cost.abs()) / r).sqrt())
    } else {
        exact
    }
}

const N: usize = 30;

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + b.abs())
}

fn axis_state(p_max: f64, v_max: f64) -> impl Strategy<Value = [f64; 2]> {
    (-p_max..p_max, -v_max..v_max).prop_map(|(p, v)| [p, v])
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(48), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn a_reused_centralised_qp_solves_like_a_fresh_one(
        states in prop::collection::vec((axis_state(40.0, 4.0), axis_state(40.0, 3.0)), 2..5),
        axis in 0usize..2,
    ) {
        let p = params();
        for (kind, warm, tol) in KINDS {
            let make = || CentralisedAxisQp::new(
                N, &p.uav.axes[axis], &p.usv.axes[axis], &p.centralised_weights[axis],
                p.constraints, settings(p, kind, warm),
            ).unwrap();
            let mut reused = make();
            for (i, &(uav, usv)) in states.iter().enumerate() {
                let a = reused.solve(uav, usv).unwrap();
                let mut fresh = make();
                let b = fresh.solve(uav, usv).unwrap();
                prop_assert_eq!(a.status, SolveStatus::Solved);
                prop_assert_eq!(b.status, SolveStatus::Solved);
                let r = p.uav.axes[axis].r.min(p.usv.axes[axis].r);
                for (x, y) in [
                    (reused.uav_inputs()[0], fresh.uav_inputs()[0]),
                    (reused.usv_inputs()[0], fresh.usv_inputs()[0]),
                ] {
                    let t = input_tolerance(warm, tol, y, b.objective, r);
                    prop_assert!((x - y).abs() <= t, "{kind:?} warm={warm} solve {i}: first input {x} vs fresh {y} (tolerance {t})");
                }
                prop_assert!(close(a.objective, b.objective, COST_TOLERANCE), "{kind:?} objective {} vs {}", a.objective, b.objective);
            }
        }
    }

    #[test]
    fn a_reused_tracking_qp_solves_like_a_fresh_one(
        starts in prop::collection::vec((axis_state(30.0, 4.0), axis_state(30.0, 2.5), -0.5..0.5f64), 2..5),
        axis in 0usize..2,
    ) {
        let p = params();
        for (kind, warm, tol) in KINDS {
            let make = || TrackingAxisQp::new(
                N, &p.uav.axes[axis], &p.uav_weights[axis], p.constraints, settings(p, kind, warm),
            ).unwrap();
            let mut reused = make();
            for (i, &(x0, [mut pos, mut vel], acc)) in starts.iter().enumerate() {
                let plan: Vec<[f64; 2]> = (0..=N).map(|_| {
                    let s = [pos, vel];
                    pos += vel * p.ts;
                    vel += acc * p.ts;
                    s
                }).collect();
                let a = reused.solve(x0, &plan).unwrap();
                let mut fresh = make();
                let b = fresh.solve(x0, &plan).unwrap();
                prop_assert_eq!(a.status, SolveStatus::Solved);
                let (x, y) = (reused.inputs()[0], fresh.inputs()[0]);
                let t = input_tolerance(warm, tol, y, b.objective, p.uav.axes[axis].r);
                prop_assert!((x - y).abs() <= t, "{kind:?} warm={warm} solve {i}: first input {x} vs fresh {y} (tolerance {t})");
                prop_assert!(close(a.objective, b.objective, COST_TOLERANCE), "{kind:?} objective {} vs {}", a.objective, b.objective);
            }
        }
    }

    #[test]
    fn a_reused_vertical_qp_solves_like_a_fresh_one(
        cases in prop::collection::vec((0.2..8.0f64, -1.0..1.0f64, 0.0..12.0f64, 0.0..3.0f64), 2..5),
    ) {
        let p = params();
        for (kind, warm, tol) in KINDS {
            let make = || VerticalQp::new(
                N, &p.models.uav_v, &p.geometry, p.wmax, &p.vertical_weights, p.constraints,
                settings(p, kind, warm),
            ).unwrap();
            let mut reused = make();
            for (i, &(h, w, d0, rate)) in cases.iter().enumerate() {
                let d: Vec<f64> = (0..=N).map(|k| (d0 - rate * k as f64 * p.ts).abs()).collect();
                let x0 = VerticalState { h, w };
                // The Δu cost remembers the last first input by design: the fresh object
                // is given the same one, so what is compared is everything else.
                let mut fresh = make();
                fresh.set_previous_input(reused.previous_input());
                let a = reused.solve(x0, &d).unwrap();
                let b = fresh.solve(x0, &d).unwrap();
                prop_assert_eq!(a.info.status, SolveStatus::Solved);
                let (x, y) = (a.trajectory.inputs[0], b.trajectory.inputs[0]);
                let t = input_tolerance(warm, tol, y, b.info.objective, p.vertical_weights.rv);
                prop_assert!((x - y).abs() <= t, "{kind:?} warm={warm} solve {i}: first input {x} vs fresh {y} (tolerance {t})");
                prop_assert!(close(a.info.objective, b.info.objective, COST_TOLERANCE), "{kind:?} objective {} vs {}", a.info.objective, b.info.objective);
                prop_assert_eq!(a.stages_in_zone, b.stages_in_zone);
            }
        }
    }

    #[test]
    fn nan_data_is_refused_and_does_not_poison_the_next_solve(
        uav in axis_state(40.0, 4.0),
        usv in axis_state(40.0, 3.0),
        which in 0usize..4,
        h in 0.2..8.0f64,
    ) {
        let p = params();
        for (kind, warm, tol) in KINDS {
            let make = || CentralisedAxisQp::new(
                N, &p.uav.axes[0], &p.usv.axes[0], &p.centralised_weights[0],
                p.constraints, settings(p, kind, warm),
            ).unwrap();
            let mut reused = make();
            let mut bad = [uav[0], uav[1], usv[0], usv[1]];
            bad[which] = f64::NAN;
            prop_assert!(reused.solve([bad[0], bad[1]], [bad[2], bad[3]]).is_err(), "{kind:?}: NaN state solved");
            reused.solve(uav, usv).unwrap();
            let mut fresh = make();
            fresh.solve(uav, usv).unwrap();
            prop_assert!(close(reused.uav_inputs()[0], fresh.uav_inputs()[0], tol));

            let make_v = || VerticalQp::new(
                N, &p.models.uav_v, &p.geometry, p.wmax, &p.vertical_weights, p.constraints,
                settings(p, kind, warm),
            ).unwrap();
            let mut v = make_v();
            let mut d = vec![5.0; N + 1];
            d[which * 7] = f64::NAN;
            prop_assert!(v.solve(VerticalState { h, w: 0.0 }, &d).is_err(), "{kind:?}: NaN distance solved");
            let good = vec![5.0; N + 1];
            let a = v.solve(VerticalState { h, w: 0.0 }, &good).unwrap();
            let b = make_v().solve(VerticalState { h, w: 0.0 }, &good).unwrap();
            prop_assert!(close(a.trajectory.inputs[0], b.trajectory.inputs[0], tol));
        }
    }
}

/// A number a load might carry: mostly finite in `-m..m`, sometimes NaN or ±infinity.
fn value(m: f64) -> impl Strategy<Value = f64> {
    prop_oneof![
        30 => -m..m,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
    ]
}

const BACKENDS: [SolverKind; 2] = [SolverKind::Riccati, SolverKind::Clarabel];

/// Horizons 1…30 (the data-update code has no special case for any length).
const MAX_N: usize = 30;

/// Runs `loads` through one object and checks it against a fresh one: a load is refused
/// exactly when `bad` says so, a load refused for its length leaves the data as it was, and
/// after the sequence the data is bit for bit a fresh object's after only the last good load.
/// (One fresh build a case, not one a load: shorter sequences are other cases.)
fn check_loads<Q, L>(
    make: impl Fn() -> Q,
    load: impl Fn(&mut Q, &L) -> Result<(), QpError>,
    snapshot: impl Fn(&Q) -> DataSnapshot,
    loads: &[(L, bool, bool)],
) -> Result<(), TestCaseError> {
    let mut reused = make();
    let mut last_good = None;
    for (i, (l, bad_value, bad_length)) in loads.iter().enumerate() {
        let before = snapshot(&reused);
        let result = load(&mut reused, l);
        if *bad_length {
            prop_assert!(
                matches!(result, Err(QpError::Update(_))),
                "load {i}: wrong length taken: {result:?}"
            );
            prop_assert!(
                snapshot(&reused).same_bits(&before),
                "load {i}: refused length changed the data"
            );
        } else if *bad_value {
            prop_assert!(result.is_err(), "load {i}: non-finite data taken");
        } else {
            prop_assert!(result.is_ok(), "load {i}: {result:?}");
            // A later refused value may leave entries half written (the next good load
            // rewrites them), so the comparison is of the data right after this load.
            last_good = Some((i, snapshot(&reused)));
        }
    }
    if let Some((i, data)) = last_good {
        let mut fresh = make();
        load(&mut fresh, &loads[i].0).unwrap();
        prop_assert!(
            data.same_bits(&snapshot(&fresh)),
            "after load {i}: in-place data differs from a fresh build's"
        );
    }
    Ok(())
}

fn any_non_finite(v: &[f64]) -> bool {
    v.iter().any(|x| !x.is_finite())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(1024), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn centralised_loads_leave_the_data_of_a_fresh_build(
        n in 1..=MAX_N,
        backend in 0usize..2,
        axis in 0usize..2,
        loads in prop::collection::vec([value(60.0), value(5.0), value(60.0), value(5.0)], 1..6),
    ) {
        let p = params();
        let kind = BACKENDS[backend];
        let make = || CentralisedAxisQp::new(
            n, &p.uav.axes[axis], &p.usv.axes[axis], &p.centralised_weights[axis],
            p.constraints, settings(p, kind, true),
        ).unwrap();
        let loads: Vec<_> = loads.into_iter().map(|s| (s, any_non_finite(&s), false)).collect();
        check_loads(make, |q, s| q.load([s[0], s[1]], [s[2], s[3]]), |q| q.data_snapshot(), &loads)?;
    }

    #[test]
    fn tracking_loads_leave_the_data_of_a_fresh_build(
        (n, loads) in (1..=MAX_N).prop_flat_map(|n| (Just(n), prop::collection::vec(
            ([value(60.0), value(5.0)], prop::collection::vec([value(60.0), value(5.0)], n..=n + 2)),
            1..6,
        ))),
        backend in 0usize..2,
        axis in 0usize..2,
    ) {
        let p = params();
        let kind = BACKENDS[backend];
        let make = || TrackingAxisQp::new(
            n, &p.uav.axes[axis], &p.uav_weights[axis], p.constraints, settings(p, kind, true),
        ).unwrap();
        let loads: Vec<_> = loads.into_iter().map(|(x0, plan)| {
            let bad_value = any_non_finite(&x0) || plan.iter().any(|s| any_non_finite(s));
            let bad_length = plan.len() != n + 1;
            ((x0, plan), bad_value, bad_length)
        }).collect();
        check_loads(make, |q, (x0, plan)| q.load(*x0, plan), |q| q.data_snapshot(), &loads)?;
    }

    #[test]
    fn vertical_loads_leave_the_data_of_a_fresh_build(
        (n, loads) in (1..=MAX_N).prop_flat_map(|n| (Just(n), prop::collection::vec(
            (value(10.0), value(2.0), prop::collection::vec(prop_oneof![
                // Distances near the zone edges matter most: the weights switch there.
                8 => 0.0..3.0f64,
                4 => 0.0..40.0f64,
                1 => value(40.0),
            ], n..=n + 2)),
            1..6,
        ))),
        backend in 0usize..2,
    ) {
        let p = params();
        let kind = BACKENDS[backend];
        let make = || VerticalQp::new(
            n, &p.models.uav_v, &p.geometry, p.wmax, &p.vertical_weights, p.constraints,
            settings(p, kind, true),
        ).unwrap();
        let loads: Vec<_> = loads.into_iter().map(|(h, w, d)| {
            let bad_value = !h.is_finite() || !w.is_finite() || any_non_finite(&d);
            let bad_length = d.len() != n + 1;
            ((VerticalState { h, w }, d), bad_value, bad_length)
        }).collect();
        check_loads(make, |q, (x0, d)| q.load(*x0, d), |q| q.data_snapshot(), &loads)?;
    }
}
