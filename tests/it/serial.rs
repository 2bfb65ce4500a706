//! The drone daemon's serial path on one machine: the built-in autopilot's serial endpoint
//! (`rendezvous_sitl::vehicle::serial`) on one pseudo-terminal, the daemon on another, a
//! relay pacing the line between their masters (`rendezvous_sitl::real::serial`), in real
//! time.
//!
//! What they hold is the link budget flown (`core::mavlink::budget`, docs/deploy.md): at
//! 115 200 baud the daemon asks for its full 50 Hz and lands; at 57 600 baud with signing it
//! lowers its telemetry to 38 Hz, says so in a STATUSTEXT, and lands; at 19 200 baud it
//! refuses to take control, naming the numbers. The line's measured bytes each way stay
//! under what it carries.

use std::io::{Read, Write};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rendezvous_core::config::{Algorithm, Config};
use rendezvous_sitl::real::serial::PtyPair;
use rendezvous_sitl::{self as sitl, Clock, Scenario, SitlOptions, SitlSummary};

/// Flies `sitl/serial/line-BAUD.toml` (with MAVLink signing when `signed`) in real time.
fn fly(baud: u32, signed: bool) -> SitlSummary {
    let path = format!(
        "{}/sitl/serial/line-{baud}.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let mut scenario = Scenario::load(Path::new(&path)).unwrap();
    scenario.mavlink_signing = signed;
    let mut config = Config::default();
    config.mpc.algorithm = Algorithm::Centralised;
    sitl::fly(
        config,
        scenario,
        SitlOptions {
            clock: Clock::Wall,
            log_dir: None,
            peer_flood_hz: None,
            notify: None,
        },
    )
    .unwrap_or_else(|e| panic!("the serial flight at {baud} baud did not run: {e}"))
}

/// The landing within the limits, the stream at the control rate, and the line's bytes as
/// measured under what it carries.
fn assert_landed_over_the_line(s: &SitlSummary, baud: u32) {
    let line = f64::from(baud) / 10.0;
    assert!(s.landed, "not landed at {baud} baud: {:?}", s.final_phase);
    let contact = s.contact_speed_mps.unwrap();
    assert!(contact >= -0.3, "contact {contact} m/s");
    assert!(s.touchdown_distance_m.unwrap() <= 1.0);
    assert!(s.max_safety_violation_m <= 0.05);
    // Real time on a shared machine: the rate holds, a gap may stretch a little past 100 ms.
    assert!(
        (s.setpoint_rate_hz - 20.0).abs() <= 1.0,
        "{}",
        s.setpoint_rate_hz
    );
    assert!(s.max_setpoint_gap_ms < 250.0, "{}", s.max_setpoint_gap_ms);
    let bytes = s.drone.mavlink_bytes.as_ref().expect("bytes measured");
    assert!(
        bytes.in_bytes_per_s < line && bytes.out_bytes_per_s < line,
        "{bytes:?} over a {line} B/s line"
    );
    let carried = s.serial_line.expect("the line's counts");
    assert_eq!(carried.baud, baud);
    assert_eq!(
        carried.autopilot_dropped_frames, 0,
        "the autopilot's UART dropped frames: the daemon asked for more than the line carries"
    );
    // What the daemon counted arrived through the line.
    assert!(carried.to_drone_bytes >= bytes.bytes_in);
}

/// The daemon's budget of the line, as `uav --json` reports it.
fn budget(s: &SitlSummary) -> rendezvous_core::mavlink::budget::LinkBudget {
    s.drone
        .link_budget
        .clone()
        .expect("a budget on a serial line")
}

#[test]
fn at_115200_baud_the_daemon_asks_its_full_rate_and_lands() {
    let s = fly(115_200, false);
    let b = budget(&s);
    assert_eq!(
        (b.baud, b.telemetry_rate_hz, b.lowered),
        (115_200, 50.0, false)
    );
    assert_eq!(b.usable_bytes_per_s, 9_216.0);
    assert_eq!(
        (b.need_in_bytes_per_s, b.need_out_bytes_per_s),
        (4_391.0, 1_311.0)
    );
    assert_landed_over_the_line(&s, 115_200);
    eprintln!(
        "115200: landed in {:?} s, {:?}, line {:?}",
        s.landing_time_s, s.drone.mavlink_bytes, s.serial_line
    );
}

#[test]
fn at_57600_baud_signed_the_daemon_lowers_its_telemetry_says_so_and_lands() {
    let s = fly(57_600, true);
    let b = budget(&s);
    assert_eq!(
        (b.baud, b.telemetry_rate_hz, b.lowered),
        (57_600, 38.0, true)
    );
    assert!(b.need_in_bytes_per_s <= b.usable_bytes_per_s);
    assert!(
        s.autopilot_statustext
            .iter()
            .any(|t| t.contains("link 57600: telemetry 38 Hz")),
        "{:?}",
        s.autopilot_statustext
    );
    assert_landed_over_the_line(&s, 57_600);
    eprintln!(
        "57600 signed: landed in {:?} s, {:?}, line {:?}",
        s.landing_time_s, s.drone.mavlink_bytes, s.serial_line
    );
}

#[test]
fn at_19200_baud_the_daemon_refuses_naming_the_numbers() {
    let s = fly(19_200, false);
    let why = s.drone.refused.clone().expect("refused");
    for figure in ["19200", "1536", "1991", "20 Hz"] {
        assert!(why.contains(figure), "{why}");
    }
    assert!(!s.landed);
    assert_eq!(s.drone.link_budget, None);
    assert!(
        s.autopilot_statustext
            .iter()
            .any(|t| t.starts_with("RDV refused: link budget")),
        "{:?}",
        s.autopilot_statustext
    );
    // It never took control: the autopilot was never asked for the external mode.
    assert_ne!(s.autopilot_final_mode.as_deref(), Some("GUIDED_NOGPS"));
}

/// `rendezvous autopilot --listen serial:PATH:BAUD`: it streams on the line unasked, answers
/// a heartbeat from the other end, and sends no more than the line carries.
#[test]
fn the_built_in_autopilot_listens_on_a_serial_device() {
    let dir = std::env::temp_dir().join(format!("rendezvous-serial-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let pair = PtyPair::open(&dir, "line").expect("a pseudo-terminal");
    let mut autopilot = Command::new(env!("CARGO_BIN_EXE_rendezvous"))
        .args(["autopilot", "--timeout", "6", "--listen"])
        .arg(format!("serial:{}:57600", pair.path.display()))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut port = pair.master().unwrap();
    let mut hb = Vec::new();
    mavlink::write_v2_msg(
        &mut hb,
        mavlink::MavHeader {
            system_id: 42,
            component_id: 191,
            sequence: 0,
        },
        &rendezvous_core::mavlink::onboard_heartbeat(),
    )
    .unwrap();
    // Read for 4 s (a thread: a pty read blocks), saying hello once a second.
    let mut reader = pair.master().unwrap();
    let got = std::thread::spawn(move || {
        let mut bytes = Vec::new();
        let mut buf = [0u8; 1024];
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(4) {
            match reader.read(&mut buf) {
                Ok(n) => bytes.extend_from_slice(&buf[..n]),
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(e) => panic!("reading the line: {e}"),
            }
        }
        (bytes, start.elapsed().as_secs_f64())
    });
    for _ in 0..4 {
        port.write_all(&hb).unwrap();
        std::thread::sleep(Duration::from_secs(1));
    }
    let (mut bytes, seconds) = got.join().unwrap();
    let status = autopilot.wait().unwrap();
    let mut stderr = String::new();
    autopilot
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut stderr)
        .unwrap();
    assert!(status.success(), "{stderr}");
    let frames = rendezvous_sitl::vehicle::tcp::take_frames(&mut bytes);
    let ids: Vec<u32> = frames
        .iter()
        .filter(|f| f[0] == 0xFD)
        .map(|f| u32::from_le_bytes([f[7], f[8], f[9], 0]))
        .collect();
    let heartbeats = ids.iter().filter(|id| **id == 0).count();
    assert!(heartbeats >= 3, "{heartbeats} heartbeats in {seconds:.1} s");
    assert!(ids.len() > 20, "only {} frames", ids.len());
    let rate = frames.iter().map(Vec::len).sum::<usize>() as f64 / seconds;
    assert!(rate <= 5_760.0 * 1.05, "{rate} B/s over a 57 600 baud line");
    assert!(
        stderr.contains("serial endpoint on") && stderr.contains("57600 baud"),
        "{stderr}"
    );
    drop(pair);
    let _ = std::fs::remove_dir_all(&dir);
}
