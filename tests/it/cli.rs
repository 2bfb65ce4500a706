//! The `simulate` command as users and scripts see it: flags, `--json`, `--trace`, exit codes.

use std::process::Command;

fn rendezvous() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rendezvous"))
}

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("rendezvous-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn json_is_exactly_one_object_with_the_documented_fields() {
    let out = rendezvous()
        .args(["simulate", "--algorithm", "cascading", "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert_eq!(
        stdout.trim().lines().count(),
        1,
        "one line of JSON: {stdout}"
    );
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(v["landed"], true);
    assert!(v["landing_time_s"].as_f64().unwrap() > 0.0);
    assert!(v["steps"].as_u64().unwrap() > 0);
    assert!(v["max_safety_violation_m"].as_f64().unwrap() <= 0.05);
    for key in [
        "min_touchdown_speed_margin_mps",
        "median_step_ms",
        "max_step_ms",
    ] {
        assert!(v[key].is_number(), "{key} missing in {v}");
    }
    assert_eq!(v["solver_failures"], 0);
    assert_eq!(v["algorithm"], "cascading");
    // The bound of `bench bound` and how far above it this landing is.
    assert_eq!(v["time_optimal_s"].as_f64(), Some(12.7), "{v}");
    let ratio = v["landing_time_ratio"].as_f64().unwrap();
    assert!(
        (ratio - v["landing_time_s"].as_f64().unwrap() / 12.7).abs() < 1e-9 && ratio >= 1.0,
        "{v}"
    );
    assert_eq!(v["horizon"], 260);
}

#[test]
fn trace_has_a_header_and_one_row_per_step_and_exit_3_when_not_landed() {
    let path = tmp("trace.csv");
    let out = rendezvous()
        .args([
            "simulate",
            "--algorithm",
            "distributed",
            "--horizon",
            "20",
            "--steps",
            "40",
            "--json",
        ])
        .arg("--trace")
        .arg(&path)
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(3),
        "did not land in 40 steps: exit 3"
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["landed"], false);
    assert!(v["landing_time_s"].is_null());
    let text = std::fs::read_to_string(&path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    for col in [
        "k",
        "uav_px",
        "usv_px",
        "ax",
        "w_des",
        "axb",
        "d_m",
        "b_stages",
        "plan_age_steps",
        "uav_solve_ms",
    ] {
        assert!(header.contains(&col), "missing column {col}");
    }
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 40);
    assert!(rows.iter().all(|r| r.split(',').count() == header.len()));
}

#[test]
fn a_bad_config_value_exits_1_naming_the_key() {
    let path = tmp("bad.toml");
    std::fs::write(&path, "[safety]\ndl_m = 2.5\n").unwrap();
    let out = rendezvous()
        .arg("simulate")
        .arg("--config")
        .arg(&path)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("safety.dl_m") && err.contains("2.5"),
        "stderr: {err}"
    );
    assert!(out.stdout.is_empty());
}

