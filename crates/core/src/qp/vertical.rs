//! Vertical problem 4.6: descend only where the horizontal plans say the vehicles meet.
//!
//! Variables: states `[h_i, w_i]` (i = 0…N), commands `w_des_i` (i < N), and three slacks
//! per stage i = 1…N softening the safety bound `h_i ≥ h_min(d_i) + margin` and the two touchdown
//! bounds `w_i ≥ wmin`, `w_i ≥ -k1·h_i + wmin_land` with the exact penalty `ρ·slack`. The
//! command bounds `wmin ≤ w_des ≤ wmax` are hard. Each step updates the first state, the
//! safety right-hand sides from the predicted distances d_i, and the stage weights
//! `b_i·Qv` in P (their sparsity is fixed, so zero weights stay stored entries).

use nalgebra::{Vector2, Vector3};

use super::horizontal::StateConstraints;
use super::riccati::{OcpData, OcpSolver};
use super::{DataSnapshot, Qp, QpBuilder, QpError, QpSettings, Row, SolveInfo};
use crate::config::Mat2;
use crate::heave::DeckPoint;
use crate::model::AxisModel;
use crate::plan::{VerticalState, VerticalTrajectory};
use crate::safety::SafetyGeometry;

/// Weights of problem 4.6.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VerticalWeights {
    pub qv: Mat2,
    pub pv: Mat2,
    pub rv: f64,
    /// Weight in rdv·(w_des,0 − w̄)² on the change of the first climb command from the one
    /// the previous solve chose (0 before any).
    pub rdv: f64,
}

/// The vertical problem with its solver.
#[derive(Debug)]
pub struct VerticalQp {
    backend: Backend,
    n: usize,
    geometry: SafetyGeometry,
    weights: VerticalWeights,
    /// Stages of the last loaded distance profile inside the landing zone.
    in_zone: usize,
    /// The first climb command of the last solved plan (the Δu cost's reference).
    previous: f64,
    /// The predicted deck for the next solves (`None`: flat, at nominal height).
    deck: Option<DeckProfile>,
}

/// The deck predicted at the vertical problem's stages i = 0…N, and its crest: the drone
/// then works in absolute height above the nominal deck. Each stage's cost, safety and
/// touchdown rows are taken relative to the predicted deck (see [`VerticalQp::set_deck`]).
#[derive(Clone, Debug, PartialEq)]
pub struct DeckProfile {
    pub points: Vec<DeckPoint>,
    /// The highest the deck gets [m], with its margin: outside the landing zone the drone
    /// stays `hs` above it.
    pub crest_m: f64,
}

