//! The boat link's budget (issue 29): on the thesis landing every algorithm's link carries
//! at most 4 kB/s each way with no datagram over 1 200 bytes, and over the SITL's model of a
//! 64 kbit/s half-duplex radio losing 5 % of its frames every algorithm lands within the
//! limits. Built-in SITL on the simulated clock; the relay (`sitl::link`) counts what crosses.

use rendezvous_core::config::Algorithm;
use rendezvous_core::link::wire::MAX_SENT_DATAGRAM;
use rendezvous_sitl::{Clock, SitlSummary};

use crate::sitl::{assert_good, scenario};

/// The scenario `sitl/NAME` flown by `algorithm` on the simulated clock.
fn fly(algorithm: Algorithm, name: &str) -> SitlSummary {
    crate::sitl::fly(algorithm, scenario(name), Clock::Sim)
}

#[test]
fn every_algorithm_fits_4_kb_per_s_each_way_and_1200_byte_datagrams() {
    for a in Algorithm::ALL {
        let s = fly(a, "thesis.toml");
        assert_good(&s, &format!("{a}"));
        for (way, t) in [
            ("drone to boat", &s.link_traffic.drone_to_boat),
            ("boat to drone", &s.link_traffic.boat_to_drone),
        ] {
            eprintln!("{a} {way}: {t:?}");
            assert!(t.bytes_per_s <= 4000.0, "{a} {way}: {} B/s", t.bytes_per_s);
            assert!(
                t.largest_bytes as usize <= MAX_SENT_DATAGRAM,
                "{a} {way}: a datagram of {} bytes",
                t.largest_bytes
            );
        }
        // The daemons agree with the relay, and no track failed to decode (assert_good
        // holds the other rejections at 0).
        assert_eq!(s.drone.link.bytes_sent, s.link_traffic.drone_to_boat.bytes);
        assert_eq!(
            s.drone.link.rejected_reference + s.boat.link.rejected_reference,
            0,
            "{a}: {:?} {:?}",
            s.drone.link,
            s.boat.link
        );
    }
}

#[test]
fn every_algorithm_lands_over_a_64_kbit_half_duplex_radio_losing_5_percent() {
    for a in Algorithm::ALL {
        let s = fly(a, "radio/sik-64k.toml");
        let t = &s.link_traffic;
        eprintln!(
            "{a}: landed in {:?} s, queue delay p50/p99/max {:?} / {:?} ms, lost {} / {}, \
             queue drops {} / {}",
            s.landing_time_s,
            t.drone_to_boat.queue_delay_ms,
            t.boat_to_drone.queue_delay_ms,
            t.drone_to_boat.lost,
            t.boat_to_drone.lost,
            t.drone_to_boat.queue_drops,
            t.boat_to_drone.queue_drops
        );
        assert_good(&s, &format!("{a} over the radio"));
        assert_eq!(t.radio_kbps, Some(64.0));
        // The radio did lose frames, and it queued: the model was in the way.
        assert!(t.drone_to_boat.lost + t.boat_to_drone.lost > 0);
        assert!(t.drone_to_boat.air_time_ms.p50 > 10.0, "{t:?}");
    }
}
