//! Criterion micro-benchmarks of one solve of each landing QP, for both solvers, at the
//! thesis's horizons and beyond: `cargo bench --bench qp`. The problems start from the
//! thesis scenario (drone at the origin, boat 30 m east / 15 m north, 7 m up). Every solve
//! is a cold start (warm starts need a receding horizon: `rendezvous bench step` times them).
//!
//! `kernel_*`: the Riccati solver's kernel alone, one factorisation of the Newton system and
//! one solve of it (`OcpSolver::kernel_step`), on each problem's own data at its cold start,
//! at N = 68, 300 and 5000 (`cargo bench --bench qp -- kernel`). A solve's time over its
//! iterations and this gives what an interior-point iteration adds to its kernel
//! (docs/performance.md, "The solver against its kernel").

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use rendezvous_core::config::Config;
use rendezvous_core::control::{ControlParams, DriverOptions};
use rendezvous_core::plan::VerticalState;
use rendezvous_core::qp::horizontal::{CentralisedAxisQp, TrackingAxisQp};
use rendezvous_core::qp::riccati::{OcpData, OcpSolver};
use rendezvous_core::qp::vertical::VerticalQp;
use rendezvous_core::qp::{QpSettings, SolverKind};

const HORIZONS: [usize; 5] = [68, 260, 300, 1000, 5000];
const KERNEL_HORIZONS: [usize; 3] = [68, 300, 5000];

fn params() -> ControlParams {
    ControlParams::new(
        &Config::default(),
        DriverOptions {
            solver_time_limit: false,
            stopwatch: None,
        },
    )
    .expect("default configuration is valid")
}

fn kinds(n: usize) -> Vec<SolverKind> {
    // clarabel at N = 5000 takes seconds per solve: measured by `rendezvous bench`, not here.
    if n <= 1000 {
        vec![SolverKind::Riccati, SolverKind::Clarabel]
    } else {
        vec![SolverKind::Riccati]
    }
}

/// The settings of `kind` with cold starts.
fn cold(p: &ControlParams, kind: SolverKind) -> QpSettings {
    QpSettings {
        kind,
        warm_start: false,
        ..p.solver
    }
}

fn centralised_qp(p: &ControlParams, n: usize, settings: QpSettings) -> CentralisedAxisQp {
    let (uav, usv) = (&p.uav.axes[0], &p.usv.axes[0]);
    CentralisedAxisQp::new(
        n,
        uav,
        usv,
        &p.centralised_weights[0],
        p.constraints,
        settings,
    )
    .expect("builds")
}

/// The drone's axis problem against a boat plan 30 m off, drifting at 1 m/s.
fn tracking_qp(p: &ControlParams, n: usize, settings: QpSettings) -> TrackingAxisQp {
    TrackingAxisQp::new(
        n,
        &p.uav.axes[0],
        &p.uav_weights[0],
        p.constraints,
        settings,
    )
    .expect("builds")
}

fn tracking_reference(n: usize) -> Vec<[f64; 2]> {
    (0..=n).map(|i| [30.0 + 0.05 * i as f64, 1.0]).collect()
}

fn vertical_qp(p: &ControlParams, n: usize, settings: QpSettings) -> VerticalQp {
    VerticalQp::new(
        n,
        &p.models.uav_v,
        &p.geometry,
        p.wmax,
        &p.vertical_weights,
        p.constraints,
        settings,
    )
    .expect("builds")
}

/// Closing from 33.5 m at 3 m/s: the zone is reached about half way at N = 260.
fn closing(p: &ControlParams, n: usize) -> Vec<f64> {
    (0..=n)
        .map(|i| (33.5 - 3.0 * p.ts * i as f64).max(0.0))
        .collect()
}

const START: VerticalState = VerticalState { h: 7.0, w: 0.0 };

fn centralised(c: &mut Criterion) {
    let p = params();
    let mut g = c.benchmark_group("centralised_axis");
    g.sample_size(10);
    for n in HORIZONS {
        for kind in kinds(n) {
            let mut qp = centralised_qp(&p, n, cold(&p, kind));
            g.bench_with_input(BenchmarkId::new(format!("{kind:?}"), n), &n, |b, _| {
                b.iter(|| qp.solve([0.0, 0.0], [30.0, 0.0]).expect("solves"))
            });
        }
    }
    g.finish();
}

fn tracking(c: &mut Criterion) {
    let p = params();
    let mut g = c.benchmark_group("tracking_axis");
    g.sample_size(10);
    for n in HORIZONS {
        let reference = tracking_reference(n);
        for kind in kinds(n) {
            let mut qp = tracking_qp(&p, n, cold(&p, kind));
            g.bench_with_input(BenchmarkId::new(format!("{kind:?}"), n), &n, |b, _| {
                b.iter(|| qp.solve([0.0, 0.0], &reference).expect("solves"))
            });
        }
    }
    g.finish();
}

fn vertical(c: &mut Criterion) {
    let p = params();
    let mut g = c.benchmark_group("vertical");
    g.sample_size(10);
    for n in HORIZONS {
        let d = closing(&p, n);
        for kind in kinds(n) {
            let mut qp = vertical_qp(&p, n, cold(&p, kind));
            g.bench_with_input(BenchmarkId::new(format!("{kind:?}"), n), &n, |b, _| {
                b.iter(|| qp.solve(START, &d).expect("solves"))
            });
        }
    }
    g.finish();
}

/// Times `OcpSolver::kernel_step` on `data` at its cold start, and prints the cold solve's
/// iterations beside it.
fn bench_kernel<const NX: usize, const NU: usize, const NC: usize>(
    c: &mut Criterion,
    group: &str,
    problems: impl Fn(usize) -> OcpData<NX, NU, NC>,
) {
    let p = params();
    let mut g = c.benchmark_group(group);
    g.sample_size(20);
    for n in KERNEL_HORIZONS {
        let data = problems(n);
        let mut solver = OcpSolver::<NX, NU, NC>::new(n, cold(&p, SolverKind::Riccati));
        let iterations = solver.solve(&data).expect("solves").iterations;
        eprintln!("{group} N = {n}: the cold solve takes {iterations} iterations");
        solver.kernel_start(&data);
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| assert!(solver.kernel_step(&data)))
        });
    }
    g.finish();
}

fn kernels(c: &mut Criterion) {
    let p = params();
    let riccati = cold(&p, SolverKind::Riccati);
    bench_kernel(c, "kernel_tracking_axis", |n| {
        let mut qp = tracking_qp(&p, n, riccati);
        qp.load([0.0, 0.0], &tracking_reference(n)).expect("loads");
        qp.riccati_data().expect("riccati").clone()
    });
    bench_kernel(c, "kernel_centralised_axis", |n| {
        let mut qp = centralised_qp(&p, n, riccati);
        qp.load([0.0, 0.0], [30.0, 0.0]).expect("loads");
        qp.riccati_data().expect("riccati").clone()
    });
    bench_kernel(c, "kernel_vertical", |n| {
        let mut qp = vertical_qp(&p, n, riccati);
        qp.load(START, &closing(&p, n)).expect("loads");
        qp.riccati_data().expect("riccati").clone()
    });
}

criterion_group!(benches, centralised, tracking, vertical, kernels);
criterion_main!(benches);
