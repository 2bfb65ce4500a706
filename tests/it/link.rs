//! The drone–boat link in the field (issue 16): two endpoints on a simulated clock with a
//! seeded network between them that loses, delays, reorders, duplicates, records and
//! replays datagrams, and a man in the middle who flips bits. Tests drive it step by step,
//! at the link alone ([`Pair`]) and with both controllers flying their vehicles ([`Flight`]).
//!
//! Every case names what an attacker or a field crew does and asserts what the link (and
//! the drone) must then do. Nothing here sleeps or opens a socket.

use std::collections::VecDeque;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rendezvous_core::config::{Algorithm, Config};
use rendezvous_core::control::boat::UsvController;
use rendezvous_core::control::drone::{UavController, UavMeasurement};
use rendezvous_core::control::{ControlParams, DriverOptions, PeerMessage};
use rendezvous_core::link::session::{Incoming, PeerSession};
use rendezvous_core::link::wire::{Key, Role, WireError};
use rendezvous_core::plan::{PlanarState, TimedPlan, VerticalState};
use rendezvous_core::safety::{SAFE_VIOLATION_M, SafetyGeometry};

// ---------------------------------------------------------------------------------------
// The only places the harness touches how a session is made and how a restart is reported.

fn key() -> Key {
    Key::new(b"the crew's pre-shared link key!!").unwrap()
}

/// A daemon's link at start-up: `seed` stands for its randomness, `wall_clock_us` for what
/// its real-time clock says then (a companion computer without an RTC may say less after a
/// reboot than before it).
fn session(role: Role, config: &Config, seed: u64, wall_clock_us: u64) -> PeerSession {
    let _ = wall_clock_us; // the session no longer depends on it
    PeerSession::new(key(), role, config, rand::rngs::StdRng::seed_from_u64(seed))
}

/// Whether the link has replaced its session since asked last (the peer restarted).
fn take_restart(link: &mut PeerSession) -> bool {
    link.take_peer_restart()
}

/// The session the link holds (`None`: none).
fn session_of(link: &PeerSession) -> Option<u64> {
    link.session_id()
}

/// Datagrams refused as another session's, and as mistimed.
fn refused_as_other_session(link: &PeerSession) -> u64 {
    link.stats.rejected_session
}

fn refused_as_mistimed(link: &PeerSession) -> u64 {
    link.stats.rejected_time
}

/// The controllers are told that the peer's session was replaced.
fn tell_uav_restart(uav: &mut UavController) {
    uav.handle_peer_restart();
}

fn tell_usv_restart(usv: &mut UsvController) {
    usv.handle_peer_restart();
}

// ---------------------------------------------------------------------------------------

/// Housekeeping period of both daemons [µs] (hello until a session stands, clock pings).
const TIMER_US: i64 = 500_000;
/// The network's time step [µs].
const TICK_US: i64 = 5_000;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum To {
    Drone,
    Boat,
}

/// The radio link between the two, and whoever listens on it.
struct Network {
    rng: ChaCha8Rng,
    /// Probability that a datagram is lost; that a copy arrives twice; that a bit of it is
    /// flipped on the way (a man in the middle, or noise past the radio's CRC).
    loss: f64,
    duplicate: f64,
    flip: f64,
    /// One-way delay, uniform in [min, max] µs: a spread reorders datagrams.
    delay_us: (i64, i64),
    /// (due, order, destination, bytes).
    in_flight: Vec<(i64, u64, To, Vec<u8>)>,
    order: u64,
    /// Every datagram put on the air, in order, as an eavesdropper records it.
    recorded: Vec<(To, Vec<u8>)>,
    flipped: u64,
}

