//! The structure-exploiting solver (`qp::riccati`) against clarabel, the reference, on the
//! same problems: random and scenario instances of all three problem shapes agree to 1e-6
//! in objective (relative) and 1e-4 in the first input; iteration limits, inconsistent
//! bounds and non-finite data are reported as such, never as a solution.

#![allow(clippy::needless_range_loop)]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rendezvous_core::config::Config;
use rendezvous_core::control::{ControlParams, DriverOptions};
use rendezvous_core::plan::VerticalState;
use rendezvous_core::qp::horizontal::{CentralisedAxisQp, TrackingAxisQp};
use rendezvous_core::qp::riccati::{OcpData, OcpSolver};
use rendezvous_core::qp::vertical::VerticalQp;
use rendezvous_core::qp::{QpError, QpSettings, SolveInfo, SolveStatus, SolverKind};

fn params() -> ControlParams {
    ControlParams::new(
        &Config::default(),
        DriverOptions {
            solver_time_limit: false,
            stopwatch: None,
        },
    )
    .unwrap()
}

/// The reference runs with tightened tolerances: at clarabel's defaults (gap 1e-8
/// relative) its first input can be 3e-4 off on flat problems, where ours is closer.
fn settings(p: &ControlParams, kind: SolverKind) -> QpSettings {
    QpSettings {
        kind,
        tolerance: (kind == SolverKind::Clarabel).then_some(1e-12),
        max_iterations: 200,
        ..p.solver
    }
}

/// The vertical problem of `p` at horizon `n` for `kind`.
fn vertical_qp(p: &ControlParams, n: usize, kind: SolverKind) -> VerticalQp {
    VerticalQp::new(
        n,
        &p.models.uav_v,
        &p.geometry,
        p.wmax,
        &p.vertical_weights,
        p.constraints,
        settings(p, kind),
    )
    .unwrap()
}

/// The centralised problem of `p` on `axis` at horizon `n` for `kind`.
fn centralised_qp(p: &ControlParams, n: usize, axis: usize, kind: SolverKind) -> CentralisedAxisQp {
    CentralisedAxisQp::new(
        n,
        &p.uav.axes[axis],
        &p.usv.axes[axis],
        &p.centralised_weights[axis],
        p.constraints,
        settings(p, kind),
    )
    .unwrap()
}

fn agree(what: &str, a: &SolveInfo, b: &SolveInfo, ua: f64, ub: f64) {
    assert_eq!(a.status, SolveStatus::Solved, "{what}: riccati {a:?}");
    let rel = (a.objective - b.objective).abs() / (1.0 + b.objective.abs());
    assert!(
        rel <= 1e-6,
        "{what}: objectives {} (riccati) vs {} (clarabel), rel {rel:.2e}",
        a.objective,
        b.objective
    );
    assert!((ua - ub).abs() <= 1e-4, "{what}: first inputs {ua} vs {ub}");
}

#[test]
fn centralised_problems_agree_with_clarabel() {
    let p = params();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for n in [10, 68, 150] {
        for trial in 0..8 {
            let axis = trial % 2;
            let make = |kind| centralised_qp(&p, n, axis, kind);
            let (mut fast, mut reference) = (make(SolverKind::Riccati), make(SolverKind::Clarabel));
            // Some start beyond the speed box, so that soft constraints are active.
            let uav = [rng.random_range(-40.0..40.0), rng.random_range(-4.0..4.0)];
            let usv = [rng.random_range(-40.0..40.0), rng.random_range(-3.0..3.0)];
            let a = fast.solve(uav, usv).unwrap();
            let b = reference.solve(uav, usv).unwrap();
            let what = format!("centralised N={n} trial {trial} from {uav:?} {usv:?}");
            agree(
                &what,
                &a,
                &b,
                fast.uav_inputs()[0],
                reference.uav_inputs()[0],
            );
            assert!(
                (fast.usv_inputs()[0] - reference.usv_inputs()[0]).abs() <= 1e-4,
                "{what}: boat input"
            );
        }
    }
}

