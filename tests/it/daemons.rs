//! The flight binaries as a user runs them, on loopback: `rendezvous autopilot` (the
//! built-in simulated ArduCopter, and with `--vehicle boat` ArduRover), `rendezvous usv`
//! (`--simulated-hull` or `--mavlink`) and `rendezvous uav`, in real time. SIGTERM to the
//! drone daemon mid-descent must leave its autopilot in LOITER, and SIGTERM to the boat
//! daemon driving a boat autopilot must leave that in HOLD, each within a second (the drone's
//! confirmed by its autopilot's HEARTBEAT, the boat's timed by the boat autopilot itself), and
//! every `--json` report must say which exit it was.

#![cfg(unix)]

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub(crate) fn rendezvous() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rendezvous"))
}

/// A loopback UDP port free a moment ago (the daemons must know each other's address before
/// either starts, so port 0 alone cannot do).
pub(crate) fn free_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Kills the child on drop, so a failing assertion leaves no daemon behind.
pub(crate) struct Daemon(pub(crate) Child);

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// SIGTERM through the shell's own `kill` (a builtin: no procps needed).
pub(crate) fn sigterm(child: &Child) {
    let ok = Command::new("sh")
        .args(["-c", &format!("kill -TERM {}", child.id())])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill -TERM failed");
}