impl Network {
    fn new(seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            loss: 0.0,
            duplicate: 0.0,
            flip: 0.0,
            delay_us: (20_000, 20_000),
            in_flight: Vec::new(),
            order: 0,
            recorded: Vec::new(),
            flipped: 0,
        }
    }

    fn send(&mut self, now_us: i64, to: To, bytes: Vec<u8>) {
        self.recorded.push((to, bytes.clone()));
        if self.rng.random_bool(self.loss) {
            return;
        }
        let copies = if self.rng.random_bool(self.duplicate) {
            2
        } else {
            1
        };
        for _ in 0..copies {
            let mut b = bytes.clone();
            if self.rng.random_bool(self.flip) {
                let bit = self.rng.random_range(0..b.len() * 8);
                b[bit / 8] ^= 1 << (bit % 8);
                self.flipped += 1;
            }
            let (lo, hi) = self.delay_us;
            let due = now_us + self.rng.random_range(lo..=hi);
            self.order += 1;
            self.in_flight.push((due, self.order, to, b));
        }
    }

    /// Datagrams due by `now_us`, in arrival order.
    fn due(&mut self, now_us: i64) -> Vec<(To, Vec<u8>)> {
        self.in_flight.sort_by_key(|d| (d.0, d.1));
        let n = self.in_flight.iter().take_while(|d| d.0 <= now_us).count();
        self.in_flight
            .drain(..n)
            .map(|(_, _, to, b)| (to, b))
            .collect()
    }
}

/// What a daemon's link handed up, in order.
#[derive(Debug, PartialEq)]
enum Event {
    /// A new session replaced the old one.
    Restart,
    Accepted(Incoming),
    Refused(WireError),
}

/// One daemon process's link.
struct End {
    link: PeerSession,
    /// Network time at which this process's monotonic clock read 0 (its start).
    epoch_us: i64,
    next_timer_us: i64,
    /// Events not yet taken by a controller.
    inbox: VecDeque<Event>,
    /// Every event, for the assertions.
    log: Vec<Event>,
    /// A dead process neither sends nor receives.
    alive: bool,
}

impl End {
    fn new(link: PeerSession, now_us: i64) -> Self {
        Self {
            link,
            epoch_us: now_us,
            next_timer_us: now_us,
            inbox: VecDeque::new(),
            log: Vec::new(),
            alive: true,
        }
    }

    fn accepted(&self) -> impl Iterator<Item = &Incoming> {
        self.log.iter().filter_map(|e| match e {
            Event::Accepted(i) => Some(i),
            _ => None,
        })
    }

    fn finished(&self) -> usize {
        self.accepted()
            .filter(|i| matches!(i, Incoming::Finished { .. }))
            .count()
    }

    fn restarts(&self) -> usize {
        self.log.iter().filter(|e| **e == Event::Restart).count()
    }
}

/// The two links and the network: the drone daemon's and the boat daemon's.
struct Pair {
    now_us: i64,
    net: Network,
    config: Config,
    drone: End,
    boat: End,
}

impl Pair {
    fn new(config: &Config, seed: u64) -> Self {
        Self {
            now_us: 0,
            net: Network::new(seed),
            config: config.clone(),
            drone: End::new(
                session(Role::Drone, config, seed * 2 + 1, 1_700_000_000_000_000),
                0,
            ),
            boat: End::new(
                session(Role::Boat, config, seed * 2 + 2, 1_700_000_000_000_000),
                0,
            ),
        }
    }

    fn end(&mut self, to: To) -> &mut End {
        match to {
            To::Drone => &mut self.drone,
            To::Boat => &mut self.boat,
        }
    }

    /// `to`'s monotonic clock now [µs].
    fn local_us(&self, to: To) -> i64 {
        let end = match to {
            To::Drone => &self.drone,
            To::Boat => &self.boat,
        };
        self.now_us - end.epoch_us
    }

