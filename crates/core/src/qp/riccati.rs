//! A structure-exploiting primal-dual interior-point solver for the landing problems'
//! optimal-control form (like HPIPM's OCP QP, for our small fixed sizes):
//!
//! ```text
//! min  Σ_{i=0..N} ½ x_iᵀ Q_i x_i + q_iᵀ x_i  +  Σ_{i<N} ½ u_iᵀ R u_i  +  ρ Σ_{i,j} σ_ij
//!      + ½ u_0ᵀ R₀ u_0 + r₀ᵀ u_0                 (the first move's own cost, e.g. Δu)
//! s.t. x_{i+1} = A x_i + B u_i,   x_0 = x̄,
//!      u_lo ≤ u_i ≤ u_hi                      (hard, i < N)
//!      c_jᵀ x_i ≤ d_ij + σ_ij,  σ_ij ≥ 0       (soft state rows, i ≥ first_soft_stage)
//! ```
//!
//! with `NX` states, `NU` inputs and `NC` soft rows per stage as const generics (nalgebra
//! fixed-size matrices, no allocation per iteration). Mehrotra predictor–corrector on the
//! inequalities; the iterates satisfy the dynamics exactly (inputs are the free variables,
//! states are rolled out), so each Newton system is an unconstrained LQ problem in the
//! input steps, solved by one Riccati recursion backward and a roll-out forward. The soft
//! slacks σ are eliminated stage by stage: a soft row with barrier weights D₁ (its own row)
//! and D₂ (σ ≥ 0) adds `D₁D₂/(D₁+D₂)·c cᵀ` to the stage Hessian. One factorisation serves
//! both the predictor and the corrector. Cost per iteration: O(N·NX³).
//!
//! Termination is honest: `Solved` only when the primal residual, the complementarity gap
//! and the reduced dual residual (the input-space gradient of the Lagrangian, by an adjoint
//! sweep) are all below tolerance; otherwise `MaxIterations`, `MaxTime` or
//! `NumericalError`. Inconsistent input bounds (`u_lo > u_hi`) are `PrimalInfeasible`; with
//! every state constraint soft, nothing else can be infeasible.

use nalgebra::{SMatrix, SVector};

use super::{QpError, QpSettings, SolveInfo, SolveStatus, Stopwatch};

/// `max` without NaN handling: a NaN `b` is ignored. `f64::max` is NaN-aware, which costs
/// a compare/and/or chain in the hot loops; non-finite iterates are caught elsewhere (the
/// objective and the gap are sums, so a NaN shows there).
#[inline(always)]
fn fmax(a: f64, b: f64) -> f64 {
    if b > a { b } else { a }
}

/// The smallest slack or multiplier of a warm start. Smaller starts closer to the previous
/// optimum: mean warm iterations over 30 randomised landings per algorithm (local
/// simulation) 8.9 at 1e-3, 6.7 at 1e-6, 5.7 at 1e-8, and over the SITL fault campaign
/// 10.4, 8.5, 8.2 — but the longest warm solve grows (27, 32, 38 and 29, 37, 44
/// iterations), and no warm start failed at any of them. 1e-6 takes most of the gain.
const WARM_FLOOR: f64 = 1e-6;

/// Relative tolerance on the residuals and the gap.
pub const TOLERANCE: f64 = 1e-9;

/// Problem data. `q`, `ql` and `d` have N+1 entries (stage N is terminal: no input).
#[derive(Clone, Debug)]
pub struct OcpData<const NX: usize, const NU: usize, const NC: usize> {
    pub n: usize,
    pub a: SMatrix<f64, NX, NX>,
    pub b: SMatrix<f64, NX, NU>,
    pub q: Vec<SMatrix<f64, NX, NX>>,
    pub ql: Vec<SVector<f64, NX>>,
    pub r: SMatrix<f64, NU, NU>,
    /// Extra input cost of stage 0 only: ½u₀ᵀR₀u₀ + r₀ᵀu₀. A penalty on the change from the
    /// previous step's input ū, ½(u₀ − ū)ᵀW(u₀ − ū), is R₀ = W, r₀ = −Wū (the constant
    /// dropped): it adds nothing to the structure, one more term in one stage.
    pub r0: SMatrix<f64, NU, NU>,
    pub rl0: SVector<f64, NU>,
    pub u_lo: SVector<f64, NU>,
    pub u_hi: SVector<f64, NU>,
    pub c: [SVector<f64, NX>; NC],
    pub d: Vec<SVector<f64, NC>>,
    pub first_soft_stage: usize,
    pub rho: f64,
    pub x0: SVector<f64, NX>,
}

impl<const NX: usize, const NU: usize, const NC: usize> OcpData<NX, NU, NC> {
    /// The input Hessian of stage `i` (R, plus R₀ at stage 0).
    #[inline]
    fn r_at(&self, i: usize) -> SMatrix<f64, NU, NU> {
        if i == 0 { self.r + self.r0 } else { self.r }
    }

    /// The input-cost gradient of stage `i` at `u`.
    #[inline]
    fn gu_at(&self, i: usize, u: &SVector<f64, NU>) -> SVector<f64, NU> {
        if i == 0 {
            (self.r + self.r0) * u + self.rl0
        } else {
            self.r * u
        }
    }

