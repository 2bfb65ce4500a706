//! Quadratic programs: the landing problems ([`horizontal`], [`vertical`]) on two backends,
//! chosen in one place ([`Backend::choose`]):
//!
//! - **Riccati** ([`riccati`]): a structured interior-point solver for the problems' optimal
//!   control shape, one Riccati recursion per iteration, O(N) per solve. The default, and
//!   the one the daemons fly; it takes the soft (L1-penalty) state constraints only.
//! - **clarabel**, through the adapter here: [`QpBuilder`] collects a problem
//!   `min ½xᵀPx + qᵀx  s.t.  Ax + s = b, s ∈ K` with K a sequence of zero cones (equalities)
//!   and nonnegative cones (`≤` rows); [`Qp`] owns the solver, built once per problem shape,
//!   and updates its data in place each step. The reference the tests hold Riccati to, the
//!   backend for hard constraints, and `[mpc] solver = "clarabel"`.
//!
//! Each problem keeps both layouts behind its own backend enum; `docs/design.md` explains
//! them.

pub mod horizontal;
pub mod riccati;
pub mod vertical;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Why a QP produced no usable solution.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum QpError {
    /// The solver rejected the problem or settings when it was built.
    #[error("solver setup failed: {0}")]
    Setup(String),
    /// The solver rejected a data update (changed sparsity, presolve on).
    #[error("solver data update failed: {0}")]
    Update(String),
    /// Problem data contained NaN or infinity; nothing was solved.
    #[error("non-finite problem data in {0}")]
    NonFiniteInput(&'static str),
    /// The solver stopped without a solution.
    #[error("solver stopped with status {status:?} after {iterations} iterations")]
    Failed {
        status: SolveStatus,
        iterations: u32,
    },
    /// The solver claimed success but returned a non-finite point.
    #[error("solver returned a non-finite solution")]
    NonFiniteSolution,
}

/// Our mirror of clarabel's status, so that callers and logs do not depend on its enum.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SolveStatus {
    Solved,
    AlmostSolved,
    PrimalInfeasible,
    DualInfeasible,
    MaxIterations,
    MaxTime,
    NumericalError,
    InsufficientProgress,
    Other,
}

impl From<SolverStatus> for SolveStatus {
    fn from(s: SolverStatus) -> Self {
        match s {
            SolverStatus::Solved => Self::Solved,
            SolverStatus::AlmostSolved => Self::AlmostSolved,
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                Self::PrimalInfeasible
            }
            SolverStatus::DualInfeasible | SolverStatus::AlmostDualInfeasible => {
                Self::DualInfeasible
            }
            SolverStatus::MaxIterations => Self::MaxIterations,
            SolverStatus::MaxTime => Self::MaxTime,
            SolverStatus::NumericalError => Self::NumericalError,
            SolverStatus::InsufficientProgress => Self::InsufficientProgress,
            SolverStatus::Unsolved | SolverStatus::CallbackTerminated => Self::Other,
        }
    }
}

/// What one successful solve reports.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SolveInfo {
    pub status: SolveStatus,
    pub iterations: u32,
    /// Solver-internal time [s] (the solver's own clock, not ours).
    pub solve_time_s: f64,
    /// Objective value ½xᵀPx + qᵀx (without constant terms).
    pub objective: f64,
}

pub use crate::config::SolverKind;

/// The backend a problem is built on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Backend {
    /// The Riccati solver, with the L1 penalty `rho` on state-constraint violations.
    Riccati { rho: f64 },
    /// clarabel, with the constraints as given.
    Clarabel,
}

impl Backend {
    /// Riccati when it is asked for and the state constraints are soft (the only kind it
    /// takes); clarabel otherwise.
    pub fn choose(settings: &QpSettings, constraints: horizontal::StateConstraints) -> Self {
        match (settings.kind, constraints) {
            (SolverKind::Riccati, horizontal::StateConstraints::Soft(rho)) => Self::Riccati { rho },
            _ => Self::Clarabel,
        }
    }
}

