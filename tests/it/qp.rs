//! The QPs are checked independently of the solver's own claim of success: KKT residuals
//! from our copy of the data, agreement with a Riccati (LQR) solution where no constraint
//! is active, agreement with a brute-force active-set enumeration at small N, and the exact
//! penalty reproducing the hard-constrained solution.
#![allow(clippy::needless_range_loop)]

use nalgebra::{DMatrix, DVector, Matrix4, Matrix4x2};
use rendezvous_core::config::Config;
use rendezvous_core::control::{ControlParams, DriverOptions};
use rendezvous_core::plan::{PlanarState, VerticalState};
use rendezvous_core::qp::horizontal::{
    AxisVehicle, AxisWeights, CentralisedAxisQp, StateConstraints, TrackingAxisQp,
};
use rendezvous_core::qp::vertical::VerticalQp;
use rendezvous_core::qp::{Qp, QpError, QpSettings, SolveStatus};

/// These tests check the sparse formulation itself, so they run it on clarabel
/// (`tests/it/riccati.rs` checks the structured solver against it).
fn params() -> ControlParams {
    let mut config = Config::default();
    config.mpc.solver = rendezvous_core::qp::SolverKind::Clarabel;
    ControlParams::new(
        &config,
        DriverOptions {
            solver_time_limit: false,
            stopwatch: None,
        },
    )
    .unwrap()
}

fn soft(p: &ControlParams) -> StateConstraints {
    p.constraints
}

fn vertical(p: &ControlParams, n: usize, constraints: StateConstraints) -> VerticalQp {
    VerticalQp::new(
        n,
        &p.models.uav_v,
        &p.geometry,
        p.wmax,
        &p.vertical_weights,
        constraints,
        p.solver,
    )
    .unwrap()
}

fn assert_kkt(qp: &Qp, what: &str) {
    let r = qp.kkt_residuals();
    // Scale-aware: the problem data reach the soft penalty (1e5).
    assert!(r.primal < 1e-6, "{what}: primal residual {:.3e}", r.primal);
    assert!(r.dual < 1e-4, "{what}: dual residual {:.3e}", r.dual);
    assert!(r.cone < 1e-8, "{what}: cone violation {:.3e}", r.cone);
    assert!(
        r.complementarity < 1e-4 * (1.0 + r.objective.abs()),
        "{what}: complementarity {:.3e}",
        r.complementarity
    );
}

#[test]
fn centralised_horizontal_kkt_at_the_thesis_start() {
    let p = params();
    let n = p.horizon;
    for axis in 0..2 {
        let mut qp = CentralisedAxisQp::new(
            n,
            &p.uav.axes[axis],
            &p.usv.axes[axis],
            &p.centralised_weights[axis],
            soft(&p),
            p.solver,
        )
        .unwrap();
        let boat = [[30.0, 0.0], [15.0, 0.0]][axis];
        let info = qp.solve([0.0, 0.0], boat).unwrap();
        assert_eq!(info.status, SolveStatus::Solved);
        assert_kkt(qp.qp().unwrap(), "centralised horizontal");
        // The plan satisfies its own constraints (inputs hard, speeds within tolerance).
        let lim = &p.uav.axes[axis];
        assert!(qp.uav_inputs().iter().all(|a| a.abs() <= lim.amax + 1e-6));
        assert!(
            qp.uav_states()
                .iter()
                .all(|x| x[1].abs() <= lim.vmax + 1e-6)
        );
        // The vehicles are pulled toward each other: the drone accelerates toward the boat.
        assert!(qp.uav_inputs()[0] > 0.0 && qp.usv_inputs()[0] < 0.0);
    }
}