    /// Zero costs and wide-open rows for horizon `n`; the caller fills in the rest.
    pub fn new(n: usize, a: SMatrix<f64, NX, NX>, b: SMatrix<f64, NX, NU>) -> Self {
        Self {
            n,
            a,
            b,
            q: vec![SMatrix::zeros(); n + 1],
            ql: vec![SVector::zeros(); n + 1],
            r: SMatrix::identity(),
            r0: SMatrix::zeros(),
            rl0: SVector::zeros(),
            u_lo: SVector::from_element(-1.0),
            u_hi: SVector::from_element(1.0),
            c: [SVector::zeros(); NC],
            d: vec![SVector::from_element(1.0); n + 1],
            first_soft_stage: 0,
            rho: 1.0,
            x0: SVector::zeros(),
        }
    }

    /// Checks the data a solve would read: stage lengths, finiteness, the soft penalty.
    pub fn check(&self) -> Result<(), QpError> {
        let n = self.n;
        if self.q.len() != n + 1 || self.ql.len() != n + 1 || self.d.len() != n + 1 {
            return Err(QpError::Update(format!(
                "stage data lengths {}, {}, {} do not match the horizon {n} + 1",
                self.q.len(),
                self.ql.len(),
                self.d.len()
            )));
        }
        if !self.x0.iter().all(|v| v.is_finite()) {
            return Err(QpError::NonFiniteInput("initial state"));
        }
        if !self.ql.iter().flat_map(|v| v.iter()).all(|v| v.is_finite())
            || !self.q.iter().flat_map(|m| m.iter()).all(|v| v.is_finite())
        {
            return Err(QpError::NonFiniteInput("stage costs"));
        }
        if !self.d.iter().flat_map(|v| v.iter()).all(|v| v.is_finite()) {
            return Err(QpError::NonFiniteInput("state bounds"));
        }
        if !self.r0.iter().chain(self.rl0.iter()).all(|v| v.is_finite()) {
            return Err(QpError::NonFiniteInput("first-move cost"));
        }
        if !(self.rho.is_finite() && self.rho > 0.0) {
            return Err(QpError::Setup(format!(
                "soft penalty {} must be > 0",
                self.rho
            )));
        }
        Ok(())
    }

    /// Appends every number a solve reads, in a fixed order (see [`crate::qp::DataSnapshot`]).
    pub fn snapshot_into(&self, out: &mut Vec<f64>) {
        out.push(self.n as f64);
        out.extend(self.a.iter().chain(self.b.iter()));
        out.extend(self.q.iter().flat_map(|m| m.iter()));
        out.extend(self.ql.iter().flat_map(|v| v.iter()));
        out.extend(
            self.r
                .iter()
                .chain(self.r0.iter())
                .chain(self.rl0.iter())
                .chain(self.u_lo.iter())
                .chain(self.u_hi.iter()),
        );
        out.extend(self.c.iter().flat_map(|v| v.iter()));
        out.extend(self.d.iter().flat_map(|v| v.iter()));
        out.push(self.first_soft_stage as f64);
        out.push(self.rho);
        out.extend(self.x0.iter());
    }
}

/// The solver with its workspace, reused from solve to solve.
#[derive(Clone, Debug)]
pub struct OcpSolver<const NX: usize, const NU: usize, const NC: usize> {
    settings: QpSettings,
    x: Vec<SVector<f64, NX>>,
    u: Vec<SVector<f64, NU>>,
    sig: Vec<SVector<f64, NC>>,
    // Inequality slacks t and multipliers λ: box upper/lower (i < N), soft row / σ ≥ 0.
    t_hi: Vec<SVector<f64, NU>>,
    t_lo: Vec<SVector<f64, NU>>,
    t_s: Vec<SVector<f64, NC>>,
    t_p: Vec<SVector<f64, NC>>,
    l_hi: Vec<SVector<f64, NU>>,
    l_lo: Vec<SVector<f64, NU>>,
    l_s: Vec<SVector<f64, NC>>,
    l_p: Vec<SVector<f64, NC>>,
    // Riccati factors and the step.
    p: Vec<SMatrix<f64, NX, NX>>,
    k: Vec<SMatrix<f64, NU, NX>>,
    s_chol: Vec<SMatrix<f64, NU, NU>>,
    hxx: Vec<SMatrix<f64, NX, NX>>,
    dx: Vec<SVector<f64, NX>>,
    du: Vec<SVector<f64, NU>>,
    dsig: Vec<SVector<f64, NC>>,
    // Per-iteration caches: stage gradient Qx + q, primal residuals of every row, P_{i+1}B.
    gf: Vec<SVector<f64, NX>>,
    rp_hi: Vec<SVector<f64, NU>>,
    rp_lo: Vec<SVector<f64, NU>>,
    rp_s: Vec<SVector<f64, NC>>,
    rp_p: Vec<SVector<f64, NC>>,
    pb: Vec<SMatrix<f64, NX, NU>>,
    // 1/t and 1/λ of every row, and 1/(D₁+D₂) of every soft row (divisions are slow).
    it_hi: Vec<SVector<f64, NU>>,
    it_lo: Vec<SVector<f64, NU>>,
    it_s: Vec<SVector<f64, NC>>,
    it_p: Vec<SVector<f64, NC>>,
    il_hi: Vec<SVector<f64, NU>>,
    il_lo: Vec<SVector<f64, NU>>,
    il_s: Vec<SVector<f64, NC>>,
    il_p: Vec<SVector<f64, NC>>,
    id12: Vec<SVector<f64, NC>>,
    // Per-direction scratch, kept to avoid allocating in the iterations.
    gx: Vec<SVector<f64, NX>>,
    gs: Vec<SVector<f64, NC>>,
    kff: Vec<SVector<f64, NU>>,
    aff: RowSteps<NU, NC>,
    cor: RowSteps<NU, NC>,
    iterations: u32,
    objective: f64,
    /// The last solve succeeded: its iterate, shifted one stage, starts the next solve.
    solved: bool,
}

