//! `rendezvous bench`: the thesis's experiments, measured on this machine, in the local
//! simulation ([`rendezvous_sitl::local`]: both vehicles on their linear models, a simulated link).
//!
//! One module per experiment, each with its report (`Display` for the table, `Serialize` for
//! `--json`):
//!
//! - [`horizon`]: the thesis's §5.2 method — the longest N at which both the mean and the
//!   median control-step time stay under the step budget (Ts; cascading: the outer solve
//!   under c·Ts) — found by doubling then bisection instead of counting down.
//! - [`step`]: median, p99 and max of the drone's whole control step at one N (and the
//!   boat's, and the cascading outer solve's).
//! - [`landing`]: landing time, success and worst violation per algorithm, in the thesis
//!   scenario and in seeded randomised scenarios around it (Table 5.2's setting).
//! - [`delay`]: landing and safety against link delay, loss and a dropout.
//! - [`heave`]: landing on a heaving deck, heave-aware against the flat-deck design.
//! - [`course`]: the boat's own course against the landing.
//! - [`faults`]: every fault scenario in the SITL, each algorithm, scored safe or not.
//! - [`real_faults`]: fault rows injected into the real ArduCopter's and PX4's simulators.
//! - [`real_landing`]: a Monte Carlo of landings on the real firmware, shardable.
//! - [`flood::flood`]: the setpoint stream's latency with junk flooding the peer port.
//! - [`soak::soak`]: an hour of real-time SITL landings with memory and descriptors sampled.
//!
//! Timing is wall time of the real code on this machine; runs of a campaign are spread over
//! the cores with rayon, except where timing is measured (one run at a time there, so that
//! runs do not compete for a core).

use serde::Serialize;

pub mod bound;
pub mod course;
pub mod delay;
pub mod error;
pub mod faults;
pub mod flood;
pub mod heave;
pub mod horizon;
pub mod landing;
pub mod real_faults;
pub mod real_landing;
pub mod soak;
pub mod step;

pub use course::{CourseReport, CourseRow, course};
pub use delay::{DelayReport, DelayRow, Direction, LinkCondition, delay, delay_conditions};
pub use error::BenchError;
pub use faults::{FaultOutcome, FaultReport, FaultRow, fault_outcome, fault_scenarios, faults};
pub use heave::{DeckDesign, HeaveReport, HeaveRow, heave, heave_sitl};
pub use horizon::{HorizonReport, HorizonResult, horizon, search};
pub use landing::{LandingReport, LandingRow, SAFE_VIOLATION_M, landing, randomised};
pub use step::{StepResult, step};

use rendezvous_core::config::Algorithm;

/// Table 5.1: the longest horizon at 20 Hz (thesis, Python + CVXPY + OSQP on an Intel NUC).
pub fn thesis_max_horizon(a: Algorithm) -> usize {
    match a {
        Algorithm::Centralised => 68,
        Algorithm::Distributed => 79,
        Algorithm::Cascading => 260,
    }
}

/// Table 5.2: mean landing time [s], local setup, 100 runs.
pub fn thesis_landing_time_s(a: Algorithm) -> f64 {
    match a {
        Algorithm::Centralised => 15.64,
        Algorithm::Distributed => 15.41,
        Algorithm::Cascading => 36.43,
    }
}

/// Percentile summary [ms].
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Timing {
    pub mean_ms: f64,
    pub median_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
    pub samples: usize,
}

impl Timing {
    /// Nearest-rank percentiles (as `review` computes them) and the mean of the finite
    /// samples.
    pub fn of(v: &[f64]) -> Self {
        let finite: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
        if finite.is_empty() {
            return Self::default();
        }
        let p = rendezvous_review::Percentiles::of(&finite);
        Self {
            mean_ms: finite.iter().sum::<f64>() / finite.len() as f64,
            median_ms: p.p50,
            p99_ms: p.p99,
            max_ms: p.max,
            samples: finite.len(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rendezvous_core::config::Config;

    #[test]
    fn search_finds_the_threshold_within_two_percent_and_few_tries() {
        for threshold in [1usize, 5, 63, 64, 65, 100, 1000, 5003, 20_000, 65_535] {
            let mut tries = 0;
            let (n, capped) = search(65_536, |n| {
                tries += 1;
                n <= threshold
            });
            assert!(!capped);
            assert!(n <= threshold, "{n} > {threshold}");
            assert!(
                (threshold - n) as f64 <= 0.02 * threshold as f64 + 1.0,
                "{n} too far below {threshold}"
            );
            assert!(tries <= 20, "{tries} tries for {threshold}");
        }
        assert_eq!(search(65_536, |_| true), (65_536, true));
        assert_eq!(search(100, |_| true), (100, true));
        assert_eq!(search(65_536, |_| false), (0, false));
    }

    #[test]
    fn percentiles_are_ranks_of_the_finite_samples() {
        let v: Vec<f64> = (1..=100).map(f64::from).chain([f64::NAN]).collect();
        let t = Timing::of(&v);
        assert_eq!(t.samples, 100);
        assert_eq!(t.median_ms, 50.0);
        assert_eq!(t.p99_ms, 99.0);
        assert_eq!(t.max_ms, 100.0);
        assert!((t.mean_ms - 50.5).abs() < 1e-12);
        assert_eq!(Timing::of(&[]), Timing::default());
    }

    #[test]
    fn randomised_scenarios_are_seeded_and_differ() {
        let c = Config::default();
        let a = randomised(&c, 7, 3);
        assert_eq!(
            a.scenario.uav_position_m,
            randomised(&c, 7, 3).scenario.uav_position_m
        );
        assert_ne!(
            a.scenario.uav_position_m,
            randomised(&c, 7, 4).scenario.uav_position_m
        );
        assert!((6.0..8.0).contains(&a.scenario.uav_height_m));
    }
}