/// Finite-horizon LQR on the per-axis relative system [p, v, pb, vb] with inputs [a, ab].
fn riccati_first_input(
    uav: &AxisVehicle,
    usv: &AxisVehicle,
    w: &AxisWeights,
    n: usize,
    x0: [f64; 4],
) -> [f64; 2] {
    let mut a = Matrix4::<f64>::zeros();
    let mut b = Matrix4x2::<f64>::zeros();
    for r in 0..2 {
        for c in 0..2 {
            a[(r, c)] = uav.model.a[(r, c)];
            a[(r + 2, c + 2)] = usv.model.a[(r, c)];
        }
        b[(r, 0)] = uav.model.b[r];
        b[(r + 2, 1)] = usv.model.b[r];
    }
    let block = |m: &[[f64; 2]; 2]| {
        let mut q = Matrix4::<f64>::zeros();
        for r in 0..2 {
            for c in 0..2 {
                q[(r, c)] = m[r][c];
                q[(r + 2, c + 2)] = m[r][c];
                q[(r, c + 2)] = -m[r][c];
                q[(r + 2, c)] = -m[r][c];
            }
        }
        q
    };
    let (q, pf) = (block(&w.q), block(&w.p));
    let r = nalgebra::Matrix2::new(uav.r, 0.0, 0.0, usv.r);
    let mut p = pf;
    let mut k0 = nalgebra::Matrix2x4::zeros();
    for _ in 0..n {
        let s = r + b.transpose() * p * b;
        let k = s.try_inverse().unwrap() * b.transpose() * p * a;
        p = q + a.transpose() * p * (a - b * k);
        k0 = k;
    }
    let u = -k0 * nalgebra::Vector4::from(x0);
    [u[0], u[1]]
}

#[test]
fn centralised_horizontal_equals_lqr_when_no_constraint_is_active() {
    let p = params();
    let n = 40;
    let (uav, usv, w) = (&p.uav.axes[0], &p.usv.axes[0], &p.centralised_weights[0]);
    let mut qp = CentralisedAxisQp::new(n, uav, usv, w, soft(&p), p.solver).unwrap();
    // Small offsets keep every input and speed far from its bound.
    let x0 = [0.05, 0.01, -0.03, 0.0];
    qp.solve([x0[0], x0[1]], [x0[2], x0[3]]).unwrap();
    let lqr = riccati_first_input(uav, usv, w, n, x0);
    let qp_u = [qp.uav_inputs()[0], qp.usv_inputs()[0]];
    assert!(
        qp_u.iter()
            .chain(&lqr)
            .all(|u| u.abs() < 0.5 * uav.amax.min(usv.amax))
    );
    for i in 0..2 {
        assert!(
            (qp_u[i] - lqr[i]).abs() < 1e-5,
            "input {i}: QP {} vs Riccati {}",
            qp_u[i],
            lqr[i]
        );
    }
}