impl<const NX: usize, const NU: usize, const NC: usize> OcpSolver<NX, NU, NC> {
    pub fn new(n: usize, settings: QpSettings) -> Self {
        Self {
            settings,
            x: vec![SVector::zeros(); n + 1],
            u: vec![SVector::zeros(); n],
            sig: vec![SVector::zeros(); n + 1],
            t_hi: vec![SVector::zeros(); n],
            t_lo: vec![SVector::zeros(); n],
            t_s: vec![SVector::zeros(); n + 1],
            t_p: vec![SVector::zeros(); n + 1],
            l_hi: vec![SVector::zeros(); n],
            l_lo: vec![SVector::zeros(); n],
            l_s: vec![SVector::zeros(); n + 1],
            l_p: vec![SVector::zeros(); n + 1],
            p: vec![SMatrix::zeros(); n + 1],
            k: vec![SMatrix::zeros(); n],
            s_chol: vec![SMatrix::zeros(); n],
            hxx: vec![SMatrix::zeros(); n + 1],
            dx: vec![SVector::zeros(); n + 1],
            du: vec![SVector::zeros(); n],
            dsig: vec![SVector::zeros(); n + 1],
            gf: vec![SVector::zeros(); n + 1],
            rp_hi: vec![SVector::zeros(); n],
            rp_lo: vec![SVector::zeros(); n],
            rp_s: vec![SVector::zeros(); n + 1],
            rp_p: vec![SVector::zeros(); n + 1],
            pb: vec![SMatrix::zeros(); n],
            it_hi: vec![SVector::zeros(); n],
            it_lo: vec![SVector::zeros(); n],
            it_s: vec![SVector::zeros(); n + 1],
            it_p: vec![SVector::zeros(); n + 1],
            il_hi: vec![SVector::zeros(); n],
            il_lo: vec![SVector::zeros(); n],
            il_s: vec![SVector::zeros(); n + 1],
            il_p: vec![SVector::zeros(); n + 1],
            id12: vec![SVector::zeros(); n + 1],
            gx: vec![SVector::zeros(); n + 1],
            gs: vec![SVector::zeros(); n + 1],
            kff: vec![SVector::zeros(); n],
            aff: RowSteps::new(n),
            cor: RowSteps::new(n),
            iterations: 0,
            objective: 0.0,
            solved: false,
        }
    }

    pub fn states(&self) -> &[SVector<f64, NX>] {
        &self.x
    }
    pub fn inputs(&self) -> &[SVector<f64, NU>] {
        &self.u
    }
    pub fn slacks(&self) -> &[SVector<f64, NC>] {
        &self.sig
    }

    /// Solves `data`. After a successful solve at the same horizon, the next one starts
    /// from its solution shifted one stage (the receding horizon's step) with the slacks
    /// and multipliers pushed away from zero; if that start fails to converge, it retries
    /// once from the cold start, so a warm start can cost iterations but never a result.
    pub fn solve(&mut self, data: &OcpData<NX, NU, NC>) -> Result<SolveInfo, QpError> {
        let started = self.settings.stopwatch.map(Stopwatch::now_s);
        if self.solved && self.settings.warm_start && self.x.len() == data.n + 1 {
            self.solved = false;
            let warm = self.solve_from(data, started, true);
            let warm_iterations = self.iterations;
            match warm {
                Ok(info) => return Ok(info),
                Err(QpError::Failed { status, .. })
                    if status != SolveStatus::PrimalInfeasible
                        && status != SolveStatus::MaxTime =>
                {
                    let cold = self.solve_from(data, started, false);
                    self.iterations += warm_iterations;
                    return cold.map(|mut info| {
                        info.iterations = self.iterations;
                        info
                    });
                }
                Err(e) => return Err(e),
            }
        }
        self.solved = false;
        self.solve_from(data, started, false)
    }

    /// Puts the solver at the cold start of `data` without iterating: the point
    /// [`Self::kernel_step`] is timed at (benchmarks; `cargo bench --bench qp`).
    pub fn kernel_start(&mut self, data: &OcpData<NX, NU, NC>) {
        if self.x.len() != data.n + 1 {
            *self = Self::new(data.n, self.settings);
        }
        self.initialise(data);
        self.gradient(data);
    }