#[test]
fn tracking_problems_agree_with_clarabel() {
    let p = params();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for n in [10, 79, 260] {
        for trial in 0..8 {
            let v = &p.uav.axes[trial % 2];
            let w = &p.uav_weights[trial % 2];
            let make =
                |kind| TrackingAxisQp::new(n, v, w, p.constraints, settings(&p, kind)).unwrap();
            let (mut fast, mut reference) = (make(SolverKind::Riccati), make(SolverKind::Clarabel));
            // A boat plan: start, speed and a turn in its acceleration.
            let (mut pos, mut vel) = (rng.random_range(-30.0..30.0), rng.random_range(-2.5..2.5));
            let acc = rng.random_range(-0.5..0.5);
            let reference_plan: Vec<[f64; 2]> = (0..=n)
                .map(|i| {
                    let s = [pos, vel];
                    let a = if i > n / 2 { -acc } else { acc };
                    pos += vel * p.ts;
                    vel += a * p.ts;
                    s
                })
                .collect();
            let x0 = [rng.random_range(-30.0..30.0), rng.random_range(-4.0..4.0)];
            let a = fast.solve(x0, &reference_plan).unwrap();
            let b = reference.solve(x0, &reference_plan).unwrap();
            agree(
                &format!("tracking N={n} trial {trial}"),
                &a,
                &b,
                fast.inputs()[0],
                reference.inputs()[0],
            );
        }
    }
}

#[test]
fn vertical_problems_agree_with_clarabel() {
    let p = params();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for n in [10, 68, 260] {
        for trial in 0..8 {
            let make = |kind| vertical_qp(&p, n, kind);
            let (mut fast, mut reference) = (make(SolverKind::Riccati), make(SolverKind::Clarabel));
            // Distance closing from d0 at a random rate, sometimes reaching the zone.
            let d0 = rng.random_range(0.0..12.0);
            let rate = rng.random_range(0.0..3.0);
            let d: Vec<f64> = (0..=n)
                .map(|i| (d0 - rate * i as f64 * p.ts).abs())
                .collect();
            // Sometimes inside the cone already (soft safety rows active).
            let x0 = VerticalState {
                h: rng.random_range(0.2..8.0),
                w: rng.random_range(-1.0..1.0),
            };
            let a = fast.solve(x0, &d).unwrap();
            let b = reference.solve(x0, &d).unwrap();
            agree(
                &format!("vertical N={n} trial {trial} from {x0:?}, d0 {d0:.2}, rate {rate:.2}"),
                &a.info,
                &b.info,
                a.trajectory.inputs[0],
                b.trajectory.inputs[0],
            );
            assert_eq!(a.stages_in_zone, b.stages_in_zone);
        }
    }
}

#[test]
fn vertical_problems_on_a_heaving_deck_agree_with_clarabel() {
    let p = params();
    let w = std::f64::consts::TAU / 8.0;
    for n in [20, 68] {
        for (trial, phase) in [0.0, 1.0, 2.5, 4.0, 5.5].into_iter().enumerate() {
            let deck = rendezvous_core::heave::DeckMotion {
                t_s: 0.0,
                mean_m: 0.0,
                z_m: 0.5 * f64::sin(phase),
                vz_mps: 0.5 * w * f64::cos(phase),
                omega_rps: w,
                sigma_m: 0.02,
            };
            let profile =
                rendezvous_core::control::planner::deck_profile(Some(&deck), 0.0, p.ts, n);
            let make = |kind| {
                let mut q = vertical_qp(&p, n, kind);
                q.set_deck(profile.clone());
                q
            };
            let (mut fast, mut reference) = (make(SolverKind::Riccati), make(SolverKind::Clarabel));
            let d: Vec<f64> = (0..=n).map(|i| (3.0 - 0.08 * i as f64).abs()).collect();
            let x0 = VerticalState {
                h: 2.0 + 0.3 * trial as f64,
                w: -0.2,
            };
            let a = fast.solve(x0, &d).unwrap();
            let b = reference.solve(x0, &d).unwrap();
            agree(
                &format!("heaving vertical N={n} phase {phase}"),
                &a.info,
                &b.info,
                a.trajectory.inputs[0],
                b.trajectory.inputs[0],
            );
        }
    }
}