/// Minimises the condensed tracking cost over inputs `u` with |u_i| ≤ amax by enumerating
/// every active set (each input free, at its lower or at its upper bound): 3^N candidates.
fn brute_force_tracking(
    v: &AxisVehicle,
    w: &AxisWeights,
    n: usize,
    x0: [f64; 2],
    reference: &[[f64; 2]],
) -> (Vec<f64>, f64) {
    // x_i = A^i x0 + Σ_{j<i} A^{i-1-j} B u_j  →  x = F x0 + G u
    let a = DMatrix::from_column_slice(2, 2, v.model.a.as_slice());
    let b = DMatrix::from_column_slice(2, 1, v.model.b.as_slice());
    let mut g = DMatrix::<f64>::zeros(2 * (n + 1), n);
    let mut f = DMatrix::<f64>::zeros(2 * (n + 1), 2);
    let mut ai = DMatrix::<f64>::identity(2, 2);
    for i in 0..=n {
        f.view_mut((2 * i, 0), (2, 2)).copy_from(&ai);
        ai = &a * &ai;
    }
    for i in 1..=n {
        for j in 0..i {
            let mut m = DMatrix::<f64>::identity(2, 2);
            for _ in 0..(i - 1 - j) {
                m = &a * &m;
            }
            g.view_mut((2 * i, j), (2, 1)).copy_from(&(&m * &b));
        }
    }
    let mut qbar = DMatrix::<f64>::zeros(2 * (n + 1), 2 * (n + 1));
    for i in 0..=n {
        let m = if i < n { &w.q } else { &w.p };
        for r in 0..2 {
            for c in 0..2 {
                qbar[(2 * i + r, 2 * i + c)] = m[r][c];
            }
        }
    }
    let rvec: DVector<f64> =
        DVector::from_iterator(2 * (n + 1), reference.iter().flatten().copied());
    let x0v = DVector::from_column_slice(&x0);
    let free = &f * &x0v - &rvec;
    // cost(u) = (free + G u)ᵀ Q̄ (free + G u) + r uᵀu
    let h = g.transpose() * &qbar * &g + DMatrix::<f64>::identity(n, n) * v.r;
    let lin = g.transpose() * &qbar * &free;
    let cost = |u: &DVector<f64>| {
        let e = &free + &g * u;
        (e.transpose() * &qbar * &e)[0] + v.r * u.dot(u)
    };
    let mut best: Option<(DVector<f64>, f64)> = None;
    let total = 3usize.pow(n as u32);
    for code in 0..total {
        let mut c = code;
        let mut state = vec![0u8; n]; // 0 free, 1 lower, 2 upper
        for s in state.iter_mut() {
            *s = (c % 3) as u8;
            c /= 3;
        }
        let free_idx: Vec<usize> = (0..n).filter(|&i| state[i] == 0).collect();
        let mut u = DVector::<f64>::zeros(n);
        for i in 0..n {
            u[i] = match state[i] {
                1 => -v.amax,
                2 => v.amax,
                _ => 0.0,
            };
        }
        if !free_idx.is_empty() {
            // Stationarity on the free inputs: H_ff u_f = -(lin_f + H_fb u_b)
            let k = free_idx.len();
            let mut hff = DMatrix::<f64>::zeros(k, k);
            let mut rhs = DVector::<f64>::zeros(k);
            for (a_, &i) in free_idx.iter().enumerate() {
                rhs[a_] = -lin[i];
                for j in 0..n {
                    if state[j] != 0 {
                        rhs[a_] -= h[(i, j)] * u[j];
                    }
                }
                for (b_, &j) in free_idx.iter().enumerate() {
                    hff[(a_, b_)] = h[(i, j)];
                }
            }
            let sol = hff.lu().solve(&rhs).unwrap();
            for (a_, &i) in free_idx.iter().enumerate() {
                u[i] = sol[a_];
            }
        }
        if u.iter().any(|x| x.abs() > v.amax + 1e-12) {
            continue;
        }
        let c = cost(&u);
        if best.as_ref().is_none_or(|(_, bc)| c < *bc) {
            best = Some((u, c));
        }
    }
    let (u, c) = best.unwrap();
    (u.iter().copied().collect(), c)
}

#[test]
fn tracking_problem_equals_brute_force_enumeration_at_small_n() {
    let p = params();
    let n = 6;
    let v = &p.uav.axes[0];
    let w = &p.uav_weights[0];
    let mut qp = TrackingAxisQp::new(n, v, w, soft(&p), p.solver).unwrap();
    // The reference is far away: the input bounds are active for most of the horizon.
    let reference: Vec<[f64; 2]> = (0..=n).map(|i| [100.0 - 0.05 * i as f64, -1.0]).collect();
    let x0 = [0.0, 0.3];
    let info = qp.solve(x0, &reference).unwrap();
    assert_kkt(qp.qp().unwrap(), "tracking");
    let (u_bf, cost_bf) = brute_force_tracking(v, w, n, x0, &reference);
    let u_qp = qp.inputs();
    for i in 0..n {
        assert!(
            (u_qp[i] - u_bf[i]).abs() < 1e-5,
            "u[{i}]: QP {} vs brute force {}",
            u_qp[i],
            u_bf[i]
        );
    }
    assert!(
        u_bf.iter().any(|u| (u.abs() - v.amax).abs() < 1e-9),
        "the case must exercise a bound"
    );
    // The QP drops the constant rᵀQr; compare costs through the solver's objective plus it.
    let constant: f64 = reference
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let m = if i < n { &w.q } else { &w.p };
            r[0] * (m[0][0] * r[0] + m[0][1] * r[1]) + r[1] * (m[1][0] * r[0] + m[1][1] * r[1])
        })
        .sum();
    assert!(
        (info.objective + constant - cost_bf).abs() < 1e-6 * cost_bf.max(1.0),
        "objective {} vs brute force {}",
        info.objective + constant,
        cost_bf
    );
}

