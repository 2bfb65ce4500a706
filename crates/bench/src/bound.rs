//! `bench bound`: the time-optimal landing — the fewest steps in which *any* controller could
//! land the drone from the scenario's start, under the controllers' own models, boxes, safety
//! rule and touchdown cone (issue 32).
//!
//! The safe region is not convex (the drone may be low only near the boat), but it is once
//! the step k* at which the drone first goes below hs is fixed: before k*, `h ≥ hs`; from k*
//! on, the distance within what the height allows, `‖Δp‖ ≤ dl + (ds − dl)·h/hs` (a
//! second-order cone; with `--boxes` per axis instead of a disc). Landed at N: `h_N ≤ landed
//! height`, `‖Δp_N‖ ≤ dl`. Each (N, k*) is a feasibility SOCP solved by clarabel; N is found
//! by bisection, each N trying the k* between the earliest step the pair can be within ds
//! and the last that leaves the fastest descent from hs time to land. A vessel that does not
//! cooperate (`usv.cooperative = false`) keeps its own course: its states are fixed to the
//! local simulation's vessel's (its speed held, turning at `scenario.vessel_turn_rate_deg_s`).

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use serde::Serialize;

use rendezvous_core::config::Config;
use rendezvous_core::model::{AxisModel, Models};
use rendezvous_core::safety::SafetyGeometry;

/// How the distance rule is drawn: the true disc, or per-axis boxes (what a QP with boxes
/// could impose).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DistanceRule {
    Disc,
    Boxes,
}

/// `bench bound`'s answer.
#[derive(Clone, Debug, Serialize)]
pub struct BoundReport {
    /// The fewest steps' landing time [s].
    pub time_optimal_s: f64,
    pub steps: usize,
    /// The step [s] at which the drone first goes below hs in the bound's trajectory.
    pub below_hs_at_s: f64,
    /// One step fewer is infeasible for every k* (checked).
    pub one_step_shorter_infeasible: bool,
    /// The two parts that bind it: the earliest the pair can be within ds of each other
    /// [s], and the fastest descent from hs to the landed height under the cone [s].
    pub within_ds_s: f64,
    pub descent_s: f64,
    pub distance_rule: DistanceRule,
    /// The plan margin on the safe region [m] (0: the safety rule itself).
    pub plan_margin_m: f64,
    pub cooperative: bool,
    /// SOCPs solved.
    pub solves: usize,
    /// A landing in the bound's time (one point of its feasible set: the SOCP has no cost, so
    /// this is *a* fastest trajectory, not a preferred one). Not in `--json`; `--trace`.
    #[serde(skip)]
    pub trajectory: Vec<BoundStage>,
}

/// One stage of the bound's trajectory (ENU, heights above the deck).
#[derive(Clone, Copy, Debug, Serialize)]
pub struct BoundStage {
    pub t_s: f64,
    pub uav_px: f64,
    pub uav_py: f64,
    pub uav_vx: f64,
    pub uav_vy: f64,
    pub uav_h: f64,
    pub uav_w: f64,
    pub usv_px: f64,
    pub usv_py: f64,
    pub usv_vx: f64,
    pub usv_vy: f64,
    pub d_m: f64,
}

impl BoundStage {
    /// CSV columns, in field order.
    pub const COLUMNS: &'static str =
        "t_s,uav_px,uav_py,uav_vx,uav_vy,uav_h,uav_w,usv_px,usv_py,usv_vx,usv_vy,d_m";

    pub fn csv(&self) -> String {
        [
            self.t_s,
            self.uav_px,
            self.uav_py,
            self.uav_vx,
            self.uav_vy,
            self.uav_h,
            self.uav_w,
            self.usv_px,
            self.usv_py,
            self.usv_vx,
            self.usv_vy,
            self.d_m,
        ]
        .map(|v| format!("{v:.6}"))
        .join(",")
    }
}

/// Variables per stage: drone px, vx, py, vy, h, w; boat px, vx, py, vy.
const NX: usize = 10;
/// Inputs per step: drone ax, ay, w_des; boat ax, ay.
const NU: usize = 5;

/// Which feasibility question a SOCP asks.
#[derive(Clone, Copy, Debug)]
enum Ask {
    /// A landing in `n` steps that first goes below hs at step `kstar`.
    Land { n: usize, kstar: usize },
    /// The pair within ds of each other at step `n` (the vertical free).
    Within { n: usize },
    /// From hs at rest, landed in `n` steps under the cone (the horizontal free).
    Descend { n: usize },
}