/// Waits for the child to exit (at most `limit`) and parses its one JSON line.
pub(crate) fn json_report(mut d: Daemon, limit: Duration) -> serde_json::Value {
    let started = Instant::now();
    loop {
        if d.0.try_wait().unwrap().is_some() {
            break;
        }
        assert!(
            started.elapsed() < limit,
            "daemon did not exit within {limit:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut out = String::new();
    std::io::Read::read_to_string(d.0.stdout.as_mut().unwrap(), &mut out).unwrap();
    serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}"))
}

/// A key file for the link in a fresh folder (mode 0600, as the daemons require).
pub(crate) fn key_file(name: &str) -> String {
    let dir = std::env::temp_dir().join(format!("rendezvous-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let key = dir.join("key");
    std::fs::write(&key, [0x42u8; 32]).unwrap();
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
    }
    key.to_str().unwrap().to_string()
}

/// `rendezvous autopilot` with `extra` arguments, and the address it says it listens on.
pub(crate) fn simulated_autopilot(extra: &[&str]) -> (Daemon, String) {
    let mut autopilot = Daemon(
        rendezvous()
            .args([
                "autopilot",
                "--listen",
                "127.0.0.1:0",
                "--timeout",
                "60",
                "--json",
            ])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    // "simulated [boat] autopilot listening on 127.0.0.1:PORT"
    let mut line = String::new();
    let mut stderr = BufReader::new(autopilot.0.stderr.take().unwrap());
    stderr.read_line(&mut line).unwrap();
    // The rest of its stderr is read too: a closed pipe would fail its last lines.
    std::thread::spawn(move || std::io::copy(&mut stderr, &mut std::io::sink()));
    let addr = line.trim().rsplit(' ').next().unwrap().to_string();
    assert!(addr.starts_with("127.0.0.1:"), "{line}");
    (autopilot, addr)
}

/// A daemon (`uav`, `usv`) with its JSON report on stdout and its log discarded.
pub(crate) fn daemon(role: &str, extra: &[&str], peer: &str, listen: &str, key: &str) -> Daemon {
    Daemon(
        rendezvous()
            .args([role, "--no-log", "--json", "--timeout", "60"])
            .args(extra)
            .args(["--peer", peer, "--listen", listen, "--key-file", key])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    )
}

#[test]
fn sigterm_mid_descent_leaves_the_autopilot_in_loiter() {
    let key = key_file("daemons");
    let (_autopilot, ap_addr) = simulated_autopilot(&[]);
    let (drone_port, boat_port) = (free_port(), free_port());
    let drone_addr = format!("127.0.0.1:{drone_port}");
    let boat_addr = format!("127.0.0.1:{boat_port}");
    let boat = daemon("usv", &["--simulated-hull"], &drone_addr, &boat_addr, &key);
    let mavlink = format!("udpout:{ap_addr}");
    let drone = daemon(
        "uav",
        &["--allow-arm", "--mavlink", &mavlink],
        &boat_addr,
        &drone_addr,
        &key,
    );
    // Mid-descent: the landing takes about 14 s after the daemon takes control (≈ 2 s).
    std::thread::sleep(Duration::from_secs(9));
    sigterm(&drone.0);
    let r = json_report(drone, Duration::from_secs(10));
    assert!(!r["landed"].as_bool().unwrap(), "{r}");
    let exit = &r["exit"];
    assert_eq!(exit["cause"], "shutdown", "{r}");
    assert_eq!(exit["mode_requested"], "BRAKE", "{r}");
    assert_eq!(exit["outcome"], "confirmed", "{r}");
    // Seen in the autopilot's next HEARTBEAT (1 Hz) after the first request: within one
    // period and the scheduling slack of a loaded 2-core machine, not after a second request.
    let after = exit["after_s"].as_f64().unwrap();
    assert!(after < 1.5, "BRAKE seen {after:.2} s after the exit began");
    assert!(
        r["active_since_s"].as_f64().is_some(),
        "it had taken control: {r}"
    );

    sigterm(&boat.0);
    let b = json_report(boat, Duration::from_secs(10));
    assert_eq!(b["exit_cause"], "shutdown", "{b}");
}

#[test]
fn sigterm_to_the_boat_daemon_leaves_the_boat_autopilot_in_hold() {
    let key = key_file("boat-daemon");
    let (_copter, copter_addr) = simulated_autopilot(&[]);
    let (rover, rover_addr) = simulated_autopilot(&["--vehicle", "boat"]);
    let (drone_port, boat_port) = (free_port(), free_port());
    let drone_addr = format!("127.0.0.1:{drone_port}");
    let boat_addr = format!("127.0.0.1:{boat_port}");
    let rover_link = format!("udpout:{rover_addr}");
    let boat = daemon(
        "usv",
        &["--allow-arm", "--mavlink", &rover_link],
        &drone_addr,
        &boat_addr,
        &key,
    );
    let copter_link = format!("udpout:{copter_addr}");
    let drone = daemon(
        "uav",
        &["--allow-arm", "--mavlink", &copter_link],
        &boat_addr,
        &drone_addr,
        &key,
    );
    // The boat under way in GUIDED, the drone descending toward it.
    std::thread::sleep(Duration::from_secs(8));
    let stopped_at = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64();
    sigterm(&boat.0);
    let b = json_report(boat, Duration::from_secs(10));
    assert_eq!(b["exit_cause"], "shutdown", "{b}");
    assert!(
        b["targets_sent"].as_u64().unwrap() > 50,
        "it drove the boat: {b}"
    );
    assert_eq!(b["exit"]["mode_requested"], "HOLD", "{b}");
    assert_eq!(b["exit"]["outcome"], "confirmed", "{b}");
    assert_eq!(b["vehicle_lock"]["system_id"], 2, "{b}");

    sigterm(&drone.0);
    let d = json_report(drone, Duration::from_secs(10));
    assert_eq!(d["exit"]["cause"], "shutdown", "{d}");
    assert_eq!(d["exit"]["outcome"], "confirmed", "{d}");

    // The boat autopilot's own record: GUIDED while driven, HOLD within a second of SIGTERM.
    sigterm(&rover.0);
    let r = json_report(rover, Duration::from_secs(10));
    assert_eq!(r["final_mode"], "HOLD", "{r}");
    let changes = r["mode_changes"].as_array().unwrap();
    assert!(changes.iter().any(|c| c["mode"] == "GUIDED"), "{r}");
    let hold = changes
        .iter()
        .rfind(|c| c["mode"] == "HOLD")
        .unwrap_or_else(|| panic!("never HOLD: {r}"));
    let after = hold["unix_s"].as_f64().unwrap() - stopped_at;
    assert!(
        (0.0..1.0).contains(&after),
        "HOLD {after:.3} s after SIGTERM: {r}"
    );
}