#[test]
fn soft_constraints_reproduce_the_hard_solution_when_it_exists() {
    let p = params();
    let n = 68;
    let (uav, usv, w) = (&p.uav.axes[0], &p.usv.axes[0], &p.centralised_weights[0]);
    let mut soft_qp = CentralisedAxisQp::new(n, uav, usv, w, soft(&p), p.solver).unwrap();
    let mut hard_qp =
        CentralisedAxisQp::new(n, uav, usv, w, StateConstraints::Hard, p.solver).unwrap();
    // Far apart: the speed boxes are active for much of the plan.
    let si = soft_qp.solve([0.0, 0.0], [30.0, 0.0]).unwrap();
    let hi = hard_qp.solve([0.0, 0.0], [30.0, 0.0]).unwrap();
    assert!(
        hard_qp
            .uav_states()
            .iter()
            .any(|x| (x[1] - uav.vmax).abs() < 1e-4)
    );
    // Same optimum: the penalty is inactive (slacks ≈ 0), so the objectives agree to the
    // solver's relative tolerance, and the applied (first) inputs closely.
    assert!(
        (si.objective - hi.objective).abs() < 1e-7 * hi.objective.abs(),
        "objective soft {} vs hard {}",
        si.objective,
        hi.objective
    );
    assert!((soft_qp.uav_inputs()[0] - hard_qp.uav_inputs()[0]).abs() < 1e-4);
    assert!((soft_qp.usv_inputs()[0] - hard_qp.usv_inputs()[0]).abs() < 1e-4);
    for (s, h) in soft_qp.uav_inputs().iter().zip(hard_qp.uav_inputs()) {
        assert!((s - h).abs() < 2e-3, "soft {s} vs hard {h}");
    }

    let mut soft_v = vertical(&p, n, soft(&p));
    let mut hard_v = vertical(&p, n, StateConstraints::Hard);
    let d: Vec<f64> = (0..=n).map(|i| (4.0 - 0.06 * i as f64).max(0.0)).collect();
    let x0 = VerticalState { h: 6.0, w: 0.0 };
    let s = soft_v.solve(x0, &d).unwrap();
    let h = hard_v.solve(x0, &d).unwrap();
    assert!(s.stages_in_zone > 0);
    assert!(
        (s.info.objective - h.info.objective).abs() < 1e-7 * h.info.objective.abs().max(1.0),
        "objective soft {} vs hard {}",
        s.info.objective,
        h.info.objective
    );
    for (a, b) in s.trajectory.inputs.iter().zip(&h.trajectory.inputs) {
        assert!((a - b).abs() < 1e-4, "soft {a} vs hard {b}");
    }
}

#[test]
fn vertical_plan_respects_safety_and_touchdown_and_has_small_kkt_residuals() {
    let p = params();
    let n = 68;
    let g = p.geometry;
    let mut qp = vertical(&p, n, soft(&p));
    // Approaching: outside ds for a while, then inside, ending over the deck centre.
    let d: Vec<f64> = (0..=n).map(|i| (6.0 - 0.1 * i as f64).max(0.0)).collect();
    let sol = qp.solve(VerticalState { h: 7.0, w: 0.0 }, &d).unwrap();
    assert_kkt(qp.qp().unwrap(), "vertical");
    let t = &sol.trajectory;
    for i in 1..=n {
        let s = t.states[i];
        assert!(
            s.h >= g.min_height(d[i]) - 1e-6,
            "stage {i}: h {} below {}",
            s.h,
            g.min_height(d[i])
        );
        assert!(
            s.w >= g.min_climb(s.h) - 1e-6,
            "stage {i}: w {} too fast",
            s.w
        );
    }
    assert!(
        t.inputs
            .iter()
            .all(|w| *w >= p.wmin - 1e-9 && *w <= p.wmax + 1e-9)
    );
    // It descends once the plan is inside the landing zone.
    assert!(t.states[n].h < 5.0, "final height {}", t.states[n].h);
}