/// The rows of `A·z + s = b`, in cone order.
#[derive(Default)]
struct Rows {
    entries: Vec<(usize, usize, f64)>,
    b: Vec<f64>,
}

impl Rows {
    fn push(&mut self, e: &[(usize, f64)], rhs: f64) {
        let row = self.b.len();
        self.entries.extend(e.iter().map(|&(col, v)| (col, row, v)));
        self.b.push(rhs);
    }
}

struct Problem<'a> {
    config: &'a Config,
    models: Models,
    g: SafetyGeometry,
    rule: DistanceRule,
    margin: f64,
    solves: usize,
}

fn x(k: usize, i: usize) -> usize {
    k * NX + i
}

impl Problem<'_> {
    fn feasible(&mut self, ask: Ask) -> bool {
        self.solve(ask).is_some()
    }

    /// A point of `ask`'s feasible set, if there is one: the stages' states, then the inputs.
    /// The start and the dynamics (`A·z = b` rows); whether the boat is a vessel on its own
    /// course (its states then fixed).
    fn equalities(&self, ask: Ask, n: usize, r: &mut Rows) -> bool {
        let u = |k: usize, i: usize| (n + 1) * NX + k * NU + i;
        let c = self.config;
        let s = &c.scenario;
        let g = self.g;
        // Equalities: the start and the dynamics.
        let mut start = [
            s.uav_position_m[0],
            s.uav_velocity_mps[0],
            s.uav_position_m[1],
            s.uav_velocity_mps[1],
            s.uav_height_m,
            s.uav_climb_mps,
            s.usv_position_m[0],
            s.usv_velocity_mps[0],
            s.usv_position_m[1],
            s.usv_velocity_mps[1],
        ];
        // The fastest descent from hs: arriving there at the lowest climb rate allowed, so
        // that its length bounds every landing's time below hs from beneath.
        if let Ask::Descend { .. } = ask {
            start[4] = g.hs + self.margin;
            start[5] = g.wmin;
        }
        for (i, v) in start.iter().enumerate() {
            r.push(&[(x(0, i), 1.0)], *v);
        }
        let m = &self.models;
        let axes: [(&AxisModel, usize, usize); 5] = [
            (&m.uav_x, 0, 0),
            (&m.uav_y, 2, 1),
            (&m.uav_v, 4, 2),
            (&m.usv, 6, 3),
            (&m.usv, 8, 4),
        ];
        // A vessel keeps its own course whatever anyone plans: its states are data, the
        // course of the local simulation's vessel (its speed held, turning at its rate).
        let vessel = (!c.usv.cooperative).then(|| rendezvous_core::vessel::VesselEstimate {
            t_s: 0.0,
            state: rendezvous_core::plan::PlanarState::new(start[6], start[8], start[7], start[9]),
            turn_rps: s.vessel_turn_rate_deg_s.to_radians(),
            sigma_m: 0.0,
            sigma_rate_mps: 0.0,
        });
        for k in 0..n {
            if let Some(v) = &vessel {
                let at = v.predict((k + 1) as f64 * self.models.ts);
                for (i, value) in [(6, at.px), (7, at.vx), (8, at.py), (9, at.vy)] {
                    r.push(&[(x(k + 1, i), 1.0)], value);
                }
            }
            for &(am, xi, ui) in &axes {
                if vessel.is_some() && xi >= 6 {
                    continue;
                }
                for row in 0..2 {
                    r.push(
                        &[
                            (x(k + 1, xi + row), 1.0),
                            (x(k, xi), -am.a[(row, 0)]),
                            (x(k, xi + 1), -am.a[(row, 1)]),
                            (u(k, ui), -am.b[row]),
                        ],
                        0.0,
                    );
                }
            }
        }
        vessel.is_some()
    }

    fn solve(&mut self, ask: Ask) -> Option<Vec<f64>> {
        self.solves += 1;
        let n = match ask {
            Ask::Land { n, .. } | Ask::Within { n } | Ask::Descend { n } => n,
        };
        let u = |k: usize, i: usize| (n + 1) * NX + k * NU + i;
        let nv = (n + 1) * NX + n * NU;
        let c = self.config;
        let g = self.g;
        let mut r = Rows::default();
        let mut cones = Vec::new();
        let vessel = self.equalities(ask, n, &mut r);
        cones.push(SupportedConeT::ZeroConeT(r.b.len()));
        let first_ineq = r.b.len();
        let root2 = std::f64::consts::SQRT_2;
        let (vmax, amax) = (c.uav.vmax_mps / root2, c.uav.amax_mps2 / root2);
        let (bvmax, bamax) = (c.usv.vmax_mps / root2, c.usv.amax_mps2 / root2);
        let (vertical, horizontal) = match ask {
            Ask::Land { .. } => (true, true),
            Ask::Within { .. } => (false, true),
            Ask::Descend { .. } => (true, false),
        };
        for k in 1..=n {
            if horizontal {
                for (i, lim) in [(1, vmax), (3, vmax), (7, bvmax), (9, bvmax)] {
                    if vessel && i >= 7 {
                        continue;
                    }
                    r.push(&[(x(k, i), 1.0)], lim);
                    r.push(&[(x(k, i), -1.0)], lim);
                }
            }
            if vertical {
                // w ≥ wmin; w ≥ −k1·h + wmin_land; below hs only from k*, never below the deck.
                r.push(&[(x(k, 5), -1.0)], -g.wmin);
                r.push(&[(x(k, 5), -1.0), (x(k, 4), -g.k1)], -g.wmin_land);
                let floor = match ask {
                    Ask::Land { kstar, .. } if k < kstar => g.hs + self.margin,
                    _ => 0.0,
                };
                r.push(&[(x(k, 4), -1.0)], -floor);
            }
        }
        for k in 0..n {
            if horizontal {
                for (i, lim) in [(0, amax), (1, amax), (3, bamax), (4, bamax)] {
                    r.push(&[(u(k, i), 1.0)], lim);
                    r.push(&[(u(k, i), -1.0)], lim);
                }
            }
            if vertical {
                r.push(&[(u(k, 2), 1.0)], c.uav.wmax_mps);
                r.push(&[(u(k, 2), -1.0)], -c.uav.wmin_mps);
            }
        }
        if vertical {
            r.push(&[(x(n, 4), 1.0)], c.safety.landed_height_m);
        }
        // The distance rule: |Δp| ≤ t0 + t_h·h per stage, from k* on; dl at the landing.
        let slope = (g.ds - g.dl) / g.hs;
        let rule: Vec<(usize, f64, f64)> = match ask {
            Ask::Land { n, kstar } => (kstar.max(1)..=n)
                .map(|k| match k == n {
                    true => (k, 0.0, g.dl),
                    false => (k, slope, g.dl - slope * self.margin),
                })
                .collect(),
            Ask::Within { n } => vec![(n, 0.0, g.ds)],
            Ask::Descend { .. } => Vec::new(),
        };
        if self.rule == DistanceRule::Boxes {
            // The square inscribed in the disc, as the speed boxes are in their circles.
            let inscribed = std::f64::consts::FRAC_1_SQRT_2;
            for &(k, t_h, t0) in &rule {
                let (t_h, t0) = (t_h * inscribed, t0 * inscribed);
                for (d, bd) in [(0, 6), (2, 8)] {
                    for sign in [1.0, -1.0] {
                        r.push(&[(x(k, d), sign), (x(k, bd), -sign), (x(k, 4), -t_h)], t0);
                    }
                }
            }
        }
        cones.push(SupportedConeT::NonnegativeConeT(r.b.len() - first_ineq));
        if self.rule == DistanceRule::Disc {
            for &(k, t_h, t0) in &rule {
                r.push(&[(x(k, 4), -t_h)], t0);
                r.push(&[(x(k, 0), -1.0), (x(k, 6), 1.0)], 0.0);
                r.push(&[(x(k, 2), -1.0), (x(k, 8), 1.0)], 0.0);
                cones.push(SupportedConeT::SecondOrderConeT(3));
            }
        }
        let a = rendezvous_core::qp::csc(r.b.len(), nv, r.entries);
        let p = CscMatrix::zeros((nv, nv));
        let q = vec![0.0; nv];
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .max_iter(200)
            .build()
            .ok()?;
        let mut solver = DefaultSolver::new(&p, &q, &a, &r.b, &cones, settings).ok()?;
        solver.solve();
        matches!(
            solver.solution.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        )
        .then(|| solver.solution.x.clone())
    }

    /// The fewest steps in `1..=max` for which `ask(n)` is feasible (it is monotone in n).
    fn fewest(&mut self, max: usize, ask: impl Fn(usize) -> Ask) -> Option<usize> {
        if !self.feasible(ask(max)) {
            return None;
        }
        let (mut lo, mut hi) = (0, max);
        while hi - lo > 1 {
            let mid = (lo + hi) / 2;
            if self.feasible(ask(mid)) {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        Some(hi)
    }

    /// A landing in `n` steps for some k*: the feasible k* lie between the earliest step the
    /// pair can be within ds (`within`) and the last that leaves the fastest descent from hs
    /// (`descent` steps) time to land. The first feasible k*, if any.
    fn lands_in(&mut self, n: usize, within: usize, descent: usize) -> Option<usize> {
        let last = (n + 1).saturating_sub(descent).min(n);
        (within.max(1)..=last).find(|&kstar| self.feasible(Ask::Land { n, kstar }))
    }
}

/// The longest landing searched [steps] (100 s at 20 Hz).
const MAX_STEPS: usize = 2000;

/// The time-optimal landing for `config`'s scenario, models and limits.
pub fn bound(
    config: &Config,
    rule: DistanceRule,
    with_margin: bool,
) -> Result<BoundReport, crate::BenchError> {
    let ts = config.ts();
    let g = SafetyGeometry::new(config);
    let mut p = Problem {
        config,
        models: Models::new(config),
        g,
        rule,
        margin: if with_margin { g.plan_margin } else { 0.0 },
        solves: 0,
    };
    let none = || crate::BenchError::NoBound(MAX_STEPS as f64 * ts);
    let within = p
        .fewest(MAX_STEPS, |n| Ask::Within { n })
        .ok_or_else(none)?;
    let descent = p
        .fewest(MAX_STEPS, |n| Ask::Descend { n })
        .ok_or_else(none)?;
    // Landing takes at least the later of the two; search up from there by doubling, then
    // bisect.
    let mut lo = within.max(descent).saturating_sub(1);
    let mut step = 8;
    let mut hi = lo + step;
    let mut at = None;
    while hi <= MAX_STEPS {
        if let Some(k) = p.lands_in(hi, within, descent) {
            at = Some(k);
            break;
        }
        lo = hi;
        step *= 2;
        hi = lo + step;
    }
    let mut kstar = at.ok_or_else(none)?;
    while hi - lo > 1 {
        let mid = (lo + hi) / 2;
        match p.lands_in(mid, within, descent) {
            Some(k) => {
                hi = mid;
                kstar = k;
            }
            None => lo = mid,
        }
    }
    let shorter_infeasible = p.lands_in(hi - 1, within, descent).is_none();
    let point = p.solve(Ask::Land { n: hi, kstar }).unwrap_or_default();
    let trajectory = (0..=hi)
        .filter_map(|k| {
            let z = |i: usize| point.get(x(k, i)).copied();
            let [px, vx, py, vy, h, w, bx, bvx, by, bvy] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9].map(z);
            Some(BoundStage {
                t_s: k as f64 * ts,
                uav_px: px?,
                uav_py: py?,
                uav_vx: vx?,
                uav_vy: vy?,
                uav_h: h?,
                uav_w: w?,
                usv_px: bx?,
                usv_py: by?,
                usv_vx: bvx?,
                usv_vy: bvy?,
                d_m: (px? - bx?).hypot(py? - by?),
            })
        })
        .collect();
    // Whole steps in seconds, to the microsecond (254 · 0.05 is 12.700000000000001).
    let secs = |steps: usize| (steps as f64 * ts * 1e6).round() / 1e6;
    Ok(BoundReport {
        time_optimal_s: secs(hi),
        steps: hi,
        below_hs_at_s: secs(kstar),
        one_step_shorter_infeasible: shorter_infeasible,
        within_ds_s: secs(within),
        descent_s: secs(descent),
        distance_rule: rule,
        plan_margin_m: p.margin,
        cooperative: config.usv.cooperative,
        solves: p.solves,
        trajectory,
    })
}

impl std::fmt::Display for BoundReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "time-optimal landing: {:.2} s ({} steps; one step fewer {}), below hs from {:.2} s\n\
             binding: within ds of the boat at the earliest {:.2} s, the fastest descent from hs {:.2} s\n\
             distance rule {:?}, plan margin {:.2} m, {} boat; {} SOCPs",
            self.time_optimal_s,
            self.steps,
            if self.one_step_shorter_infeasible {
                "infeasible"
            } else {
                "FEASIBLE"
            },
            self.below_hs_at_s,
            self.within_ds_s,
            self.descent_s,
            self.distance_rule,
            self.plan_margin_m,
            if self.cooperative {
                "cooperating"
            } else {
                "non-cooperating"
            },
            self.solves
        )
    }
}
