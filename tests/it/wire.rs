//! The drone–boat link: every spoofed, tampered, replayed, truncated, oversized or
//! wrong-version datagram is rejected and counted, and the handshake refuses a peer with
//! another configuration. Pure: sessions are driven with byte slices and given times.

use rendezvous_core::config::{Algorithm, Config};
use rendezvous_core::control::PeerMessage;
use rendezvous_core::link::session::{Incoming, PeerSession};
use rendezvous_core::link::track::{Frames, Reference, Track, TrackError, TrackId};
use rendezvous_core::link::wire::{self, Body, Key, MAX_DATAGRAM, Role, WireError};
use rendezvous_core::plan::{PlanarState, TimedPlan};

use rand::SeedableRng;
use rand::rngs::StdRng;

fn rng(seed: u64) -> StdRng {
    StdRng::seed_from_u64(seed)
}

fn key() -> Key {
    Key::new(b"a pre-shared key of 32 bytes....").unwrap()
}

/// Two sessions that have completed the handshake and one clock exchange.
fn pair(config: &Config) -> (PeerSession, PeerSession) {
    let mut drone = PeerSession::new(key(), Role::Drone, config, rng(1));
    let mut boat = PeerSession::new(key(), Role::Boat, config, rng(2));
    for round in 0..3 {
        let t = 10_000 * round;
        drone.handle_timer(t);
        boat.handle_timer(t);
        let to_boat: Vec<_> = drone.drain().collect();
        for d in &to_boat {
            let _ = boat.handle_datagram(t + 100, d);
        }
        let to_drone: Vec<_> = boat.drain().collect();
        for d in &to_drone {
            let _ = drone.handle_datagram(t + 200, d);
        }
        let back: Vec<_> = drone.drain().collect();
        for d in &back {
            let _ = boat.handle_datagram(t + 300, d);
        }
    }
    assert!(
        drone.ready() && boat.ready(),
        "handshake and clock offset in place"
    );
    (drone, boat)
}

fn one_plan(drone: &mut PeerSession) -> Vec<u8> {
    drone.send(&PeerMessage::Plan(TimedPlan::new(
        1.0,
        vec![PlanarState::new(1.0, 2.0, 0.5, -0.5); 5],
    )));
    let mut out: Vec<_> = drone.drain().collect();
    assert_eq!(out.len(), 1);
    out.remove(0)
}

#[test]
fn a_valid_plan_arrives_in_local_time() {
    let (mut drone, mut boat) = pair(&Config::default());
    let d = one_plan(&mut drone);
    match boat.handle_datagram(2_000_000, &d) {
        Ok(Incoming::Control(PeerMessage::Plan(p))) => {
            assert_eq!(p.states.len(), 5);
            assert!((p.states[0].px - 1.0).abs() < 1e-6);
            // Both clocks started together here, so the offset is small.
            assert!((p.t0_s - 1.0).abs() < 0.01, "t0 {}", p.t0_s);
        }
        other => panic!("expected a plan, got {other:?}"),
    }
}

#[test]
fn tampered_or_wrong_key_datagrams_are_rejected() {
    let (mut drone, mut boat) = pair(&Config::default());
    let d = one_plan(&mut drone);
    for i in [0usize, 3, 5, 13, 20, d.len() - 1] {
        let mut bad = d.clone();
        bad[i] ^= 0x40;
        assert!(
            boat.handle_datagram(0, &bad).is_err(),
            "flipped byte {i} accepted"
        );
    }
    let other = Key::new(b"another key, also 32 bytes long.").unwrap();
    let spoofed = wire::encode(
        &other,
        Role::Drone,
        boat.session_id().unwrap(),
        u64::MAX / 2,
        &Body::Finished { landed: true },
    )
    .unwrap();
    assert_eq!(boat.handle_datagram(0, &spoofed), Err(WireError::BadMac));
    assert!(boat.stats.rejected_mac >= 1);
    // The genuine one still goes through afterwards (at its own time: a plan 1 s in the
    // future is refused, `peer_times_far_in_the_future_or_past_are_refused`).
    assert!(matches!(
        boat.handle_datagram(1_000_000, &d),
        Ok(Incoming::Control(_))
    ));
}

