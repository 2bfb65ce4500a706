//! A real-time SITL landing while another thread floods the drone daemon's peer port with
//! junk (random bytes, boat datagrams sealed with a wrong key, 1400-byte frames). The
//! daemon must land as without it, refuse every junk datagram it reads and lose none of
//! the boat's. How much the flood delays the setpoint stream is measured, not asserted
//! here: `rendezvous bench flood` (docs/reliability.md).
//!
//! A test binary of its own, so that it runs alone (real time, and the flood takes a core).

use rendezvous_core::config::{Algorithm, Config};
use rendezvous_sitl::{self as sitl, Clock, Scenario, SitlOptions};

#[test]
fn a_junk_flood_on_the_peer_port_does_not_stop_the_landing() {
    let mut config = Config::default();
    config.mpc.algorithm = Algorithm::Centralised;
    let s = sitl::fly(
        config,
        Scenario::thesis(),
        SitlOptions {
            clock: Clock::Wall,
            log_dir: None,
            peer_flood_hz: Some(20_000.0),
            notify: None,
        },
    )
    .unwrap();
    let link = &s.drone.link;
    eprintln!(
        "flooded: landed={} in {:?} s, violation {:.3} m, {} junk sent, link {link:?}, latency {:?}",
        s.landed,
        s.landing_time_s,
        s.max_safety_violation_m,
        s.flood_datagrams_sent,
        s.drone.setpoint_latency_ms
    );
    assert!(s.landed, "did not land (phase {:?})", s.final_phase);
    assert!(s.max_safety_violation_m <= 0.05);
    assert!(
        s.flood_datagrams_sent > 100_000,
        "{}",
        s.flood_datagrams_sent
    );
    // Junk is refused as junk (read ones; the kernel may drop some unread), never decoded.
    assert!(link.rejected() <= s.flood_datagrams_sent);
    assert!(
        link.rejected() * 2 > s.flood_datagrams_sent,
        "only {} of {} junk datagrams were read and refused",
        link.rejected(),
        s.flood_datagrams_sent
    );
    assert!(
        link.rejected_mac > 0 && link.rejected_malformed > 0,
        "{link:?}"
    );
    // The boat's datagrams still get through: its plans and pings at 20 Hz.
    assert!(link.received > 200, "{link:?}");
}
