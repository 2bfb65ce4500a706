//! Horizontal problems 4.3 (centralised), 4.7 and 4.8 (distributed), one QP per axis.
//!
//! With axis-separable weights (checked by the config) and box constraints, the east and
//! north axes share nothing, so each is its own QP of a quarter the size. Per axis and per
//! vehicle the variables are the states `[p_i, v_i]` (i = 0…N), the inputs `a_i` (i < N) and
//! one slack `s_i ≥ 0` per stage that softens the speed box `|v_i| ≤ vmax + s_i` with the
//! exact penalty `ρ·s_i`. Input boxes stay hard. Dynamics are equality rows, the first
//! state is pinned by two rows whose right-hand side is the only data updated per step
//! (plus q, for the tracking problem's reference).

use nalgebra::{Matrix2, Matrix4, Matrix4x2, Vector2, Vector4};

use super::riccati::{OcpData, OcpSolver};
use super::{
    Backend, DataSnapshot, Qp, QpBuilder, QpError, QpSettings, Row, SolveInfo, SolveStatus,
};
use crate::config::Mat2;
use crate::model::AxisModel;
use crate::plan::{PlanarState, PlanarTrajectory};

/// One vehicle along one axis: its model, box half-widths and input weight.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisVehicle {
    pub model: AxisModel,
    /// Speed box half-width [m/s] (vmax/√2).
    pub vmax: f64,
    /// Input box half-width [m/s²] (amax/√2).
    pub amax: f64,
    /// Input weight r in r·a².
    pub r: f64,
    /// Weight rd in rd·(a_0 − ā)² on the change of the first input from the one the previous
    /// solve chose, ā (0 before any): smooths the command from step to step.
    pub rd: f64,
    /// The vehicle's own objective (the boat keeping its course): weight wc in
    /// wc·(v_i − v_c)² at every stage on this axis's velocity (0: none, the thesis), and v_c.
    pub course_weight: f64,
    pub course_mps: f64,
}

impl AxisVehicle {
    /// The course term's weight and linear coefficient on the velocity of a stage, in the
    /// ½zᵀPz + qᵀz convention: (2·wc, −2·wc·v_c).
    fn course_terms(&self) -> (f64, f64) {
        (
            2.0 * self.course_weight,
            -2.0 * self.course_weight * self.course_mps,
        )
    }
}

/// Error weights on `[position, velocity]` of one axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisWeights {
    pub q: Mat2,
    pub p: Mat2,
}

/// How state constraints are imposed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum StateConstraints {
    /// Exact L1 penalty with this weight per unit of violation.
    Soft(f64),
    /// Hard (slacks pinned at zero); only for checking the soft form in tests.
    Hard,
}

/// Variable indices of one vehicle's block.
#[derive(Clone, Copy, Debug)]
struct Block {
    offset: usize,
    n: usize,
}

impl Block {
    fn len(n: usize) -> usize {
        2 * (n + 1) + n + (n + 1)
    }
    fn x(&self, i: usize, c: usize) -> usize {
        self.offset + 2 * i + c
    }
    fn u(&self, i: usize) -> usize {
        self.offset + 2 * (self.n + 1) + i
    }
    fn s(&self, i: usize) -> usize {
        self.offset + 2 * (self.n + 1) + self.n + i
    }
}

