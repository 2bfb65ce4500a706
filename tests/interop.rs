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