#[test]
fn the_boats_course_objective_agrees_with_clarabel() {
    let mut config = Config::default();
    config.usv.course_mps = [1.0, -0.5];
    config.usv.course_weight = 2.0;
    config.validate().unwrap();
    let p = ControlParams::new(
        &config,
        DriverOptions {
            solver_time_limit: false,
            stopwatch: None,
        },
    )
    .unwrap();
    let n = 68;
    for axis in 0..2 {
        let make = |kind| {
            TrackingAxisQp::new(
                n,
                &p.usv.axes[axis],
                &p.usv_weights[axis],
                p.constraints,
                settings(&p, kind),
            )
            .unwrap()
        };
        let (mut fast, mut reference) = (make(SolverKind::Riccati), make(SolverKind::Clarabel));
        let r: Vec<[f64; 2]> = (0..=n).map(|i| [3.0 - 0.02 * i as f64, -0.4]).collect();
        let a = fast.solve([0.0, 0.5], &r).unwrap();
        let b = reference.solve([0.0, 0.5], &r).unwrap();
        agree(
            &format!("boat tracking with course, axis {axis}"),
            &a,
            &b,
            fast.inputs()[0],
            reference.inputs()[0],
        );
        let make = |kind| centralised_qp(&p, n, axis, kind);
        let (mut fast, mut reference) = (make(SolverKind::Riccati), make(SolverKind::Clarabel));
        let a = fast.solve([0.0, 0.0], [25.0, 0.8]).unwrap();
        let b = reference.solve([0.0, 0.0], [25.0, 0.8]).unwrap();
        agree(
            &format!("centralised with course, axis {axis}"),
            &a,
            &b,
            fast.usv_inputs()[0],
            reference.usv_inputs()[0],
        );
    }
}

#[test]
fn the_thesis_start_agrees_at_long_horizons() {
    let p = params();
    for n in [300, 1000] {
        let make = |kind| centralised_qp(&p, n, 0, kind);
        let (mut fast, mut reference) = (make(SolverKind::Riccati), make(SolverKind::Clarabel));
        let a = fast.solve([0.0, 0.0], [30.0, 0.0]).unwrap();
        let b = reference.solve([0.0, 0.0], [30.0, 0.0]).unwrap();
        agree(
            &format!("thesis start N={n}"),
            &a,
            &b,
            fast.uav_inputs()[0],
            reference.uav_inputs()[0],
        );
        // The whole plan, not just its first input.
        for (x, y) in fast.uav_states().iter().zip(reference.uav_states()) {
            assert!((x[0] - y[0]).abs() < 1e-3 && (x[1] - y[1]).abs() < 1e-3);
        }
    }
}

#[test]
fn iteration_limits_are_reported_not_hidden() {
    let p = params();
    let tight = QpSettings {
        max_iterations: 2,
        ..settings(&p, SolverKind::Riccati)
    };
    let mut qp = CentralisedAxisQp::new(
        68,
        &p.uav.axes[0],
        &p.usv.axes[0],
        &p.centralised_weights[0],
        p.constraints,
        tight,
    )
    .unwrap();
    match qp.solve([0.0, 0.0], [30.0, 0.0]) {
        Err(QpError::Failed {
            status: SolveStatus::MaxIterations,
            iterations: 2,
        }) => {}
        other => panic!("expected an iteration-limit failure, got {other:?}"),
    }
    let mut timed = CentralisedAxisQp::new(
        2000,
        &p.uav.axes[0],
        &p.usv.axes[0],
        &p.centralised_weights[0],
        p.constraints,
        QpSettings {
            time_limit_s: 1e-9,
            stopwatch: Some(rendezvous_daemon::clock::STOPWATCH),
            ..settings(&p, SolverKind::Riccati)
        },
    )
    .unwrap();
    assert!(matches!(
        timed.solve([0.0, 0.0], [30.0, 0.0]),
        Err(QpError::Failed {
            status: SolveStatus::MaxTime,
            ..
        })
    ));
    // Without the driver's stopwatch the core has no clock: the limit cannot apply.
    let mut untimed = CentralisedAxisQp::new(
        2000,
        &p.uav.axes[0],
        &p.usv.axes[0],
        &p.centralised_weights[0],
        p.constraints,
        QpSettings {
            time_limit_s: 1e-9,
            stopwatch: None,
            ..settings(&p, SolverKind::Riccati)
        },
    )
    .unwrap();
    assert!(!matches!(
        untimed.solve([0.0, 0.0], [30.0, 0.0]),
        Err(QpError::Failed {
            status: SolveStatus::MaxTime,
            ..
        })
    ));
}

