//! Flight logs and `rendezvous review`: a SITL landing's flight folder is reviewed and its
//! figures agree with the flight's own summary; damaged logs give partial results and a
//! named problem, never a panic; a log showing a violation is judged so.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use rendezvous_core::config::{Algorithm, Config};
use rendezvous_core::mission::record::{DRONE_DECISIONS, DRONE_TLOG, DroneDecision, SUMMARY};
use rendezvous_daemon::logs::file::LogFile;
use rendezvous_review::tlog::{read_tlog, read_tlog_file};
use rendezvous_review::{self as review, Verdict};
use rendezvous_sitl::{self as sitl, Clock, Scenario, SitlOptions, SitlSummary};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "rendezvous-review-{}-{name}-{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// One distributed SITL landing on the simulated clock, with logs, shared by the tests.
fn flight() -> &'static (SitlSummary, PathBuf) {
    static FLIGHT: OnceLock<(SitlSummary, PathBuf)> = OnceLock::new();
    FLIGHT.get_or_init(|| {
        let mut config = Config::default();
        config.mpc.algorithm = Algorithm::Distributed;
        let options = SitlOptions {
            clock: Clock::Sim,
            log_dir: Some(scratch("flights")),
            peer_flood_hz: None,
            notify: None,
        };
        let s = sitl::fly(config, Scenario::thesis(), options).unwrap();
        let dir = s.flight_dir.clone().expect("logging was on");
        (s, dir)
    })
}

fn copy_folder(from: &Path, name: &str) -> PathBuf {
    let to = scratch(name);
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        if p.is_file() {
            std::fs::copy(&p, to.join(p.file_name().unwrap())).unwrap();
        }
    }
    to
}

#[test]
fn review_of_a_sitl_flight_folder_matches_the_flight() {
    let (summary, dir) = flight();
    assert!(summary.landed);
    for f in [DRONE_TLOG, DRONE_DECISIONS, "boat.decisions.jsonl", SUMMARY] {
        assert!(
            dir.join(f).metadata().unwrap().len() > 0,
            "{f} missing or empty"
        );
    }
    let logs = review::load(dir).unwrap();
    let r = review::review(dir, &logs, &Config::default());
    assert!(r.problems.is_empty(), "{:?}", r.problems);
    // Every setpoint the daemon sent is in the .tlog.
    assert_eq!(r.setpoint_count as u64, summary.setpoints_sent);
    assert_eq!(summary.drone.tlog_frames as usize, r.tlog_records);
    assert!(
        (r.setpoint_rate_hz - 20.0).abs() < 0.5,
        "{}",
        r.setpoint_rate_hz
    );
    assert!(r.max_setpoint_gap_ms <= 100.0);
    assert_eq!(r.type_mask, Some(7));
    assert!(r.type_mask_consistent);
    assert!(r.max_quaternion_norm_error < 1e-5);
    assert!(r.max_tilt_deg <= 30.0 + 1e-3);
    let pos = r
        .telemetry
        .iter()
        .find(|m| m.name == "LOCAL_POSITION_NED")
        .unwrap();
    assert!(pos.rate_hz > 40.0, "{}", pos.rate_hz);
    assert!(r.mode_changes.iter().any(|e| e.value == "external"));
    assert!(r.mode_changes.iter().any(|e| e.value == "land"));
    assert!(r.landed_states.iter().any(|e| e.value == "on_ground"));
    let d = r.decisions.as_ref().unwrap();
    assert!(d.landed);
    // The decision log counts from the daemon's first active step, the summary from the
    // autopilot's mode change; the heartbeat that reports it comes up to 1 s later.
    let (a, b) = (d.landing_time_s.unwrap(), summary.landing_time_s.unwrap());
    assert!(a <= b && b - a < 1.2, "{a} vs {b}");
    assert!(d.min_safety_margin_m.unwrap() > -0.05);
    assert_eq!(d.solver_failures as u64, summary.drone.solver_failures);
    assert!(d.boat_steps > 100);
    assert!(r.safety_checked);
    assert_eq!(r.verdict, Verdict::LandedSafely, "{:?}", r.violations);
    assert!(
        review::render_text(&r)
            .trim_end()
            .ends_with("verdict: landed safely")
    );
}