#[test]
fn a_disturbed_state_stays_solvable_where_hard_constraints_are_infeasible() {
    let p = params();
    let n = 100;
    let g = p.geometry;
    let far = vec![20.0; n + 1];
    // 3 m up, far from the boat and sinking: h ≥ hs cannot hold at the next step.
    let x0 = VerticalState { h: 3.0, w: -1.0 };
    let mut hard = vertical(&p, n, StateConstraints::Hard);
    match hard.solve(x0, &far) {
        Err(QpError::Failed { status, .. }) => assert_eq!(status, SolveStatus::PrimalInfeasible),
        other => panic!("hard problem should be infeasible, got {other:?}"),
    }
    let mut softq = vertical(&p, n, soft(&p));
    let sol = softq.solve(x0, &far).unwrap();
    // The soft plan climbs back as hard as it may.
    assert!(
        sol.trajectory.inputs[0] > 0.99 * p.wmax,
        "first command {}",
        sol.trajectory.inputs[0]
    );
    assert!(sol.trajectory.states[n].h >= g.hs - 1e-3);
}

#[test]
fn iteration_limit_is_reported_as_a_failure() {
    let p = params();
    let settings = QpSettings {
        max_iterations: 1,
        time_limit_s: f64::INFINITY,
        ..p.solver
    };
    let mut qp = CentralisedAxisQp::new(
        68,
        &p.uav.axes[0],
        &p.usv.axes[0],
        &p.centralised_weights[0],
        soft(&p),
        settings,
    )
    .unwrap();
    match qp.solve([0.0, 0.0], [30.0, 0.0]) {
        Err(QpError::Failed { status, iterations }) => {
            assert_eq!(status, SolveStatus::MaxIterations);
            assert!(iterations <= 1);
        }
        other => panic!("expected an iteration-limit failure, got {other:?}"),
    }
}

#[test]
fn non_finite_measurements_never_reach_the_solver() {
    let p = params();
    let mut qp = CentralisedAxisQp::new(
        10,
        &p.uav.axes[0],
        &p.usv.axes[0],
        &p.centralised_weights[0],
        soft(&p),
        p.solver,
    )
    .unwrap();
    assert_eq!(
        qp.solve([f64::NAN, 0.0], [1.0, 0.0]),
        Err(QpError::NonFiniteInput("b"))
    );
    let mut t =
        TrackingAxisQp::new(10, &p.uav.axes[0], &p.uav_weights[0], soft(&p), p.solver).unwrap();
    let mut r = vec![[0.0, 0.0]; 11];
    r[3][0] = f64::INFINITY;
    assert_eq!(t.solve([0.0, 0.0], &r), Err(QpError::NonFiniteInput("q")));
    // The same solver keeps working afterwards.
    assert!(qp.solve([0.0, 0.0], [1.0, 0.0]).is_ok());
    let _ = PlanarState::default();
}

/// Issue 14 §3: the boat's first input can be pinned to what the boat is known to apply; both
/// backends then plan it within 1e-3 m/s² of the pin, the rest of the plan free, and the
/// clarabel solution still satisfies its KKT conditions.
#[test]
fn a_pinned_boat_input_is_planned_at_its_value_by_both_backends() {
    let p = params();
    let n = p.horizon;
    for kind in [
        rendezvous_core::qp::SolverKind::Riccati,
        rendezvous_core::qp::SolverKind::Clarabel,
    ] {
        let settings = QpSettings { kind, ..p.solver };
        let mut qp = CentralisedAxisQp::new(
            n,
            &p.uav.axes[0],
            &p.usv.axes[0],
            &p.centralised_weights[0],
            soft(&p),
            settings,
        )
        .unwrap();
        qp.solve([0.0, 0.0], [30.0, 0.0]).unwrap();
        let free = qp.usv_inputs();
        assert!(
            free[0] < -0.1,
            "{kind:?}: the boat heads for the drone: {}",
            free[0]
        );
        qp.pin_usv_input(Some(0.4));
        qp.solve([0.0, 0.0], [30.0, 0.0]).unwrap();
        let pinned = qp.usv_inputs();
        assert!((pinned[0] - 0.4).abs() < 1e-3, "{kind:?}: {}", pinned[0]);
        assert!(
            pinned[1] < 0.0,
            "{kind:?}: the rest stays free: {}",
            pinned[1]
        );
        if let Some(q) = qp.qp() {
            assert_kkt(q, "pinned centralised horizontal");
        }
        qp.pin_usv_input(None);
        qp.solve([0.0, 0.0], [30.0, 0.0]).unwrap();
        assert!(
            (qp.usv_inputs()[0] - free[0]).abs() < 1e-6,
            "{kind:?}: unpinned again"
        );
    }
}

