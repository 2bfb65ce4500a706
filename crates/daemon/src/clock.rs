//! The clocks the daemons lend the core, which reads none of its own.

use std::sync::OnceLock;
use std::time::Instant;

use rendezvous_core::qp::Stopwatch;

/// Seconds on the process's monotonic clock (since its first reading).
pub fn monotonic_s() -> f64 {
    static START: OnceLock<Instant> = OnceLock::new();
    START.get_or_init(Instant::now).elapsed().as_secs_f64()
}

/// The monotonic clock as the solvers take it: their solve times and wall-time limits are
/// the machine's, whatever clock the flight runs on.
pub const STOPWATCH: Stopwatch = Stopwatch(monotonic_s);
