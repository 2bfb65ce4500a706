//! The flight binaries as a user runs them, on loopback: `rendezvous autopilot` (the
//! built-in simulated ArduCopter), `rendezvous usv --simulated-hull` and `rendezvous uav`, in
//! real time. SIGTERM to the drone daemon mid-descent must leave the autopilot in its position
//! hold, confirmed by the autopilot's own HEARTBEAT within a second, and both `--json` reports
//! must say which exit it was.

#![cfg(unix)]

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn rendezvous() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rendezvous"))
}

/// A loopback UDP port free a moment ago (the daemons must know each other's address before
/// either starts, so port 0 alone cannot do).
fn free_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Kills the child on drop, so a failing assertion leaves no daemon behind.
struct Daemon(Child);

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// SIGTERM through the shell's own `kill` (a builtin: no procps needed).
fn sigterm(child: &Child) {
    let ok = Command::new("sh")
        .args(["-c", &format!("kill -TERM {}", child.id())])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill -TERM failed");
}

/// Waits for the child to exit (at most `limit`) and parses its one JSON line.
fn json_report(mut d: Daemon, limit: Duration) -> serde_json::Value {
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

#[test]
fn sigterm_mid_descent_leaves_the_autopilot_in_loiter() {
    let dir = std::env::temp_dir().join(format!("rendezvous-daemons-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let key = dir.join("key");
    std::fs::write(&key, [0x42u8; 32]).unwrap();
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
    }
    let key = key.to_str().unwrap().to_string();

    let mut autopilot = Daemon(
        rendezvous()
            .args(["autopilot", "--listen", "127.0.0.1:0", "--timeout", "60"])
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    // "simulated autopilot listening on 127.0.0.1:PORT"
    let mut line = String::new();
    BufReader::new(autopilot.0.stderr.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let ap_addr = line.trim().rsplit(' ').next().unwrap().to_string();
    assert!(ap_addr.starts_with("127.0.0.1:"), "{line}");

    let (drone_port, boat_port) = (free_port(), free_port());
    let drone_addr = format!("127.0.0.1:{drone_port}");
    let boat_addr = format!("127.0.0.1:{boat_port}");
    // A daemon with its JSON report on stdout and its log discarded.
    let daemon = |role: &str, extra: &[&str], peer: &str, listen: &str| {
        Daemon(
            rendezvous()
                .args([role, "--no-log", "--json", "--timeout", "60"])
                .args(extra)
                .args(["--peer", peer, "--listen", listen, "--key-file", &key])
                .stdout(Stdio::piped())
                .stderr(Stdio::null())
                .spawn()
                .unwrap(),
        )
    };
    let boat = daemon("usv", &["--simulated-hull"], &drone_addr, &boat_addr);
    let mavlink = format!("udpout:{ap_addr}");
    let drone = daemon(
        "uav",
        &["--allow-arm", "--mavlink", &mavlink],
        &boat_addr,
        &drone_addr,
    );
    // Mid-descent: the landing takes about 14 s after the daemon takes control (≈ 2 s).
    std::thread::sleep(Duration::from_secs(9));
    sigterm(&drone.0);
    let r = json_report(drone, Duration::from_secs(10));
    assert!(!r["landed"].as_bool().unwrap(), "{r}");
    let exit = &r["exit"];
    assert_eq!(exit["cause"], "shutdown", "{r}");
    assert_eq!(exit["mode_requested"], "LOITER", "{r}");
    assert_eq!(exit["outcome"], "confirmed", "{r}");
    let after = exit["after_s"].as_f64().unwrap();
    assert!(after < 1.0, "LOITER seen {after:.2} s after the exit began");
    assert!(
        r["active_since_s"].as_f64().is_some(),
        "it had taken control: {r}"
    );

    sigterm(&boat.0);
    let b = json_report(boat, Duration::from_secs(10));
    assert_eq!(b["exit_cause"], "shutdown", "{b}");
}