/// Adds a vehicle's dynamics and constraints; returns the two rows pinning its first state.
fn add_vehicle(
    b: &mut QpBuilder,
    blk: Block,
    v: &AxisVehicle,
    constraints: StateConstraints,
) -> [Row; 2] {
    let n = blk.n;
    let x0 = [
        b.eq(&[(blk.x(0, 0), 1.0)], 0.0),
        b.eq(&[(blk.x(0, 1), 1.0)], 0.0),
    ];
    let a = &v.model.a;
    let bb = &v.model.b;
    for i in 0..n {
        for r in 0..2 {
            b.eq(
                &[
                    (blk.x(i + 1, r), 1.0),
                    (blk.x(i, 0), -a[(r, 0)]),
                    (blk.x(i, 1), -a[(r, 1)]),
                    (blk.u(i), -bb[r]),
                ],
                0.0,
            );
        }
    }
    for i in 0..=n {
        b.le(&[(blk.x(i, 1), 1.0), (blk.s(i), -1.0)], v.vmax);
        b.le(&[(blk.x(i, 1), -1.0), (blk.s(i), -1.0)], v.vmax);
        b.le(&[(blk.s(i), -1.0)], 0.0);
        match constraints {
            StateConstraints::Soft(rho) => b.add_q(blk.s(i), rho),
            StateConstraints::Hard => {
                b.le(&[(blk.s(i), 1.0)], 0.0);
            }
        }
    }
    for i in 0..n {
        b.le(&[(blk.u(i), 1.0)], v.amax);
        b.le(&[(blk.u(i), -1.0)], v.amax);
        b.add_p(blk.u(i), blk.u(i), 2.0 * v.r);
    }
    if n > 0 {
        // The Δu cost's quadratic part; its linear part is loaded each solve.
        b.add_p(blk.u(0), blk.u(0), 2.0 * v.rd);
    }
    if v.course_weight > 0.0 {
        let (p, q) = v.course_terms();
        for i in 0..=n {
            b.add_p(blk.x(i, 1), blk.x(i, 1), p);
            b.add_q(blk.x(i, 1), q);
        }
    }
    x0
}

/// Adds `(x_i - y_i)ᵀ W (x_i - y_i)` for states of blocks `x` and (optionally) `y`.
fn add_error_cost(b: &mut QpBuilder, x: Block, y: Option<Block>, w: &AxisWeights) {
    for i in 0..=x.n {
        let m = if i < x.n { &w.q } else { &w.p };
        for r in 0..2 {
            for c in r..2 {
                // ½·zᵀPz convention: P = 2W. Off-diagonal entries appear once in the upper triangle.
                let v = 2.0 * m[r][c];
                b.add_p(x.x(i, r), x.x(i, c), v);
                if let Some(y) = y {
                    b.add_p(y.x(i, r), y.x(i, c), v);
                }
            }
            if let Some(y) = y {
                for c in 0..2 {
                    b.add_p(x.x(i, r), y.x(i, c), -2.0 * m[r][c]);
                }
            }
        }
    }
}

fn states(x: &[f64], blk: Block) -> Vec<[f64; 2]> {
    (0..=blk.n)
        .map(|i| [x[blk.x(i, 0)], x[blk.x(i, 1)]])
        .collect()
}

fn inputs(x: &[f64], blk: Block) -> Vec<f64> {
    (0..blk.n).map(|i| x[blk.u(i)]).collect()
}

/// Centralised problem 4.3 along one axis: both vehicles free, cost on their difference.
#[derive(Debug)]
pub struct CentralisedAxisQp {
    backend: CentralisedBackend,
    /// Δu weights `[uav, usv]` and the first inputs of the last solved plan.
    rd: [f64; 2],
    previous: [f64; 2],
    /// The boat's first input, when it is known (the boat is already applying it): held
    /// there by a weight of [`PIN_WEIGHT`] on its distance from the value.
    pin: Option<f64>,
    /// The boat's input weight r (for the first input's quadratic term).
    usv_r: f64,
}

/// Weight [cost/(m/s²)²] that holds a pinned input at its value: against the problem's own
/// gradients (at most ~10² here) it leaves the input within ~10⁻⁴ m/s² of the pin, and it
/// changes only the first stage's input weight and linear term, so the Riccati structure
/// and the sparsity pattern stay.
pub const PIN_WEIGHT: f64 = 1e6;

#[derive(Debug)]
enum CentralisedBackend {
    Clarabel {
        qp: Box<Qp>,
        uav: Block,
        usv: Block,
        uav_x0: [Row; 2],
        usv_x0: [Row; 2],
    },
    /// Stage state `[p_uav, v_uav, p_usv, v_usv]`, input `[a_uav, a_usv]`.
    Riccati {
        solver: Box<OcpSolver<4, 2, 4>>,
        data: Box<OcpData<4, 2, 4>>,
    },
}

