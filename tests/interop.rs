//! pymavlink as an independent MAVLink peer (tests/interop/pymavlink_peer.py): it plays a
//! minimal ArduCopter to the drone daemon and checks its stream and failsafes, and it reads
//! the built-in simulated autopilot's telemetry.
//!
//! Needs Python with pymavlink: `.ci/run` installs it into `.venv`. The interpreter is
//! `$RENDEZVOUS_PYTHON`, else `.venv/bin/python`, else `python3`. Without pymavlink the test
//! fails (a skipped interop test would hide a broken install), unless
//! `RENDEZVOUS_SKIP_INTEROP=1` says to skip it.

use std::path::{Path, PathBuf};
use std::process::Command;

fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("RENDEZVOUS_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    if venv.exists() {
        venv
    } else {
        PathBuf::from("python3")
    }
}

#[test]
fn pymavlink_peer_checks_the_daemon_and_reads_the_sitl() {
    let py = python();
    let has_pymavlink = Command::new(&py)
        .args(["-c", "import pymavlink"])
        .status()
        .is_ok_and(|s| s.success());
    if !has_pymavlink {
        if std::env::var_os("RENDEZVOUS_SKIP_INTEROP").is_some() {
            eprintln!("skipped: no pymavlink for {}", py.display());
            return;
        }
        panic!(
            "pymavlink is not importable by {} — run .ci/run (it creates .venv) or set \
             RENDEZVOUS_PYTHON, or RENDEZVOUS_SKIP_INTEROP=1 to skip",
            py.display()
        );
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/interop/pymavlink_peer.py");
    let out = Command::new(&py)
        .arg(&script)
        .arg(env!("CARGO_BIN_EXE_rendezvous"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    eprintln!("{stdout}");
    assert!(
        out.status.success(),
        "interop checks failed: {stdout}\nstderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_str(stdout.trim().lines().last().unwrap()).unwrap();
    assert_eq!(v["failures"].as_array().map(Vec::len), Some(0));
    assert!(v["part1"]["setpoints"].as_u64().unwrap() > 100);
}

/// Runs tests/interop/pymavlink_tlog.py with `args`; `None` when pymavlink is absent and
/// skipping is allowed.
fn tlog_script(args: &[&str]) -> Option<serde_json::Value> {
    let py = python();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/interop/pymavlink_tlog.py");
    let out = Command::new(&py).arg(&script).args(args).output().unwrap();
    if !out.status.success() && std::env::var_os("RENDEZVOUS_SKIP_INTEROP").is_some() {
        eprintln!("skipped: {}", String::from_utf8_lossy(&out.stderr));
        return None;
    }
    assert!(
        out.status.success(),
        "pymavlink_tlog.py {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(serde_json::from_slice(&out.stdout).unwrap())
}

fn scratch_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("rendezvous-interop-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn pymavlink_reads_our_tlog_and_counts_the_same_setpoints() {
    let logs = scratch_dir("flight");
    let out = Command::new(env!("CARGO_BIN_EXE_rendezvous"))
        .args(["sitl", "--clock", "sim", "--json", "--log-dir"])
        .arg(&logs)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let dir = PathBuf::from(summary["flight_dir"].as_str().unwrap());
    let tlog = dir.join("drone.tlog");
    let review = Command::new(env!("CARGO_BIN_EXE_rendezvous"))
        .arg("review")
        .arg(&dir)
        .arg("--json")
        .output()
        .unwrap();
    let ours: serde_json::Value = serde_json::from_slice(&review.stdout).unwrap();
    let Some(theirs) = tlog_script(&["count", tlog.to_str().unwrap()]) else {
        return;
    };
    eprintln!("pymavlink: {theirs}");
    assert_eq!(
        theirs["counts"].get("BAD_DATA"),
        None,
        "pymavlink found bad data"
    );
    assert_eq!(
        theirs["counts"]["SET_ATTITUDE_TARGET"].as_u64(),
        ours["setpoint_count"].as_u64()
    );
    assert_eq!(
        theirs["counts"]["SET_ATTITUDE_TARGET"].as_u64(),
        summary["setpoints_sent"].as_u64()
    );
    let total: u64 = theirs["counts"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert_eq!(Some(total), ours["tlog_records"].as_u64());
}

#[test]
fn we_read_a_tlog_written_by_pymavlink() {
    let path = scratch_dir("theirs").join("pymavlink.tlog");
    if tlog_script(&["write", path.to_str().unwrap()]).is_none() {
        return;
    }
    let out = Command::new(env!("CARGO_BIN_EXE_rendezvous"))
        .arg("review")
        .arg(&path)
        .arg("--json")
        .output()
        .unwrap();
    // No landing in that log: exit 3, verdict not_landed, the stream reported.
    assert_eq!(
        out.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r["setpoint_count"], 100);
    assert_eq!(r["verdict"], "not_landed");
    assert!((r["max_setpoint_gap_ms"].as_f64().unwrap() - 300.0).abs() < 1e-6);
    assert!((r["setpoint_interval_p50_ms"].as_f64().unwrap() - 50.0).abs() < 1e-6);
    // 99 intervals over 4.95 s + 0.25 s extra.
    assert!((r["setpoint_rate_hz"].as_f64().unwrap() - 99.0 / 5.2).abs() < 1e-6);
    assert_eq!(r["type_mask"], 7);
    assert_eq!(
        r["problems"].as_array().unwrap().len(),
        0,
        "{}",
        r["problems"]
    );
    assert_eq!(r["mode_changes"][0]["value"], "external");
}

#[test]
fn pymavlink_checks_the_boat_daemons_velocity_targets() {
    let logs = scratch_dir("boat");
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("sitl/boat-autopilot.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_rendezvous"))
        .args(["sitl", "--clock", "sim", "--json", "--scenario"])
        .arg(&scenario)
        .arg("--log-dir")
        .arg(&logs)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let tlog = PathBuf::from(summary["flight_dir"].as_str().unwrap()).join("boat.tlog");
    let Some(v) = tlog_script(&["count", tlog.to_str().unwrap()]) else {
        return;
    };
    eprintln!("pymavlink on boat.tlog: {v}");
    // Velocity only: position, acceleration, yaw and yaw rate ignored (ArduRover refuses
    // targets that set acceleration), in MAV_FRAME_LOCAL_NED, from the onboard computer.
    assert_eq!(v["position_target_masks"], serde_json::json!([3527]));
    assert_eq!(v["position_target_frames"], serde_json::json!([1]));
    assert_eq!(v["position_target_sources"], serde_json::json!([[2, 191]]));
    assert_eq!(
        v["counts"]["SET_POSITION_TARGET_LOCAL_NED"].as_u64(),
        summary["boat"]["targets_sent"].as_u64()
    );
    assert!(v["counts"]["GPS_GLOBAL_ORIGIN"].as_u64().unwrap() >= 1);
}
