//! The daemons as systemd services, without systemd: a test listens on the socket that
//! `$NOTIFY_SOCKET` names and checks what arrives — `READY=1` once the daemon runs,
//! `WATCHDOG=1` at least every half of `$WATCHDOG_USEC` from its control loop, nothing while
//! that loop is stalled, `STOPPING=1` on SIGTERM.

#![cfg(unix)]

use std::os::unix::net::UnixDatagram;
use std::path::PathBuf;
use std::process::Stdio;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rendezvous_core::config::{Algorithm, Config};
use rendezvous_daemon::notify::Notifier;
use rendezvous_sitl::{self as sitl, Clock, Scenario, SitlOptions};

use crate::daemons::{
    Daemon, free_port, json_report, key_file, rendezvous, sigterm, simulated_autopilot,
};

/// A notification socket in a fresh folder, and what arrives on it with its arrival time.
struct Listener {
    path: PathBuf,
    got: Arc<Mutex<Vec<(Instant, String)>>>,
}

impl Listener {
    fn new(name: &str) -> Self {
        let dir =
            std::env::temp_dir().join(format!("rendezvous-notify-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("notify.sock");
        let _ = std::fs::remove_file(&path);
        let socket = UnixDatagram::bind(&path).unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(100)))
            .unwrap();
        let got = Arc::new(Mutex::new(Vec::new()));
        let sink = got.clone();
        std::thread::spawn(move || {
            let mut buf = [0u8; 512];
            // Ends when the test's process does (the listener outlives nothing it needs).
            loop {
                if let Ok(n) = socket.recv(&mut buf) {
                    let text = String::from_utf8_lossy(&buf[..n]).into_owned();
                    sink.lock().unwrap().push((Instant::now(), text));
                }
            }
        });
        Self { path, got }
    }

    fn messages(&self) -> Vec<(Instant, String)> {
        self.got.lock().unwrap().clone()
    }
}

/// The gaps between consecutive watchdog pings [s], from the first.
fn ping_gaps(messages: &[(Instant, String)]) -> Vec<f64> {
    let pings: Vec<Instant> = messages
        .iter()
        .filter(|(_, m)| m == "WATCHDOG=1\n")
        .map(|(t, _)| *t)
        .collect();
    pings
        .windows(2)
        .map(|w| (w[1] - w[0]).as_secs_f64())
        .collect()
}

