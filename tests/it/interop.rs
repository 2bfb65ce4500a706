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

/// Whether `module` imports under the test interpreter; a missing one fails the test (the
/// install is broken) unless `RENDEZVOUS_SKIP_INTEROP=1`.
fn have(module: &str) -> bool {
    let ok = Command::new(python())
        .args(["-c", &format!("import {module}")])
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        assert!(
            std::env::var_os("RENDEZVOUS_SKIP_INTEROP").is_some(),
            "{module} is not importable by {} — run .ci/run (it installs it into .venv) or set \
             RENDEZVOUS_SKIP_INTEROP=1 to skip",
            python().display()
        );
        eprintln!("skipped: no {module}");
    }
    ok
}

/// Runs tests/interop/SCRIPT with `args` for each profile at once; the last JSON line of each.
fn per_profile(
    script: &str,
    args: impl Fn(&str) -> Vec<String>,
) -> Vec<(String, serde_json::Value)> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/interop")
        .join(script);
    let runs: Vec<_> = ["ardupilot", "px4"]
        .into_iter()
        .map(|profile| {
            let (script, args) = (script.clone(), args(profile));
            std::thread::spawn(move || {
                let out = Command::new(python())
                    .arg(&script)
                    .args(&args)
                    .output()
                    .unwrap();
                let stdout = String::from_utf8_lossy(&out.stdout).to_string();
                let last = stdout.trim().lines().last().unwrap_or("").to_string();
                let v = serde_json::from_str(&last).unwrap_or_else(|e| {
                    panic!(
                        "{profile}: no JSON from {} ({e}): {stdout}\nstderr: {}",
                        script.display(),
                        String::from_utf8_lossy(&out.stderr)
                    )
                });
                (profile.to_string(), v)
            })
        })
        .collect();
    runs.into_iter().map(|r| r.join().unwrap()).collect()
}

/// MAVSDK (the native library) discovers `rendezvous autopilot --out`, reads its telemetry
/// and parameters, arms, takes off, flies attitude targets (PX4: Offboard; ArduPilot:
/// GUIDED_NOGPS through MAVLink passthrough), lands and disarms, in both profiles, each step
/// checked by value in tests/interop/mavsdk_client.py; and asks for nothing again and again.
#[test]
fn mavsdk_flies_the_built_in_autopilot_in_both_profiles() {
    if !have("mavsdk") {
        return;
    }
    let binary = env!("CARGO_BIN_EXE_rendezvous");
    for (profile, v) in per_profile("mavsdk_client.py", |p| vec![binary.into(), p.into()]) {
        eprintln!("{profile}: {v}");
        assert_eq!(v["failures"], serde_json::json!([]), "{profile}: {v}");
        let roll = v["figures"]["attitude_roll_deg"].as_f64().unwrap();
        assert!((roll - 10.0).abs() < 1.0, "{profile}: roll {roll}");
        assert!(
            v["figures"]["rtl_landed_off_home_m"].as_f64().unwrap() < 1.5,
            "{profile}: {v}"
        );
        // Over the two flights (about a minute) MAVSDK asked for each message and rate once
        // or twice: nothing was left unanswered and asked for again every few seconds (as
        // before, when it asked for AUTOPILOT_VERSION and HOME_POSITION every 2 s for ever).
        // Mode changes, arming and take-offs are the flights' own.
        let commands = v["autopilot"]["commands"].as_object().unwrap();
        assert!(!commands.is_empty(), "{profile}: {v}");
        for (name, n) in commands {
            let n = n.as_u64().unwrap();
            let request = name.starts_with("MAV_CMD_REQUEST_MESSAGE")
                || name.starts_with("MAV_CMD_SET_MESSAGE_INTERVAL");
            assert!(!request || n <= 3, "{profile}: {name} sent {n} times: {v}");
            assert!(!name.starts_with("unknown"), "{profile}: {name}: {v}");
        }
    }
}