#[test]
fn inconsistent_bounds_and_bad_data_are_refused() {
    let mut data = OcpData::<2, 1, 2>::new(
        5,
        nalgebra::Matrix2::new(1.0, 0.05, 0.0, 1.0),
        nalgebra::Vector2::new(0.0, 0.05),
    );
    data.rho = 10.0;
    data.u_lo[0] = 1.0;
    data.u_hi[0] = -1.0;
    let mut solver = OcpSolver::new(5, QpSettings::default());
    assert!(matches!(
        solver.solve(&data),
        Err(QpError::Failed {
            status: SolveStatus::PrimalInfeasible,
            ..
        })
    ));
    data.u_lo[0] = -1.0;
    data.u_hi[0] = 1.0;
    data.x0[0] = f64::NAN;
    assert_eq!(
        solver.solve(&data),
        Err(QpError::NonFiniteInput("initial state"))
    );
    data.x0[0] = 0.0;
    data.d.pop();
    assert!(matches!(solver.solve(&data), Err(QpError::Update(_))));
}

#[test]
fn a_solution_satisfies_its_constraints_and_optimality() {
    // A small problem checked from first principles: bounds hold, and no feasible
    // perturbation of one input lowers the cost.
    let n = 20;
    let mut data = OcpData::<2, 1, 2>::new(
        n,
        nalgebra::Matrix2::new(1.0, 0.05, 0.0, 0.975),
        nalgebra::Vector2::new(0.00125, 0.05),
    );
    for i in 0..=n {
        data.q[i] = nalgebra::Matrix2::new(2.0, 0.0, 0.0, 0.2);
        data.d[i] = nalgebra::Vector2::new(1.0, 1.0);
    }
    data.c = [
        nalgebra::Vector2::new(0.0, 1.0),
        nalgebra::Vector2::new(0.0, -1.0),
    ];
    data.r = nalgebra::Matrix1::new(0.1);
    data.u_lo[0] = -2.0;
    data.u_hi[0] = 2.0;
    data.rho = 100.0;
    data.x0 = nalgebra::Vector2::new(5.0, 0.0);
    let mut solver = OcpSolver::new(n, QpSettings::default());
    let info = solver.solve(&data).unwrap();
    let u: Vec<f64> = solver.inputs().iter().map(|u| u[0]).collect();
    assert!(u.iter().all(|u| (-2.0 - 1e-9..=2.0 + 1e-9).contains(u)));
    let cost = |u: &[f64]| {
        let mut x = data.x0;
        let mut f = 0.0;
        for i in 0..=n {
            f += 0.5 * x.dot(&(data.q[i] * x));
            f += data.rho * ((x[1] - 1.0).max(0.0) + (-x[1] - 1.0).max(0.0));
            if i < n {
                f += 0.5 * 0.1 * u[i] * u[i];
                x = data.a * x + data.b * u[i];
            }
        }
        f
    };
    assert!((cost(&u) - info.objective).abs() < 1e-6 * (1.0 + info.objective.abs()));
    for i in 0..n {
        for h in [1e-3, -1e-3] {
            let mut v = u.clone();
            v[i] = (v[i] + h).clamp(-2.0, 2.0);
            assert!(
                cost(&v) >= cost(&u) - 1e-7,
                "input {i} moved by {h} lowers the cost"
            );
        }
    }
}