#[test]
fn replays_are_rejected() {
    let (mut drone, mut boat) = pair(&Config::default());
    let d = one_plan(&mut drone);
    assert!(boat.handle_datagram(1_000_000, &d).is_ok());
    assert!(matches!(
        boat.handle_datagram(1_000_000, &d),
        Err(WireError::Replay(_))
    ));
    assert_eq!(boat.stats.rejected_replay, 1);
}

#[test]
fn own_role_datagrams_are_rejected() {
    // A boat's datagram reflected back at the boat.
    let (_drone, mut boat) = pair(&Config::default());
    boat.push_body(&Body::Finished { landed: true });
    let mirrored = boat.drain().next().unwrap();
    assert!(matches!(
        boat.handle_datagram(0, &mirrored),
        Err(WireError::Role(2))
    ));
}

#[test]
fn truncated_oversized_garbage_and_wrong_version_are_rejected() {
    let (mut drone, mut boat) = pair(&Config::default());
    let d = one_plan(&mut drone);
    for n in [0, 1, 13, 14, 29, d.len() - 1] {
        assert!(
            boat.handle_datagram(0, &d[..n]).is_err(),
            "truncated to {n} accepted"
        );
    }
    assert!(matches!(
        boat.handle_datagram(0, &vec![0u8; MAX_DATAGRAM + 1]),
        Err(WireError::Oversized(_))
    ));
    assert!(matches!(
        boat.handle_datagram(0, b"RZ\x07\x01garbage-garbage-garbage-garbage-garbage"),
        Err(WireError::Version(7))
    ));
    // A datagram from a build that speaks an older version (no plan revisions).
    let mut v1 = d.clone();
    v1[2] = 1;
    assert!(matches!(
        boat.handle_datagram(0, &v1),
        Err(WireError::Version(1))
    ));
    assert!(boat.stats.rejected() >= 8);
}

#[test]
fn a_non_finite_plan_is_not_sent_and_a_malformed_track_is_refused() {
    let (mut drone, mut boat) = pair(&Config::default());
    drone.send(&PeerMessage::Plan(TimedPlan::new(
        1.0,
        vec![PlanarState::new(f64::NAN, 0.0, 0.0, 0.0)],
    )));
    assert_eq!(
        drone.drain().count(),
        0,
        "nothing to quantise, nothing sent"
    );
    let rows = [
        [0.001, 0.0, 0.0, 0.0],
        [0.002, 0.0, 0.0, 0.0],
        [0.004, 0.0, 0.0, 0.0],
    ];
    let frames = Frames::quantise(rows.iter().map(|r| r.as_slice()), &[1000; 4]).unwrap();
    let mut body = Body::Plan {
        t0_us: 0,
        sent_us: 0,
        committed_until_us: 0,
        revision: 1,
        answers: 0,
        have: None,
        states: Track::encode(&frames, 3, 1, None).unwrap().0,
    };
    drone.push_body(&body);
    let d = drone.drain().next().unwrap();
    match boat.handle_datagram(0, &d) {
        Ok(Incoming::Control(PeerMessage::Plan(p))) => {
            let px: Vec<f64> = p.states.iter().map(|s| s.px).collect();
            assert_eq!(px, [0.001, 0.002, 0.004]);
        }
        other => panic!("expected a plan, got {other:?}"),
    }
    // One knot more than the code holds: refused by name, counted as malformed.
    if let Body::Plan { states, .. } = &mut body {
        states.len = 4;
        states.dense = 4;
    }
    drone.push_body(&body);
    let d = drone.drain().next().unwrap();
    assert_eq!(
        boat.handle_datagram(0, &d),
        Err(WireError::Track(TrackError::Truncated))
    );
    // Coded against a plan the boat never had: refused and counted apart.
    if let Body::Plan { states, .. } = &mut body {
        states.code = vec![0b0100_0000]; // a run of two zero knots
        states.len = 2;
        states.dense = 2;
        states.reference = Some(Reference {
            id: TrackId {
                revision: 9,
                t0_us: 7,
            },
            shift: 1,
        });
    }
    drone.push_body(&body);
    let d = drone.drain().next().unwrap();
    assert!(matches!(
        boat.handle_datagram(0, &d),
        Err(WireError::Reference(TrackId { revision: 9, .. }))
    ));
    assert_eq!(boat.stats.rejected_reference, 1);
    assert_eq!(boat.stats.rejected_malformed, 1);
}