impl CentralisedAxisQp {
    pub fn new(
        n: usize,
        uav: &AxisVehicle,
        usv: &AxisVehicle,
        weights: &AxisWeights,
        constraints: StateConstraints,
        settings: QpSettings,
    ) -> Result<Self, QpError> {
        if let Backend::Riccati { rho } = Backend::choose(&settings, constraints) {
            let mut a = Matrix4::zeros();
            a.fixed_view_mut::<2, 2>(0, 0).copy_from(&uav.model.a);
            a.fixed_view_mut::<2, 2>(2, 2).copy_from(&usv.model.a);
            let mut b = Matrix4x2::zeros();
            b.fixed_view_mut::<2, 1>(0, 0).copy_from(&uav.model.b);
            b.fixed_view_mut::<2, 1>(2, 1).copy_from(&usv.model.b);
            let mut data = OcpData::new(n, a, b);
            for i in 0..=n {
                let w = mat2(if i < n { &weights.q } else { &weights.p }) * 2.0;
                let mut q = Matrix4::zeros();
                q.fixed_view_mut::<2, 2>(0, 0).copy_from(&w);
                q.fixed_view_mut::<2, 2>(2, 2).copy_from(&w);
                q.fixed_view_mut::<2, 2>(0, 2).copy_from(&(-w));
                q.fixed_view_mut::<2, 2>(2, 0).copy_from(&(-w));
                // The boat's own course on its velocity (state 3).
                let (cp, cq) = usv.course_terms();
                q[(3, 3)] += cp;
                data.ql[i][3] = cq;
                q[(1, 1)] += uav.course_terms().0;
                data.ql[i][1] = uav.course_terms().1;
                data.q[i] = q;
                data.d[i] = Vector4::new(uav.vmax, uav.vmax, usv.vmax, usv.vmax);
            }
            data.r = Matrix2::new(2.0 * uav.r, 0.0, 0.0, 2.0 * usv.r);
            data.r0 = Matrix2::new(2.0 * uav.rd, 0.0, 0.0, 2.0 * usv.rd);
            data.u_lo = Vector2::new(-uav.amax, -usv.amax);
            data.u_hi = Vector2::new(uav.amax, usv.amax);
            data.c = [
                Vector4::new(0.0, 1.0, 0.0, 0.0),
                Vector4::new(0.0, -1.0, 0.0, 0.0),
                Vector4::new(0.0, 0.0, 0.0, 1.0),
                Vector4::new(0.0, 0.0, 0.0, -1.0),
            ];
            data.rho = rho;
            return Ok(Self {
                backend: CentralisedBackend::Riccati {
                    solver: Box::new(OcpSolver::new(n, settings)),
                    data: Box::new(data),
                },
                rd: [uav.rd, usv.rd],
                previous: [0.0; 2],
                pin: None,
                usv_r: usv.r,
            });
        }
        let len = Block::len(n);
        let ub = Block { offset: 0, n };
        let bb = Block { offset: len, n };
        let mut b = QpBuilder::new(2 * len);
        let uav_x0 = add_vehicle(&mut b, ub, uav, constraints);
        let usv_x0 = add_vehicle(&mut b, bb, usv, constraints);
        add_error_cost(&mut b, ub, Some(bb), weights);
        Ok(Self {
            backend: CentralisedBackend::Clarabel {
                qp: Box::new(b.build(settings)?),
                uav: ub,
                usv: bb,
                uav_x0,
                usv_x0,
            },
            rd: [uav.rd, usv.rd],
            previous: [0.0; 2],
            pin: None,
            usv_r: usv.r,
        })
    }

    /// Holds the boat's first input at `pin` in the solves that follow (`None`: free).
    pub fn pin_usv_input(&mut self, pin: Option<f64>) {
        self.pin = pin.filter(|u| u.is_finite());
    }

    /// Solves from the measured `[p, v]` of each vehicle.
    pub fn solve(&mut self, uav: [f64; 2], usv: [f64; 2]) -> Result<SolveInfo, QpError> {
        self.load(uav, usv)?;
        self.solve_loaded()
    }