    /// The solver's kernel, once, at the present iterate: the Newton system's Riccati
    /// factorisation and one solve of it (the predictor), with the per-iteration caches
    /// they share. An interior-point iteration is this plus a second solve (the corrector),
    /// the residuals and the step. Leaves the iterate where it was, so it can be timed over
    /// and over; false if the Hessian is not positive definite.
    pub fn kernel_step(&mut self, data: &OcpData<NX, NU, NC>) -> bool {
        if self.x.len() != data.n + 1 {
            return false;
        }
        self.prepare(data);
        if !self.factor(data) {
            return false;
        }
        let mut affine = std::mem::take(&mut self.aff);
        self.direction(data, 0.0, None, &mut affine);
        self.aff = affine;
        true
    }

    /// Seconds since `started` on the driver's stopwatch (0 without one).
    fn elapsed_s(&self, started: Option<f64>) -> f64 {
        match (self.settings.stopwatch, started) {
            (Some(clock), Some(t0)) => clock.now_s() - t0,
            _ => 0.0,
        }
    }

    fn solve_from(
        &mut self,
        data: &OcpData<NX, NU, NC>,
        started: Option<f64>,
        warm: bool,
    ) -> Result<SolveInfo, QpError> {
        data.check()?;
        let n = data.n;
        if self.x.len() != n + 1 {
            *self = Self::new(n, self.settings);
        }
        if (0..NU).any(|m| data.u_lo[m] > data.u_hi[m]) {
            return Err(QpError::Failed {
                status: SolveStatus::PrimalInfeasible,
                iterations: 0,
            });
        }
        if warm {
            self.initialise_warm(data);
        } else {
            self.initialise(data);
        }
        let scale = 1.0
            + data.u_hi.abs().max().max(data.u_lo.abs().max())
            + data.d.iter().map(|v| v.abs().max()).fold(0.0, f64::max);
        let rows = self.row_count(data) as f64;
        self.iterations = 0;
        loop {
            self.gradient(data);
            let (rp, mu) = self.primal_residual_and_gap(data);
            self.objective = self.cost(data);
            let tol = TOLERANCE * (1.0 + self.objective.abs());
            // The dual residual takes an adjoint sweep: only worth it once the rest holds.
            if rp <= TOLERANCE * scale
                && mu * rows <= tol
                && self.dual_residual(data) <= TOLERANCE * (1.0 + data.rho)
            {
                if self.x.iter().any(|v| !v.iter().all(|e| e.is_finite())) {
                    return Err(QpError::NonFiniteSolution);
                }
                self.solved = true;
                return Ok(SolveInfo {
                    status: SolveStatus::Solved,
                    iterations: self.iterations,
                    solve_time_s: self.elapsed_s(started),
                    objective: self.objective,
                });
            }
            if self.iterations >= self.settings.max_iterations {
                return Err(QpError::Failed {
                    status: SolveStatus::MaxIterations,
                    iterations: self.iterations,
                });
            }
            if self.elapsed_s(started) > self.settings.time_limit_s {
                return Err(QpError::Failed {
                    status: SolveStatus::MaxTime,
                    iterations: self.iterations,
                });
            }
            if !mu.is_finite() || !rp.is_finite() || !self.objective.is_finite() {
                return Err(QpError::Failed {
                    status: SolveStatus::NumericalError,
                    iterations: self.iterations,
                });
            }
            self.iterations += 1;
            self.prepare(data);
            if !self.factor(data) {
                return Err(QpError::Failed {
                    status: SolveStatus::NumericalError,
                    iterations: self.iterations,
                });
            }
            let (mut affine, mut step) =
                (std::mem::take(&mut self.aff), std::mem::take(&mut self.cor));
            // Predictor: pure Newton on the complementarity t∘λ = 0.
            self.direction(data, 0.0, None, &mut affine);
            let mu_aff = self.complementarity_after(data, &affine) / rows;
            let centring = (mu_aff / mu).powi(3).clamp(0.0, 1.0);
            // Corrector: aim at σμ with the predictor's second-order term.
            self.direction(data, centring * mu, Some(&affine), &mut step);
            let alpha = (0.99 * step.alpha).min(1.0);
            self.take_step(data, alpha, &step);
            (self.aff, self.cor) = (affine, step);
        }
    }

    fn row_count(&self, data: &OcpData<NX, NU, NC>) -> usize {
        2 * NU * data.n + 2 * NC * (data.n + 1 - data.first_soft_stage.min(data.n + 1))
    }

    fn soft_active(data: &OcpData<NX, NU, NC>, i: usize) -> bool {
        i >= data.first_soft_stage
    }

    fn initialise(&mut self, data: &OcpData<NX, NU, NC>) {
        let n = data.n;
        for i in 0..n {
            let mid = (data.u_lo + data.u_hi) * 0.5;
            // Start at 0 where the box allows, else its middle.
            self.u[i] = SVector::from_fn(|m, _| {
                if data.u_lo[m] < 0.0 && data.u_hi[m] > 0.0 {
                    0.0
                } else {
                    mid[m]
                }
            });
        }
        self.x[0] = data.x0;
        for i in 0..n {
            self.x[i + 1] = data.a * self.x[i] + data.b * self.u[i];
        }
        for i in 0..n {
            self.t_hi[i] = (data.u_hi - self.u[i]).map(|v| v.max(1.0));
            self.t_lo[i] = (self.u[i] - data.u_lo).map(|v| v.max(1.0));
            self.l_hi[i] = SVector::from_element(1.0);
            self.l_lo[i] = SVector::from_element(1.0);
        }
        for i in 0..=n {
            if !Self::soft_active(data, i) {
                self.clear_soft_stage(i);
                continue;
            }
            for j in 0..NC {
                let g = data.c[j].dot(&self.x[i]) - data.d[i][j];
                self.sig[i][j] = g.max(0.0) + 1.0;
                self.t_s[i][j] = (self.sig[i][j] - g).max(1.0);
                self.t_p[i][j] = self.sig[i][j];
                // σ ≥ 0 is the row that holds at the optimum of an inactive soft row: its
                // multiplier there is ρ.
                self.l_s[i][j] = 1.0;
                self.l_p[i][j] = data.rho;
            }
        }
    }