/// A folder under the temporary directory, fresh.
fn fresh_dir(name: &str) -> PathBuf {
    let dir =
        std::env::temp_dir().join(format!("rendezvous-service-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Bytes in the files under `dir`.
fn bytes_under(dir: &std::path::Path) -> u64 {
    std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| {
            let p = e.path();
            if p.is_dir() {
                bytes_under(&p)
            } else {
                p.metadata().unwrap().len()
            }
        })
        .sum()
}

/// `rendezvous uav --config FILE` as systemd starts it: every option from the file's
/// `[daemon]` table (one overridden by a flag), `$NOTIFY_SOCKET` and `$WATCHDOG_USEC` set.
#[test]
fn uav_from_its_config_file_tells_systemd_it_is_ready_pings_the_watchdog_and_says_it_stops() {
    let listener = Listener::new("uav");
    let key = key_file("service");
    let (_autopilot, ap_addr) = simulated_autopilot(&[]);
    let dir = fresh_dir("uav");
    // Older flights than the limit allows: 3 × 0.5 MiB under a 1 MiB limit.
    let logs = dir.join("logs");
    for stamp in ["20261201-100000", "20261201-110000", "20261202-090000"] {
        let flight = logs.join(format!("{stamp}-drone"));
        std::fs::create_dir_all(&flight).unwrap();
        std::fs::write(flight.join("drone.tlog"), vec![0u8; 512 * 1024]).unwrap();
    }
    let config = dir.join("uav.toml");
    std::fs::write(
        &config,
        format!(
            "[daemon]\nmavlink = \"udpout:{ap_addr}\"\npeer = \"127.0.0.1:{}\"\n\
             listen = \"127.0.0.1:{}\"\nkey_file = \"{key}\"\nlog_dir = \"{}\"\n\
             log_limit_mib = 1.0\n# overridden by --timeout: the daemon would stop at once\n\
             timeout_s = 0.5\n\n[mpc]\nalgorithm = \"centralised\"\n",
            free_port(),
            free_port(),
            logs.display()
        ),
    )
    .unwrap();
    let drone = Daemon(
        rendezvous()
            .args(["uav", "--json", "--timeout", "60", "--config"])
            .arg(&config)
            .env("NOTIFY_SOCKET", &listener.path)
            .env("WATCHDOG_USEC", "400000")
            .env_remove("WATCHDOG_PID")
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    std::thread::sleep(Duration::from_secs(3));
    sigterm(&drone.0);
    let report = json_report(drone, Duration::from_secs(10));
    assert_eq!(report["exit"]["cause"], "shutdown", "{report}");
    std::thread::sleep(Duration::from_millis(200));

    let messages = listener.messages();
    let texts: Vec<&str> = messages.iter().map(|(_, m)| m.as_str()).collect();
    assert!(
        texts.first().is_some_and(|m| m.starts_with("READY=1\n")),
        "{texts:?}"
    );
    assert!(texts.contains(&"STOPPING=1\n"), "{texts:?}");
    let gaps = ping_gaps(&messages);
    // About 3 s of pings every quarter of the 400 ms interval: the half is the bound.
    assert!(gaps.len() >= 10, "{} pings: {texts:?}", gaps.len() + 1);
    let worst = gaps.iter().cloned().fold(0.0, f64::max);
    assert!(
        worst <= 0.2,
        "a gap of {worst:.3} s between pings: {gaps:?}"
    );

    // The logs: the two oldest flights went, the newest old one and this flight stayed, and
    // together they are within the limit.
    let mut left: Vec<String> = std::fs::read_dir(&logs)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    left.sort();
    assert_eq!(left.len(), 2, "{left:?}");
    assert_eq!(left[0], "20261202-090000-drone", "{left:?}");
    assert!(
        left[1].ends_with("-drone") && left[1].as_str() > "20261224",
        "{left:?}"
    );
    assert!(
        bytes_under(&logs) <= 1024 * 1024,
        "{} bytes",
        bytes_under(&logs)
    );
}

#[test]
fn a_watchdog_for_another_process_is_not_ours() {
    let listener = Listener::new("pid");
    let key = key_file("service-pid");
    let (_autopilot, ap_addr) = simulated_autopilot(&[]);
    let mavlink = format!("udpout:{ap_addr}");
    let (listen, peer) = (
        format!("127.0.0.1:{}", free_port()),
        format!("127.0.0.1:{}", free_port()),
    );
    let drone = Daemon(
        rendezvous()
            .args([
                "uav",
                "--no-log",
                "--json",
                "--timeout",
                "60",
                "--mavlink",
                &mavlink,
            ])
            .args(["--peer", &peer, "--listen", &listen, "--key-file", &key])
            .env("NOTIFY_SOCKET", &listener.path)
            .env("WATCHDOG_USEC", "400000")
            .env("WATCHDOG_PID", "1")
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    std::thread::sleep(Duration::from_millis(1500));
    sigterm(&drone.0);
    json_report(drone, Duration::from_secs(10));
    let texts: Vec<String> = listener.messages().into_iter().map(|(_, m)| m).collect();
    assert!(
        texts.first().is_some_and(|m| m.starts_with("READY=1\n")),
        "{texts:?}"
    );
    assert!(!texts.iter().any(|m| m == "WATCHDOG=1\n"), "{texts:?}");
}

#[test]
fn a_stalled_control_loop_stops_the_watchdog_pings() {
    let listener = Listener::new("stall");
    let mut scenario = Scenario::thesis();
    // The first solve after 5 s blocks the drone daemon's loop until 6.5 s.
    scenario.faults.solver_hang_s = Some([5.0, 6.5]);
    let mut config = Config::default();
    config.mpc.algorithm = Algorithm::Centralised;
    let notify = Notifier::new(
        listener.path.to_str().unwrap(),
        Some(Duration::from_millis(400)),
    )
    .unwrap();
    let summary = sitl::fly(
        config,
        scenario,
        SitlOptions {
            clock: Clock::Wall,
            log_dir: None,
            peer_flood_hz: None,
            notify: Some(notify),
        },
    )
    .unwrap();
    let messages = listener.messages();
    let gaps = ping_gaps(&messages);
    // Pings come every 0.1 s (a quarter of the 400 ms watchdog, on the 50 ms ticks). A gap
    // counts as the stall from 0.5 s (the hang itself is 1.2–2.0 s): a tick late by one step
    // under a loaded machine makes a 0.2 s gap, which a 0.2 s threshold could count as a
    // second stall (this test failed once under the full suite's load, cause not recorded).
    const STALL_S: f64 = 0.5;
    let stalled: Vec<f64> = gaps.iter().cloned().filter(|g| *g > STALL_S).collect();
    eprintln!(
        "landed {} in {:?} s; {} pings, gaps over {STALL_S} s: {stalled:?}",
        summary.landed,
        summary.landing_time_s,
        gaps.len() + 1
    );
    assert!(
        messages
            .first()
            .is_some_and(|(_, m)| m.starts_with("READY=1\n"))
    );
    // One silence, as long as the hang (1.5 s less the time to the first solve in it), and
    // pings on both sides of it.
    assert_eq!(stalled.len(), 1, "{gaps:?}");
    assert!(stalled[0] > 1.2 && stalled[0] < 2.0, "{stalled:?}");
    let at = gaps.iter().position(|g| *g > STALL_S).unwrap();
    assert!(
        at > 20 && gaps.len() - at > 20,
        "pings before {at}, after {}",
        gaps.len() - at
    );
    // The loop that comes back still lands the drone: the autopilot held the last target.
    assert!(summary.landed, "{summary:?}");
}

/// A landing flown by the binaries on loopback (the built-in autopilot, the boat daemon on
/// its simulated hull), with drone daemons started into it by [`Landing::drone`] with one
/// state directory.
struct Landing {
    key: String,
    state: PathBuf,
    mavlink: String,
    drone_addr: String,
    boat_addr: String,
    _autopilot: Daemon,
    boat: Option<Daemon>,
}

impl Landing {
    fn start(name: &str) -> Self {
        use crate::daemons::daemon;
        let key = key_file(name);
        let state = fresh_dir(name);
        let (autopilot, ap_addr) = simulated_autopilot(&[]);
        let (drone_addr, boat_addr) = (
            format!("127.0.0.1:{}", free_port()),
            format!("127.0.0.1:{}", free_port()),
        );
        let boat = daemon("usv", &["--simulated-hull"], &drone_addr, &boat_addr, &key);
        Self {
            key,
            state,
            mavlink: format!("udpout:{ap_addr}"),
            drone_addr,
            boat_addr,
            _autopilot: autopilot,
            boat: Some(boat),
        }
    }

    /// A drone daemon with the same command line every time, as systemd restarts it.
    fn drone(&self) -> Daemon {
        let state = self.state.to_str().unwrap();
        let args = [
            "--allow-arm",
            "--mavlink",
            &self.mavlink,
            "--state-dir",
            state,
        ];
        crate::daemons::daemon("uav", &args, &self.boat_addr, &self.drone_addr, &self.key)
    }

    /// SIGKILL to `d`, waited for.
    fn kill(mut d: Daemon) {
        d.0.kill().unwrap();
        d.0.wait().unwrap();
    }

    fn record(&self) -> PathBuf {
        self.state.join("uav-landing.json")
    }

    fn starts(&self) -> u64 {
        let text = std::fs::read_to_string(self.record()).unwrap();
        serde_json::from_str::<serde_json::Value>(&text).unwrap()["starts"]
            .as_u64()
            .unwrap()
    }
}

impl Drop for Landing {
    fn drop(&mut self) {
        if let Some(boat) = self.boat.take() {
            sigterm(&boat.0);
            json_report(boat, Duration::from_secs(10));
        }
    }
}

/// Killed (SIGKILL) mid-descent and started again with the same command line, the drone
/// daemon resumes; killed again in the same landing, the third daemon finds the record in
/// its state directory, does not resume, and hands over to BRAKE with exit cause
/// `crash_loop`. A clean end removes the record.
#[test]
fn a_third_start_into_one_landing_hands_over_instead_of_resuming() {
    let landing = Landing::start("crash-loop");
    // The first daemon takes control (≈ 2 s) and descends; killed at 6 s.
    let first = landing.drone();
    std::thread::sleep(Duration::from_secs(6));
    Landing::kill(first);
    assert_eq!(landing.starts(), 1);
    // The second resumes: it takes control again within a few seconds; killed at 4 s.
    let second = landing.drone();
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(landing.starts(), 2);
    std::thread::sleep(Duration::from_millis(3700));
    Landing::kill(second);
    // The third hands over.
    let r = json_report(landing.drone(), Duration::from_secs(15));
    let exit = &r["exit"];
    assert_eq!(exit["cause"], "crash_loop", "{r}");
    assert_eq!(exit["mode_requested"], "BRAKE", "{r}");
    assert_eq!(exit["outcome"], "confirmed", "{r}");
    assert!(r["active_since_s"].is_null(), "it took control: {r}");
    assert!(!landing.record().exists(), "a clean end leaves no record");
}

/// Killed once mid-descent, the drone daemon started again (as systemd's restart would, with
/// the same command line) resumes and lands: the restart that works.
#[test]
fn a_daemon_killed_mid_descent_and_started_again_resumes_and_lands() {
    let landing = Landing::start("restart");
    let first = landing.drone();
    std::thread::sleep(Duration::from_secs(6));
    Landing::kill(first);
    std::thread::sleep(Duration::from_millis(500));
    let r = json_report(landing.drone(), Duration::from_secs(40));
    assert_eq!(r["landed"], true, "{r}");
    assert_eq!(r["exit"]["cause"], "landed", "{r}");
    // It held level and read the parameters before it took control again.
    let active = r["active_since_s"].as_f64().expect("took control");
    assert!(active > 0.0, "{r}");
    assert!(r["autopilot_params"]["GUID_TIMEOUT"].is_number(), "{r}");
    assert!(!landing.record().exists());
    eprintln!(
        "restarted daemon active {active:.2} s after its start, landed at {}",
        r["landed_distance_m"]
    );
}