    /// Writes the measured states into the problem without solving; refuses non-finite ones
    /// (the data may then hold them until the next load overwrites them).
    pub fn load(&mut self, uav: [f64; 2], usv: [f64; 2]) -> Result<(), QpError> {
        match &mut self.backend {
            CentralisedBackend::Clarabel {
                qp,
                uav: ub,
                usv: bb,
                uav_x0,
                usv_x0,
            } => {
                let (w, at) = self.pin.map_or((0.0, 0.0), |u| (PIN_WEIGHT, u));
                let q = qp.q_mut();
                q[ub.u(0)] = -2.0 * self.rd[0] * self.previous[0];
                q[bb.u(0)] = -2.0 * self.rd[1] * self.previous[1] - 2.0 * w * at;
                qp.push_q()?;
                if let Some(k) = qp.p_index(bb.u(0), bb.u(0)) {
                    let v = 2.0 * (self.usv_r + self.rd[1] + w);
                    if qp.p_values_mut()[k] != v {
                        qp.p_values_mut()[k] = v;
                        qp.push_p()?;
                    }
                }
                let b = qp.b_mut();
                for c in 0..2 {
                    b[uav_x0[c]] = uav[c];
                    b[usv_x0[c]] = usv[c];
                }
                qp.push_b()
            }
            CentralisedBackend::Riccati { data, .. } => {
                let (w, at) = self.pin.map_or((0.0, 0.0), |u| (PIN_WEIGHT, u));
                data.x0 = Vector4::new(uav[0], uav[1], usv[0], usv[1]);
                data.r0 = Matrix2::new(2.0 * self.rd[0], 0.0, 0.0, 2.0 * (self.rd[1] + w));
                data.rl0 = Vector2::new(
                    -2.0 * self.rd[0] * self.previous[0],
                    -2.0 * self.rd[1] * self.previous[1] - 2.0 * w * at,
                );
                data.check()
            }
        }
    }

    /// Solves the problem as last loaded; a solved plan's first inputs become the previous
    /// inputs of the next solve's Δu cost.
    pub fn solve_loaded(&mut self) -> Result<SolveInfo, QpError> {
        let info = match &mut self.backend {
            CentralisedBackend::Clarabel { qp, .. } => qp.solve(),
            CentralisedBackend::Riccati { solver, data } => solver.solve(data),
        }?;
        // Both backends return only solutions (Solved, AlmostSolved) as Ok.
        for v in 0..2 {
            if let Some(&a) = self.vehicle_inputs(v == 1).first() {
                self.previous[v] = a;
            }
        }
        Ok(info)
    }

    /// The first inputs `[uav, usv]` the Δu cost compares the next plan's with.
    pub fn previous_inputs(&self) -> [f64; 2] {
        self.previous
    }

    /// Every number the next solve would read (see [`DataSnapshot`]).
    pub fn data_snapshot(&self) -> DataSnapshot {
        let mut out = Vec::new();
        match &self.backend {
            CentralisedBackend::Clarabel { qp, .. } => qp.snapshot_into(&mut out),
            CentralisedBackend::Riccati { data, .. } => data.snapshot_into(&mut out),
        }
        DataSnapshot(out)
    }

    fn vehicle_states(&self, second: bool) -> Vec<[f64; 2]> {
        match &self.backend {
            CentralisedBackend::Clarabel { qp, uav, usv, .. } => {
                states(qp.x(), if second { *usv } else { *uav })
            }
            CentralisedBackend::Riccati { solver, .. } => {
                let o = if second { 2 } else { 0 };
                solver.states().iter().map(|x| [x[o], x[o + 1]]).collect()
            }
        }
    }

    fn vehicle_inputs(&self, second: bool) -> Vec<f64> {
        match &self.backend {
            CentralisedBackend::Clarabel { qp, uav, usv, .. } => {
                inputs(qp.x(), if second { *usv } else { *uav })
            }
            CentralisedBackend::Riccati { solver, .. } => solver
                .inputs()
                .iter()
                .map(|u| u[usize::from(second)])
                .collect(),
        }
    }

    pub fn uav_states(&self) -> Vec<[f64; 2]> {
        self.vehicle_states(false)
    }
    pub fn usv_states(&self) -> Vec<[f64; 2]> {
        self.vehicle_states(true)
    }
    pub fn uav_inputs(&self) -> Vec<f64> {
        self.vehicle_inputs(false)
    }
    pub fn usv_inputs(&self) -> Vec<f64> {
        self.vehicle_inputs(true)
    }
    /// The underlying sparse QP (clarabel backend only), for KKT checks.
    pub fn qp(&self) -> Option<&Qp> {
        match &self.backend {
            CentralisedBackend::Clarabel { qp, .. } => Some(qp),
            CentralisedBackend::Riccati { .. } => None,
        }
    }
    /// The Riccati backend's problem data as last loaded (for the kernel benchmark).
    pub fn riccati_data(&self) -> Option<&OcpData<4, 2, 4>> {
        match &self.backend {
            CentralisedBackend::Riccati { data, .. } => Some(data),
            CentralisedBackend::Clarabel { .. } => None,
        }
    }
}