    /// A stage without soft rows: slacks and multipliers at neutral values that no sum sees.
    fn clear_soft_stage(&mut self, i: usize) {
        self.sig[i] = SVector::zeros();
        self.t_s[i] = SVector::from_element(1.0);
        self.t_p[i] = SVector::from_element(1.0);
        self.l_s[i] = SVector::zeros();
        self.l_p[i] = SVector::zeros();
    }

    /// The previous solution shifted one stage: inputs (last one repeated), states rolled
    /// out from the new x̄, slacks recomputed from the rows so that only the complementarity
    /// is off, every slack and multiplier at least `WARM_FLOOR`.
    fn initialise_warm(&mut self, data: &OcpData<NX, NU, NC>) {
        let n = data.n;
        let floor = WARM_FLOOR;
        if n > 1 {
            self.u.copy_within(1.., 0);
            self.l_hi.copy_within(1.., 0);
            self.l_lo.copy_within(1.., 0);
            self.sig.copy_within(1.., 0);
            self.l_s.copy_within(1.., 0);
            self.l_p.copy_within(1.., 0);
        }
        self.x[0] = data.x0;
        for i in 0..n {
            // Keep the inputs strictly inside their box.
            let width = data.u_hi - data.u_lo;
            self.u[i] = SVector::from_fn(|m, _| {
                let margin = (0.01 * width[m]).min(floor);
                self.u[i][m].clamp(data.u_lo[m] + margin, data.u_hi[m] - margin)
            });
            self.x[i + 1] = data.a * self.x[i] + data.b * self.u[i];
            self.t_hi[i] = (data.u_hi - self.u[i]).map(|v| fmax(v, floor));
            self.t_lo[i] = (self.u[i] - data.u_lo).map(|v| fmax(v, floor));
            self.l_hi[i] = self.l_hi[i].map(|v| fmax(v, floor));
            self.l_lo[i] = self.l_lo[i].map(|v| fmax(v, floor));
        }
        for i in 0..=n {
            if !Self::soft_active(data, i) {
                self.clear_soft_stage(i);
                continue;
            }
            for j in 0..NC {
                let g = data.c[j].dot(&self.x[i]) - data.d[i][j];
                // σ at least what makes the row hold with room `floor`.
                let sig = fmax(self.sig[i][j], fmax(g + floor, 0.0) + floor);
                self.sig[i][j] = sig;
                self.t_s[i][j] = sig - g;
                self.t_p[i][j] = sig;
                let (ls, lp) = (fmax(self.l_s[i][j], floor), fmax(self.l_p[i][j], floor));
                self.l_s[i][j] = ls;
                self.l_p[i][j] = lp;
            }
        }
    }

    /// The cost's state gradient `Q x + q` at every stage, shared by the cost, the dual
    /// residual and the Newton step of this iterate.
    fn gradient(&mut self, data: &OcpData<NX, NU, NC>) {
        for i in 0..=data.n {
            self.gf[i] = data.q[i] * self.x[i] + data.ql[i];
        }
    }

    /// Primal residual (∞) and mean complementarity.
    fn primal_residual_and_gap(&self, data: &OcpData<NX, NU, NC>) -> (f64, f64) {
        let n = data.n;
        let mut rp = 0.0f64;
        let mut gap = 0.0;
        for i in 0..n {
            for m in 0..NU {
                rp = fmax(rp, (self.u[i][m] - data.u_hi[m] + self.t_hi[i][m]).abs());
                rp = fmax(rp, (data.u_lo[m] - self.u[i][m] + self.t_lo[i][m]).abs());
            }
            gap += self.t_hi[i].dot(&self.l_hi[i]) + self.t_lo[i].dot(&self.l_lo[i]);
        }
        for i in (0..=n).filter(|&i| Self::soft_active(data, i)) {
            for j in 0..NC {
                let g = data.c[j].dot(&self.x[i]) - self.sig[i][j] - data.d[i][j];
                rp = fmax(rp, (g + self.t_s[i][j]).abs());
                rp = fmax(rp, (-self.sig[i][j] + self.t_p[i][j]).abs());
            }
            gap += self.t_s[i].dot(&self.l_s[i]) + self.t_p[i].dot(&self.l_p[i]);
        }
        let rows = self.row_count(data).max(1) as f64;
        (rp, gap / rows)
    }