/// The same questions put to the real ArduCopter and PX4 (their answers recorded in
/// tests/data/command_results.json) get the same MAV_RESULT from the built-in autopilot,
/// addressed to the sender, except where it deliberately differs (listed here).
#[test]
fn the_built_in_autopilot_answers_commands_as_the_real_ones_do() {
    if !have("pymavlink") {
        return;
    }
    let real: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/command_results.json"),
        )
        .unwrap(),
    )
    .unwrap();
    // (profile, probe, our answer, why)
    let differs = [
        // No mission protocol here: AUTO is refused as not simulated rather than entered.
        (
            "ardupilot",
            "set_mode_auto_without_mission",
            "MAV_RESULT_UNSUPPORTED",
        ),
        (
            "px4",
            "set_mode_auto_without_mission",
            "MAV_RESULT_UNSUPPORTED",
        ),
        // The real PX4 ACKs an unknown main mode and stays where it is; here it is refused.
        ("px4", "set_mode_made_up", "MAV_RESULT_DENIED"),
        // The real PX4 does not answer a REQUEST_MESSAGE to system 0; here it is answered.
        (
            "px4",
            "request_autopilot_version_broadcast",
            "MAV_RESULT_ACCEPTED",
        ),
        (
            "px4",
            "request_autopilot_version_broadcast_late",
            "MAV_RESULT_ACCEPTED",
        ),
    ];
    let binary = env!("CARGO_BIN_EXE_rendezvous").to_string();
    let ours = per_profile("command_probe.py", |p| {
        // The probe listens; the autopilot sends to it first (--out).
        let port = std::net::UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let sitl = Command::new(&binary)
            .args([
                "autopilot",
                "--listen",
                "127.0.0.1:0",
                "--on-ground",
                "--timeout",
                "100",
            ])
            .args(["--out", &format!("udp:127.0.0.1:{port}"), "--autopilot", p])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        std::mem::forget(sitl); // stops itself after --timeout
        vec![
            format!("udpin:127.0.0.1:{port}"),
            p.to_string(),
            "--fly".into(),
        ]
    });
    for (profile, v) in ours {
        let probes = v["probes"]
            .as_object()
            .unwrap_or_else(|| panic!("{profile}: {v}"));
        let expected = real[&profile].as_object().unwrap();
        for (name, want) in expected {
            let got = &probes[name]["result"];
            let want = differs
                .iter()
                .find(|(p, n, _)| *p == profile && n == name)
                .map_or(want.clone(), |(_, _, ours)| serde_json::json!(ours));
            assert_eq!(got, &want, "{profile} {name}: {}", probes[name]);
            if !got.is_null() {
                assert_eq!(
                    probes[name]["ack_target"],
                    serde_json::json!([245, 190]),
                    "{profile} {name}"
                );
            }
        }
        // What the probe measured beside the answers.
        let p = &probes;
        assert!(
            (p["set_interval_global_position_5hz"]["rate_hz"]
                .as_f64()
                .unwrap()
                - 5.0)
                .abs()
                <= 0.6,
            "{profile}: {v}"
        );
        assert_eq!(
            p["set_interval_global_position_off"]["rate_hz"].as_f64(),
            Some(0.0),
            "{profile}"
        );
        assert_eq!(p["disarm_in_flight"]["still_armed"], true, "{profile}");
        assert!(
            p["takeoff"]["reached_m"].as_f64().unwrap() > 2.0,
            "{profile}: {v}"
        );
        assert_eq!(
            p["land"]["armed_at_end"], false,
            "{profile}: landed and disarmed"
        );
        assert_eq!(p["param_read_unknown"]["answered"], false, "{profile}");
    }
}

/// A loopback UDP port free a moment ago (the processes must know each other's ports).
fn free_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Kills the child on drop (a failed assertion leaves nothing running).
struct Child(std::process::Child);