/// A monotonic clock [s] that the driver lends the solvers (the core reads none of its own):
/// it times each Riccati solve (`SolveInfo::solve_time_s`) and enforces `time_limit_s`.
/// Without one, a Riccati solve is neither timed (0 s) nor limited in time; clarabel keeps its
/// own timer either way.
#[derive(Clone, Copy)]
pub struct Stopwatch(pub fn() -> f64);

impl Stopwatch {
    /// Seconds on this clock.
    pub fn now_s(self) -> f64 {
        (self.0)()
    }
}

impl std::fmt::Debug for Stopwatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Stopwatch")
    }
}

/// Settings compare by what they ask of a solve: any two clocks measure the same time.
impl PartialEq for Stopwatch {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

/// Limits applied to every solve, and the solver.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QpSettings {
    pub max_iterations: u32,
    /// Wall-time limit [s]; `f64::INFINITY` for none (a Riccati solve needs `stopwatch`).
    pub time_limit_s: f64,
    /// The driver's clock for the Riccati solver's timing and time limit.
    pub stopwatch: Option<Stopwatch>,
    pub kind: SolverKind,
    /// clarabel's gap and feasibility tolerances (`None`: its defaults, 1e-8); tests
    /// tighten them to make clarabel an exact reference. The Riccati solver uses
    /// [`riccati::TOLERANCE`].
    pub tolerance: Option<f64>,
    /// Riccati: start each solve from the previous solution, shifted one stage.
    pub warm_start: bool,
}

impl Default for QpSettings {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            time_limit_s: f64::INFINITY,
            stopwatch: None,
            kind: SolverKind::default(),
            tolerance: None,
            warm_start: false,
        }
    }
}

/// A row of A in the builder, by the index it will have in the final problem.
pub type Row = usize;

/// Collects a QP in triplet form. Rows are numbered in the order they are added.
#[derive(Debug, Default)]
pub struct QpBuilder {
    n: usize,
    /// Triplets `(column, row, value)`; repeats are summed when building.
    p: Vec<(usize, usize, f64)>,
    q: Vec<f64>,
    a: Vec<(usize, usize, f64)>,
    b: Vec<f64>,
    cones: Vec<SupportedConeT<f64>>,
}

impl QpBuilder {
    /// A problem in `n` variables.
    pub fn new(n: usize) -> Self {
        Self {
            n,
            q: vec![0.0; n],
            ..Self::default()
        }
    }

    /// Adds `v` to P[i][j] (and keeps the entry, even if zero, so it can be updated later).
    /// Only the upper triangle is stored; `(i, j)` and `(j, i)` name the same entry.
    pub fn add_p(&mut self, i: usize, j: usize, v: f64) {
        self.p.push((i.max(j), i.min(j), v)); // (column, row) with row ≤ column
    }

    /// Adds `v` to q[i].
    pub fn add_q(&mut self, i: usize, v: f64) {
        self.q[i] += v;
    }

    /// Adds the equality `Σ c·x = rhs`; returns its row.
    pub fn eq(&mut self, coefs: &[(usize, f64)], rhs: f64) -> Row {
        self.row(coefs, rhs, true)
    }

    /// Adds the inequality `Σ c·x ≤ rhs`; returns its row.
    pub fn le(&mut self, coefs: &[(usize, f64)], rhs: f64) -> Row {
        self.row(coefs, rhs, false)
    }

    fn row(&mut self, coefs: &[(usize, f64)], rhs: f64, equality: bool) -> Row {
        let r = self.b.len();
        self.a.extend(coefs.iter().map(|&(j, c)| (j, r, c)));
        self.b.push(rhs);
        match (self.cones.last_mut(), equality) {
            (Some(SupportedConeT::ZeroConeT(k)), true)
            | (Some(SupportedConeT::NonnegativeConeT(k)), false) => *k += 1,
            (_, true) => self.cones.push(SupportedConeT::ZeroConeT(1)),
            (_, false) => self.cones.push(SupportedConeT::NonnegativeConeT(1)),
        }
        r
    }

