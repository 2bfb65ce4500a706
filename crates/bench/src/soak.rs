//! `rendezvous bench soak`: the SITL flying landing after landing in real time, in this one
//! process, for as long as asked (an hour by default), with the process's resident memory
//! and open file descriptors sampled throughout.
//!
//! What it looks for is what a long flight day would show: memory that grows landing after
//! landing (a leak, an unbounded buffer), descriptors that are never closed (sockets, logs),
//! and control steps that miss their 50 ms slot. Every landing writes its full logs (so the
//! writers are exercised) into a scratch folder that is removed after the landing unless
//! `--keep-logs` is given.
//!
//! Growth is measured on the samples taken between landings (all tasks of a landing ended,
//! its logs closed): the largest such sample after the warm-up minus the first one after it.
//! A periodic sampler also records the peak during landings.
//!
//! A missed setpoint can be the daemon's fault or the machine's. To tell them apart a probe
//! thread in the same process (so on the same cores) asks to wake every millisecond and
//! records each wake-up more than [`PROBE_STALL_MS`] late. A thread that sleeps nearly all
//! the time is woken ahead of busy threads by the kernel's scheduler, so a late probe means
//! the core was not this process's to use (another process, the kernel, or the hypervisor
//! running another guest: the `steal` time of `/proc/stat`, recorded too). Each gap in the
//! setpoint stream is matched with the probe stalls that overlap it.

use std::fmt;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::BenchError;
use rendezvous_core::config::{Algorithm, Config};
use rendezvous_sitl::{self as sitl, Clock, Scenario, SitlOptions};

/// A probe wake-up later than this [ms] is a stall.
pub const PROBE_STALL_MS: f64 = 10.0;

/// Total steal time of all CPUs [ms] from `/proc/stat` (time the hypervisor ran something
/// else while this guest had work), where the OS tells it.
pub fn steal_ms() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let cpu = stat.lines().find(|l| l.starts_with("cpu "))?;
    // user nice system idle iowait irq softirq steal, in USER_HZ = 100 ticks a second.
    let ticks: f64 = cpu.split_whitespace().nth(8)?.parse().ok()?;
    Some(ticks * 10.0)
}

/// One late wake-up of the probe.
#[derive(Clone, Copy, Debug)]
struct Stall {
    woke: Instant,
    late_ms: f64,
}

/// The probe thread (see the module notes).
struct Probe {
    stalls: Arc<Mutex<Vec<Stall>>>,
    stop: Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Probe {
    /// Stalls kept at most (a stall a second for a day); later ones are dropped.
    const MAX_STALLS: usize = 86_400;

    fn start() -> std::io::Result<Self> {
        let stalls = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let thread = {
            let (stalls, stop) = (stalls.clone(), stop.clone());
            std::thread::Builder::new()
                .name("soak-probe".into())
                .spawn(move || {
                    let period = Duration::from_millis(1);
                    let mut next = Instant::now() + period;
                    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                        if let Some(d) = next.checked_duration_since(Instant::now()) {
                            std::thread::sleep(d);
                        }
                        let woke = Instant::now();
                        let late_ms = woke.saturating_duration_since(next).as_secs_f64() * 1e3;
                        if late_ms > PROBE_STALL_MS {
                            if let Ok(mut s) = stalls.lock()
                                && s.len() < Self::MAX_STALLS
                            {
                                s.push(Stall { woke, late_ms });
                            }
                            next = woke;
                        }
                        next += period;
                    }
                })?
        };
        Ok(Self {
            stalls,
            stop,
            thread: Some(thread),
        })
    }

    /// Stalls that overlap `[from, to]`.
    fn between(&self, from: Instant, to: Instant) -> Vec<Stall> {
        let Ok(s) = self.stalls.lock() else {
            return Vec::new();
        };
        s.iter()
            .filter(|st| {
                st.woke >= from
                    && st
                        .woke
                        .checked_sub(Duration::from_secs_f64(st.late_ms * 1e-3))
                        .is_none_or(|began| began <= to)
            })
            .copied()
            .collect()
    }

    fn all(&self) -> Vec<Stall> {
        self.stalls.lock().map(|s| s.clone()).unwrap_or_default()
    }
}