/// The deck predicted by a heave estimate at the vertical stages (0.5 m, 8 s).
fn heaving_deck(
    p: &ControlParams,
    n: usize,
    phase: f64,
) -> rendezvous_core::qp::vertical::DeckProfile {
    let w = std::f64::consts::TAU / 8.0;
    let deck = rendezvous_core::heave::DeckMotion {
        t_s: 0.0,
        mean_m: 0.0,
        z_m: 0.5 * phase.sin(),
        vz_mps: 0.5 * w * phase.cos(),
        omega_rps: w,
        sigma_m: 0.01,
    };
    rendezvous_core::control::planner::deck_profile(Some(&deck), 0.0, p.ts, n).unwrap()
}

#[test]
fn a_vertical_plan_on_a_heaving_deck_keeps_its_bounds_relative_to_the_deck() {
    let p = params();
    let n = 68;
    let g = p.geometry;
    // Over the deck for the whole horizon, from 0.8 m above the nominal deck.
    let d = vec![0.2; n + 1];
    let x0 = VerticalState { h: 0.8, w: 0.0 };
    for phase in [0.0, 1.6, 3.1, 4.7] {
        let deck = heaving_deck(&p, n, phase);
        let mut qp = vertical(&p, n, soft(&p));
        qp.set_deck(Some(deck.clone()));
        let sol = qp.solve(x0, &d).unwrap();
        assert_kkt(
            qp.qp().unwrap(),
            &format!("heaving vertical, phase {phase}"),
        );
        for (i, (s, z)) in sol
            .trajectory
            .states
            .iter()
            .zip(&deck.points)
            .enumerate()
            .skip(1)
        {
            let (h_rel, w_rel) = (s.h - z.z_m, s.w - z.vz_mps);
            assert!(
                w_rel >= -g.k1 * h_rel + g.wmin_land - 1e-6,
                "phase {phase} stage {i}: relative climb {w_rel:.3} at {h_rel:.3} m breaks the cone"
            );
            assert!(s.w >= g.wmin - 1e-6, "stage {i}: w {} below wmin", s.w);
        }
        // It ends on the deck, moving with it.
        let last = sol.trajectory.states[n];
        let z = deck.points[n];
        assert!(
            (last.h - z.z_m).abs() < 0.1,
            "phase {phase}: ends {:.3} m off the deck",
            last.h - z.z_m
        );
        // The flat problem plans to h = 0 instead: the deck changes the plan.
        let mut flat = vertical(&p, n, soft(&p));
        let f = flat.solve(x0, &d).unwrap();
        let gap = (f.trajectory.states[n].h - last.h).abs();
        assert!(
            (gap - z.z_m.abs()).abs() < 0.1,
            "phase {phase}: flat and heaving plans {gap:.3} m apart, deck at {:.3}",
            z.z_m
        );
    }
}