    /// One network step: timers, arrivals, and what the links queued goes on the air.
    fn tick(&mut self) {
        self.now_us += TICK_US;
        for to in [To::Drone, To::Boat] {
            let local = self.local_us(to);
            let now = self.now_us;
            let end = self.end(to);
            if end.alive && now >= end.next_timer_us {
                end.next_timer_us += TIMER_US;
                end.link.handle_timer(local);
            }
        }
        for (to, bytes) in self.net.due(self.now_us) {
            let local = self.local_us(to);
            let end = self.end(to);
            if !end.alive {
                continue;
            }
            let r = end.link.handle_datagram(local, &bytes);
            if take_restart(&mut end.link) {
                end.inbox.push_back(Event::Restart);
                end.log.push(Event::Restart);
            }
            match r {
                Ok(i) => {
                    if i != Incoming::Internal {
                        end.log.push(Event::Accepted(i.clone()));
                        end.inbox.push_back(Event::Accepted(i));
                    }
                }
                Err(e) => end.log.push(Event::Refused(e)),
            }
        }
        self.flush();
    }

    /// Puts what both links queued on the air now.
    fn flush(&mut self) {
        for (from, to) in [(To::Drone, To::Boat), (To::Boat, To::Drone)] {
            let out: Vec<_> = self.end(from).link.drain().collect();
            if self.end(from).alive {
                for d in out {
                    self.net.send(self.now_us, to, d);
                }
            }
        }
    }

    fn run_for(&mut self, us: i64) {
        let until = self.now_us + us;
        while self.now_us < until {
            self.tick();
        }
    }

    /// Runs until `done` or `max_us` have passed; whether `done` came.
    fn run_until(&mut self, max_us: i64, mut done: impl FnMut(&Pair) -> bool) -> bool {
        let until = self.now_us + max_us;
        while self.now_us < until {
            if done(self) {
                return true;
            }
            self.tick();
        }
        done(self)
    }

    /// `to`'s daemon restarts now: a new process, its monotonic clock from 0, its real-time
    /// clock at `wall_clock_us`.
    fn restart(&mut self, to: To, seed: u64, wall_clock_us: u64) {
        let role = match to {
            To::Drone => Role::Drone,
            To::Boat => Role::Boat,
        };
        let link = session(role, &self.config, seed, wall_clock_us);
        *self.end(to) = End::new(link, self.now_us);
    }

    /// An attacker's datagram, arriving at `to` with the next step.
    fn inject(&mut self, to: To, bytes: Vec<u8>) {
        self.net.order += 1;
        self.net
            .in_flight
            .push((self.now_us, self.net.order, to, bytes));
    }

    /// Both links ready, in the same session.
    fn ready(&self) -> bool {
        self.drone.link.ready()
            && self.boat.link.ready()
            && session_of(&self.drone.link) == session_of(&self.boat.link)
    }
}

fn plan_at(t0_s: f64, px: f64) -> PeerMessage {
    PeerMessage::Plan(TimedPlan::new(
        t0_s,
        vec![PlanarState::new(px, 2.0, 0.5, -0.5); 5],
    ))
}

/// The plans `end` has accepted, by their first state's x.
fn plans_received(end: &End) -> Vec<f64> {
    end.accepted()
        .filter_map(|i| match i {
            Incoming::Control(PeerMessage::Plan(p)) => Some(p.states[0].px),
            _ => None,
        })
        .collect()
}

/// A recorded earlier flight: a handshake, plans both ways, and the drone's `Finished`.
fn an_earlier_flight(config: &Config, seed: u64) -> Vec<(To, Vec<u8>)> {
    let mut p = Pair::new(config, seed);
    assert!(
        p.run_until(2_000_000, Pair::ready),
        "the earlier flight's link came up"
    );
    for i in 0..10 {
        let t = p.local_us(To::Drone) as f64 * 1e-6;
        p.drone.link.send(&plan_at(t, 100.0 + i as f64));
        p.run_for(50_000);
    }
    p.drone.link.send_finished(true);
    p.run_for(200_000);
    assert_eq!(p.boat.finished(), 1, "the earlier flight ended genuinely");
    p.net.recorded
}

// ---------------------------------------------------------------------------------------
// The link alone.