/// Receding horizon: each solve starts one step on from the last one's prediction (plus a
/// velocity disturbance of up to 0.01 m/s per step). The warm-started solver gives the cold
/// solver's answers, in fewer iterations overall — the reason it is on by default
/// (measured here: 709 against 1052 iterations over 60 steps).
#[test]
fn warm_starts_agree_with_cold_starts_and_save_iterations() {
    let p = params();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let make = |warm_start| {
        CentralisedAxisQp::new(
            150,
            &p.uav.axes[0],
            &p.usv.axes[0],
            &p.centralised_weights[0],
            p.constraints,
            QpSettings {
                warm_start,
                ..settings(&p, SolverKind::Riccati)
            },
        )
        .unwrap()
    };
    let (mut warm, mut cold) = (make(true), make(false));
    let (mut uav, mut usv) = ([0.0, 0.0], [30.0, 1.0]);
    let (mut warm_iterations, mut cold_iterations) = (0, 0);
    for step in 0..60 {
        let a = warm.solve(uav, usv).unwrap();
        let b = cold.solve(uav, usv).unwrap();
        warm_iterations += a.iterations;
        cold_iterations += b.iterations;
        agree(
            &format!("step {step}"),
            &a,
            &b,
            warm.uav_inputs()[0],
            cold.uav_inputs()[0],
        );
        let (x, y) = (cold.uav_states()[1], cold.usv_states()[1]);
        uav = [x[0], x[1] + rng.random_range(-0.01..0.01)];
        usv = [y[0], y[1] + rng.random_range(-0.01..0.01)];
    }
    assert!(
        (warm_iterations as f64) < 0.8 * cold_iterations as f64,
        "warm {warm_iterations} vs cold {cold_iterations} iterations"
    );
}

/// A warm start from a very different problem (a jump in the state and the distance
/// profile) still converges to the cold answer: the shifted iterate is only a start.
#[test]
fn a_warm_start_after_a_jump_still_finds_the_optimum() {
    let p = params();
    let n = 100;
    let make = |warm_start| {
        VerticalQp::new(
            n,
            &p.models.uav_v,
            &p.geometry,
            p.wmax,
            &p.vertical_weights,
            p.constraints,
            QpSettings {
                warm_start,
                ..settings(&p, SolverKind::Riccati)
            },
        )
        .unwrap()
    };
    let (mut warm, mut cold) = (make(true), make(false));
    let far: Vec<f64> = (0..=n).map(|i| (12.0 - 0.1 * i as f64).abs()).collect();
    let near: Vec<f64> = (0..=n).map(|i| 0.5 + 0.01 * i as f64).collect();
    let x_far = VerticalState { h: 8.0, w: 0.0 };
    let x_near = VerticalState { h: 0.4, w: -0.8 };
    warm.solve(x_far, &far).unwrap();
    let a = warm.solve(x_near, &near).unwrap();
    let b = cold.solve(x_near, &near).unwrap();
    agree(
        "after a jump",
        &a.info,
        &b.info,
        a.trajectory.inputs[0],
        b.trajectory.inputs[0],
    );
}