/// A plan whose track has other than its four channels (here two, an input plan's), or
/// input plans of four, is refused by name: the receiver reads each frame's channels by
/// position.
#[test]
fn a_track_of_the_wrong_channel_count_is_refused() {
    let (mut drone, mut boat) = pair(&Config::default());
    let rows = [[0.5, 0.25], [0.75, 0.5]];
    let two = Frames::quantise(rows.iter().map(|r| r.as_slice()), &[1000; 2]).unwrap();
    let track = Track::encode(&two, 2, 1, None).unwrap().0;
    drone.push_body(&Body::Plan {
        t0_us: 0,
        sent_us: 0,
        committed_until_us: 0,
        revision: 1,
        answers: 0,
        have: None,
        states: track,
    });
    let d = drone.drain().next().unwrap();
    assert_eq!(
        boat.handle_datagram(0, &d),
        Err(WireError::Track(TrackError::Channels(2)))
    );
    let rows = [[0.5, 0.25, 0.0, 0.0]];
    let four = Frames::quantise(rows.iter().map(|r| r.as_slice()), &[1000; 4]).unwrap();
    drone.push_body(&Body::BoatInputs {
        t0_us: 0,
        inputs: Track::encode(&four, 1, 1, None).unwrap().0,
    });
    let d = drone.drain().next().unwrap();
    assert_eq!(
        boat.handle_datagram(0, &d),
        Err(WireError::Track(TrackError::Channels(4)))
    );
    assert_eq!(boat.stats.rejected_malformed, 2);
}

#[test]
fn a_peer_with_another_configuration_is_refused() {
    let a = Config::default();
    let mut b = Config::default();
    b.mpc.algorithm = Algorithm::Distributed;
    let mut drone = PeerSession::new(key(), Role::Drone, &a, rng(1));
    let mut boat = PeerSession::new(key(), Role::Boat, &b, rng(2));
    for t in 0..3 {
        drone.handle_timer(t);
        for d in drone.drain().collect::<Vec<_>>() {
            let _ = boat.handle_datagram(t, &d);
        }
        for d in boat.drain().collect::<Vec<_>>() {
            let _ = drone.handle_datagram(t, &d);
        }
    }
    assert!(!drone.agreed() && !boat.agreed());
    assert!(drone.stats.rejected_handshake > 0);
    // Control data before agreement is dropped.
    drone.send(&PeerMessage::UsvInputs {
        t0_s: 0.0,
        inputs: vec![[0.0, 0.0]],
    });
    assert_eq!(drone.drain().count(), 0);
}

#[test]
fn a_different_model_parameter_changes_the_hash() {
    let a = Config::default();
    let mut b = Config::default();
    b.safety.hs_m = 4.0;
    assert_ne!(
        rendezvous_core::link::model_hash(&a),
        rendezvous_core::link::model_hash(&b)
    );
}

#[test]
fn short_keys_are_refused() {
    assert_eq!(Key::new(b"short").unwrap_err(), WireError::ShortKey(5));
}

#[test]
fn the_shared_origin_arrives_and_an_implausible_one_is_rejected() {
    use rendezvous_core::mavlink::GeoOrigin;
    let (mut drone, mut boat) = pair(&Config::default());
    let o = GeoOrigin {
        lat_e7: 593_497_000,
        lon_e7: 180_788_000,
        alt_mm: 1_500,
    };
    drone.send_origin(o);
    let d: Vec<_> = drone.drain().collect();
    assert_eq!(
        boat.handle_datagram(3_000_000, &d[0]).unwrap(),
        Incoming::Origin(o)
    );
    // Latitude 95°: refused and counted, the session goes on.
    drone.send_origin(GeoOrigin {
        lat_e7: 950_000_000,
        ..o
    });
    let d: Vec<_> = drone.drain().collect();
    let before = boat.stats.rejected_malformed;
    assert!(boat.handle_datagram(3_100_000, &d[0]).is_err());
    assert_eq!(boat.stats.rejected_malformed, before + 1);
    drone.send_origin(o);
    let d: Vec<_> = drone.drain().collect();
    assert!(boat.handle_datagram(3_200_000, &d[0]).is_ok());
}