#[test]
fn a_bad_flag_value_is_a_usage_error() {
    let out = rendezvous()
        .args(["simulate", "--algorithm", "telepathic"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("telepathic"));
    // A horizon of 0 passes clap but not validation: exit 1 naming the key.
    let out = rendezvous()
        .args(["simulate", "--horizon", "0"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("mpc.horizon.centralised"));
}

#[test]
fn dropout_flag_takes_a_step_range() {
    let out = rendezvous()
        .args([
            "simulate",
            "--algorithm",
            "distributed",
            "--horizon",
            "20",
            "--steps",
            "150",
        ])
        .args(["--dropout", "80,130", "--json"])
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stderr)));
    assert!(v["datagrams_lost"].as_u64().unwrap() > 0);
    let out = rendezvous()
        .args(["simulate", "--dropout", "130,80"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let out = rendezvous()
        .args(["simulate", "--dropout", "80"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn the_documented_flags_are_in_help() {
    for (cmd, flags) in [
        (
            "sitl",
            &[
                "--clock",
                "--log-dir",
                "--no-log",
                "--scenario",
                "--json",
                "ship",
            ][..],
        ),
        (
            "usv",
            &[
                "--mavlink",
                "--simulated-hull",
                "--vessel",
                "--vessel-sysid",
                "--allow-arm",
                "--log-dir",
                "--peer",
                "--listen",
                "--mavlink-key",
                "--mavlink-accept-unsigned",
            ][..],
        ),
        (
            "uav",
            &[
                "--mavlink",
                "--allow-arm",
                "--log-dir",
                "--autopilot",
                "--vessel",
                "--mavlink-key",
                "--mavlink-accept-unsigned",
            ][..],
        ),
        ("autopilot", &["--listen", "--mavlink-key", "--timeout"][..]),
        ("review", &["--plot", "--json", "--config"][..]),
        (
            "simulate",
            &["--ideal-link", "--estimated-clock", "--trace"][..],
        ),
        (
            "bench",
            &[
                "horizon",
                "step",
                "landing",
                "delay",
                "bound",
                "faults",
                "soak",
                "--json",
                "--algorithm",
            ][..],
        ),
    ] {
        let out = rendezvous().args([cmd, "--help"]).output().unwrap();
        assert!(out.status.success());
        let help = String::from_utf8(out.stdout).unwrap();
        for f in flags {
            assert!(help.contains(f), "{cmd} --help lacks {f}");
        }
    }
}

#[test]
fn sitl_json_on_the_simulated_clock_without_logs() {
    let out = rendezvous()
        .args(["sitl", "--clock", "sim", "--no-log", "--json"])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert_eq!(stdout.trim().lines().count(), 1);
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    for k in [
        "landed",
        "landing_time_s",
        "max_safety_violation_m",
        "setpoints_sent",
        "setpoint_rate_hz",
        "max_setpoint_gap_ms",
        "flight_dir",
        "boat_autopilot",
        "contact_speed_mps",
        "autopilot_final_mode",
        "safe_mode_after_stop_s",
        "autopilot_statustext",
        "second_vehicle_frames",
    ] {
        assert!(v.get(k).is_some(), "missing {k}");
    }
    assert_eq!(v["landed"], true);
    assert!(v["flight_dir"].is_null());
    // How it ended, by the names the README gives.
    let d = &v["drone"];
    assert_eq!(d["exit"]["cause"], "landed");
    // Disarmed before the exit began (nothing to ask), or LAND asked for and shown.
    let outcome = d["exit"]["outcome"].as_str().unwrap();
    assert!(
        ["not_commanding", "confirmed"].contains(&outcome),
        "{outcome}"
    );
    assert_eq!(d["vehicle_lock"]["system_id"], 1);
    assert_eq!(d["log_records_dropped"], 0);
    assert!(d["contact_distance_m"].as_f64().is_some_and(|m| m <= 1.0));
    assert_eq!(v["autopilot_final_mode"], "LAND");
    assert_eq!(v["boat"]["exit_cause"], "peer_finished");
}

fn json_of(args: &[&str]) -> serde_json::Value {
    let out = rendezvous().args(args).output().unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert_eq!(stdout.trim().lines().count(), 1, "one JSON line: {stdout}");
    serde_json::from_str(stdout.trim()).unwrap()
}

#[test]
fn bench_step_reports_ordered_percentiles_of_the_whole_step() {
    let v = json_of(&[
        "bench",
        "step",
        "--horizon",
        "40",
        "--runs",
        "1",
        "--steps",
        "30",
        "--json",
    ]);
    assert_eq!(v["algorithm"], "centralised");
    assert_eq!(v["horizon"], 40);
    let (m, p, x) = (
        v["median_ms"].as_f64().unwrap(),
        v["p99_ms"].as_f64().unwrap(),
        v["max_ms"].as_f64().unwrap(),
    );
    assert!(m > 0.0 && m <= p && p <= x, "{v}");
    assert_eq!(v["drone"]["samples"], 30);
    let v = json_of(&[
        "bench",
        "step",
        "--algorithm",
        "cascading",
        "--horizon",
        "60",
        "--runs",
        "1",
        "--steps",
        "30",
        "--json",
    ]);
    assert!(v["outer"]["samples"].as_u64().unwrap() > 0, "{v}");
}

#[test]
fn bench_horizon_json_names_the_longest_horizon_that_fitted() {
    let v = json_of(&[
        "bench",
        "horizon",
        "--algorithm",
        "distributed",
        "--runs",
        "1",
        "--steps",
        "3",
        "--max",
        "100",
        "--json",
    ]);
    assert_eq!(v["algorithm"], "distributed");
    assert_eq!(v["runs"], 1);
    assert_eq!(v["thesis_max_horizon"], 79);
    let n = v["max_horizon"].as_u64().unwrap();
    let tried = v["tried"].as_array().unwrap();
    assert!(!tried.is_empty());
    // The answer is a horizon that was tried and fitted (or 0 when none did).
    assert!(
        n == 0 || tried.iter().any(|t| t[0] == n && t[1] == true),
        "{v}"
    );
    assert!(n <= 100);
}

#[test]
fn bench_landing_and_delay_rows() {
    let v = json_of(&[
        "bench",
        "landing",
        "--algorithm",
        "distributed",
        "--runs",
        "3",
        "--json",
    ]);
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[0]["scenario"], "thesis");
    assert_eq!(rows[1]["scenario"], "randomised");
    assert_eq!(rows[1]["runs"], 3);
    for r in rows {
        assert_eq!(r["success_rate"], 1.0, "{r}");
        assert!(r["max_safety_violation_m"].as_f64().unwrap() <= 0.05);
        assert_eq!(r["thesis_mean_landing_time_s"], 15.41);
        // No landing beats the fastest possible one.
        let ratio = r["landing_time_ratio"].as_f64().unwrap();
        assert!(ratio >= 1.0 && r["time_optimal_s"].is_number(), "{r}");
    }
    let v = json_of(&["bench", "delay", "--json"]);
    let rows = v["rows"].as_array().unwrap();
    // 18 link conditions; distributed flown with both exchanges.
    assert_eq!(rows.len(), 18 * 4);
    assert!(
        rows.iter()
            .any(|r| r["dropout"] == serde_json::json!([80, 130]))
    );
    let clean = &rows[0];
    assert_eq!(clean["delay_s"], 0.0);
    assert_eq!(clean["landed"], true);
    // Issue 14: every algorithm (distributed with its default, the token exchange) lands
    // through 0.5, 0.75 and 1 s of delay, both ways and each way alone, safely.
    for (algorithm, exchange) in [
        ("centralised", None),
        ("distributed", Some("token")),
        ("cascading", None),
    ] {
        for d in [0.5, 0.75, 1.0] {
            for dir in ["both", "to_boat", "to_drone"] {
                let row = rows
                    .iter()
                    .find(|r| {
                        r["algorithm"] == algorithm
                            && exchange.is_none_or(|e| r["exchange"] == e)
                            && r["delay_s"] == d
                            && r["direction"] == dir
                            && r["loss"] == 0.0
                    })
                    .unwrap_or_else(|| panic!("no {algorithm} row at {d} s {dir}"));
                assert_eq!(row["landed"], true, "{row}");
                assert!(
                    row["max_safety_violation_m"].as_f64().unwrap() <= 0.05,
                    "{row}"
                );
                assert!(
                    row["min_touchdown_speed_margin_mps"].as_f64().unwrap() >= -1e-3,
                    "{row}"
                );
            }
        }
    }
}

/// `usv` flies nothing it was not told to: without --mavlink or --simulated-hull it is a usage
/// error naming both, and the two together are refused.
#[test]
fn usv_needs_a_boat_or_an_explicit_simulated_hull() {
    let key = tmp("usv-key");
    std::fs::write(&key, [7u8; 32]).unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
    }
    let base = [
        "usv",
        "--peer",
        "127.0.0.1:9",
        "--listen",
        "127.0.0.1:0",
        "--key-file",
        key.to_str().unwrap(),
    ];
    let out = rendezvous().args(base).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("--mavlink") && err.contains("--simulated-hull"),
        "{err}"
    );
    let out = rendezvous()
        .args(base)
        .args(["--simulated-hull", "--mavlink", "udpin:127.0.0.1:0"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let out = rendezvous()
        .args(base)
        .args(["--position", "1,2"])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(2),
        "--position needs --simulated-hull"
    );
}