impl Drop for Probe {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A gap in one landing's setpoint stream, with what the probe saw during it.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct SoakGap {
    /// When the gap ended [s since the landing's autopilot started].
    pub at_s: f64,
    pub gap_ms: f64,
    pub missed: u64,
    /// The longest probe stall overlapping the gap [ms]; 0 if none.
    pub probe_stall_ms: f64,
}

/// The resident set [KiB] and open descriptors of this process, where the OS tells them
/// (Linux `/proc/self`); `None` elsewhere.
pub fn process_usage() -> Option<(u64, u64)> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let rss_kb = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())?;
    let fds = std::fs::read_dir("/proc/self/fd").ok()?.count() as u64;
    // The read_dir handle itself is one of the descriptors counted.
    Some((rss_kb, fds.saturating_sub(1)))
}

/// How a soak is run.
#[derive(Clone, Debug)]
pub struct SoakOptions {
    /// Keep flying landings until this much time has passed [s].
    pub duration_s: f64,
    /// Samples before this time [s] are warm-up and not counted in the growth.
    pub warmup_s: f64,
    /// Period of the background sampler [s].
    pub sample_s: f64,
    /// Algorithms flown in turn.
    pub algorithms: Vec<Algorithm>,
    /// Keep every landing's flight folder under this folder instead of a scratch folder
    /// that is emptied after each landing.
    pub keep_logs: Option<PathBuf>,
}

/// One sample of the process.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct SoakSample {
    pub t_s: f64,
    pub rss_kb: u64,
    pub fds: u64,
    /// Landings finished when the sample was taken.
    pub landings: usize,
}

/// One landing of the soak, with the process sampled after it.
#[derive(Clone, Debug, Serialize)]
pub struct SoakLanding {
    pub index: usize,
    pub algorithm: Algorithm,
    pub outcome: super::FaultOutcome,
    pub landing_time_s: Option<f64>,
    pub max_safety_violation_m: f64,
    pub max_setpoint_gap_ms: f64,
    pub missed_setpoints: u64,
    /// The drone daemon's own tick-to-socket latency [ms]: a missed setpoint with a small
    /// maximum here was late in delivery, not in the daemon.
    pub setpoint_latency_ms: rendezvous_review::Percentiles,
    pub solver_failures: u64,
    /// The stream's gaps (each over 1.5 Ts), with the probe stalls during them.
    pub setpoint_gaps: Vec<SoakGap>,
    /// Probe stalls during the landing, and the longest [ms].
    pub probe_stalls: usize,
    pub max_probe_stall_ms: f64,
    /// Hypervisor steal time during the landing [ms, all CPUs].
    pub steal_ms: f64,
    /// When the landing ended [s since the soak started].
    pub end_t_s: f64,
    pub rss_kb: u64,
    pub fds: u64,
}

/// The soak's figures (`bench soak --json`).
#[derive(Clone, Debug, Serialize)]
pub struct SoakReport {
    pub duration_s: f64,
    pub warmup_s: f64,
    pub landings: usize,
    pub landed: usize,
    pub unsafe_landings: usize,
    /// Control steps without a setpoint at the autopilot, over all landings.
    pub missed_setpoints: u64,
    /// Of those, the ones in gaps that a probe stall overlapped (the machine held the core),
    /// and the rest (the daemon's or the delivery's own lateness).
    pub missed_setpoints_during_probe_stalls: u64,
    pub missed_setpoints_without_probe_stall: u64,
    /// Probe wake-ups more than [`PROBE_STALL_MS`] late over the whole soak, and the latest.
    pub probe_stalls: usize,
    pub max_probe_stall_ms: f64,
    /// Hypervisor steal time over the soak [ms, all CPUs]; `None` where not reported.
    pub steal_ms: Option<f64>,
    pub max_setpoint_gap_ms: f64,
    /// The largest tick-to-socket latency of the drone daemon over all landings [ms].
    pub max_setpoint_latency_ms: f64,
    pub solver_failures: u64,
    /// Between-landing sample that the growth is measured from (first after the warm-up).
    pub rss_warm_kb: u64,
    pub rss_end_kb: u64,
    /// Largest between-landing sample after the warm-up minus `rss_warm_kb`.
    pub rss_growth_kb: i64,
    /// Peak of the background sampler, landings included.
    pub rss_peak_kb: u64,
    pub fds_warm: u64,
    pub fds_max: u64,
    /// Largest between-landing descriptor count after the warm-up minus `fds_warm`.
    pub fds_growth: i64,
    /// No unsafe landing, every landing landed, no missed setpoint, memory growth at most
    /// [`MAX_RSS_GROWTH_KB`] and no descriptor growth.
    pub passed: bool,
    pub runs: Vec<SoakLanding>,
    pub samples: Vec<SoakSample>,
}