/// The handshake costs no round trip more than the old hello-and-ping: its answer carries
/// the answer to the hello's clock probe, and the first datagram of the session answers the
/// answer. With 40 ms each way both links are ready one round trip after starting together;
/// a drone daemon that starts while the boat's has long been running is ready one round
/// trip after its start and the boat half a round trip later, and the first plan each way
/// is taken.
#[test]
fn the_handshake_adds_no_round_trip_before_the_first_plan() {
    const D: i64 = 40_000;
    let config = Config::default();
    let mut p = Pair::new(&config, 1);
    p.net.delay_us = (D, D);
    assert!(p.run_until(1_000_000, Pair::ready));
    assert!(p.now_us <= 2 * D + TICK_US, "ready at {} µs", p.now_us);

    // The boat has been up for 3 s with nobody listening; then the drone daemon starts.
    let mut p = Pair::new(&config, 2);
    p.net.delay_us = (D, D);
    p.drone.alive = false;
    p.run_for(3_000_000);
    assert!(!p.boat.link.agreed());
    p.restart(To::Drone, 99, 1_700_000_003_000_000);
    let start = p.now_us;
    // How long after the drone's start `who`'s link is ready, at most `bound` µs.
    let ready_within = |p: &mut Pair, who: To, bound: i64| {
        assert!(p.run_until(1_000_000, |p| match who {
            To::Drone => p.drone.link.ready(),
            To::Boat => p.boat.link.ready(),
        }));
        let after = p.now_us - start;
        assert!(
            after <= bound + TICK_US,
            "{who:?} ready {after} µs after the start"
        );
    };
    ready_within(&mut p, To::Drone, 2 * D);
    // Its first plan, sent now, is taken by the boat, and the boat's by the drone.
    let t = p.local_us(To::Drone) as f64 * 1e-6;
    p.drone.link.send(&plan_at(t, 7.0));
    ready_within(&mut p, To::Boat, 3 * D);
    let t = p.local_us(To::Boat) as f64 * 1e-6;
    p.boat.link.send(&plan_at(t, 8.0));
    p.run_for(2 * D);
    assert_eq!(plans_received(&p.boat), vec![7.0]);
    assert_eq!(plans_received(&p.drone), vec![8.0]);
}

/// What the link carried, counted each way: every byte one side queued arrives at the other
/// on a clean network, and the plans are the difference between the two sides.
#[test]
fn the_link_counts_its_bytes_and_its_largest_datagram_each_way() {
    let config = Config::default();
    let mut p = Pair::new(&config, 3);
    p.net.delay_us = (5_000, 5_000);
    assert!(p.run_until(1_000_000, Pair::ready));
    for i in 0..20 {
        let t = p.local_us(To::Drone) as f64 * 1e-6;
        p.drone.link.send(&plan_at(t, f64::from(i)));
        p.run_for(50_000);
    }
    p.run_for(100_000);
    let (d, b) = (&p.drone.link.stats, &p.boat.link.stats);
    assert_eq!(d.bytes_sent, b.bytes_received, "drone to boat");
    assert_eq!(b.bytes_sent, d.bytes_received, "boat to drone");
    assert_eq!(d.largest_sent_bytes, b.largest_received_bytes);
    assert_eq!(b.rejected() + d.rejected(), 0);
    // Both sides said hello and pinged alike; only the drone sent plans (twenty of five
    // states): its largest datagram is a plan, larger than anything of the boat's, and the
    // plans are the difference between what the two sent (each over 50 bytes: header, tag,
    // times, revisions and a track).
    // (A plan of five equal states is a track of a few bytes: the largest datagram of
    // either side may be a handshake's.)
    assert!(d.largest_sent_bytes >= b.largest_sent_bytes, "{d:?} {b:?}");
    assert!(d.bytes_sent >= b.bytes_sent + 20 * 50, "{d:?} {b:?}");
    assert_eq!(d.sent, b.received);
}