    /// Number of rows so far.
    pub fn rows(&self) -> usize {
        self.b.len()
    }

    /// Builds the solver.
    pub fn build(self, settings: QpSettings) -> Result<Qp, QpError> {
        let m = self.b.len();
        let p = csc(self.n, self.n, self.p);
        let a = csc(m, self.n, self.a);
        let mut s = DefaultSettingsBuilder::<f64>::default();
        s.verbose(false)
            .presolve_enable(false)
            .input_sparse_dropzeros(false)
            .max_iter(settings.max_iterations)
            .time_limit(settings.time_limit_s);
        if let Some(tol) = settings.tolerance {
            s.tol_gap_abs(tol)
                .tol_gap_rel(tol)
                .tol_feas(tol)
                .tol_ktratio(tol);
        }
        let s = s.build().map_err(|e| QpError::Setup(e.to_string()))?;
        let solver = DefaultSolver::new(&p, &self.q, &a, &self.b, &self.cones, s)
            .map_err(|e| QpError::Setup(e.to_string()))?;
        Ok(Qp {
            solver,
            p,
            q: self.q,
            a,
            b: self.b,
            cones: self.cones,
        })
    }
}

/// Compressed columns from `(column, row, value)` triplets, repeats summed (and kept even
/// when they sum to zero, so that the entry can be updated later).
pub fn csc(m: usize, n: usize, mut entries: Vec<(usize, usize, f64)>) -> CscMatrix<f64> {
    // Stable, so repeats are summed in the order they were added.
    entries.sort_by_key(|&(col, row, _)| (col, row));
    let mut colptr = vec![0usize; n + 1];
    let mut rowval = Vec::with_capacity(entries.len());
    let mut nzval: Vec<f64> = Vec::with_capacity(entries.len());
    let mut last = None;
    for (col, row, v) in entries {
        if last == Some((col, row)) {
            if let Some(x) = nzval.last_mut() {
                *x += v;
            }
            continue;
        }
        last = Some((col, row));
        colptr[col + 1] += 1;
        rowval.push(row);
        nzval.push(v);
    }
    for j in 0..n {
        colptr[j + 1] += colptr[j];
    }
    CscMatrix::new(m, n, colptr, rowval, nzval)
}

/// A QP with its solver, kept between steps. Updates overwrite values, never structure.
pub struct Qp {
    solver: DefaultSolver<f64>,
    // Our own unscaled copy of the data, for updates and for independent KKT checks.
    p: CscMatrix<f64>,
    q: Vec<f64>,
    a: CscMatrix<f64>,
    b: Vec<f64>,
    cones: Vec<SupportedConeT<f64>>,
}

impl std::fmt::Debug for Qp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Qp")
            .field("n", &self.q.len())
            .field("m", &self.b.len())
            .finish()
    }
}

impl Qp {
    /// Number of variables.
    pub fn n(&self) -> usize {
        self.q.len()
    }

    /// Index into P's stored values of entry (i, j), if it was added when building.
    pub fn p_index(&self, i: usize, j: usize) -> Option<usize> {
        let (col, row) = (i.max(j), i.min(j));
        let lo = self.p.colptr[col];
        let hi = self.p.colptr[col + 1];
        self.p.rowval[lo..hi]
            .binary_search(&row)
            .ok()
            .map(|k| lo + k)
    }

    /// Mutable access to q; call [`Qp::push_q`] after editing.
    pub fn q_mut(&mut self) -> &mut [f64] {
        &mut self.q
    }

    /// Mutable access to b; call [`Qp::push_b`] after editing.
    pub fn b_mut(&mut self) -> &mut [f64] {
        &mut self.b
    }

    /// Mutable access to P's stored values (see [`Qp::p_index`]); call [`Qp::push_p`] after.
    pub fn p_values_mut(&mut self) -> &mut [f64] {
        &mut self.p.nzval
    }