/// The growth a soak may show after its warm-up (1 MB).
pub const MAX_RSS_GROWTH_KB: i64 = 1024;

/// Flies landings of `scenario` (its seed varied per landing) on the wall clock until
/// `options.duration_s` has passed; `progress` is called after each landing.
pub fn soak(
    config: &Config,
    scenario: &Scenario,
    options: &SoakOptions,
    progress: &dyn Fn(&SoakLanding),
) -> Result<SoakReport, BenchError> {
    if options.algorithms.is_empty() {
        return Err(BenchError::NoAlgorithm);
    }
    if process_usage().is_none() {
        return Err(BenchError::NoProcfs);
    }
    let start = Instant::now();
    let scratch = std::env::temp_dir().join(format!("rendezvous-soak-{}", std::process::id()));
    let log_root = options.keep_logs.clone().unwrap_or_else(|| scratch.clone());
    std::fs::create_dir_all(&log_root)?;
    let sampler = Sampler::start(start, options.sample_s);
    let probe = Probe::start()?;
    let steal_start = steal_ms();
    // One runtime for the whole soak, as a daemon has one for its whole life.
    let rt = sitl::runtime(Clock::Wall)?;
    let mut runs = Vec::new();
    let result = (|| -> Result<(), BenchError> {
        while start.elapsed().as_secs_f64() < options.duration_s {
            let index = runs.len();
            let algorithm = options.algorithms[index % options.algorithms.len()];
            let mut c = config.clone();
            c.mpc.algorithm = algorithm;
            let mut sc = scenario.clone();
            sc.seed = scenario.seed.wrapping_add(index as u64);
            let (began, steal_before) = (Instant::now(), steal_ms());
            let s = rt
                .block_on(sitl::run(
                    c.clone(),
                    sc,
                    SitlOptions {
                        clock: Clock::Wall,
                        log_dir: Some(log_root.clone()),
                        peer_flood_hz: None,
                        notify: None,
                    },
                ))
                .map_err(crate::error::sitl_case(format!("landing {}", index + 1)))?;
            if options.keep_logs.is_none()
                && let Some(dir) = &s.flight_dir
            {
                std::fs::remove_dir_all(dir)?;
            }
            let steal = steal_ms().zip(steal_before).map_or(0.0, |(b, a)| b - a);
            let stalls = probe.between(began, Instant::now());
            sampler.landed();
            let (rss_kb, fds) = process_usage().unwrap_or((0, 0));
            let run = SoakLanding {
                index,
                algorithm,
                outcome: super::fault_outcome(&c, &s),
                landing_time_s: s.landing_time_s.filter(|_| s.landed),
                max_safety_violation_m: s.max_safety_violation_m,
                max_setpoint_gap_ms: s.max_setpoint_gap_ms,
                missed_setpoints: s.missed_setpoints,
                setpoint_latency_ms: s.drone.setpoint_latency_ms,
                solver_failures: s.solver_failures,
                setpoint_gaps: gaps_with_stalls(&s, &probe, began),
                probe_stalls: stalls.len(),
                max_probe_stall_ms: stalls.iter().map(|st| st.late_ms).fold(0.0, f64::max),
                steal_ms: steal,
                end_t_s: start.elapsed().as_secs_f64(),
                rss_kb,
                fds,
            };
            progress(&run);
            runs.push(run);
        }
        Ok(())
    })();
    let samples = sampler.stop();
    if options.keep_logs.is_none() {
        let _ = std::fs::remove_dir_all(&scratch);
    }
    result?;
    let stalls = probe.all();
    drop(probe);
    let mut r = report(options, start.elapsed().as_secs_f64(), runs, samples);
    r.probe_stalls = stalls.len();
    r.max_probe_stall_ms = stalls.iter().map(|st| st.late_ms).fold(0.0, f64::max);
    r.steal_ms = steal_ms().zip(steal_start).map(|(b, a)| b - a);
    Ok(r)
}