/// A companion computer without a real-time clock (a Raspberry Pi after a power cut)
/// reboots with its clock an hour earlier than before. Its new link must be taken — as a
/// new session, the restart counted — not refused as a replay for good.
#[test]
fn a_reboot_with_an_earlier_clock_is_a_new_session_not_a_replay() {
    let config = Config::default();
    let mut p = Pair::new(&config, 3);
    assert!(p.run_until(2_000_000, Pair::ready));
    for i in 0..5 {
        let t = p.local_us(To::Drone) as f64 * 1e-6;
        p.drone.link.send(&plan_at(t, i as f64));
        p.run_for(50_000);
    }
    assert_eq!(plans_received(&p.boat).len(), 5);

    p.drone.alive = false;
    p.run_for(2_000_000);
    p.restart(To::Drone, 77, 1_700_000_000_000_000 - 3_600_000_000);
    assert!(
        p.run_until(3_000_000, Pair::ready),
        "the rebooted drone's link never came up"
    );
    let t = p.local_us(To::Drone) as f64 * 1e-6;
    p.drone.link.send(&plan_at(t, 42.0));
    p.run_for(100_000);
    assert_eq!(plans_received(&p.boat).last(), Some(&42.0));
    assert_eq!(p.boat.restarts(), 1, "the boat saw the drone restart");
    assert_eq!(p.boat.link.stats.rejected_replay, 0);
}

/// Everything recorded in an earlier flight under the same key — its hellos, plans and the
/// `Finished` that ended it — replayed at a boat daemon that has just started, before and
/// after its own drone comes up. Nothing of it is acted on: no session forms from it, no
/// plan reaches the controller, the boat does not stop, and the genuine session stands.
#[test]
fn a_whole_earlier_session_replayed_is_refused() {
    let config = Config::default();
    let recorded = an_earlier_flight(&config, 4);
    let to_boat: Vec<_> = recorded
        .into_iter()
        .filter(|(to, _)| *to == To::Boat)
        .map(|(_, b)| b)
        .collect();
    assert!(to_boat.len() >= 15, "{} recorded", to_boat.len());

    // A new boat daemon, its drone not yet started: the replay comes first.
    let mut p = Pair::new(&config, 5);
    p.drone.alive = false;
    for b in &to_boat {
        p.inject(To::Boat, b.clone());
        p.tick();
    }
    assert!(!p.boat.link.agreed(), "a session formed from a recording");
    assert_eq!(
        p.boat.finished(),
        0,
        "the replayed Finished stopped the boat"
    );
    assert!(plans_received(&p.boat).is_empty());

    // Its drone starts; once the genuine session stands, the recording again.
    p.restart(To::Drone, 55, 1_700_000_010_000_000);
    assert!(p.run_until(2_000_000, Pair::ready));
    let session = session_of(&p.boat.link);
    for b in &to_boat {
        p.inject(To::Boat, b.clone());
        p.tick();
    }
    assert_eq!(
        p.boat.finished(),
        0,
        "the replayed Finished stopped the boat"
    );
    assert!(
        plans_received(&p.boat).is_empty(),
        "a recorded plan was taken"
    );
    assert_eq!(
        session_of(&p.boat.link),
        session,
        "the replay moved the session"
    );
    assert_eq!(p.boat.restarts(), 0);
    assert!(refused_as_other_session(&p.boat.link) > 0);
    // The genuine link still works.
    let t = p.local_us(To::Drone) as f64 * 1e-6;
    p.drone.link.send(&plan_at(t, 3.0));
    p.run_for(100_000);
    assert_eq!(plans_received(&p.boat), vec![3.0]);
}

