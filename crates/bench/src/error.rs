//! What stops an experiment: one error type for the bench layer.

use rendezvous_core::config::ConfigError;
use rendezvous_sitl::SitlError;
use rendezvous_sitl::local::SimError;

/// Why an experiment could not be run to its end.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// No landing within the longest searched (`bench bound`).
    #[error("no landing is possible within {0:.0} s from this start under these limits")]
    NoBound(f64),
    /// A local simulation failed.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// A SITL flight of the campaign failed; `case` names it (scenario, phase, algorithm).
    #[error("{case}: {source}")]
    Sitl {
        case: String,
        #[source]
        source: SitlError,
    },
    /// A scenario file could not be read.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A folder, a runtime or a thread could not be had.
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// `bench flood --rate` is not a positive number.
    #[error("--rate must be a positive number of datagrams per second, not {0}")]
    FloodRate(f64),
    /// A soak was asked for without an algorithm.
    #[error("a soak needs at least one algorithm")]
    NoAlgorithm,
    /// A Monte Carlo's run file cannot be read or written.
    #[error("{path}: {error}")]
    RunFile { path: String, error: std::io::Error },
    /// A line of a Monte Carlo's run file is not a run.
    #[error("{path}:{line}: not a run line: {message}")]
    RunLine {
        path: String,
        line: usize,
        message: String,
    },
    /// The soak samples `/proc/self`.
    #[error("the soak samples /proc/self, which this system does not have")]
    NoProcfs,
}

/// The [`BenchError::Sitl`] of the case `case`.
pub(crate) fn sitl_case(case: impl Into<String>) -> impl FnOnce(SitlError) -> BenchError {
    let case = case.into();
    move |source| BenchError::Sitl { case, source }
}