    /// Reduced dual residual (∞), from [`Self::gradient`]'s `gf`.
    fn dual_residual(&self, data: &OcpData<NX, NU, NC>) -> f64 {
        let n = data.n;
        // Adjoint sweep: ν_i = ∇x L at stage i plus Aᵀν_{i+1}; the input gradient is
        // R u_i + box multipliers + Bᵀν_{i+1}; the slack gradient ρ − λ_s − λ_p.
        let mut rd = 0.0f64;
        let mut nu = SVector::<f64, NX>::zeros();
        for i in (0..=n).rev() {
            let mut gx = self.gf[i];
            if Self::soft_active(data, i) {
                for j in 0..NC {
                    gx += data.c[j] * self.l_s[i][j];
                    rd = fmax(rd, (data.rho - self.l_s[i][j] - self.l_p[i][j]).abs());
                }
            }
            if i < n {
                let gu = data.gu_at(i, &self.u[i]) + self.l_hi[i] - self.l_lo[i]
                    + data.b.transpose() * nu;
                for m in 0..NU {
                    rd = fmax(rd, gu[m].abs());
                }
                nu = gx + data.a.transpose() * nu;
            } else {
                nu = gx;
            }
        }
        rd
    }

    fn cost(&self, data: &OcpData<NX, NU, NC>) -> f64 {
        let mut f = 0.0;
        for i in 0..=data.n {
            // ½xᵀQx + qᵀx = ½xᵀ(Qx + q) + ½qᵀx, with Qx + q from `gradient`.
            f += 0.5 * (self.x[i].dot(&self.gf[i]) + data.ql[i].dot(&self.x[i]));
            if Self::soft_active(data, i) {
                f += data.rho * self.sig[i].sum();
            }
        }
        for u in &self.u {
            f += 0.5 * u.dot(&(data.r * u));
        }
        if let Some(u) = self.u.first() {
            f += 0.5 * u.dot(&(data.r0 * u)) + data.rl0.dot(u);
        }
        f
    }

    /// Caches what both Newton solves of an iteration share.
    fn prepare(&mut self, data: &OcpData<NX, NU, NC>) {
        let n = data.n;
        for i in 0..=n {
            if Self::soft_active(data, i) {
                for j in 0..NC {
                    self.rp_s[i][j] =
                        data.c[j].dot(&self.x[i]) - self.sig[i][j] - data.d[i][j] + self.t_s[i][j];
                    self.rp_p[i][j] = -self.sig[i][j] + self.t_p[i][j];
                }
                self.it_s[i] = self.t_s[i].map(|t| 1.0 / t);
                self.it_p[i] = self.t_p[i].map(|t| 1.0 / t);
                self.il_s[i] = self.l_s[i].map(|l| 1.0 / l);
                self.il_p[i] = self.l_p[i].map(|l| 1.0 / l);
                let d1 = self.l_s[i].component_mul(&self.it_s[i]);
                let d2 = self.l_p[i].component_mul(&self.it_p[i]);
                self.id12[i] = (d1 + d2).map(|v| 1.0 / v);
            }
        }
        for i in 0..n {
            self.rp_hi[i] = self.u[i] - data.u_hi + self.t_hi[i];
            self.rp_lo[i] = data.u_lo - self.u[i] + self.t_lo[i];
            self.it_hi[i] = self.t_hi[i].map(|t| 1.0 / t);
            self.it_lo[i] = self.t_lo[i].map(|t| 1.0 / t);
            self.il_hi[i] = self.l_hi[i].map(|l| 1.0 / l);
            self.il_lo[i] = self.l_lo[i].map(|l| 1.0 / l);
        }
    }

    /// Factorises the Newton system's Hessian (barrier weights D = λ/t); false if it is not
    /// positive definite.
    fn factor(&mut self, data: &OcpData<NX, NU, NC>) -> bool {
        let n = data.n;
        for i in 0..=n {
            let mut h = data.q[i];
            if Self::soft_active(data, i) {
                for j in 0..NC {
                    let d1 = self.l_s[i][j] * self.it_s[i][j];
                    let d2 = self.l_p[i][j] * self.it_p[i][j];
                    let w = d1 * d2 * self.id12[i][j];
                    h += data.c[j] * data.c[j].transpose() * w;
                }
            }
            self.hxx[i] = h;
        }
        self.p[n] = self.hxx[n];
        let bt = data.b.transpose();
        let at = data.a.transpose();
        for i in (0..n).rev() {
            let mut ruu = data.r_at(i);
            for m in 0..NU {
                ruu[(m, m)] +=
                    self.l_hi[i][m] * self.it_hi[i][m] + self.l_lo[i][m] * self.it_lo[i][m];
            }
            let pb = self.p[i + 1] * data.b;
            let s = ruu + bt * pb;
            // Positive definite (Cholesky exists); the inverse itself in closed form, which
            // nalgebra has for the small sizes here (Cholesky::inverse is a general solve).
            if s.cholesky().is_none() {
                return false;
            }
            let Some(s_inv) = s.try_inverse() else {
                return false;
            };
            let pbt_a = pb.transpose() * data.a;
            let k = -(s_inv * pbt_a);
            // P_i = H_i + AᵀP A − Kᵀ S K, with S K = −BᵀP A.
            let pn = self.hxx[i] + at * (self.p[i + 1] * data.a) + k.transpose() * pbt_a;
            self.p[i] = (pn + pn.transpose()) * 0.5;
            self.k[i] = k;
            self.s_chol[i] = s_inv;
            self.pb[i] = pb;
            if !self.p[i].iter().all(|v| v.is_finite()) {
                return false;
            }
        }
        true
    }

