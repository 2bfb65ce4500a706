//! One SITL landing in real time (`Clock::Wall`) with logs on: the setpoint stream as the
//! simulated autopilot receives it — 20 ± 1 Hz, no gap over 100 ms — with solve times
//! counting, while the `.tlog` and the decision logs are written on their own threads
//! (`rendezvous_daemon::logs::sink`), complete, nothing dropped.
//!
//! A test binary of its own, so that cargo runs it alone, not beside the simulated-clock
//! flights of `tests/it/sitl.rs` that keep both cores busy.

use rendezvous_core::config::{Algorithm, Config};
use rendezvous_sitl::{self as sitl, Clock, Scenario, SitlOptions};

#[test]
fn real_time_stream_is_20_hz_without_gaps() {
    let mut config = Config::default();
    config.mpc.algorithm = Algorithm::Centralised;
    let logs = std::env::temp_dir().join(format!("rendezvous-realtime-{}", std::process::id()));
    let s = sitl::fly(
        config,
        Scenario::thesis(),
        SitlOptions {
            clock: Clock::Wall,
            log_dir: Some(logs.clone()),
            peer_flood_hz: None,
            notify: None,
        },
    )
    .unwrap();
    let dir = s.flight_dir.clone().expect("a flight folder");
    let decisions = std::fs::read_to_string(dir.join("drone.decisions.jsonl")).unwrap();
    let tlog = std::fs::metadata(dir.join("drone.tlog")).unwrap().len();
    eprintln!(
        "logs: {} decision records, .tlog {tlog} bytes ({} frames), {} dropped",
        decisions.lines().count(),
        s.drone.tlog_frames,
        s.drone.log_records_dropped
    );
    assert_eq!(s.drone.log_records_dropped, 0);
    assert_eq!(s.boat.log_records_dropped, 0);
    // Complete to the end (closing flushed it) and every line whole.
    let ks: Vec<u64> = decisions
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["k"]
                .as_u64()
                .unwrap()
        })
        .collect();
    assert!(ks.windows(2).all(|w| w[1] > w[0]), "records out of order");
    let last = *ks.last().unwrap();
    assert!(
        last + 3 >= s.drone.steps,
        "last record k {last} of {} steps",
        s.drone.steps
    );
    assert!(s.drone.tlog_frames > s.setpoints_sent && tlog > 0);
    let _ = std::fs::remove_dir_all(&logs);
    eprintln!(
        "real time: landed={} in {:?} s, violation {:.3} m, {} setpoints at {:.2} Hz, gap {:.1} ms, failures {}",
        s.landed,
        s.landing_time_s,
        s.max_safety_violation_m,
        s.setpoints_sent,
        s.setpoint_rate_hz,
        s.max_setpoint_gap_ms,
        s.solver_failures
    );
    assert!(s.landed, "did not land (phase {:?})", s.final_phase);
    assert!(
        s.max_safety_violation_m <= 0.05,
        "violation {}",
        s.max_safety_violation_m
    );
    assert!(
        (s.setpoint_rate_hz - 20.0).abs() <= 1.0,
        "rate {}",
        s.setpoint_rate_hz
    );
    assert!(
        s.max_setpoint_gap_ms <= 100.0,
        "gap {} ms",
        s.max_setpoint_gap_ms
    );
    // A solve can hit its wall-time limit on a loaded machine; each such step takes the
    // fallback. Rare, not zero.
    assert!(
        s.solver_failures * 100 <= s.drone.steps.max(1),
        "{} failures",
        s.solver_failures
    );
}
