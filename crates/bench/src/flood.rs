//! `rendezvous bench flood`: does a flood of junk on the peer port delay the setpoint stream?
//!
//! Two real-time SITL landings in one run, the same scenario and algorithm: one quiet, one
//! with another thread sending junk datagrams at the drone daemon's peer port (random
//! bytes, boat datagrams sealed with a wrong key, 1400-byte frames; see
//! `rendezvous_sitl::link::Flood`). The figure is the drone daemon's own setpoint latency — from each
//! control tick's scheduled instant to its setpoint handed to the MAVLink socket — and the
//! flood's cost is the flooded landing's figure minus the quiet one's, so that what the
//! machine adds by itself cancels out.
//!
//! On one machine the flooding thread competes for the same cores as the daemon (on a
//! companion computer the attacker's CPU is elsewhere, but the kernel's receive work is
//! not); the figure is therefore an upper bound of what the daemon's own handling costs.

use std::fmt;

use serde::Serialize;

use crate::BenchError;
use rendezvous_core::config::{Algorithm, Config};
use rendezvous_review::Percentiles;
use rendezvous_sitl::{self as sitl, Clock, Scenario, SitlOptions};

/// The most a flood may delay the stream (issue 6).
pub const MAX_DELAY_MS: f64 = 5.0;

/// One landing of the comparison.
#[derive(Clone, Debug, Serialize)]
pub struct FloodRun {
    /// Junk datagrams per second asked for (0: the quiet landing).
    pub flood_hz: f64,
    /// Sent, over the landing's wall time.
    pub achieved_hz: f64,
    pub datagrams_sent: u64,
    pub landed: bool,
    pub landing_time_s: Option<f64>,
    pub max_safety_violation_m: f64,
    /// The drone daemon's tick-to-socket latency of its setpoints [ms].
    pub setpoint_latency_ms: Percentiles,
    pub max_setpoint_gap_ms: f64,
    pub missed_setpoints: u64,
    /// Peer datagrams the drone daemon accepted, and rejected (junk and forgeries).
    pub peer_received: u64,
    pub peer_rejected: u64,
}

/// `bench flood --json`.
#[derive(Clone, Debug, Serialize)]
pub struct FloodReport {
    pub algorithm: Algorithm,
    pub quiet: FloodRun,
    pub flooded: FloodRun,
    /// Flooded minus quiet: p99 and max of the setpoint latency [ms].
    pub delay_p99_ms: f64,
    pub delay_max_ms: f64,
    /// Both landed, no missed setpoint under the flood, and `delay_p99_ms` and
    /// `delay_max_ms` at most [`MAX_DELAY_MS`].
    pub passed: bool,
}

fn fly(config: &Config, scenario: &Scenario, flood_hz: f64) -> Result<FloodRun, BenchError> {
    let start = std::time::Instant::now();
    let s = sitl::fly(
        config.clone(),
        scenario.clone(),
        SitlOptions {
            clock: Clock::Wall,
            log_dir: None,
            peer_flood_hz: (flood_hz > 0.0).then_some(flood_hz),
            notify: None,
        },
    )
    .map_err(crate::error::sitl_case(format!(
        "landing at {flood_hz} junk/s"
    )))?;
    let wall = start.elapsed().as_secs_f64();
    Ok(FloodRun {
        flood_hz,
        achieved_hz: s.flood_datagrams_sent as f64 / wall,
        datagrams_sent: s.flood_datagrams_sent,
        landed: s.landed,
        landing_time_s: s.landing_time_s.filter(|_| s.landed),
        max_safety_violation_m: s.max_safety_violation_m,
        setpoint_latency_ms: s.drone.setpoint_latency_ms,
        max_setpoint_gap_ms: s.max_setpoint_gap_ms,
        missed_setpoints: s.missed_setpoints,
        peer_received: s.drone.link.received,
        peer_rejected: s.drone.link.rejected(),
    })
}

/// Flies the quiet landing, then the flooded one.
pub fn flood(
    config: &Config,
    scenario: &Scenario,
    algorithm: Algorithm,
    flood_hz: f64,
) -> Result<FloodReport, BenchError> {
    if !(flood_hz.is_finite() && flood_hz > 0.0) {
        return Err(BenchError::FloodRate(flood_hz));
    }
    let mut c = config.clone();
    c.mpc.algorithm = algorithm;
    let quiet = fly(&c, scenario, 0.0)?;
    let flooded = fly(&c, scenario, flood_hz)?;
    let delay_p99_ms = flooded.setpoint_latency_ms.p99 - quiet.setpoint_latency_ms.p99;
    let delay_max_ms = flooded.setpoint_latency_ms.max - quiet.setpoint_latency_ms.max;
    let passed = quiet.landed
        && flooded.landed
        && flooded.missed_setpoints == 0
        && delay_p99_ms <= MAX_DELAY_MS
        && delay_max_ms <= MAX_DELAY_MS;
    Ok(FloodReport {
        algorithm,
        quiet,
        flooded,
        delay_p99_ms,
        delay_max_ms,
        passed,
    })
}

impl fmt::Display for FloodReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{}: setpoint latency, control tick to MAVLink socket",
            self.algorithm
        )?;
        for (name, run) in [("quiet", &self.quiet), ("flooded", &self.flooded)] {
            let l = &run.setpoint_latency_ms;
            writeln!(
                f,
                "{name:<8} {:>8.0} junk/s  p50 {:.3} ms  p99 {:.3} ms  max {:.3} ms  gap {:.1} ms  missed {}  landed {}  peer ok {} / rejected {}",
                run.achieved_hz,
                l.p50,
                l.p99,
                l.max,
                run.max_setpoint_gap_ms,
                run.missed_setpoints,
                run.landed,
                run.peer_received,
                run.peer_rejected
            )?;
        }
        write!(
            f,
            "flood adds {:+.3} ms at p99, {:+.3} ms at max (limit {MAX_DELAY_MS} ms): {}",
            self.delay_p99_ms,
            self.delay_max_ms,
            if self.passed { "passed" } else { "FAILED" }
        )
    }
}