#[test]
fn a_deck_estimate_crosses_the_link_and_a_bad_one_is_rejected() {
    let (mut drone, mut boat) = pair(&Config::default());
    let deck = rendezvous_core::heave::DeckMotion {
        t_s: 1.0,
        mean_m: 0.05,
        z_m: 0.2,
        vz_mps: 0.1,
        omega_rps: 0.78,
        sigma_m: 0.01,
    };
    boat.send(&PeerMessage::Deck(deck));
    let d: Vec<_> = boat.drain().collect();
    assert_eq!(d.len(), 1);
    match drone.handle_datagram(2_000_000, &d[0]) {
        Ok(Incoming::Control(PeerMessage::Deck(got))) => {
            assert!((got.z_m - 0.2).abs() < 1e-6 && (got.omega_rps - 0.78).abs() < 1e-6);
            // In the drone's time: the boat's clock runs 4 ms ahead in `pair`.
            assert!((got.t_s - deck.t_s).abs() < 0.01, "{got:?}");
        }
        other => panic!("expected a deck estimate, got {other:?}"),
    }
    let bad = |z_m: f32, omega_rps: f32| Body::Deck {
        t_us: 5,
        mean_m: 0.0,
        z_m,
        vz_mps: 0.1,
        omega_rps,
        sigma_m: 0.01,
    };
    boat.push_body(&bad(f32::NAN, 0.78));
    let nan = boat.drain().next().unwrap();
    assert_eq!(
        drone.handle_datagram(0, &nan),
        Err(WireError::NonFinite("deck"))
    );
    boat.push_body(&bad(0.2, -0.78));
    let negative = boat.drain().next().unwrap();
    assert!(matches!(
        drone.handle_datagram(0, &negative),
        Err(WireError::Body(m)) if m.contains("negative")
    ));
}

/// Version 6: a vessel's estimate crosses the link in the drone's time, and one with a
/// non-finite value, a negative spread or a turn beyond the tracker's limit is refused.
#[test]
fn a_vessel_estimate_crosses_the_link_and_a_bad_one_is_rejected() {
    let (mut drone, mut boat) = pair(&Config::default());
    let vessel = rendezvous_core::vessel::VesselEstimate {
        t_s: 1.0,
        state: PlanarState::new(30.0, 15.0, 3.0, -0.5),
        turn_rps: 0.035,
        sigma_m: 0.02,
        sigma_rate_mps: 0.07,
    };
    boat.send(&PeerMessage::Vessel(vessel));
    let d: Vec<_> = boat.drain().collect();
    assert_eq!(d.len(), 1);
    match drone.handle_datagram(2_000_000, &d[0]) {
        Ok(Incoming::Control(PeerMessage::Vessel(got))) => {
            assert!(got.state.distance(&vessel.state) < 1e-5, "{got:?}");
            assert!(
                (got.turn_rps - 0.035).abs() < 1e-7 && (got.sigma_rate_mps - 0.07).abs() < 1e-7
            );
            assert!((got.t_s - vessel.t_s).abs() < 0.01, "{got:?}");
        }
        other => panic!("expected a vessel estimate, got {other:?}"),
    }
    let bad = |px: f32, turn_rps: f32, sigma_m: f32| Body::Vessel {
        t_us: 5,
        state: rendezvous_core::link::wire::WireState([px, 15.0, 3.0, 0.0]),
        turn_rps,
        sigma_m,
        sigma_rate_mps: 0.1,
    };
    boat.push_body(&bad(f32::NAN, 0.0, 0.1));
    let nan = boat.drain().next().unwrap();
    assert_eq!(
        drone.handle_datagram(0, &nan),
        Err(WireError::NonFinite("vessel"))
    );
    for (turn, sigma) in [(0.0, -0.1), (0.25, 0.1)] {
        boat.push_body(&bad(30.0, turn, sigma));
        let d = boat.drain().next().unwrap();
        assert!(
            matches!(drone.handle_datagram(0, &d), Err(WireError::Body(m)) if m.contains("vessel")),
            "turn {turn}, sigma {sigma}"
        );
    }
}