    /// Solves the Newton system for the complementarity target `target` (0: predictor), with
    /// the predictor's second-order term if `corrector`; leaves the step in dx/du/dσ and
    /// returns the largest feasible step length.
    fn direction(
        &mut self,
        data: &OcpData<NX, NU, NC>,
        target: f64,
        aff: Option<&RowSteps<NU, NC>>,
        out: &mut RowSteps<NU, NC>,
    ) {
        let n = data.n;
        // Per-row Newton weight w = λ + (λ r_p − r_c)/t with r_c = tλ − target + Δt_aff Δλ_aff.
        let w = |t: f64, l: f64, inv_t: f64, rp: f64, dta: f64, dla: f64| {
            let rc = t * l - target + dta * dla;
            l + (l * rp - rc) * inv_t
        };
        // Gradients per stage, reduced over σ.
        for i in 0..=n {
            let mut g = self.gf[i];
            let mut gsig = SVector::<f64, NC>::zeros();
            if Self::soft_active(data, i) {
                for j in 0..NC {
                    let (ts, ls, tp, lp) = (
                        self.t_s[i][j],
                        self.l_s[i][j],
                        self.t_p[i][j],
                        self.l_p[i][j],
                    );
                    let (rps, rpp) = (self.rp_s[i][j], self.rp_p[i][j]);
                    let (a_s, a_p) = match aff {
                        Some(a) => (a.soft[i][j], a.pos[i][j]),
                        None => ((0.0, 0.0), (0.0, 0.0)),
                    };
                    let (its, itp) = (self.it_s[i][j], self.it_p[i][j]);
                    let w1 = w(ts, ls, its, rps, a_s.0, a_s.1);
                    let w2 = w(tp, lp, itp, rpp, a_p.0, a_p.1);
                    let g_sig = data.rho - w1 - w2;
                    g += data.c[j] * (w1 + ls * its * g_sig * self.id12[i][j]);
                    gsig[j] = g_sig;
                }
            }
            self.gx[i] = g;
            self.gs[i] = gsig;
        }
        // Backward: p_i = g_x,i + Aᵀ(p_{i+1} + P_{i+1} B k_i), k_i = −S⁻¹(g_u + Bᵀp_{i+1}).
        let mut pv = self.gx[n];
        for i in (0..n).rev() {
            let mut gu = data.gu_at(i, &self.u[i]);
            for m in 0..NU {
                let (rph, rpl) = (self.rp_hi[i][m], self.rp_lo[i][m]);
                let (ah, al) = match aff {
                    Some(a) => (a.hi[i][m], a.lo[i][m]),
                    None => ((0.0, 0.0), (0.0, 0.0)),
                };
                gu[m] += w(
                    self.t_hi[i][m],
                    self.l_hi[i][m],
                    self.it_hi[i][m],
                    rph,
                    ah.0,
                    ah.1,
                ) - w(
                    self.t_lo[i][m],
                    self.l_lo[i][m],
                    self.it_lo[i][m],
                    rpl,
                    al.0,
                    al.1,
                );
            }
            let kf = -(self.s_chol[i] * (gu + data.b.transpose() * pv));
            pv = self.gx[i] + data.a.transpose() * (pv + self.pb[i] * kf);
            self.kff[i] = kf;
        }
        // Forward roll-out of the step.
        self.dx[0] = SVector::zeros();
        for i in 0..n {
            self.du[i] = self.k[i] * self.dx[i] + self.kff[i];
            self.dx[i + 1] = data.a * self.dx[i] + data.b * self.du[i];
        }
        for i in 0..=n {
            if !Self::soft_active(data, i) {
                self.dsig[i] = SVector::zeros();
                continue;
            }
            for j in 0..NC {
                let d1 = self.l_s[i][j] * self.it_s[i][j];
                self.dsig[i][j] =
                    (d1 * data.c[j].dot(&self.dx[i]) - self.gs[i][j]) * self.id12[i][j];
            }
        }
        // The rows' steps for this direction, and the largest step keeping t, λ ≥ 0.
        self.row_steps_for(data, target, aff, out);
    }

