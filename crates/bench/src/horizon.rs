//! `bench horizon`: the thesis's §5.2 method — the longest N at which both the mean and the
//! median control-step time stay under the step budget (Ts; cascading: the outer solve under
//! c·Ts) — found by doubling then bisection instead of counting down.

use std::fmt;

use serde::Serialize;
use serde::ser::{SerializeMap, Serializer};

use crate::step::{StepResult, step};
use crate::thesis_max_horizon;
use rendezvous_core::config::{Algorithm, Config};
use rendezvous_sitl::local::SimError;

/// The longest horizon at the configured rate.
#[derive(Clone, Debug, Serialize)]
pub struct HorizonResult {
    pub algorithm: Algorithm,
    pub max_horizon: usize,
    pub runs: usize,
    pub steps: usize,
    /// The budget the mean and median had to stay under [ms]: Ts, or c·Ts for cascading.
    pub budget_ms: f64,
    /// The measured figure at `max_horizon` (mean and median of what is judged).
    pub mean_ms: f64,
    pub median_ms: f64,
    /// Every horizon tried, in order, with whether it passed.
    pub tried: Vec<(usize, bool)>,
    /// Table 5.1's value, for comparison.
    pub thesis_max_horizon: usize,
    /// The search stopped at the cap without failing.
    pub capped: bool,
}

/// What the thesis judged: the drone's and the boat's steps (both must pass); for
/// cascading, the outer solves against c·Ts.
fn passes(r: &StepResult, budget_ms: f64) -> (bool, f64, f64) {
    match &r.outer {
        Some(o) => (
            o.mean_ms < budget_ms && o.median_ms < budget_ms,
            o.mean_ms,
            o.median_ms,
        ),
        None => {
            let worst_mean = r.drone.mean_ms.max(r.boat.mean_ms);
            let worst_median = r.drone.median_ms.max(r.boat.median_ms);
            (
                worst_mean < budget_ms && worst_median < budget_ms,
                worst_mean,
                worst_median,
            )
        }
    }
}

/// The largest N ≤ `cap` for which `fits` holds, assuming it holds below some threshold
/// and not above: doubling from 64, then bisection to within 2 % (or one step). Returns
/// (N, capped) where `capped` says that `cap` itself fitted. 0 when even N = 1 does not fit.
pub fn search(cap: usize, mut fits: impl FnMut(usize) -> bool) -> (usize, bool) {
    let cap = cap.max(1);
    let mut lo = 0usize;
    let mut n = 64usize.min(cap);
    let mut hi = loop {
        if !fits(n) {
            break n;
        }
        lo = n;
        if n >= cap {
            return (lo, true);
        }
        n = (n * 2).min(cap);
    };
    // Invariant: lo fits (or is 0), hi does not.
    while hi - lo > 1 && (hi - lo) as f64 > 0.02 * lo as f64 {
        let mid = lo + (hi - lo) / 2;
        if fits(mid.max(1)) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    (lo, false)
}

/// [`search`] over measured step times. `progress` is told each horizon tried.
pub fn horizon(
    config: &Config,
    algorithm: Algorithm,
    runs: usize,
    steps: usize,
    cap: usize,
    mut progress: impl FnMut(usize, bool),
) -> Result<HorizonResult, SimError> {
    let ts_ms = config.ts() * 1e3;
    let budget_ms = match algorithm {
        Algorithm::Cascading => ts_ms * config.cascading.c as f64,
        _ => ts_ms,
    };
    let mut tried = Vec::new();
    let mut at = |n: usize, tried: &mut Vec<(usize, bool)>| -> Result<(bool, f64, f64), SimError> {
        let r = step(config, algorithm, n, runs, steps)?;
        let out = passes(&r, budget_ms);
        tried.push((n, out.0));
        progress(n, out.0);
        Ok(out)
    };
    let mut last = (0.0, 0.0);
    let mut err = None;
    let (max_horizon, capped) = search(cap, |n| {
        if err.is_some() {
            return false;
        }
        match at(n, &mut tried) {
            Ok((ok, mean, median)) => {
                if ok {
                    last = (mean, median);
                }
                ok
            }
            Err(e) => {
                err = Some(e);
                false
            }
        }
    });
    if let Some(e) = err {
        return Err(e);
    }
    let lo = (max_horizon, last.0, last.1);
    Ok(HorizonResult {
        algorithm,
        max_horizon: lo.0,
        runs,
        steps,
        budget_ms,
        mean_ms: lo.1,
        median_ms: lo.2,
        tried,
        thesis_max_horizon: thesis_max_horizon(algorithm),
        capped,
    })
}

/// The longest horizons of one or more algorithms (`bench horizon`). As JSON: one
/// algorithm's [`HorizonResult`] by itself, several as `{"results": […]}`.
#[derive(Clone, Debug)]
pub struct HorizonReport {
    pub results: Vec<HorizonResult>,
}

impl Serialize for HorizonReport {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        match self.results.as_slice() {
            [one] => one.serialize(serializer),
            all => {
                let mut map = serializer.serialize_map(Some(1))?;
                map.serialize_entry("results", all)?;
                map.end()
            }
        }
    }
}

impl fmt::Display for HorizonReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "algorithm    longest N  thesis N  budget   mean     median   (runs x steps)"
        )?;
        for r in &self.results {
            write!(
                f,
                "\n{:<12} {:>9}{} {:>8}  {:>5.0} ms {:>6.2} ms {:>6.2} ms ({} x {})",
                r.algorithm.to_string(),
                r.max_horizon,
                if r.capped { "+" } else { " " },
                r.thesis_max_horizon,
                r.budget_ms,
                r.mean_ms,
                r.median_ms,
                r.runs,
                r.steps
            )?;
        }
        Ok(())
    }
}