/// Issue 16: nothing but the handshake is acted on before it. A session-less link sends no
/// mission message, and a `Finished` (or an origin) signed under the handshake key — by a
/// key holder, or a bug — is refused and counted; in a session the same message is taken.
#[test]
fn finished_and_origin_before_the_handshake_are_refused() {
    let config = Config::default();
    let mut drone = PeerSession::new(key(), Role::Drone, &config, rng(1));
    let mut boat = PeerSession::new(key(), Role::Boat, &config, rng(2));
    let origin = rendezvous_core::mavlink::GeoOrigin {
        lat_e7: 593_497_000,
        lon_e7: 180_788_000,
        alt_mm: 1_500,
    };
    drone.send_finished(true);
    drone.send_origin(origin);
    assert_eq!(drone.drain().count(), 0, "sent before the handshake");
    for body in [
        Body::Finished { landed: true },
        Body::Origin {
            lat_e7: origin.lat_e7,
            lon_e7: origin.lon_e7,
            alt_mm: origin.alt_mm,
        },
    ] {
        let d = drone.seal_raw(
            Role::Drone as u8,
            None,
            &postcard::to_stdvec(&body).unwrap(),
        );
        assert!(
            matches!(boat.handle_datagram(0, &d), Err(WireError::Handshake(_))),
            "acted on before the handshake"
        );
    }
    assert_eq!(boat.stats.rejected_handshake, 2);

    let (mut drone, mut boat) = pair(&config);
    drone.send_finished(true);
    let d: Vec<_> = drone.drain().collect();
    assert_eq!(
        boat.handle_datagram(3_000_000, &d[0]).unwrap(),
        Incoming::Finished { landed: true }
    );
}

/// Issue 16: peer times are clamped at the edge. A plan stamped 10 s in our future (it froze
/// the drone's "strictly newer" rule) or 1000 s in the past (its age drove shift loops) is
/// refused with a counted reason; one stamped now is taken.
#[test]
fn peer_times_far_in_the_future_or_past_are_refused() {
    let (mut drone, mut boat) = pair(&Config::default());
    let now_us = 2_000_000;
    for (t0_s, field) in [(12.0, "t0"), (-998.0, "t0")] {
        drone.send(&PeerMessage::Plan(TimedPlan::new(
            t0_s,
            vec![PlanarState::new(1.0, 2.0, 0.5, -0.5); 5],
        )));
        let d: Vec<_> = drone.drain().collect();
        match boat.handle_datagram(now_us, &d[0]) {
            Err(WireError::Time { field: f, .. }) => assert_eq!(f, field),
            other => panic!("plan at {t0_s} s taken at 2 s: {other:?}"),
        }
    }
    assert_eq!(boat.stats.rejected_time, 2);
    // The margin (0.5 s by default) leaves room for the clock offset's error.
    let d = one_plan(&mut drone);
    assert!(matches!(
        boat.handle_datagram(now_us, &d),
        Ok(Incoming::Control(PeerMessage::Plan(_)))
    ));
    assert_eq!(boat.stats.rejected_time, 2);
}

