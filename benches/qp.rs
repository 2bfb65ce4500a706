//! Criterion micro-benchmarks of one solve of each landing QP, for both solvers, at the
//! thesis's horizons and beyond: `cargo bench --bench qp`. The problems start from the
//! thesis scenario (drone at the origin, boat 30 m east / 15 m north, 7 m up). Every solve
//! is a cold start (warm starts need a receding horizon: `rendezvous bench step` times them).

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use rendezvous_core::config::Config;
use rendezvous_core::control::{ControlParams, DriverOptions};
use rendezvous_core::plan::VerticalState;
use rendezvous_core::qp::horizontal::{CentralisedAxisQp, TrackingAxisQp};
use rendezvous_core::qp::vertical::VerticalQp;
use rendezvous_core::qp::{QpSettings, SolverKind};

const HORIZONS: [usize; 4] = [68, 260, 1000, 5000];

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

fn centralised(c: &mut Criterion) {
    let p = params();
    let mut g = c.benchmark_group("centralised_axis");
    g.sample_size(10);
    for n in HORIZONS {
        for kind in kinds(n) {
            let mut qp = CentralisedAxisQp::new(
                n,
                &p.uav.axes[0],
                &p.usv.axes[0],
                &p.centralised_weights[0],
                p.constraints,
                QpSettings {
                    kind,
                    warm_start: false,
                    ..p.solver
                },
            )
            .expect("builds");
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
        let reference: Vec<[f64; 2]> = (0..=n).map(|i| [30.0 + 0.05 * i as f64, 1.0]).collect();
        for kind in kinds(n) {
            let mut qp = TrackingAxisQp::new(
                n,
                &p.uav.axes[0],
                &p.uav_weights[0],
                p.constraints,
                QpSettings {
                    kind,
                    warm_start: false,
                    ..p.solver
                },
            )
            .expect("builds");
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
        // Closing from 33.5 m at 3 m/s: the zone is reached about half way at N = 260.
        let d: Vec<f64> = (0..=n)
            .map(|i| (33.5 - 3.0 * p.ts * i as f64).max(0.0))
            .collect();
        for kind in kinds(n) {
            let mut qp = VerticalQp::new(
                n,
                &p.models.uav_v,
                &p.geometry,
                p.wmax,
                &p.vertical_weights,
                p.constraints,
                QpSettings {
                    kind,
                    warm_start: false,
                    ..p.solver
                },
            )
            .expect("builds");
            let x0 = VerticalState { h: 7.0, w: 0.0 };
            g.bench_with_input(BenchmarkId::new(format!("{kind:?}"), n), &n, |b, _| {
                b.iter(|| qp.solve(x0, &d).expect("solves"))
            });
        }
    }
    g.finish();
}

criterion_group!(benches, centralised, tracking, vertical);
criterion_main!(benches);