    /// Hands the edited q to the solver.
    pub fn push_q(&mut self) -> Result<(), QpError> {
        check_finite(&self.q, "q")?;
        self.solver
            .update_q(&self.q)
            .map_err(|e| QpError::Update(e.to_string()))
    }

    /// Hands the edited b to the solver.
    pub fn push_b(&mut self) -> Result<(), QpError> {
        check_finite(&self.b, "b")?;
        self.solver
            .update_b(&self.b)
            .map_err(|e| QpError::Update(e.to_string()))
    }

    /// Hands the edited P values to the solver.
    pub fn push_p(&mut self) -> Result<(), QpError> {
        check_finite(&self.p.nzval, "P")?;
        self.solver
            .update_P(&self.p.nzval)
            .map_err(|e| QpError::Update(e.to_string()))
    }

    /// Solves with the current data. On success the primal point is [`Qp::x`].
    pub fn solve(&mut self) -> Result<SolveInfo, QpError> {
        self.solver.solve();
        let sol = &self.solver.solution;
        let status = SolveStatus::from(sol.status);
        match status {
            SolveStatus::Solved | SolveStatus::AlmostSolved => {}
            _ => {
                return Err(QpError::Failed {
                    status,
                    iterations: sol.iterations,
                });
            }
        }
        if sol.x.iter().any(|v| !v.is_finite()) {
            return Err(QpError::NonFiniteSolution);
        }
        Ok(SolveInfo {
            status,
            iterations: sol.iterations,
            solve_time_s: sol.solve_time,
            objective: sol.obj_val,
        })
    }

    /// Appends our copy of the data (P's stored values, q, A's stored values, b).
    pub fn snapshot_into(&self, out: &mut Vec<f64>) {
        out.extend(
            self.p
                .nzval
                .iter()
                .chain(&self.q)
                .chain(&self.a.nzval)
                .chain(&self.b),
        );
    }

    /// The primal solution of the last solve.
    pub fn x(&self) -> &[f64] {
        &self.solver.solution.x
    }

    /// Residuals of the KKT conditions at the last solution, computed from our own copy of
    /// the problem data (independently of the solver's internal scaling).
    pub fn kkt_residuals(&self) -> KktResiduals {
        let sol = &self.solver.solution;
        let (x, z, s) = (&sol.x, &sol.z, &sol.s);
        let n = self.q.len();
        let m = self.b.len();
        // P is stored upper-triangular: apply it symmetrically.
        let mut px = vec![0.0; n];
        for col in 0..n {
            for k in self.p.colptr[col]..self.p.colptr[col + 1] {
                let row = self.p.rowval[k];
                let v = self.p.nzval[k];
                px[row] += v * x[col];
                if row != col {
                    px[col] += v * x[row];
                }
            }
        }
        let mut ax = vec![0.0; m];
        let mut atz = vec![0.0; n];
        for col in 0..n {
            for k in self.a.colptr[col]..self.a.colptr[col + 1] {
                let row = self.a.rowval[k];
                ax[row] += self.a.nzval[k] * x[col];
                atz[col] += self.a.nzval[k] * z[row];
            }
        }
        let dual = (0..n)
            .map(|i| (px[i] + self.q[i] + atz[i]).abs())
            .fold(0.0, f64::max);
        let primal = (0..m)
            .map(|i| (ax[i] + s[i] - self.b[i]).abs())
            .fold(0.0, f64::max);
        let mut cone = 0.0f64;
        let mut row = 0;
        for c in &self.cones {
            match *c {
                SupportedConeT::ZeroConeT(k) => {
                    for i in row..row + k {
                        cone = cone.max(s[i].abs());
                    }
                    row += k;
                }
                SupportedConeT::NonnegativeConeT(k) => {
                    for i in row..row + k {
                        cone = cone.max((-s[i]).max(0.0)).max((-z[i]).max(0.0));
                    }
                    row += k;
                }
                _ => {}
            }
        }
        let gap = s.iter().zip(z).map(|(s, z)| s * z).sum::<f64>().abs();
        let objective = 0.5 * x.iter().zip(&px).map(|(a, b)| a * b).sum::<f64>()
            + x.iter().zip(&self.q).map(|(a, b)| a * b).sum::<f64>();
        KktResiduals {
            primal,
            dual,
            complementarity: gap,
            cone,
            objective,
        }
    }
}