/// A `Finished` recorded at the end of an earlier flight — whose drone's clock ran ahead
/// of this flight's (fake-hwclock after a reboot) — replayed before and after this
/// flight's handshake, is refused both times and counted; this flight's own is taken.
#[test]
fn a_replayed_finished_is_refused_before_and_after_the_handshake() {
    let config = Config::default();
    let recorded = an_earlier_flight(&config, 6);
    let mut p = Pair::new(&config, 7);
    // The earlier flight's drone had started at a later wall clock than this one's.
    p.restart(To::Drone, 71, 1_600_000_000_000_000);
    let finished = recorded.last().unwrap().1.clone();
    p.inject(To::Boat, finished.clone());
    p.tick();
    assert_eq!(p.boat.finished(), 0, "acted on before the handshake");
    assert!(p.run_until(2_000_000, Pair::ready));
    p.inject(To::Boat, finished.clone());
    p.tick();
    assert_eq!(p.boat.finished(), 0, "acted on after the handshake");
    let refused = p.boat.link.stats.rejected();
    assert!(refused >= 2, "{:?}", p.boat.link.stats);
    p.drone.link.send_finished(true);
    p.run_for(100_000);
    assert_eq!(p.boat.finished(), 1);
}

/// A man in the middle flips one bit in a third of the datagrams, both ways, while the
/// network also loses, duplicates and reorders. The session still forms; every flipped
/// datagram is refused and counted; every plan that arrives is one that was sent.
#[test]
fn a_man_in_the_middle_flipping_bits_gets_nothing_through() {
    let config = Config::default();
    let mut p = Pair::new(&config, 8);
    p.net.flip = 0.33;
    p.net.loss = 0.1;
    p.net.duplicate = 0.1;
    p.net.delay_us = (10_000, 60_000);
    assert!(
        p.run_until(5_000_000, Pair::ready),
        "no session through the noise"
    );
    let mut sent = Vec::new();
    for i in 0..200 {
        let t = p.local_us(To::Drone) as f64 * 1e-6;
        let x = 1000.0 + i as f64;
        p.drone.link.send(&plan_at(t, x));
        sent.push(x);
        p.run_for(20_000);
    }
    p.run_for(200_000);
    let got = plans_received(&p.boat);
    assert!(got.len() > 100, "only {} of 200 plans arrived", got.len());
    assert!(
        got.iter().all(|x| sent.contains(x)),
        "a forged plan got through"
    );
    let mut unique = got.clone();
    unique.sort_by(f64::total_cmp);
    unique.dedup();
    assert_eq!(unique.len(), got.len(), "a duplicate was taken twice");
    let refused = p.boat.link.stats.rejected() + p.drone.link.stats.rejected();
    assert!(p.net.flipped > 50);
    assert!(
        refused >= p.net.flipped,
        "{refused} refused of {} flipped",
        p.net.flipped
    );
}

/// A key holder's plan (or one from a sender whose clock jumped) stamped 10 s in the
/// boat's future is refused as `time`; it does not freeze the boat's "newer than" rule, so
/// the plans after it are taken.
#[test]
fn a_future_timestamp_is_refused_and_does_not_freeze_later_plans() {
    let config = Config::default();
    let mut p = Pair::new(&config, 9);
    assert!(p.run_until(2_000_000, Pair::ready));
    let t = p.local_us(To::Drone) as f64 * 1e-6;
    p.drone.link.send(&plan_at(t + 10.0, 66.0));
    p.run_for(50_000);
    for i in 0..3 {
        let t = p.local_us(To::Drone) as f64 * 1e-6;
        p.drone.link.send(&plan_at(t, i as f64));
        p.run_for(50_000);
    }
    assert_eq!(plans_received(&p.boat), vec![0.0, 1.0, 2.0]);
    assert_eq!(refused_as_mistimed(&p.boat.link), 1);
}

// ---------------------------------------------------------------------------------------
// With the controllers flying.

fn params(config: &Config) -> ControlParams {
    ControlParams::new(
        config,
        DriverOptions {
            solver_time_limit: false,
            stopwatch: None,
        },
    )
    .unwrap()
}

/// Both vehicles on the controllers' linear models, their controllers talking through a
/// [`Pair`]; cascading outer solves run inline.
struct Flight {
    pair: Pair,
    params: ControlParams,
    geometry: SafetyGeometry,
    uav: UavController,
    usv: Option<UsvController>,
    drone: PlanarState,
    vertical: VerticalState,
    boat: PlanarState,
    ts_us: i64,
    landed_height_m: f64,
}

