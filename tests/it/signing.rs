//! MAVLink 2 signing on the autopilot link (src/signing.rs): the simulated autopilot refuses
//! unsigned, wrongly signed and replayed commands; a signed SITL flight shrugs off an
//! intruder that, on an unsigned link, drives the drone into the unsafe region; key files
//! with loose permissions or a bad format are refused by name; the boat's link to its
//! (simulated ArduRover) autopilot is signed both ways too. pymavlink's view of our
//! signatures is in tests/it/interop.rs (part 3).

use std::process::Command;
use std::time::Duration;

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader};
use rendezvous_core::config::{Algorithm, Config};
use rendezvous_core::mavlink::signing::{LinkSigning, Signer, SigningKey};
use rendezvous_core::mavlink::{self as mav, ThrustMapping};
use rendezvous_daemon::logs::tlog::unix_now_us;
use rendezvous_sitl::vehicle::autopilot::{self, Truth};
use rendezvous_sitl::{self as sitl, Clock, Scenario, SitlOptions};
use tokio::net::UdpSocket;

fn setpoint() -> MavMessage {
    let c = rendezvous_core::attitude::AttitudeCommand::level_climb(0.0, 0.0, 9.81);
    mav::attitude_target(
        &c,
        &ThrustMapping::new(mav::Autopilot::Ardupilot, 9.81),
        1,
        0,
    )
}

fn header(seq: u8) -> MavHeader {
    MavHeader {
        system_id: 1,
        component_id: mav::ONBOARD_COMPUTER_COMPONENT,
        sequence: seq,
    }
}