#[derive(Debug)]
enum Backend {
    Clarabel {
        qp: Box<Qp>,
        x0: [Row; 2],
        /// Row of `-h_i - σ_i ≤ -h_min(d_i)` for i = 1…N (index i-1).
        safety: Vec<Row>,
        /// Row of `−k1·h_i − w_i − σ_i ≤ −wmin_land` for i = 1…N (index i-1).
        touchdown: Vec<Row>,
        /// Stored P indices of (h,h), (h,w), (w,w) at each stage i = 0…N.
        weight_entries: Vec<[usize; 3]>,
    },
    /// Soft rows per stage i ≥ 1: `−h ≤ −(h_min(d_i) + margin)`, `−w ≤ −wmin`,
    /// `−k1·h − w ≤ −wmin_land`.
    Riccati {
        solver: Box<OcpSolver<2, 1, 3>>,
        data: Box<OcpData<2, 1, 3>>,
    },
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
        let g = geometry;
        if let super::Backend::Riccati { rho } = super::Backend::choose(&settings, constraints) {
            let mut data = OcpData::new(n, model.a, model.b);
            for i in 0..=n {
                data.d[i] = Vector3::new(-g.hs, -g.wmin, -g.wmin_land);
            }
            data.r = nalgebra::Matrix1::new(2.0 * weights.rv);
            data.r0 = nalgebra::Matrix1::new(2.0 * weights.rdv);
            data.u_lo = nalgebra::Vector1::new(g.wmin);
            data.u_hi = nalgebra::Vector1::new(wmax);
            data.c = [
                Vector2::new(-1.0, 0.0),
                Vector2::new(0.0, -1.0),
                Vector2::new(-g.k1, -1.0),
            ];
            data.first_soft_stage = 1;
            data.rho = rho;
            return Ok(Self {
                backend: Backend::Riccati {
                    solver: Box::new(OcpSolver::new(n, settings)),
                    data: Box::new(data),
                },
                n,
                geometry: *geometry,
                weights: *weights,
                in_zone: 0,
                previous: 0.0,
                deck: None,
            });
        }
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
        let mut safety = Vec::with_capacity(n);
        let mut touchdown = Vec::with_capacity(n);
        for i in 1..=n {
            safety.push(b.le(&[(x(i, 0), -1.0), (sl(i, 0), -1.0)], -g.hs));
            b.le(&[(x(i, 1), -1.0), (sl(i, 1), -1.0)], -g.wmin);
            touchdown.push(b.le(
                &[(x(i, 1), -1.0), (x(i, 0), -g.k1), (sl(i, 2), -1.0)],
                -g.wmin_land,
            ));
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
        if n > 0 {
            // The Δu cost's quadratic part; its linear part is loaded each solve.
            b.add_p(u(0), u(0), 2.0 * weights.rdv);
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
            backend: Backend::Clarabel {
                qp: Box::new(qp),
                x0,
                safety,
                touchdown,
                weight_entries,
            },
            n,
            geometry: *geometry,
            weights: *weights,
            in_zone: 0,
            previous: 0.0,
            deck: None,
        })
    }

    pub fn horizon(&self) -> usize {
        self.n
    }

    /// The first climb command of the last solved plan: the Δu cost's reference for the
    /// next solve (0 before any).
    pub fn previous_input(&self) -> f64 {
        self.previous
    }

    /// Sets the Δu cost's reference (the climb command the next plan's first is compared
    /// with), e.g. for a problem that takes over from another.
    pub fn set_previous_input(&mut self, w: f64) {
        self.previous = w;
    }

    /// Sets the deck the next solves plan against (`None`: flat at nominal height, the
    /// thesis's problem). With a deck profile ẑ_i, v̂_i, ε_i the stage cost is
    /// `b_i·(x_i − (ẑ_i, v̂_i))ᵀ Qv (x_i − (ẑ_i, v̂_i))`; the safety row inside the zone is
    /// `h_i ≥ ẑ_i + h_min(d_i) + margin + ε_i` (and `h_i ≥ ẑ_i + ε_i` inside the platform
    /// radius), outside it `h_i ≥ crest + hs + margin`; the touchdown row is
    /// `w_i − v̂_i ≥ −k1·(h_i − ẑ_i) + wmin_land`; `w ≥ wmin` stays absolute. Only linear
    /// terms and right-hand sides change, so both backends keep their structure. A profile
    /// of the wrong length or with non-finite values is refused by the next load.
    pub fn set_deck(&mut self, deck: Option<DeckProfile>) {
        self.deck = deck;
    }

    /// Solves from `x0` with the predicted horizontal distances `d` (N+1 values, d_0 first).
    pub fn solve(&mut self, x0: VerticalState, d: &[f64]) -> Result<VerticalSolution, QpError> {
        self.load(x0, d)?;
        self.solve_loaded()
    }

    /// Writes the start state, the zone weights and the safety bounds of the distance profile
    /// `d` into the problem without solving; refuses a wrong length or non-finite values.
    pub fn load(&mut self, x0: VerticalState, d: &[f64]) -> Result<(), QpError> {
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
        if let Some(deck) = &self.deck {
            if deck.points.len() != n + 1 {
                return Err(QpError::Update(format!(
                    "deck profile has {} values, the horizon needs {}",
                    deck.points.len(),
                    n + 1
                )));
            }
            let finite =
                |p: &DeckPoint| p.z_m.is_finite() && p.vz_mps.is_finite() && p.margin_m.is_finite();
            if !deck.crest_m.is_finite() || !deck.points.iter().all(finite) {
                return Err(QpError::NonFiniteInput("predicted deck"));
            }
        }
        let g = self.geometry;
        let w = self.weights;
        let deck = self.deck.as_ref();
        self.in_zone = d.iter().filter(|&&di| g.in_landing_zone(di)).count();
        // Stage weight b_i·Q (P = 2·that) and the safety bound backed off by the plan
        // margin, so that model mismatch eats the margin, not safety.
        let stage_weight = |i: usize| {
            let m = if i < n { &w.qv } else { &w.pv };
            let s = if g.in_landing_zone(d[i]) { 2.0 } else { 0.0 };
            [s * m[0][0], s * m[0][1], s * m[1][1]]
        };
        let point = |i: usize| deck.map_or(DeckPoint::default(), |p| p.points[i]);
        let bound = |i: usize| match deck {
            None => -(g.min_height(d[i]) + g.plan_margin),
            Some(p) if !g.in_landing_zone(d[i]) => -(p.crest_m + g.hs + g.plan_margin),
            Some(_) => {
                let z = point(i);
                let cone = g.min_height(d[i]) + g.plan_margin;
                -(z.z_m + z.margin_m + cone)
            }
        };
        // The touchdown row's right-hand side and the stage cost's linear term −P·r.
        let touchdown = |i: usize| {
            let z = point(i);
            -g.wmin_land - z.vz_mps - g.k1 * z.z_m
        };
        let linear = |i: usize| {
            let [a, b, c] = stage_weight(i);
            let z = point(i);
            [-(a * z.z_m + b * z.vz_mps), -(b * z.z_m + c * z.vz_mps)]
        };
        match &mut self.backend {
            Backend::Clarabel {
                qp,
                x0: rows,
                safety,
                touchdown: touchdown_rows,
                weight_entries,
            } => {
                let p = qp.p_values_mut();
                for (i, idx) in weight_entries.iter().enumerate() {
                    let [a, b, c] = stage_weight(i);
                    p[idx[0]] = a;
                    p[idx[1]] = b;
                    p[idx[2]] = c;
                }
                qp.push_p()?;
                let q = qp.q_mut();
                for i in 0..=n {
                    let [l0, l1] = linear(i);
                    q[2 * i] = l0;
                    q[2 * i + 1] = l1;
                }
                q[2 * (n + 1)] = -2.0 * w.rdv * self.previous;
                qp.push_q()?;
                let b = qp.b_mut();
                b[rows[0]] = x0.h;
                b[rows[1]] = x0.w;
                for (i, &row) in safety.iter().enumerate() {
                    b[row] = bound(i + 1);
                }
                for (i, &row) in touchdown_rows.iter().enumerate() {
                    b[row] = touchdown(i + 1);
                }
                qp.push_b()
            }
            Backend::Riccati { data, .. } => {
                for i in 0..=n {
                    let [a, b, c] = stage_weight(i);
                    data.q[i] = nalgebra::Matrix2::new(a, b, b, c);
                    let [l0, l1] = linear(i);
                    data.ql[i] = Vector2::new(l0, l1);
                    data.d[i][0] = bound(i);
                    data.d[i][2] = touchdown(i);
                }
                data.x0 = Vector2::new(x0.h, x0.w);
                data.rl0 = nalgebra::Vector1::new(-2.0 * w.rdv * self.previous);
                data.check()
            }
        }
    }

    /// Solves the problem as last loaded.
    pub fn solve_loaded(&mut self) -> Result<VerticalSolution, QpError> {
        let n = self.n;
        let (info, states, inputs): (SolveInfo, Vec<VerticalState>, Vec<f64>) =
            match &mut self.backend {
                Backend::Clarabel { qp, .. } => {
                    let info = qp.solve()?;
                    let x = qp.x();
                    (
                        info,
                        (0..=n)
                            .map(|i| VerticalState {
                                h: x[2 * i],
                                w: x[2 * i + 1],
                            })
                            .collect(),
                        (0..n).map(|i| x[2 * (n + 1) + i]).collect(),
                    )
                }
                Backend::Riccati { solver, data } => {
                    let info = solver.solve(data)?;
                    (
                        info,
                        solver
                            .states()
                            .iter()
                            .map(|x| VerticalState { h: x[0], w: x[1] })
                            .collect(),
                        solver.inputs().iter().map(|u| u[0]).collect(),
                    )
                }
            };
        // Both backends return only solutions (Solved, AlmostSolved) as Ok.
        if let Some(&w) = inputs.first() {
            self.previous = w;
        }
        Ok(VerticalSolution {
            trajectory: VerticalTrajectory { states, inputs },
            info,
            stages_in_zone: self.in_zone,
        })
    }

    /// Every number the next solve would read (see [`DataSnapshot`]).
    pub fn data_snapshot(&self) -> DataSnapshot {
        let mut out = Vec::new();
        match &self.backend {
            Backend::Clarabel { qp, .. } => qp.snapshot_into(&mut out),
            Backend::Riccati { data, .. } => data.snapshot_into(&mut out),
        }
        DataSnapshot(out)
    }

    /// The underlying sparse QP (clarabel backend only), for KKT checks.
    pub fn qp(&self) -> Option<&Qp> {
        match &self.backend {
            Backend::Clarabel { qp, .. } => Some(qp),
            Backend::Riccati { .. } => None,
        }
    }

    /// The Riccati backend's problem data as last loaded (for the kernel benchmark).
    pub fn riccati_data(&self) -> Option<&OcpData<2, 1, 3>> {
        match &self.backend {
            Backend::Riccati { data, .. } => Some(data),
            Backend::Clarabel { .. } => None,
        }
    }
}