/// Plans coded against acknowledged references cross a link that loses a fifth of its
/// datagrams and delays the rest by four steps, a new revision every 12 steps (the token
/// exchange's: no sooner than a round trip), clock probes every 10: every plan that
/// arrives is the one sent,
/// to half a quantum (0.5 mm, 0.5 mm/s) plus the interpolation tolerance of a decimated tail
/// (2 quanta), most revisions arrive, and a plan sent again costs a fraction of its first
/// copy.
#[test]
fn plans_survive_loss_and_delay_exact_to_their_quanta() {
    use rand::Rng;
    use std::collections::{HashMap, VecDeque};
    let (mut drone, mut boat) = pair(&Config::default());
    let mut net = rng(7);
    type InFlight = VecDeque<(usize, Vec<u8>)>;
    let (mut to_boat, mut to_drone): (InFlight, InFlight) = Default::default();
    // By revision: the boat sees the times through its clock offset, to a microsecond.
    let mut sent: HashMap<u32, Vec<PlanarState>> = HashMap::new();
    let mut got: HashMap<u32, usize> = HashMap::new();
    let (mut first_bytes, mut repeat_bytes, mut repeats) = (0usize, 0usize, 0usize);
    let plan = |k: usize, rev: u32, t0: f64| {
        let states: Vec<PlanarState> = (0..120)
            .map(|i| {
                let t = t0 + i as f64 * 0.05;
                let wobble = 0.01 * f64::from(rev).sin();
                PlanarState::new(30.0 * (t / 8.0).tanh() + wobble, -0.2 * t, 0.3, -0.2)
            })
            .collect();
        let _ = k;
        TimedPlan {
            revision: rev,
            answers: 0,
            sent_s: t0,
            committed_until_s: t0,
            ..TimedPlan::new(t0, states)
        }
    };
    let mut current = plan(0, 1, 1.0);
    for k in 0..600usize {
        let now = 1.0 + k as f64 * 0.05;
        let now_us = (now * 1e6) as i64;
        if k % 12 == 0 {
            current = plan(k, 1 + (k / 12) as u32, now);
        }
        if k % 10 == 0 {
            drone.handle_timer(now_us);
            boat.handle_timer(now_us);
        }
        let mut copy = current.clone();
        copy.sent_s = now;
        let id = copy.revision;
        let repeat = sent.contains_key(&id);
        sent.insert(id, copy.states.clone());
        drone.send(&PeerMessage::Plan(copy));
        // The boat answers every step: its acknowledgements ride on its own plans.
        boat.send(&PeerMessage::Plan(TimedPlan::new(
            now,
            vec![PlanarState::new(30.0, 15.0, 0.0, 0.0)],
        )));
        for d in drone.drain() {
            if repeat {
                repeat_bytes += d.len();
                repeats += 1;
            } else {
                first_bytes = first_bytes.max(d.len());
            }
            if net.random::<f64>() >= 0.2 {
                to_boat.push_back((k + 4, d));
            }
        }
        for d in boat.drain() {
            if net.random::<f64>() >= 0.2 {
                to_drone.push_back((k + 4, d));
            }
        }
        while to_boat.front().is_some_and(|(due, _)| *due <= k) {
            let (_, d) = to_boat.pop_front().unwrap();
            if let Ok(Incoming::Control(PeerMessage::Plan(p))) = boat.handle_datagram(now_us, &d) {
                let id = p.revision;
                // (The harness answers probes a step late: the offset is 25 ms off.)
                assert!(
                    (p.t0_s - 1.0 - (id - 1) as f64 * 0.6).abs() < 0.06,
                    "t0 {}",
                    p.t0_s
                );
                let want = &sent[&id];
                assert_eq!(p.states.len(), want.len());
                for (a, b) in p.states.iter().zip(want) {
                    for (x, y) in [(a.px, b.px), (a.py, b.py), (a.vx, b.vx), (a.vy, b.vy)] {
                        assert!((x - y).abs() <= 2.5e-3 + 1e-9, "{x} against {y}");
                    }
                }
                *got.entry(id).or_default() += 1;
            }
        }
        while to_drone.front().is_some_and(|(due, _)| *due <= k) {
            let (_, d) = to_drone.pop_front().unwrap();
            let _ = drone.handle_datagram(now_us, &d);
        }
    }
    let revisions = sent.len();
    eprintln!(
        "{} of {revisions} revisions arrived; first copies up to {first_bytes} B, repeats {} B \
         on average; boat {:?}",
        got.len(),
        repeat_bytes / repeats.max(1),
        boat.stats
    );
    // A revision is lost only with its whole first copy and the whole one sent again
    // after a round trip and two steps unanswered.
    assert!(
        got.len() * 10 >= revisions * 9,
        "{} of {revisions}",
        got.len()
    );
    assert!(repeat_bytes / repeats.max(1) * 3 < first_bytes * 2);
    assert_eq!(boat.stats.rejected_malformed, 0);
}