#[test]
fn a_still_deck_profile_is_the_flat_problem_and_a_bad_one_is_refused() {
    let p = params();
    let n = 40;
    let d: Vec<f64> = (0..=n).map(|i| (4.0 - 0.1 * i as f64).max(0.0)).collect();
    let x0 = VerticalState { h: 5.0, w: 0.0 };
    let mut flat = vertical(&p, n, soft(&p));
    let a = flat.solve(x0, &d).unwrap();
    let mut still = vertical(&p, n, soft(&p));
    still.set_deck(Some(rendezvous_core::qp::vertical::DeckProfile {
        points: vec![rendezvous_core::heave::DeckPoint::default(); n + 1],
        crest_m: 0.0,
    }));
    let b = still.solve(x0, &d).unwrap();
    for (x, y) in a.trajectory.states.iter().zip(&b.trajectory.states) {
        assert!((x.h - y.h).abs() < 1e-6 && (x.w - y.w).abs() < 1e-6);
    }
    still.set_deck(Some(rendezvous_core::qp::vertical::DeckProfile {
        points: vec![rendezvous_core::heave::DeckPoint::default(); n],
        crest_m: 0.0,
    }));
    assert!(matches!(still.solve(x0, &d), Err(QpError::Update(_))));
    let mut nan = vec![rendezvous_core::heave::DeckPoint::default(); n + 1];
    nan[3].z_m = f64::NAN;
    still.set_deck(Some(rendezvous_core::qp::vertical::DeckProfile {
        points: nan,
        crest_m: 0.0,
    }));
    assert!(matches!(
        still.solve(x0, &d),
        Err(QpError::NonFiniteInput(_))
    ));
}

#[test]
fn the_boats_course_objective_is_in_both_boat_problems_with_small_kkt_residuals() {
    let mut config = Config::default();
    config.mpc.solver = rendezvous_core::qp::SolverKind::Clarabel;
    config.usv.course_mps = [1.0, 0.0];
    config.usv.course_weight = 5.0;
    config.validate().unwrap();
    let p = ControlParams::new(
        &config,
        DriverOptions {
            solver_time_limit: false,
            stopwatch: None,
        },
    )
    .unwrap();
    let free = params();
    let n = 60;
    // The boat's own problem (distributed): a drone holding still 5 m ahead.
    let reference = vec![[5.0, 0.0]; n + 1];
    let mut with =
        TrackingAxisQp::new(n, &p.usv.axes[0], &p.usv_weights[0], soft(&p), p.solver).unwrap();
    with.solve([0.0, 1.0], &reference).unwrap();
    assert_kkt(with.qp().unwrap(), "tracking with course");
    let mut without = TrackingAxisQp::new(
        n,
        &free.usv.axes[0],
        &free.usv_weights[0],
        soft(&free),
        free.solver,
    )
    .unwrap();
    without.solve([0.0, 1.0], &reference).unwrap();
    // Keeping its course, the boat's planned velocity stays closer to 1 m/s.
    let off_course =
        |s: &[[f64; 2]]| s.iter().map(|x| (x[1] - 1.0).abs()).sum::<f64>() / s.len() as f64;
    assert!(
        off_course(&with.states()) < 0.7 * off_course(&without.states()),
        "off course by {:.3} m/s on average vs {:.3} m/s free",
        off_course(&with.states()),
        off_course(&without.states())
    );
    // Centralised: the drone plans the boat with the same term.
    let mut central = CentralisedAxisQp::new(
        n,
        &p.uav.axes[0],
        &p.usv.axes[0],
        &p.centralised_weights[0],
        soft(&p),
        p.solver,
    )
    .unwrap();
    central.solve([0.0, 0.0], [20.0, 1.0]).unwrap();
    assert_kkt(central.qp().unwrap(), "centralised with course");
    let mut central_free = CentralisedAxisQp::new(
        n,
        &free.uav.axes[0],
        &free.usv.axes[0],
        &free.centralised_weights[0],
        soft(&free),
        free.solver,
    )
    .unwrap();
    central_free.solve([0.0, 0.0], [20.0, 1.0]).unwrap();
    assert!(
        off_course(&central.usv_states()) < 0.7 * off_course(&central_free.usv_states()),
        "centralised: off course by {:.3} m/s vs {:.3} m/s free",
        off_course(&central.usv_states()),
        off_course(&central_free.usv_states())
    );
}