/// The Δu cost on the first move (`weights.rdh`, `rdb`, `rdv`): both solvers agree on
/// problems whose previous input is the last solve's, and the first input moves less from it
/// than without the cost.
#[test]
fn first_move_costs_agree_with_clarabel_and_damp_the_change() {
    let mut p = params();
    for a in 0..2 {
        p.uav.axes[a].rd = 0.5;
        p.usv.axes[a].rd = 0.5;
    }
    p.vertical_weights.rdv = 0.5;
    let plain = params();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for trial in 0..6 {
        let n = [10, 68, 150][trial % 3];
        let axis = trial % 2;
        let make = |p: &ControlParams, kind| centralised_qp(p, n, axis, kind);
        let (mut fast, mut reference, mut undamped) = (
            make(&p, SolverKind::Riccati),
            make(&p, SolverKind::Clarabel),
            make(&plain, SolverKind::Riccati),
        );
        let uav = [rng.random_range(-40.0..40.0), rng.random_range(-4.0..4.0)];
        let usv = [rng.random_range(-40.0..40.0), rng.random_range(-3.0..3.0)];
        fast.solve(uav, usv).unwrap();
        reference.solve(uav, usv).unwrap();
        let previous = fast.previous_inputs();
        assert!((previous[0] - fast.uav_inputs()[0]).abs() < 1e-12);
        // The next start: the other way, so the undamped plan would reverse.
        let uav2 = [-uav[0], -uav[1]];
        let a = fast.solve(uav2, usv).unwrap();
        let b = reference.solve(uav2, usv).unwrap();
        let what = format!("centralised Δu N={n} trial {trial}");
        agree(
            &what,
            &a,
            &b,
            fast.uav_inputs()[0],
            reference.uav_inputs()[0],
        );
        undamped.solve(uav2, usv).unwrap();
        assert!(
            (fast.uav_inputs()[0] - previous[0]).abs()
                <= (undamped.uav_inputs()[0] - previous[0]).abs() + 1e-6,
            "{what}: the first move changed more with the Δu cost ({} -> {}) than without ({})",
            previous[0],
            fast.uav_inputs()[0],
            undamped.uav_inputs()[0]
        );

        let v = &p.uav.axes[axis];
        let w = &p.uav_weights[axis];
        let make_t =
            |kind| TrackingAxisQp::new(n, v, w, p.constraints, settings(&p, kind)).unwrap();
        let (mut fast, mut reference) = (make_t(SolverKind::Riccati), make_t(SolverKind::Clarabel));
        let plan: Vec<[f64; 2]> = (0..=n).map(|i| [i as f64 * 0.1, 2.0]).collect();
        let x0 = [rng.random_range(-30.0..30.0), rng.random_range(-4.0..4.0)];
        fast.solve(x0, &plan).unwrap();
        reference.solve(x0, &plan).unwrap();
        let a = fast.solve([-x0[0], -x0[1]], &plan).unwrap();
        let b = reference.solve([-x0[0], -x0[1]], &plan).unwrap();
        agree(
            &format!("tracking Δu N={n} trial {trial}"),
            &a,
            &b,
            fast.inputs()[0],
            reference.inputs()[0],
        );

        let make_v = |kind| vertical_qp(&p, n, kind);
        let (mut fast, mut reference) = (make_v(SolverKind::Riccati), make_v(SolverKind::Clarabel));
        let d: Vec<f64> = (0..=n)
            .map(|i| (3.0 - 2.0 * i as f64 * p.ts).abs())
            .collect();
        let x0 = VerticalState {
            h: rng.random_range(0.5..8.0),
            w: rng.random_range(-1.0..1.0),
        };
        fast.solve(x0, &d).unwrap();
        reference.solve(x0, &d).unwrap();
        let x1 = VerticalState { h: x0.h, w: -x0.w };
        let a = fast.solve(x1, &d).unwrap();
        let b = reference.solve(x1, &d).unwrap();
        agree(
            &format!("vertical Δu N={n} trial {trial}"),
            &a.info,
            &b.info,
            a.trajectory.inputs[0],
            b.trajectory.inputs[0],
        );
    }
}

/// The kernel the benchmark times (`OcpSolver::kernel_step`: one factorisation and one
/// Newton solve) works on the problem's own data, leaves the iterate where it was, so that
/// timing it over and over times the same work, and refuses data of another horizon; a
/// solve after it is the solve without it.
#[test]
fn the_benchmarked_kernel_leaves_the_iterate_and_the_solve_unchanged() {
    let p = params();
    let n = 68;
    let mut qp = centralised_qp(&p, n, 0, SolverKind::Riccati);
    qp.load([0.0, 0.0], [30.0, 0.0]).unwrap();
    let data = qp.riccati_data().expect("the Riccati backend").clone();
    let mut solver = OcpSolver::new(n, settings(&p, SolverKind::Riccati));
    solver.kernel_start(&data);
    let start = solver.states().to_vec();
    for _ in 0..3 {
        assert!(solver.kernel_step(&data));
        assert_eq!(solver.states(), &start[..]);
    }
    let mut other = OcpSolver::new(n + 1, settings(&p, SolverKind::Riccati));
    assert!(!other.kernel_step(&data), "another horizon's solver");
    let after = solver.solve(&data).unwrap();
    let fresh = OcpSolver::new(n, settings(&p, SolverKind::Riccati))
        .solve(&data)
        .unwrap();
    assert_eq!(after.iterations, fresh.iterations);
    assert_eq!(after.objective, fresh.objective);
}
