//! `bench step`: median, p99 and max of the drone's whole control step at one horizon (and
//! the boat's, and the cascading outer solve's), landings timed one after another on one
//! core.

use std::fmt;

use serde::Serialize;

use crate::Timing;
use rendezvous_core::config::{Algorithm, Config};
use rendezvous_sitl::local::{self as sim, SimError, SimOptions};

/// What one algorithm's steps cost at one horizon.
#[derive(Clone, Debug, Serialize)]
pub struct StepResult {
    pub algorithm: Algorithm,
    pub horizon: usize,
    pub runs: usize,
    pub steps: usize,
    /// The drone's whole control step (for cascading: the inner step; see `outer`).
    pub median_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
    pub mean_ms: f64,
    pub drone: Timing,
    /// The boat's step (distributed and cascading solve there too).
    pub boat: Timing,
    /// Cascading: the outer solves (drone and boat), each due within c·Ts.
    pub outer: Option<Timing>,
}

/// Times `runs` landings of at most `steps` steps each at horizon `n`, one after another.
pub fn step(
    config: &Config,
    algorithm: Algorithm,
    n: usize,
    runs: usize,
    steps: usize,
) -> Result<StepResult, SimError> {
    let mut config = config.clone();
    config.mpc.algorithm = algorithm;
    config.mpc.horizon.set(algorithm, n);
    config.scenario.max_steps = steps;
    let options = SimOptions::from_config(&config);
    let (mut drone, mut boat, mut outer) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..runs.max(1) {
        sim::run(&config, &options, |row| {
            drone.push(row.uav_step_ms);
            boat.push(row.usv_step_ms);
            if algorithm == Algorithm::Cascading {
                for v in [row.uav_solve_ms, row.usv_solve_ms] {
                    if v > 0.0 {
                        outer.push(v);
                    }
                }
            }
        })?;
    }
    let d = Timing::of(&drone);
    Ok(StepResult {
        algorithm,
        horizon: n,
        runs: runs.max(1),
        steps,
        median_ms: d.median_ms,
        p99_ms: d.p99_ms,
        max_ms: d.max_ms,
        mean_ms: d.mean_ms,
        drone: d,
        boat: Timing::of(&boat),
        outer: (algorithm == Algorithm::Cascading).then(|| Timing::of(&outer)),
    })
}

impl fmt::Display for StepResult {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{}, N = {}, {} runs, {} steps timed",
            self.algorithm, self.horizon, self.runs, self.drone.samples
        )?;
        writeln!(
            f,
            "drone step: median {:.3} ms, p99 {:.3} ms, max {:.3} ms (mean {:.3})",
            self.median_ms, self.p99_ms, self.max_ms, self.mean_ms
        )?;
        write!(
            f,
            "boat step:  median {:.3} ms, p99 {:.3} ms, max {:.3} ms",
            self.boat.median_ms, self.boat.p99_ms, self.boat.max_ms
        )?;
        if let Some(o) = &self.outer {
            write!(
                f,
                "\nouter solve: median {:.3} ms, p99 {:.3} ms, max {:.3} ms ({} solves)",
                o.median_ms, o.p99_ms, o.max_ms, o.samples
            )?;
        }
        Ok(())
    }
}