impl Drop for Child {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// MAVProxy (1.8.75, as a user runs it on a companion computer) routes between
/// `rendezvous autopilot` and `rendezvous uav`: the autopilot sends to MAVProxy (`--out`),
/// MAVProxy forwards to the daemon, and the daemon lands the drone on the boat through it.
#[test]
fn mavproxy_routes_a_landing_between_the_autopilot_and_the_drone_daemon() {
    if !have("MAVProxy") {
        return;
    }
    let binary = env!("CARGO_BIN_EXE_rendezvous");
    let dir = scratch_dir("mavproxy");
    let key = dir.join("key");
    std::fs::write(&key, [0x5au8; 32]).unwrap();
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
    }
    let (to_proxy, to_daemon, drone, boat) = (free_port(), free_port(), free_port(), free_port());
    let null = std::process::Stdio::null;
    let autopilot = Child(
        Command::new(binary)
            .args([
                "autopilot",
                "--listen",
                "127.0.0.1:0",
                "--timeout",
                "90",
                "--json",
            ])
            .args(["--out", &format!("udp:127.0.0.1:{to_proxy}")])
            .stdout(std::process::Stdio::piped())
            .stderr(null())
            .spawn()
            .unwrap(),
    );
    let _proxy = Child(
        Command::new(python())
            .args(["-m", "MAVProxy.mavproxy", "--daemon", "--non-interactive"])
            .arg(format!("--master=udpin:127.0.0.1:{to_proxy}"))
            .arg(format!("--out=udp:127.0.0.1:{to_daemon}"))
            // Leave the stream rates to the daemon (MAVProxy would otherwise ask for 4 Hz).
            .arg("--streamrate=-1")
            .arg(format!("--state-basedir={}", dir.display()))
            .current_dir(&dir)
            .stdout(null())
            .stderr(null())
            .spawn()
            .unwrap(),
    );
    let key = key.to_str().unwrap();
    let _boat = Child(
        Command::new(binary)
            .args([
                "usv",
                "--simulated-hull",
                "--no-log",
                "--timeout",
                "60",
                "--key-file",
                key,
            ])
            .args(["--peer", &format!("127.0.0.1:{drone}")])
            .args(["--listen", &format!("127.0.0.1:{boat}")])
            .stdout(null())
            .stderr(null())
            .spawn()
            .unwrap(),
    );
    let uav = Command::new(binary)
        .args([
            "uav",
            "--allow-arm",
            "--no-log",
            "--json",
            "--timeout",
            "60",
            "--key-file",
            key,
        ])
        .args(["--mavlink", &format!("udpin:127.0.0.1:{to_daemon}")])
        .args(["--peer", &format!("127.0.0.1:{boat}")])
        .args(["--listen", &format!("127.0.0.1:{drone}")])
        .output()
        .unwrap();
    let r: serde_json::Value = serde_json::from_slice(&uav.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&uav.stdout)));
    eprintln!("uav through MAVProxy: {r}");
    assert_eq!(r["landed"], true, "{r}");
    assert_eq!(r["vehicle_lock"]["system_id"], 1, "{r}");
    // MAVProxy's own HEARTBEATs (system 255) reach the daemon too: dropped by its lock.
    assert_eq!(r["vehicle_lock"]["refused_heartbeats"], 0, "{r}");
    // The autopilot's own count of what came through MAVProxy.
    let ok = Command::new("sh")
        .args(["-c", &format!("kill -TERM {}", autopilot.0.id())])
        .status()
        .unwrap()
        .success();
    assert!(ok);
    let mut autopilot = autopilot;
    let mut out = String::new();
    std::io::Read::read_to_string(autopilot.0.stdout.as_mut().unwrap(), &mut out).unwrap();
    let a: serde_json::Value = serde_json::from_str(out.trim().lines().last().unwrap())
        .unwrap_or_else(|e| panic!("{e}: {out}"));
    let sent = r["setpoints_sent"].as_u64().unwrap();
    let received = a["setpoints"].as_u64().unwrap();
    assert!(sent > 200, "{r}");
    assert!(
        received <= sent && received * 100 >= sent * 98,
        "{received} of {sent} setpoints through MAVProxy"
    );
    assert!(
        a["commands"]["MAV_CMD_SET_MESSAGE_INTERVAL(32)"].as_u64() >= Some(1),
        "the daemon's stream request reached the autopilot: {a}"
    );
}