/// What one control step saw.
struct StepLog {
    t_s: f64,
    h: f64,
    w_des: f64,
    peer_lost: bool,
    penetration: f64,
    landed: bool,
    /// The drone's link reported a new session in place of the old this step.
    restart_seen: bool,
    /// Boat control data reached the drone's controller this step.
    boat_data: bool,
}

impl Flight {
    fn new(config: &Config, seed: u64) -> Self {
        let p = params(config);
        let sc = &config.scenario;
        Self {
            pair: Pair::new(config, seed),
            geometry: SafetyGeometry::new(config),
            uav: UavController::new(p.clone()).unwrap(),
            usv: Some(UsvController::new(p.clone()).unwrap()),
            drone: PlanarState::new(sc.uav_position_m[0], sc.uav_position_m[1], 0.0, 0.0),
            vertical: VerticalState {
                h: sc.uav_height_m,
                w: 0.0,
            },
            boat: PlanarState::new(sc.usv_position_m[0], sc.usv_position_m[1], 0.0, 0.0),
            ts_us: (p.ts * 1e6).round() as i64,
            landed_height_m: config.safety.landed_height_m,
            params: p,
        }
    }

    fn step(&mut self) -> StepLog {
        self.pair.run_for(self.ts_us);
        let models = self.params.models.clone();
        // The boat, if its daemon is up.
        let mut ub = [0.0, 0.0];
        if let Some(usv) = self.usv.as_mut() {
            let end = &mut self.pair.boat;
            for e in end.inbox.drain(..) {
                match e {
                    Event::Restart => tell_usv_restart(usv),
                    Event::Accepted(Incoming::Control(m)) => usv.handle_peer(m),
                    _ => {}
                }
            }
            let t = self.pair.local_us(To::Boat) as f64 * 1e-6;
            ub = usv.step(t, &self.boat).command;
            if let Some(job) = usv.poll_job() {
                usv.handle_job_result(job.run());
            }
            while let Some(m) = usv.poll_transmit() {
                self.pair.boat.link.send(&m);
            }
        }
        let mut restart_seen = false;
        let mut boat_data = false;
        for e in self.pair.drone.inbox.drain(..) {
            match e {
                Event::Restart => {
                    restart_seen = true;
                    tell_uav_restart(&mut self.uav);
                }
                Event::Accepted(Incoming::Control(m)) => {
                    boat_data = true;
                    self.uav.handle_peer(m);
                }
                _ => {}
            }
        }
        let t = self.pair.local_us(To::Drone) as f64 * 1e-6;
        let step = self.uav.step(
            t,
            &UavMeasurement {
                planar: self.drone,
                vertical: self.vertical,
                heading_enu_rad: 0.0,
            },
        );
        if let Some(job) = self.uav.poll_job() {
            self.uav.handle_job_result(job.run());
        }
        while let Some(m) = self.uav.poll_transmit() {
            self.pair.drone.link.send(&m);
        }
        self.pair.flush();
        let c = step.command;
        self.drone = PlanarState::from_axes(
            models.uav_x.step(self.drone.axis(0), c.ax),
            models.uav_y.step(self.drone.axis(1), c.ay),
        );
        let v = models.uav_v.step(self.vertical.as_array(), c.w_des);
        self.vertical = VerticalState { h: v[0], w: v[1] };
        self.boat = PlanarState::from_axes(
            models.usv.step(self.boat.axis(0), ub[0]),
            models.usv.step(self.boat.axis(1), ub[1]),
        );
        let d = self.drone.distance(&self.boat);
        StepLog {
            t_s: self.pair.now_us as f64 * 1e-6,
            h: self.vertical.h,
            w_des: c.w_des,
            peer_lost: step.report.peer_lost,
            penetration: self.geometry.penetration(d, self.vertical.h),
            landed: self.vertical.h <= self.landed_height_m,
            restart_seen,
            boat_data,
        }
    }
}