/// Distributed problem 4.7 / 4.8 along one axis: one vehicle free, tracking a fixed
/// reference trajectory (the other vehicle's received plan, shifted by its age).
#[derive(Debug)]
pub struct TrackingAxisQp {
    backend: TrackingBackend,
    n: usize,
    weights: AxisWeights,
    /// The course term's linear coefficient on each stage's velocity (0: none).
    course_q: f64,
    /// Δu weight and the first input of the last solved plan.
    rd: f64,
    previous: f64,
}

#[derive(Debug)]
enum TrackingBackend {
    Clarabel {
        qp: Box<Qp>,
        blk: Block,
        x0: [Row; 2],
    },
    Riccati {
        solver: Box<OcpSolver<2, 1, 2>>,
        data: Box<OcpData<2, 1, 2>>,
    },
}

impl TrackingAxisQp {
    pub fn new(
        n: usize,
        vehicle: &AxisVehicle,
        weights: &AxisWeights,
        constraints: StateConstraints,
        settings: QpSettings,
    ) -> Result<Self, QpError> {
        if let Backend::Riccati { rho } = Backend::choose(&settings, constraints) {
            let mut data = OcpData::new(n, vehicle.model.a, vehicle.model.b);
            for i in 0..=n {
                data.q[i] = mat2(if i < n { &weights.q } else { &weights.p }) * 2.0;
                data.q[i][(1, 1)] += vehicle.course_terms().0;
                data.d[i] = Vector2::new(vehicle.vmax, vehicle.vmax);
            }
            data.r = nalgebra::Matrix1::new(2.0 * vehicle.r);
            data.r0 = nalgebra::Matrix1::new(2.0 * vehicle.rd);
            data.u_lo = nalgebra::Vector1::new(-vehicle.amax);
            data.u_hi = nalgebra::Vector1::new(vehicle.amax);
            data.c = [Vector2::new(0.0, 1.0), Vector2::new(0.0, -1.0)];
            data.rho = rho;
            return Ok(Self {
                backend: TrackingBackend::Riccati {
                    solver: Box::new(OcpSolver::new(n, settings)),
                    data: Box::new(data),
                },
                n,
                weights: *weights,
                course_q: vehicle.course_terms().1,
                rd: vehicle.rd,
                previous: 0.0,
            });
        }
        let blk = Block { offset: 0, n };
        let mut b = QpBuilder::new(Block::len(n));
        let x0 = add_vehicle(&mut b, blk, vehicle, constraints);
        add_error_cost(&mut b, blk, None, weights);
        Ok(Self {
            backend: TrackingBackend::Clarabel {
                qp: Box::new(b.build(settings)?),
                blk,
                x0,
            },
            n,
            weights: *weights,
            course_q: vehicle.course_terms().1,
            rd: vehicle.rd,
            previous: 0.0,
        })
    }

    /// Horizon N.
    pub fn horizon(&self) -> usize {
        self.n
    }

    /// Solves from `x0` toward `reference` (N+1 `[p, v]` pairs).
    pub fn solve(&mut self, x0: [f64; 2], reference: &[[f64; 2]]) -> Result<SolveInfo, QpError> {
        self.load(x0, reference)?;
        self.solve_loaded()
    }

