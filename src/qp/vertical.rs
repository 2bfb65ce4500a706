//! Vertical problem 4.6: descend only where the horizontal plans say the vehicles meet.
//!
//! Variables: states `[h_i, w_i]` (i = 0…N), commands `w_des_i` (i < N), and three slacks
//! per stage i = 1…N softening the safety bound `h_i ≥ h_min(d_i) + margin` and the two touchdown
//! bounds `w_i ≥ wmin`, `w_i ≥ -k1·h_i + wmin_land` with the exact penalty `ρ·slack`. The
//! command bounds `wmin ≤ w_des ≤ wmax` are hard. Each step updates the first state, the
//! safety right-hand sides from the predicted distances d_i, and the stage weights
//! `b_i·Qv` in P (their sparsity is fixed, so zero weights stay stored entries).

use super::horizontal::StateConstraints;
use super::{Qp, QpBuilder, QpError, QpSettings, Row, SolveInfo};
use crate::config::Mat2;
use crate::model::AxisModel;
use crate::plan::{VerticalState, VerticalTrajectory};
use crate::safety::SafetyGeometry;

/// Weights of problem 4.6.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VerticalWeights {
    pub qv: Mat2,
    pub pv: Mat2,
    pub rv: f64,
}

/// The vertical problem with its solver.
#[derive(Debug)]
pub struct VerticalQp {
    qp: Qp,
    n: usize,
    geometry: SafetyGeometry,
    weights: VerticalWeights,
    x0: [Row; 2],
    /// Row of `-h_i - σ_i ≤ -h_min(d_i)` for i = 1…N (index i-1).
    safety: Vec<Row>,
    /// Stored P indices of (h,h), (h,w), (w,w) at each stage i = 0…N.
    weight_entries: Vec<[usize; 3]>,
}

/// The solved vertical plan and how many of its stages were inside the landing zone.
#[derive(Clone, Debug, PartialEq)]
pub struct VerticalSolution {
    pub trajectory: VerticalTrajectory,
    pub info: SolveInfo,
    /// Number of stages i = 0…N with b_i = 1.
    pub stages_in_zone: usize,
}

impl VerticalQp {
    pub fn new(
        n: usize,
        model: &AxisModel,
        geometry: &SafetyGeometry,
        wmax: f64,
        weights: &VerticalWeights,
        constraints: StateConstraints,
        settings: QpSettings,
    ) -> Result<Self, QpError> {
        let x = |i: usize, c: usize| 2 * i + c;
        let u = |i: usize| 2 * (n + 1) + i;
        let sl = |i: usize, k: usize| 2 * (n + 1) + n + 3 * (i - 1) + k;
        let mut b = QpBuilder::new(2 * (n + 1) + n + 3 * n);
        let x0 = [b.eq(&[(x(0, 0), 1.0)], 0.0), b.eq(&[(x(0, 1), 1.0)], 0.0)];
        let (a, bv) = (&model.a, &model.b);
        for i in 0..n {
            for r in 0..2 {
                b.eq(
                    &[
                        (x(i + 1, r), 1.0),
                        (x(i, 0), -a[(r, 0)]),
                        (x(i, 1), -a[(r, 1)]),
                        (u(i), -bv[r]),
                    ],
                    0.0,
                );
            }
        }
        let g = geometry;
        let mut safety = Vec::with_capacity(n);
        for i in 1..=n {
            safety.push(b.le(&[(x(i, 0), -1.0), (sl(i, 0), -1.0)], -g.hs));
            b.le(&[(x(i, 1), -1.0), (sl(i, 1), -1.0)], -g.wmin);
            b.le(
                &[(x(i, 1), -1.0), (x(i, 0), -g.k1), (sl(i, 2), -1.0)],
                -g.wmin_land,
            );
            for k in 0..3 {
                b.le(&[(sl(i, k), -1.0)], 0.0);
                match constraints {
                    StateConstraints::Soft(rho) => b.add_q(sl(i, k), rho),
                    StateConstraints::Hard => {
                        b.le(&[(sl(i, k), 1.0)], 0.0);
                    }
                }
            }
        }
        for i in 0..n {
            b.le(&[(u(i), 1.0)], wmax);
            b.le(&[(u(i), -1.0)], -g.wmin);
            b.add_p(u(i), u(i), 2.0 * weights.rv);
        }
        for i in 0..=n {
            b.add_p(x(i, 0), x(i, 0), 0.0);
            b.add_p(x(i, 0), x(i, 1), 0.0);
            b.add_p(x(i, 1), x(i, 1), 0.0);
        }
        let qp = b.build(settings)?;
        let mut weight_entries = Vec::with_capacity(n + 1);
        for i in 0..=n {
            let idx = |r, c| {
                qp.p_index(x(i, r), x(i, c))
                    .ok_or_else(|| QpError::Setup("vertical weight entry missing from P".into()))
            };
            weight_entries.push([idx(0, 0)?, idx(0, 1)?, idx(1, 1)?]);
        }
        Ok(Self {
            qp,
            n,
            geometry: *geometry,
            weights: *weights,
            x0,
            safety,
            weight_entries,
        })
    }

    pub fn horizon(&self) -> usize {
        self.n
    }

    /// Solves from `x0` with the predicted horizontal distances `d` (N+1 values, d_0 first).
    pub fn solve(&mut self, x0: VerticalState, d: &[f64]) -> Result<VerticalSolution, QpError> {
        let n = self.n;
        if d.len() != n + 1 {
            return Err(QpError::Update(format!(
                "distance profile has {} values, the horizon needs {}",
                d.len(),
                n + 1
            )));
        }
        if d.iter().any(|v| !v.is_finite()) {
            return Err(QpError::NonFiniteInput("predicted distances"));
        }
        let g = self.geometry;
        let mut in_zone = 0;
        let w = self.weights;
        let entries = self.weight_entries.clone();
        let p = self.qp.p_values_mut();
        for (i, (&di, idx)) in d.iter().zip(&entries).enumerate() {
            let bi = g.in_landing_zone(di);
            in_zone += usize::from(bi);
            let m = if i < n { &w.qv } else { &w.pv };
            let s = if bi { 2.0 } else { 0.0 };
            p[idx[0]] = s * m[0][0];
            p[idx[1]] = s * m[0][1];
            p[idx[2]] = s * m[1][1];
        }
        self.qp.push_p()?;
        let b = self.qp.b_mut();
        b[self.x0[0]] = x0.h;
        b[self.x0[1]] = x0.w;
        for (i, &row) in self.safety.iter().enumerate() {
            // Backed off by the plan margin, so that model mismatch eats the margin, not safety.
            b[row] = -(g.min_height(d[i + 1]) + g.plan_margin);
        }
        self.qp.push_b()?;
        let info = self.qp.solve()?;
        let x = self.qp.x();
        let trajectory = VerticalTrajectory {
            states: (0..=n)
                .map(|i| VerticalState {
                    h: x[2 * i],
                    w: x[2 * i + 1],
                })
                .collect(),
            inputs: (0..n).map(|i| x[2 * (n + 1) + i]).collect(),
        };
        Ok(VerticalSolution {
            trajectory,
            info,
            stages_in_zone: in_zone,
        })
    }

    pub fn qp(&self) -> &Qp {
        &self.qp
    }
}