/// The boat daemon restarts in the middle of the drone's descent: dead for 0.3 s (shorter
/// than the lost-link limit) or 1.5 s (longer), then a new process with a new clock. The
/// drone's link sees a new session, not a continuation. The drone counts the link lost from
/// the restart until the new boat's first data (and, after the long outage, from the limit
/// on), and does not descend meanwhile; then it lands, never in the unsafe region — every
/// algorithm, on a network that loses and reorders.
#[test]
fn a_boat_restart_mid_descent_is_a_lost_link_then_a_new_session() {
    for algorithm in [
        Algorithm::Centralised,
        Algorithm::Distributed,
        Algorithm::Cascading,
    ] {
        for outage_steps in [6, 30] {
            boat_restart_mid_descent(algorithm, outage_steps);
        }
    }
}

fn boat_restart_mid_descent(algorithm: Algorithm, outage_steps: usize) {
    let mut config = Config::default();
    config.mpc.algorithm = algorithm;
    let mut f = Flight::new(&config, 10);
    f.pair.net.loss = 0.05;
    f.pair.net.delay_us = (10_000, 40_000);
    let hs = config.safety.hs_m;
    let mut log = Vec::new();
    // Fly until the drone is descending below hs, near the boat.
    while f.pair.now_us < 60_000_000 {
        let s = f.step();
        let low = s.h < hs - 1.0;
        log.push(s);
        if low {
            break;
        }
    }
    let case = format!("{algorithm}, {outage_steps}-step outage");
    assert!(log.last().unwrap().h < hs - 1.0, "{case}: never descended");
    let killed_at = log.len();
    f.pair.boat.alive = false;
    f.usv = None;
    for _ in 0..outage_steps {
        log.push(f.step());
    }
    f.pair.restart(To::Boat, 1234, 1_700_000_100_000_000);
    f.usv = Some(UsvController::new(f.params.clone()).unwrap());
    let mut landed = false;
    while f.pair.now_us < 90_000_000 && !landed {
        let s = f.step();
        landed = s.landed;
        log.push(s);
    }
    assert!(landed, "{case}: did not land after the restart");
    assert_eq!(f.pair.drone.restarts(), 1, "{case}: restart not seen");
    let seen = log.iter().position(|s| s.restart_seen).unwrap();
    assert!(seen >= killed_at + outage_steps);
    // From the restart until the first step with the new boat's data: lost.
    let first_data = seen + log[seen..].iter().position(|s| s.boat_data).unwrap();
    assert!(
        log[seen..first_data].iter().all(|s| s.peer_lost),
        "{case}: the restart was not a lost link"
    );
    // During the outage: lost once the old data are older than the limit.
    let limit_steps = (config.failsafe.peer_lost_after_s / config.ts()).round() as usize;
    assert!(
        log.get(killed_at + limit_steps + 1..seen)
            .unwrap_or_default()
            .iter()
            .all(|s| s.peer_lost),
        "{case}: a silent boat was not a lost link"
    );
    // Never a descent while lost (below hs).
    assert!(
        log.iter()
            .all(|s| !s.peer_lost || s.w_des >= -1e-9 || s.h > hs),
        "{case}: descended on a lost link"
    );
    let worst = log.iter().map(|s| s.penetration).fold(0.0, f64::max);
    assert!(
        worst <= SAFE_VIOLATION_M,
        "{case}: {worst:.3} m into the unsafe region"
    );
    let lost = log[killed_at..].iter().filter(|s| s.peer_lost).count();
    eprintln!(
        "{case}: boat dead at {:.2} s, new session at {:.2} s, its data at {:.2} s; \
         {lost} steps lost; landed at {:.2} s, {worst:.3} m into the unsafe region",
        log[killed_at].t_s,
        log[seen].t_s,
        log[first_data].t_s,
        log.last().unwrap().t_s
    );
}