/// Every number a solve reads, flattened in a fixed order: for the clarabel backend P's
/// stored values, q, A's stored values and b; for the Riccati backend the fields of
/// [`riccati::OcpData`]. Two problems whose snapshots agree bit for bit are the same
/// problem, which is how the property tests check that a problem updated in place holds
/// exactly what a fresh build would (`tests/it/properties.rs`).
#[derive(Clone, Debug, Default)]
pub struct DataSnapshot(pub Vec<f64>);

impl DataSnapshot {
    /// Bit-for-bit equality (NaN equal to the same NaN, 0.0 not equal to -0.0).
    pub fn same_bits(&self, other: &Self) -> bool {
        self.0.len() == other.0.len()
            && self
                .0
                .iter()
                .zip(&other.0)
                .all(|(a, b)| a.to_bits() == b.to_bits())
    }
}

/// Infinity-norm residuals of the KKT conditions (see [`Qp::kkt_residuals`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KktResiduals {
    /// ‖Ax + s − b‖∞
    pub primal: f64,
    /// ‖Px + q + Aᵀz‖∞
    pub dual: f64,
    /// |sᵀz|
    pub complementarity: f64,
    /// Largest cone-membership violation of s or z.
    pub cone: f64,
    /// ½xᵀPx + qᵀx from our data.
    pub objective: f64,
}

fn check_finite(v: &[f64], what: &'static str) -> Result<(), QpError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(QpError::NonFiniteInput(what))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiny_box_qp_matches_hand_solution() {
        // min ½(x0² + x1²) - x0 - 3x1  s.t. x0 + x1 = 1, x1 ≤ 0.75
        let mut b = QpBuilder::new(2);
        b.add_p(0, 0, 1.0);
        b.add_p(1, 1, 1.0);
        b.add_q(0, -1.0);
        b.add_q(1, -3.0);
        b.eq(&[(0, 1.0), (1, 1.0)], 1.0);
        b.le(&[(1, 1.0)], 0.75);
        let mut qp = b.build(QpSettings::default()).unwrap();
        let info = qp.solve().unwrap();
        assert_eq!(info.status, SolveStatus::Solved);
        assert!((qp.x()[0] - 0.25).abs() < 1e-7);
        assert!((qp.x()[1] - 0.75).abs() < 1e-7);
        let r = qp.kkt_residuals();
        assert!(r.primal < 1e-8 && r.dual < 1e-8 && r.complementarity < 1e-7 && r.cone < 1e-9);
    }

    #[test]
    fn infeasible_problem_is_an_error_not_a_solution() {
        let mut b = QpBuilder::new(1);
        b.add_p(0, 0, 1.0);
        b.le(&[(0, 1.0)], -1.0);
        b.le(&[(0, -1.0)], -1.0);
        let mut qp = b.build(QpSettings::default()).unwrap();
        match qp.solve() {
            Err(QpError::Failed { status, .. }) => {
                assert_eq!(status, SolveStatus::PrimalInfeasible)
            }
            other => panic!("expected infeasibility, got {other:?}"),
        }
    }

    #[test]
    fn non_finite_update_is_refused() {
        let mut b = QpBuilder::new(1);
        b.add_p(0, 0, 1.0);
        b.le(&[(0, 1.0)], 1.0);
        let mut qp = b.build(QpSettings::default()).unwrap();
        qp.b_mut()[0] = f64::NAN;
        assert_eq!(qp.push_b(), Err(QpError::NonFiniteInput("b")));
    }
}