    /// Writes the start state and the reference into the problem without solving; refuses a
    /// reference of the wrong length or non-finite values.
    pub fn load(&mut self, x0: [f64; 2], reference: &[[f64; 2]]) -> Result<(), QpError> {
        let n = self.n;
        if reference.len() != n + 1 {
            return Err(QpError::Update(format!(
                "reference has {} states, the horizon needs {}",
                reference.len(),
                n + 1
            )));
        }
        let w = self.weights;
        match &mut self.backend {
            TrackingBackend::Clarabel { qp, blk, x0: rows } => {
                let q = qp.q_mut();
                for (i, r) in reference.iter().enumerate() {
                    let m = if i < n { &w.q } else { &w.p };
                    for row in 0..2 {
                        // Linear term of (x - r)ᵀW(x - r): -2·W·r.
                        q[blk.x(i, row)] = -2.0 * (m[row][0] * r[0] + m[row][1] * r[1]);
                    }
                    q[blk.x(i, 1)] += self.course_q;
                }
                q[blk.u(0)] = -2.0 * self.rd * self.previous;
                qp.push_q()?;
                let b = qp.b_mut();
                b[rows[0]] = x0[0];
                b[rows[1]] = x0[1];
                qp.push_b()
            }
            TrackingBackend::Riccati { data, .. } => {
                for (i, r) in reference.iter().enumerate() {
                    let m = mat2(if i < n { &w.q } else { &w.p });
                    data.ql[i] = -2.0 * (m * Vector2::new(r[0], r[1]));
                    data.ql[i][1] += self.course_q;
                }
                data.x0 = Vector2::new(x0[0], x0[1]);
                data.rl0 = nalgebra::Vector1::new(-2.0 * self.rd * self.previous);
                data.check()
            }
        }
    }

    /// Solves the problem as last loaded; a solved plan's first input becomes the previous
    /// input of the next solve's Δu cost.
    pub fn solve_loaded(&mut self) -> Result<SolveInfo, QpError> {
        let info = match &mut self.backend {
            TrackingBackend::Clarabel { qp, .. } => qp.solve(),
            TrackingBackend::Riccati { solver, data } => solver.solve(data),
        }?;
        // Both backends return only solutions (Solved, AlmostSolved) as Ok.
        if let Some(&a) = self.inputs().first() {
            self.previous = a;
        }
        Ok(info)
    }

    /// Every number the next solve would read (see [`DataSnapshot`]).
    pub fn data_snapshot(&self) -> DataSnapshot {
        let mut out = Vec::new();
        match &self.backend {
            TrackingBackend::Clarabel { qp, .. } => qp.snapshot_into(&mut out),
            TrackingBackend::Riccati { data, .. } => data.snapshot_into(&mut out),
        }
        DataSnapshot(out)
    }

    pub fn states(&self) -> Vec<[f64; 2]> {
        match &self.backend {
            TrackingBackend::Clarabel { qp, blk, .. } => states(qp.x(), *blk),
            TrackingBackend::Riccati { solver, .. } => {
                solver.states().iter().map(|x| [x[0], x[1]]).collect()
            }
        }
    }
    pub fn inputs(&self) -> Vec<f64> {
        match &self.backend {
            TrackingBackend::Clarabel { qp, blk, .. } => inputs(qp.x(), *blk),
            TrackingBackend::Riccati { solver, .. } => {
                solver.inputs().iter().map(|u| u[0]).collect()
            }
        }
    }
    /// The underlying sparse QP (clarabel backend only), for KKT checks.
    pub fn qp(&self) -> Option<&Qp> {
        match &self.backend {
            TrackingBackend::Clarabel { qp, .. } => Some(qp),
            TrackingBackend::Riccati { .. } => None,
        }
    }
    /// The Riccati backend's problem data as last loaded (for the kernel benchmark).
    pub fn riccati_data(&self) -> Option<&OcpData<2, 1, 2>> {
        match &self.backend {
            TrackingBackend::Riccati { data, .. } => Some(data),
            TrackingBackend::Clarabel { .. } => None,
        }
    }
}

fn mat2(m: &Mat2) -> Matrix2<f64> {
    Matrix2::new(m[0][0], m[0][1], m[1][0], m[1][1])
}

/// Sums two per-axis reports into one: worst status, most iterations, total time and cost.
pub fn combine(a: SolveInfo, b: SolveInfo) -> SolveInfo {
    let status = if a.status == SolveStatus::Solved {
        b.status
    } else {
        a.status
    };
    SolveInfo {
        status,
        iterations: a.iterations.max(b.iterations),
        solve_time_s: a.solve_time_s + b.solve_time_s,
        objective: a.objective + b.objective,
    }
}