/// The landing's setpoint gaps, each with the longest probe stall that overlapped it (the
/// machine holding the core), 5 ms of slack either side.
fn gaps_with_stalls(s: &sitl::SitlSummary, probe: &Probe, began: Instant) -> Vec<SoakGap> {
    let slack = Duration::from_millis(5);
    s.setpoint_gaps
        .iter()
        .map(|g| {
            let probe_stall_ms = s.autopilot_started.map_or(0.0, |t0| {
                let end = t0 + Duration::from_secs_f64(g.at_s);
                let from = end
                    .checked_sub(Duration::from_secs_f64(g.gap_ms * 1e-3) + slack)
                    .unwrap_or(began);
                probe
                    .between(from, end + slack)
                    .iter()
                    .map(|st| st.late_ms)
                    .fold(0.0, f64::max)
            });
            SoakGap {
                at_s: g.at_s,
                gap_ms: g.gap_ms,
                missed: g.missed,
                probe_stall_ms,
            }
        })
        .collect()
}

/// The background sampler of the process's memory and descriptors.
struct Sampler {
    samples: Arc<Mutex<Vec<SoakSample>>>,
    landings_done: Arc<AtomicUsize>,
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<()>,
}

impl Sampler {
    /// Samples every `period_s` (at least 0.1 s), times from `start`.
    fn start(start: Instant, period_s: f64) -> Self {
        let samples = Arc::new(Mutex::new(Vec::new()));
        let landings_done = Arc::new(AtomicUsize::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let (s, done, halt) = (samples.clone(), landings_done.clone(), stop.clone());
        let period = Duration::from_secs_f64(period_s.max(0.1));
        let thread = std::thread::spawn(move || {
            while !halt.load(Ordering::Relaxed) {
                if let (Some((rss_kb, fds)), Ok(mut s)) = (process_usage(), s.lock()) {
                    s.push(SoakSample {
                        t_s: start.elapsed().as_secs_f64(),
                        rss_kb,
                        fds,
                        landings: done.load(Ordering::Relaxed),
                    });
                }
                std::thread::sleep(period);
            }
        });
        Self {
            samples,
            landings_done,
            stop,
            thread,
        }
    }

    /// One more landing done (the samples say how many were done by then).
    fn landed(&self) {
        self.landings_done.fetch_add(1, Ordering::Relaxed);
    }

    /// Stops the thread: every sample taken.
    fn stop(self) -> Vec<SoakSample> {
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.thread.join();
        self.samples.lock().map(|s| s.clone()).unwrap_or_default()
    }
}

/// The soak's figures from its landings and samples.
pub fn report(
    options: &SoakOptions,
    duration_s: f64,
    runs: Vec<SoakLanding>,
    samples: Vec<SoakSample>,
) -> SoakReport {
    let after: Vec<&SoakLanding> = runs
        .iter()
        .filter(|r| r.end_t_s >= options.warmup_s)
        .collect();
    let warm = after.first().copied().or(runs.last());
    let rss_warm_kb = warm.map_or(0, |r| r.rss_kb);
    let fds_warm = warm.map_or(0, |r| r.fds);
    let rss_max = after.iter().map(|r| r.rss_kb).max().unwrap_or(rss_warm_kb);
    let fds_max = after.iter().map(|r| r.fds).max().unwrap_or(fds_warm);
    let landed = runs
        .iter()
        .filter(|r| r.outcome == super::FaultOutcome::Landed)
        .count();
    let unsafe_landings = runs
        .iter()
        .filter(|r| r.outcome == super::FaultOutcome::Unsafe)
        .count();
    let missed_setpoints = runs.iter().map(|r| r.missed_setpoints).sum();
    let missed_setpoints_during_probe_stalls = runs
        .iter()
        .flat_map(|r| &r.setpoint_gaps)
        .filter(|g| g.probe_stall_ms > 0.0)
        .map(|g| g.missed)
        .sum();
    let rss_growth_kb = rss_max as i64 - rss_warm_kb as i64;
    let fds_growth = fds_max as i64 - fds_warm as i64;
    SoakReport {
        duration_s,
        warmup_s: options.warmup_s,
        landings: runs.len(),
        landed,
        unsafe_landings,
        missed_setpoints,
        missed_setpoints_during_probe_stalls,
        missed_setpoints_without_probe_stall: missed_setpoints
            .saturating_sub(missed_setpoints_during_probe_stalls),
        probe_stalls: runs.iter().map(|r| r.probe_stalls).sum(),
        max_probe_stall_ms: runs
            .iter()
            .map(|r| r.max_probe_stall_ms)
            .fold(0.0, f64::max),
        steal_ms: None,
        max_setpoint_gap_ms: runs
            .iter()
            .map(|r| r.max_setpoint_gap_ms)
            .fold(0.0, f64::max),
        max_setpoint_latency_ms: runs
            .iter()
            .map(|r| r.setpoint_latency_ms.max)
            .fold(0.0, f64::max),
        solver_failures: runs.iter().map(|r| r.solver_failures).sum(),
        rss_warm_kb,
        rss_end_kb: runs.last().map_or(0, |r| r.rss_kb),
        rss_growth_kb,
        rss_peak_kb: samples.iter().map(|s| s.rss_kb).max().unwrap_or(0),
        fds_warm,
        fds_max,
        fds_growth,
        passed: !runs.is_empty()
            && !after.is_empty()
            && landed == runs.len()
            && missed_setpoints == 0
            && rss_growth_kb <= MAX_RSS_GROWTH_KB
            && fds_growth <= 0,
        runs,
        samples,
    }
}

impl fmt::Display for SoakReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{:.0} s, {} landings: {} landed, {} unsafe, {} missed setpoints, largest gap {:.1} ms, largest tick-to-socket latency {:.1} ms, {} solver failures",
            self.duration_s,
            self.landings,
            self.landed,
            self.unsafe_landings,
            self.missed_setpoints,
            self.max_setpoint_gap_ms,
            self.max_setpoint_latency_ms,
            self.solver_failures
        )?;
        writeln!(
            f,
            "memory after warm-up ({:.0} s): {} KiB, growth {} KiB (limit {MAX_RSS_GROWTH_KB}), end {} KiB, peak {} KiB",
            self.warmup_s, self.rss_warm_kb, self.rss_growth_kb, self.rss_end_kb, self.rss_peak_kb
        )?;
        writeln!(
            f,
            "descriptors after warm-up: {}, max {}, growth {}",
            self.fds_warm, self.fds_max, self.fds_growth
        )?;
        writeln!(
            f,
            "machine: {} probe stalls over {PROBE_STALL_MS:.0} ms (longest {:.1} ms), steal {}; missed setpoints during a probe stall {}, without {}",
            self.probe_stalls,
            self.max_probe_stall_ms,
            self.steal_ms
                .map_or("unknown".into(), |s| format!("{s:.0} ms")),
            self.missed_setpoints_during_probe_stalls,
            self.missed_setpoints_without_probe_stall
        )?;
        write!(f, "{}", if self.passed { "passed" } else { "FAILED" })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn landing(index: usize, end_t_s: f64, rss_kb: u64, fds: u64) -> SoakLanding {
        SoakLanding {
            index,
            algorithm: Algorithm::Centralised,
            outcome: super::super::FaultOutcome::Landed,
            landing_time_s: Some(15.0),
            max_safety_violation_m: 0.0,
            max_setpoint_gap_ms: 55.0,
            missed_setpoints: 0,
            setpoint_latency_ms: Default::default(),
            solver_failures: 0,
            setpoint_gaps: Vec::new(),
            probe_stalls: 0,
            max_probe_stall_ms: 0.0,
            steal_ms: 0.0,
            end_t_s,
            rss_kb,
            fds,
        }
    }

    fn options() -> SoakOptions {
        SoakOptions {
            duration_s: 100.0,
            warmup_s: 20.0,
            sample_s: 1.0,
            algorithms: vec![Algorithm::Centralised],
            keep_logs: None,
        }
    }

    #[test]
    fn growth_counts_from_the_first_landing_after_the_warm_up() {
        // Warm-up growth (10 000 → 20 000) is not counted; after it 20 000 → 20 800.
        let runs = vec![
            landing(0, 10.0, 10_000, 9),
            landing(1, 25.0, 20_000, 10),
            landing(2, 40.0, 20_800, 10),
            landing(3, 55.0, 20_500, 10),
        ];
        let r = report(&options(), 60.0, runs, Vec::new());
        assert_eq!(r.rss_warm_kb, 20_000);
        assert_eq!(r.rss_growth_kb, 800);
        assert_eq!(r.fds_growth, 0);
        assert!(r.passed);
    }

    #[test]
    fn a_leak_a_descriptor_or_a_missed_step_fails_the_soak() {
        let leak = vec![landing(0, 25.0, 20_000, 10), landing(1, 40.0, 21_100, 10)];
        let r = report(&options(), 60.0, leak, Vec::new());
        assert_eq!(r.rss_growth_kb, 1100);
        assert!(!r.passed);

        let fd = vec![landing(0, 25.0, 20_000, 10), landing(1, 40.0, 20_000, 11)];
        assert!(!report(&options(), 60.0, fd, Vec::new()).passed);

        let mut missed = vec![landing(0, 25.0, 20_000, 10), landing(1, 40.0, 20_000, 10)];
        missed[1].missed_setpoints = 1;
        assert!(!report(&options(), 60.0, missed, Vec::new()).passed);

        // A soak shorter than its warm-up has nothing to judge.
        let short = vec![landing(0, 10.0, 20_000, 10)];
        assert!(!report(&options(), 15.0, short, Vec::new()).passed);
    }

    #[test]
    fn missed_setpoints_are_split_by_whether_the_probe_stalled_during_the_gap() {
        let mut runs = vec![landing(0, 25.0, 20_000, 10), landing(1, 40.0, 20_000, 10)];
        let gap = |missed, probe_stall_ms| SoakGap {
            at_s: 3.0,
            gap_ms: 50.0 * (missed + 1) as f64,
            missed,
            probe_stall_ms,
        };
        runs[0].missed_setpoints = 3;
        runs[0].setpoint_gaps = vec![gap(2, 95.0), gap(1, 0.0)];
        runs[1].missed_setpoints = 1;
        runs[1].setpoint_gaps = vec![gap(1, 0.0)];
        let r = report(&options(), 60.0, runs, Vec::new());
        assert_eq!(r.missed_setpoints, 4);
        assert_eq!(r.missed_setpoints_during_probe_stalls, 2);
        assert_eq!(r.missed_setpoints_without_probe_stall, 2);
        assert!(!r.passed, "a missed step fails the soak whatever its cause");
    }

    #[test]
    fn a_probe_stall_matches_the_windows_it_overlaps() {
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        let probe = Probe {
            // Asleep from 1000 ms, woke at 1080 ms.
            stalls: Arc::new(Mutex::new(vec![Stall {
                woke: at(1080),
                late_ms: 80.0,
            }])),
            stop: Arc::new(std::sync::atomic::AtomicBool::new(false)),
            thread: None,
        };
        assert_eq!(
            probe.between(at(900), at(1010)).len(),
            1,
            "overlaps its start"
        );
        assert_eq!(
            probe.between(at(1070), at(1200)).len(),
            1,
            "overlaps its end"
        );
        assert_eq!(probe.between(at(1020), at(1040)).len(), 1, "inside it");
        assert!(probe.between(at(500), at(990)).is_empty(), "before it");
        assert!(probe.between(at(1090), at(1200)).is_empty(), "after it");
    }

    #[test]
    fn the_probe_runs_and_stops() {
        let probe = Probe::start().unwrap();
        std::thread::sleep(Duration::from_millis(20));
        // Whether this machine stalled in those 20 ms is not for a test to say; the
        // thread must run and stop when dropped.
        assert!(probe.all().iter().all(|s| s.late_ms > PROBE_STALL_MS));
        drop(probe);
    }

    #[test]
    fn this_process_can_be_sampled() {
        let (rss, fds) = process_usage().expect("/proc/self on Linux");
        assert!(rss > 1000, "{rss} KiB");
        assert!(fds >= 3, "{fds} descriptors");
    }
}