    fn row_steps_for(
        &self,
        data: &OcpData<NX, NU, NC>,
        target: f64,
        aff: Option<&RowSteps<NU, NC>>,
        out: &mut RowSteps<NU, NC>,
    ) {
        let n = data.n;
        out.resize(n);
        // The largest step is 1/max(−Δt/t, −Δλ/λ): track the ratio, divide once.
        // Four accumulators (one per kind of row) so that the maxima do not form one chain.
        let mut ratio = [0.99f64; 4];
        let mut limit = |kind: usize, inv_t: f64, dt: f64, inv_l: f64, dl: f64| {
            ratio[kind] = fmax(fmax(ratio[kind], -dt * inv_t), -dl * inv_l);
        };
        // Δt = −r_p − aᵀΔz; Δλ = (target − tλ − Δt_aff Δλ_aff − λ Δt)/t.
        let row = |t: f64, l: f64, inv_t: f64, rp: f64, adz: f64, a: (f64, f64)| {
            let dt = -rp - adz;
            let dl = (target - t * l - a.0 * a.1 - l * dt) * inv_t;
            (dt, dl)
        };
        for i in 0..n {
            for m in 0..NU {
                let (rph, rpl) = (self.rp_hi[i][m], self.rp_lo[i][m]);
                let ah = aff.map_or((0.0, 0.0), |a| a.hi[i][m]);
                let al = aff.map_or((0.0, 0.0), |a| a.lo[i][m]);
                let h = row(
                    self.t_hi[i][m],
                    self.l_hi[i][m],
                    self.it_hi[i][m],
                    rph,
                    self.du[i][m],
                    ah,
                );
                let lo = row(
                    self.t_lo[i][m],
                    self.l_lo[i][m],
                    self.it_lo[i][m],
                    rpl,
                    -self.du[i][m],
                    al,
                );
                limit(0, self.it_hi[i][m], h.0, self.il_hi[i][m], h.1);
                limit(1, self.it_lo[i][m], lo.0, self.il_lo[i][m], lo.1);
                out.hi[i][m] = h;
                out.lo[i][m] = lo;
            }
        }
        for i in (0..=n).filter(|&i| Self::soft_active(data, i)) {
            for j in 0..NC {
                let (rps, rpp) = (self.rp_s[i][j], self.rp_p[i][j]);
                let a_s = aff.map_or((0.0, 0.0), |a| a.soft[i][j]);
                let a_p = aff.map_or((0.0, 0.0), |a| a.pos[i][j]);
                let s = row(
                    self.t_s[i][j],
                    self.l_s[i][j],
                    self.it_s[i][j],
                    rps,
                    data.c[j].dot(&self.dx[i]) - self.dsig[i][j],
                    a_s,
                );
                let p = row(
                    self.t_p[i][j],
                    self.l_p[i][j],
                    self.it_p[i][j],
                    rpp,
                    -self.dsig[i][j],
                    a_p,
                );
                limit(2, self.it_s[i][j], s.0, self.il_s[i][j], s.1);
                limit(3, self.it_p[i][j], p.0, self.il_p[i][j], p.1);
                out.soft[i][j] = s;
                out.pos[i][j] = p;
            }
        }
        // α·0.99 is the step taken; the ratio floor 0.99 caps α at 1/0.99.
        out.alpha = 1.0 / fmax(fmax(ratio[0], ratio[1]), fmax(ratio[2], ratio[3]));
    }

    fn complementarity_after(&self, data: &OcpData<NX, NU, NC>, rs: &RowSteps<NU, NC>) -> f64 {
        let a = rs.alpha.min(1.0);
        let mut gap = 0.0;
        for i in 0..data.n {
            for m in 0..NU {
                let (dt, dl) = rs.hi[i][m];
                gap += (self.t_hi[i][m] + a * dt) * (self.l_hi[i][m] + a * dl);
                let (dt, dl) = rs.lo[i][m];
                gap += (self.t_lo[i][m] + a * dt) * (self.l_lo[i][m] + a * dl);
            }
        }
        for i in (0..=data.n).filter(|&i| Self::soft_active(data, i)) {
            for j in 0..NC {
                let (dt, dl) = rs.soft[i][j];
                gap += (self.t_s[i][j] + a * dt) * (self.l_s[i][j] + a * dl);
                let (dt, dl) = rs.pos[i][j];
                gap += (self.t_p[i][j] + a * dt) * (self.l_p[i][j] + a * dl);
            }
        }
        gap
    }

    fn take_step(&mut self, data: &OcpData<NX, NU, NC>, alpha: f64, rs: &RowSteps<NU, NC>) {
        let n = data.n;
        for i in 0..n {
            self.u[i] += self.du[i] * alpha;
            for m in 0..NU {
                self.t_hi[i][m] += alpha * rs.hi[i][m].0;
                self.l_hi[i][m] += alpha * rs.hi[i][m].1;
                self.t_lo[i][m] += alpha * rs.lo[i][m].0;
                self.l_lo[i][m] += alpha * rs.lo[i][m].1;
            }
        }
        for i in 0..=n {
            self.x[i] += self.dx[i] * alpha;
            if Self::soft_active(data, i) {
                self.sig[i] += self.dsig[i] * alpha;
                for j in 0..NC {
                    self.t_s[i][j] += alpha * rs.soft[i][j].0;
                    self.l_s[i][j] += alpha * rs.soft[i][j].1;
                    self.t_p[i][j] += alpha * rs.pos[i][j].0;
                    self.l_p[i][j] += alpha * rs.pos[i][j].1;
                }
            }
        }
    }
}

/// (Δt, Δλ) of every row, and the largest feasible step.
#[derive(Clone, Debug, Default)]
struct RowSteps<const NU: usize, const NC: usize> {
    hi: Vec<[(f64, f64); NU]>,
    lo: Vec<[(f64, f64); NU]>,
    soft: Vec<[(f64, f64); NC]>,
    pos: Vec<[(f64, f64); NC]>,
    alpha: f64,
}

impl<const NU: usize, const NC: usize> RowSteps<NU, NC> {
    fn new(n: usize) -> Self {
        let mut r = Self::default();
        r.resize(n);
        r
    }

    fn resize(&mut self, n: usize) {
        self.hi.resize(n, [(0.0, 0.0); NU]);
        self.lo.resize(n, [(0.0, 0.0); NU]);
        self.soft.resize(n + 1, [(0.0, 0.0); NC]);
        self.pos.resize(n + 1, [(0.0, 0.0); NC]);
    }
}