#[test]
fn plots_are_written_as_png_and_svg() {
    let (_, dir) = flight();
    let logs = review::load(dir).unwrap();
    let out = scratch("plots");
    let (written, failed) = review::plots::write_plots(&logs, &Config::default(), &out);
    assert!(failed.is_empty(), "{failed:?}");
    for stem in [
        "altitude",
        "top_view",
        "setpoints",
        "distance_age",
        "solve_time",
    ] {
        let png = std::fs::read(out.join(format!("{stem}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{stem}.png");
        let svg = std::fs::read_to_string(out.join(format!("{stem}.svg"))).unwrap();
        assert!(
            svg.contains("<svg") && svg.contains("<text"),
            "{stem}.svg has no text"
        );
    }
    assert_eq!(written.len(), 10);
}

#[test]
fn damaged_tlogs_give_partial_results() {
    let (summary, dir) = flight();
    let bytes = std::fs::read(dir.join(DRONE_TLOG)).unwrap();
    let whole = read_tlog(&bytes);
    assert_eq!(whole.records.len() as u64, summary.drone.tlog_frames);
    assert_eq!((whole.skipped_bytes, whole.truncated_tail), (0, false));

    // Cut inside a record.
    let cut = read_tlog(&bytes[..bytes.len() / 2 + 3]);
    assert!(cut.records.len() < whole.records.len() && cut.records.len() > whole.records.len() / 3);
    assert!(cut.truncated_tail || cut.skipped_bytes > 0);
    assert_eq!(cut.records[..], whole.records[..cut.records.len()]);

    // Garbage in the middle: everything after it is found again.
    let mut garbage = bytes[..bytes.len() / 2].to_vec();
    garbage.extend((0..5000u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8));
    garbage.extend_from_slice(&bytes[bytes.len() / 2..]);
    let g = read_tlog(&garbage);
    assert!(g.skipped_bytes >= 5000 && g.resyncs >= 1);
    assert!(
        g.records.len() + 2 >= whole.records.len(),
        "{} of {}",
        g.records.len(),
        whole.records.len()
    );

    // Empty and pure garbage: nothing, no panic, and the review says why.
    assert!(read_tlog(&[]).records.is_empty());
    assert!(read_tlog(&[0xFD; 4096]).records.is_empty());
    let empty = scratch("empty").join("empty.tlog");
    std::fs::write(&empty, b"").unwrap();
    let logs = review::load(&empty).unwrap();
    let r = review::review(&empty, &logs, &Config::default());
    assert_eq!(r.verdict, Verdict::NotLanded);
    assert!(
        r.problems.iter().any(|p| p.contains("empty")),
        "{:?}",
        r.problems
    );
    assert!(review::load(Path::new("/nonexistent/flight")).is_err());
}

#[test]
fn a_violation_in_the_decision_log_is_judged_so() {
    let (_, dir) = flight();
    let copy = copy_folder(dir, "violation");
    std::fs::remove_file(copy.join(SUMMARY)).unwrap(); // no simulator truth: the log decides
    let path = copy.join(DRONE_DECISIONS);
    let text = std::fs::read_to_string(&path).unwrap();
    let mut out = String::new();
    let mut changed = false;
    for line in text.lines() {
        let mut d: DroneDecision = serde_json::from_str(line).unwrap();
        if !changed && d.phase == "active" && d.safety_margin_m.is_some() {
            d.safety_margin_m = Some(-0.2);
            changed = true;
        }
        out += &serde_json::to_string(&d).unwrap();
        out.push('\n');
    }
    // And a last line cut by a crash.
    out += "{\"k\":99999,\"t_s\":";
    std::fs::write(&path, out).unwrap();
    let logs = review::load(&copy).unwrap();
    let r = review::review(&copy, &logs, &Config::default());
    assert_eq!(r.verdict, Verdict::LandedWithViolations);
    assert!(
        r.violations.iter().any(|v| v.contains("0.200")),
        "{:?}",
        r.violations
    );
    assert!(
        r.problems.iter().any(|p| p.contains("unreadable line")),
        "{:?}",
        r.problems
    );
}

#[test]
fn log_files_rotate_and_are_read_back_in_order() {
    let dir = scratch("rotate");
    let path = dir.join("x.tlog");
    let (_, flight_dir) = flight();
    let bytes = std::fs::read(flight_dir.join(DRONE_TLOG)).unwrap();
    let records = read_tlog(&bytes).records;
    {
        let mut w = LogFile::create(&path, 40_000).unwrap();
        // Re-write the flight's records through a small rotating file.
        let mut pos = 0;
        for _ in 0..records.len() {
            let len = record_len(&bytes[pos..]);
            w.write(&bytes[pos..pos + len]);
            pos += len;
        }
        assert!(w.rotations() >= 1);
    }
    let part = LogFile::previous_part(&path);
    assert!(part.exists());
    assert!(std::fs::metadata(&path).unwrap().len() <= 40_000);
    // The two parts together end with the newest records, in order.
    let back = read_tlog_file(&path).unwrap().records;
    assert!(!back.is_empty() && back.len() < records.len());
    assert_eq!(back[..], records[records.len() - back.len()..]);
}

/// Length of the .tlog record at the start of `b` (timestamp + v2 frame, unsigned).
fn record_len(b: &[u8]) -> usize {
    assert_eq!(b[8], 0xFD);
    8 + 12 + usize::from(b[9]) + if b[10] & 1 == 1 { 13 } else { 0 }
}

#[test]
fn review_command_json_and_exit_code() {
    let (_, dir) = flight();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_rendezvous"))
        .args(["review", dir.to_str().unwrap(), "--json"])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert_eq!(stdout.trim().lines().count(), 1, "one JSON object");
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    for k in [
        "setpoint_count",
        "setpoint_rate_hz",
        "max_setpoint_gap_ms",
        "verdict",
    ] {
        assert!(v.get(k).is_some(), "missing {k}");
    }
    assert_eq!(v["verdict"], "landed_safely");
    let missing = std::process::Command::new(env!("CARGO_BIN_EXE_rendezvous"))
        .args(["review", "/nonexistent/x.tlog"])
        .output()
        .unwrap();
    assert_eq!(missing.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&missing.stderr).contains("no such file"));
}