#[tokio::test]
async fn the_signing_autopilot_obeys_only_frames_signed_with_its_key_once() {
    let key = SigningKey::from_passphrase("autopilot test");
    let scenario = Scenario::thesis();
    let (mut setup, deck) = rendezvous_sitl::vehicle::autopilot::AutopilotSetup::for_scenario(
        &Config::default(),
        &scenario,
    );
    setup.signing = Some(LinkSigning {
        key: key.clone(),
        link_id: 1,
        require: true,
    });
    let socket = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let ap_addr = socket.local_addr().unwrap();
    let (_deck_tx, deck_rx) = tokio::sync::watch::channel(deck);
    let (truth_tx, _truth_rx) = tokio::sync::watch::channel(Truth {
        t_s: 0.0,
        drone: setup.start,
        mode: setup.start_mode,
        armed: setup.armed,
    });
    let shutdown = tokio_util::sync::CancellationToken::new();
    let ap = tokio::spawn(autopilot::run(
        socket,
        setup,
        deck_rx,
        truth_tx,
        shutdown.clone(),
    ));

    let client = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let send = |raw: MAVLinkV2MessageRaw| {
        let client = &client;
        async move {
            client.send_to(raw.raw_bytes(), ap_addr).await.unwrap();
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
    };
    let mut ours = Signer::new(key, 0, true);
    let mut theirs = Signer::new(SigningKey::from_passphrase("a guess"), 0, true);
    for i in 0..20 {
        let mut unsigned = MAVLinkV2MessageRaw::new();
        unsigned.serialize_message(header(i), &setpoint());
        send(unsigned).await;
        send(theirs.sign(unix_now_us(), header(i), &setpoint())).await;
    }
    let good = ours.sign(unix_now_us(), header(100), &setpoint());
    send(good).await;
    for _ in 0..5 {
        send(good).await; // replays
    }
    for i in 0..10 {
        send(ours.sign(unix_now_us(), header(101 + i), &setpoint())).await;
    }
    tokio::time::sleep(Duration::from_millis(100)).await;
    shutdown.cancel();
    let stats = ap.await.unwrap().unwrap();
    let s = stats.signing.expect("signing stats");
    assert_eq!(stats.setpoints, 11, "{s:?}");
    // At least ours: a neighbouring loopback test's unsigned strays to a reused port are
    // refused too (see the intruder test below); the signed counts are exact.
    assert!(s.rejected_unsigned >= 20, "{s:?}");
    assert_eq!(s.rejected_bad_signature, 20, "{s:?}");
    assert_eq!(s.rejected_replay, 5, "{s:?}");
    assert_eq!(s.accepted_signed, 11, "{s:?}");
}

fn fly(signed: bool) -> sitl::SitlSummary {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("sitl/faults/mavlink-spoofing-signed.toml");
    let mut scenario = Scenario::load(&path).unwrap();
    assert!(scenario.mavlink_signing && scenario.faults.spoofed_position_s.is_some());
    scenario.mavlink_signing = signed;
    let mut config = Config::default();
    config.mpc.algorithm = Algorithm::Centralised;
    sitl::fly(
        config,
        scenario,
        SitlOptions {
            clock: Clock::Sim,
            log_dir: None,
            peer_flood_hz: None,
            notify: None,
        },
    )
    .unwrap()
}

#[test]
fn signing_stops_an_intruder_that_an_unsigned_link_lets_in() {
    let signed = fly(true);
    let d = signed.drone.mavlink_signing.expect("drone signing stats");
    let a = signed.autopilot_signing.expect("autopilot signing stats");
    eprintln!(
        "signed: landed {} in {:?} s, violation {:.3} m, drone {d:?}, autopilot {a:?}",
        signed.landed, signed.landing_time_s, signed.max_safety_violation_m
    );
    assert!(signed.spoofed_frames > 100, "{}", signed.spoofed_frames);
    // At least the intruder's frames: tests running beside this one on loopback can reuse a
    // finished test's port, and their stray unsigned telemetry is refused here too (CI once
    // counted 411 refused for 400 spoofed, every signed count equal to a quiet machine's).
    assert!(
        d.rejected_unsigned >= signed.spoofed_frames,
        "{} refused of {} spoofed",
        d.rejected_unsigned,
        signed.spoofed_frames
    );
    assert_eq!(d.rejected_bad_signature + d.rejected_replay, 0);
    assert_eq!(d.accepted_unsigned, 0);
    assert_eq!(a.rejected(), 0, "the daemon sent something unsigned: {a:?}");
    assert_eq!(a.accepted_signed, d.signed_sent);
    assert!(signed.landed && signed.max_safety_violation_m <= 0.05);
    assert_eq!(signed.drone.implausible_telemetry, 0);

    // The same intruder on an unsigned link: its positions are believed.
    let unsigned = fly(false);
    eprintln!(
        "unsigned: landed {} in {:?} s, violation {:.3} m, implausible {}",
        unsigned.landed,
        unsigned.landing_time_s,
        unsigned.max_safety_violation_m,
        unsigned.drone.implausible_telemetry
    );
    assert!(unsigned.drone.mavlink_signing.is_none());
    assert!(
        unsigned.max_safety_violation_m > 0.5,
        "the intruder did no harm unsigned ({:.3} m): the test shows nothing",
        unsigned.max_safety_violation_m
    );
}

#[test]
fn the_boat_autopilot_link_is_signed_both_ways() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("sitl/boat-autopilot.toml");
    let mut scenario = Scenario::load(&path).unwrap();
    assert!(scenario.boat.autopilot);
    scenario.mavlink_signing = true;
    let s = sitl::fly(
        Config::default(),
        scenario,
        SitlOptions {
            clock: Clock::Sim,
            log_dir: None,
            peer_flood_hz: None,
            notify: None,
        },
    )
    .unwrap();
    let rover = s.boat_autopilot.expect("rover stats");
    let r = rover.signing.expect("rover signing stats");
    let b = s.boat.mavlink_signing.expect("boat daemon signing stats");
    eprintln!(
        "landed {} in {:?} s; rover {r:?}; boat daemon {b:?}",
        s.landed, s.landing_time_s
    );
    assert!(s.landed && s.max_safety_violation_m <= 0.05);
    // Both ends signed and took each other's frames (fewer than were sent: the last ones
    // were in flight when the other end stopped); nothing was refused, nothing unsigned passed.
    assert!(b.signed_sent > 100 && r.signed_sent > 100, "{b:?} {r:?}");
    assert!(
        r.accepted_signed > 100 && r.accepted_signed <= b.signed_sent,
        "{b:?} {r:?}"
    );
    assert!(
        b.accepted_signed > 100 && b.accepted_signed <= r.signed_sent,
        "{b:?} {r:?}"
    );
    assert_eq!(
        r.rejected() + b.rejected() + r.accepted_unsigned + b.accepted_unsigned,
        0
    );
    assert!(
        rover.targets > 100,
        "the rover obeyed {} velocity targets",
        rover.targets
    );
}

fn key_file(name: &str, contents: &[u8], mode: u32) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("rendezvous-signing-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, contents).unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
    }
    p
}

#[test]
fn the_daemon_refuses_key_files_it_cannot_trust_and_names_them() {
    let link = key_file("link.key", b"a link key of more than 16 bytes", 0o600);
    let hex = SigningKey::from_passphrase("x").to_hex();
    for (name, contents, mode, expect) in [
        ("loose.key", hex.as_bytes(), 0o644, "chmod 600"),
        (
            "short.key",
            &b"0123abcd"[..],
            0o600,
            "64 hexadecimal digits",
        ),
    ] {
        let path = key_file(name, contents, mode);
        let out = Command::new(env!("CARGO_BIN_EXE_rendezvous"))
            .args([
                "uav",
                "--mavlink",
                "udpout:127.0.0.1:9",
                "--peer",
                "127.0.0.1:9",
            ])
            .args(["--listen", "127.0.0.1:0", "--no-log", "--timeout", "1"])
            .arg("--key-file")
            .arg(&link)
            .arg("--mavlink-key")
            .arg(&path)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{name}: {stderr}");
        assert!(
            stderr.contains(name) && stderr.contains(expect),
            "{name}: {stderr}"
        );
        assert!(!stderr.contains(&hex), "the key was printed: {stderr}");
    }
}