fn planar(x: &[Vec<[f64; 2]>; 2], u: &[Vec<f64>; 2]) -> PlanarTrajectory {
    PlanarTrajectory {
        states: x[0]
            .iter()
            .zip(&x[1])
            .map(|(ex, ny)| PlanarState::from_axes(*ex, *ny))
            .collect(),
        inputs: u[0].iter().zip(&u[1]).map(|(a, b)| [*a, *b]).collect(),
    }
}

/// Vehicle data for both axes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanarVehicle {
    pub axes: [AxisVehicle; 2],
}

/// The centralised horizontal planner: both axes of problem 4.3.
#[derive(Debug)]
pub struct CentralisedHorizontal {
    axes: [CentralisedAxisQp; 2],
}

impl CentralisedHorizontal {
    pub fn new(
        n: usize,
        uav: &PlanarVehicle,
        usv: &PlanarVehicle,
        weights: &[AxisWeights; 2],
        constraints: StateConstraints,
        settings: QpSettings,
    ) -> Result<Self, QpError> {
        let axis = |a: usize| {
            CentralisedAxisQp::new(
                n,
                &uav.axes[a],
                &usv.axes[a],
                &weights[a],
                constraints,
                settings,
            )
        };
        Ok(Self {
            axes: [axis(0)?, axis(1)?],
        })
    }

    /// Holds the boat's first input at `pin` (`[east, north]`) in the solves that follow.
    pub fn pin_usv_input(&mut self, pin: Option<[f64; 2]>) {
        for (a, axis) in self.axes.iter_mut().enumerate() {
            axis.pin_usv_input(pin.map(|p| p[a]));
        }
    }

    /// Plans both vehicles from their measured states; returns (drone, boat, report).
    pub fn solve(
        &mut self,
        uav: &PlanarState,
        usv: &PlanarState,
    ) -> Result<(PlanarTrajectory, PlanarTrajectory, SolveInfo), QpError> {
        let ix = self.axes[0].solve(uav.axis(0), usv.axis(0))?;
        let iy = self.axes[1].solve(uav.axis(1), usv.axis(1))?;
        let [ax, ay] = &self.axes;
        let drone = planar(
            &[ax.uav_states(), ay.uav_states()],
            &[ax.uav_inputs(), ay.uav_inputs()],
        );
        let boat = planar(
            &[ax.usv_states(), ay.usv_states()],
            &[ax.usv_inputs(), ay.usv_inputs()],
        );
        Ok((drone, boat, combine(ix, iy)))
    }

    pub fn axis(&self, a: usize) -> &CentralisedAxisQp {
        &self.axes[a]
    }
}

/// The distributed horizontal planner of one vehicle: both axes of problem 4.7 or 4.8.
#[derive(Debug)]
pub struct TrackingHorizontal {
    axes: [TrackingAxisQp; 2],
}

impl TrackingHorizontal {
    pub fn new(
        n: usize,
        vehicle: &PlanarVehicle,
        weights: &[AxisWeights; 2],
        constraints: StateConstraints,
        settings: QpSettings,
    ) -> Result<Self, QpError> {
        let axis =
            |a: usize| TrackingAxisQp::new(n, &vehicle.axes[a], &weights[a], constraints, settings);
        Ok(Self {
            axes: [axis(0)?, axis(1)?],
        })
    }

    pub fn horizon(&self) -> usize {
        self.axes[0].horizon()
    }

    /// Plans from `own` toward `reference` (N+1 states of the other vehicle).
    pub fn solve(
        &mut self,
        own: &PlanarState,
        reference: &[PlanarState],
    ) -> Result<(PlanarTrajectory, SolveInfo), QpError> {
        let rx: Vec<[f64; 2]> = reference.iter().map(|s| s.axis(0)).collect();
        let ry: Vec<[f64; 2]> = reference.iter().map(|s| s.axis(1)).collect();
        let ix = self.axes[0].solve(own.axis(0), &rx)?;
        let iy = self.axes[1].solve(own.axis(1), &ry)?;
        let [ax, ay] = &self.axes;
        Ok((
            planar(&[ax.states(), ay.states()], &[ax.inputs(), ay.inputs()]),
            combine(ix, iy),
        ))
    }

    pub fn axis(&self, a: usize) -> &TrackingAxisQp {
        &self.axes[a]
    }
}
