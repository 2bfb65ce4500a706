//! The drone–boat link of a SITL flight: both daemons' sockets, a fresh random key, and a
//! relay between them that applies the scenario's impairment (delay, jitter, loss,
//! duplication, outages); and the junk flood `bench flood` aims at the drone's port.

use std::net::SocketAddr;

use serde::Serialize;
use tokio::net::UdpSocket;
use tokio_util::sync::CancellationToken;

use rendezvous_core::link::wire::Key;
use rendezvous_core::stats::Percentiles;

use crate::scenario::{LinkImpairment, Scenario};

/// The two daemons' sockets, their link through a relay with the scenario's impairment, and
/// a fresh random key for it: what both SITL runners (built-in and real ArduPilot) set up.
pub(crate) struct DaemonLink {
    pub drone_socket: UdpSocket,
    pub boat_socket: UdpSocket,
    /// The drone daemon's own address (the flood's target).
    pub drone_real: SocketAddr,
    /// Where each daemon sends to reach the other (the relay's sockets).
    pub drone_addr: SocketAddr,
    pub boat_addr: SocketAddr,
    pub key: Key,
    pub relay: tokio::task::JoinHandle<LinkTraffic>,
}

impl DaemonLink {
    pub(crate) async fn start(
        scenario: &Scenario,
        shutdown: CancellationToken,
    ) -> std::io::Result<Self> {
        let drone_socket = UdpSocket::bind("127.0.0.1:0").await?;
        let boat_socket = UdpSocket::bind("127.0.0.1:0").await?;
        let (drone_real, boat_real) = (drone_socket.local_addr()?, boat_socket.local_addr()?);
        // Each daemon talks to the relay, which forwards to the other with the scenario's
        // impairment; with none it forwards at once.
        let relay_for_boat = UdpSocket::bind("127.0.0.1:0").await?; // the boat sends here
        let relay_for_drone = UdpSocket::bind("127.0.0.1:0").await?; // the drone sends here
        let (drone_addr, boat_addr) = (relay_for_boat.local_addr()?, relay_for_drone.local_addr()?);
        let relay = tokio::spawn(relay(
            relay_for_boat,
            relay_for_drone,
            drone_real,
            boat_real,
            scenario.link.clone(),
            scenario.seed,
            shutdown,
        ));
        let mut key_bytes = [0u8; 32];
        rand::Rng::fill(&mut rand::rng(), &mut key_bytes[..]);
        Ok(Self {
            drone_socket,
            boat_socket,
            drone_real,
            drone_addr,
            boat_addr,
            // 32 random bytes: the length a key needs, so this cannot fail.
            key: Key::new(&key_bytes).map_err(std::io::Error::other)?,
            relay,
        })
    }
}

/// A thread sending junk datagrams to one address at a fixed rate, in 1 ms bursts: a third
/// of them random bytes, a third well-formed boat handshake datagrams sealed with a wrong key
/// (each costs the receiver an HMAC under its handshake key), a third random datagrams of 1400 bytes (a full Ethernet frame).
pub(crate) struct Flood {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: std::thread::JoinHandle<u64>,
}

impl Flood {
    pub(crate) fn start(to: SocketAddr, rate_hz: f64) -> std::io::Result<Self> {
        use std::sync::atomic::{AtomicBool, Ordering};
        let socket = std::net::UdpSocket::bind("127.0.0.1:0")?;
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            use rand::{Rng, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0xf100d);
            let wrong = Key::new(b"not the link key, an attacker's").expect("long enough");
            let junk: Vec<Vec<u8>> = (0..64)
                .map(|i| match i % 3 {
                    0 => (0..rng.random_range(1..256))
                        .map(|_| rng.random())
                        .collect(),
                    1 => {
                        let body: Vec<u8> = (0..rng.random_range(8..200))
                            .map(|_| rng.random())
                            .collect();
                        rendezvous_core::link::wire::seal_raw(
                            &wrong,
                            rendezvous_core::link::wire::Role::Boat as u8,
                            rendezvous_core::link::wire::HANDSHAKE_SESSION,
                            i,
                            &body,
                        )
                    }
                    _ => (0..1400).map(|_| rng.random()).collect(),
                })
                .collect();
            let start = std::time::Instant::now();
            let mut sent: u64 = 0;
            while !flag.load(Ordering::Relaxed) {
                let due = (start.elapsed().as_secs_f64() * rate_hz) as u64;
                while sent < due {
                    let _ = socket.send_to(&junk[(sent % 64) as usize], to);
                    sent += 1;
                }
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
            sent
        });
        Ok(Self { stop, thread })
    }

    /// Stops the flood; the datagrams sent.
    pub(crate) fn stop(self) -> u64 {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.thread.join().unwrap_or(0)
    }
}

/// What the relay carried one way: every datagram a daemon sent, what became of it, and the
/// radio's queue. Field names are a stable interface (`sitl --json` `link_traffic`).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct TrafficStats {
    pub datagrams: u64,
    pub bytes: u64,
    pub largest_bytes: u64,
    /// Bytes per second from the first datagram to the last.
    pub bytes_per_s: f64,
    /// The most bytes sent in any one second (windows from each datagram on).
    pub peak_bytes_per_s: u64,
    /// Lost on the way (`loss`, a lost radio frame, an outage).
    pub lost: u64,
    /// Dropped because the radio's buffer was full.
    pub queue_drops: u64,
    /// Time from the relay's receipt to the radio's start of transmission [ms] (0 without
    /// a radio).
    pub queue_delay_ms: Percentiles,
    /// Time on the air [ms]: the serialisation delay (0 without a radio).
    pub air_time_ms: Percentiles,
}

/// Both directions of the link between the daemons, as the relay saw them.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct LinkTraffic {
    pub drone_to_boat: TrafficStats,
    pub boat_to_drone: TrafficStats,
    /// The radio's air rate [kbit/s], if one was modelled.
    pub radio_kbps: Option<f64>,
    pub half_duplex: bool,
}

/// One direction's counts while the relay runs.
#[derive(Default)]
struct Tally {
    stats: TrafficStats,
    /// (arrival [s], bytes) of the last second's datagrams.
    window: std::collections::VecDeque<(f64, u64)>,
    first_s: Option<f64>,
    last_s: f64,
    queue_delays_ms: Vec<f64>,
    air_ms: Vec<f64>,
}

impl Tally {
    fn arrived(&mut self, t: f64, n: usize) {
        let s = &mut self.stats;
        s.datagrams += 1;
        s.bytes += n as u64;
        s.largest_bytes = s.largest_bytes.max(n as u64);
        self.first_s.get_or_insert(t);
        self.last_s = t;
        self.window.push_back((t, n as u64));
        while self.window.front().is_some_and(|(a, _)| t - a >= 1.0) {
            self.window.pop_front();
        }
        let second: u64 = self.window.iter().map(|(_, b)| b).sum();
        s.peak_bytes_per_s = s.peak_bytes_per_s.max(second);
    }

    fn finish(mut self) -> TrafficStats {
        let span = self.first_s.map_or(0.0, |f| self.last_s - f);
        if span > 0.0 {
            self.stats.bytes_per_s = self.stats.bytes as f64 / span;
        }
        self.stats.queue_delay_ms = Percentiles::of(&self.queue_delays_ms);
        self.stats.air_time_ms = Percentiles::of(&self.air_ms);
        self.stats
    }
}

/// The radio of `[link] bandwidth_kbps`: a transmit buffer per direction that empties at the
/// air rate, onto one channel (half duplex) or two.
struct Radio {
    bytes_per_s: f64,
    mtu: Option<usize>,
    overhead: usize,
    queue_bytes: usize,
    half_duplex: bool,
    /// When each direction's channel is free again [s] (both the same when half duplex).
    busy_until: [f64; 2],
    /// Bytes still waiting in each direction's buffer, with their transmit end [s].
    waiting: [std::collections::VecDeque<(f64, usize)>; 2],
}

impl Radio {
    fn new(link: &LinkImpairment) -> Option<Self> {
        Some(Self {
            bytes_per_s: link.bandwidth_kbps? * 1000.0 / 8.0,
            mtu: link.mtu_bytes,
            overhead: link.frame_overhead_bytes,
            queue_bytes: link.queue_bytes.unwrap_or(4096),
            half_duplex: link.half_duplex,
            busy_until: [0.0; 2],
            waiting: Default::default(),
        })
    }

    /// Frames a datagram of `n` bytes needs.
    fn frames(&self, n: usize) -> usize {
        self.mtu.map_or(1, |m| n.div_ceil(m).max(1))
    }

    /// A datagram of `n` bytes handed to direction `dir`'s radio at `t`: when its
    /// transmission starts and ends [s], or `None` if the buffer has no room.
    fn transmit(&mut self, dir: usize, t: f64, n: usize) -> Option<(f64, f64)> {
        let q = &mut self.waiting[dir];
        while q.front().is_some_and(|(end, _)| *end <= t) {
            q.pop_front();
        }
        let queued: usize = q.iter().map(|(_, b)| b).sum();
        if queued + n > self.queue_bytes {
            return None;
        }
        let air = (n + self.frames(n) * self.overhead) as f64 / self.bytes_per_s;
        let channel = if self.half_duplex { 0 } else { dir };
        let start = t.max(self.busy_until[channel]);
        let end = start + air;
        self.busy_until[channel] = end;
        if self.half_duplex {
            self.busy_until[1] = end;
        }
        self.waiting[dir].push_back((end, n));
        Some((start, end))
    }
}

/// Forwards boat → drone (arriving on `from_boat`) and drone → boat (on `from_drone`), each
/// datagram through the radio if one is modelled, delayed and possibly dropped; what it
/// carried when `shutdown` ends it.
async fn relay(
    from_boat: UdpSocket,
    from_drone: UdpSocket,
    drone: SocketAddr,
    boat: SocketAddr,
    link: LinkImpairment,
    seed: u64,
    shutdown: CancellationToken,
) -> LinkTraffic {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let start = tokio::time::Instant::now();
    let (mut a, mut b) = (vec![0u8; 65_536], vec![0u8; 65_536]);
    let from_drone = std::sync::Arc::new(from_drone);
    let from_boat = std::sync::Arc::new(from_boat);
    let mut radio = Radio::new(&link);
    // [drone → boat, boat → drone]
    let mut tally: [Tally; 2] = Default::default();
    loop {
        // Biased: on the simulated clock both sides can be ready at one instant, and the
        // order (hence each datagram's random draws) must not change from run to run.
        let (bytes, out, to, dir) = tokio::select! {
            biased;
            _ = shutdown.cancelled() => break,
            r = from_boat.recv_from(&mut a) => match r {
                Ok((n, _)) => (a[..n].to_vec(), from_drone.clone(), drone, 1),
                Err(_) => continue,
            },
            r = from_drone.recv_from(&mut b) => match r {
                Ok((n, _)) => (b[..n].to_vec(), from_boat.clone(), boat, 0),
                Err(_) => continue,
            },
        };
        let t = start.elapsed().as_secs_f64();
        let tl = &mut tally[dir];
        tl.arrived(t, bytes.len());
        let mut wait_s = 0.0;
        if let Some(r) = radio.as_mut() {
            let Some((begin, end)) = r.transmit(dir, t, bytes.len()) else {
                tl.stats.queue_drops += 1;
                continue;
            };
            tl.queue_delays_ms.push((begin - t) * 1e3);
            tl.air_ms.push((end - begin) * 1e3);
            wait_s = end - t;
        }
        if link.outages_s.iter().any(|&[a, b]| t >= a && t < b) {
            tl.stats.lost += 1;
            continue;
        }
        // Each radio frame is lost on its own, and the datagram with any of them.
        let frames = radio.as_ref().map_or(1, |r| r.frames(bytes.len()));
        if (0..frames).any(|_| link.loss > 0.0 && rng.random::<f64>() < link.loss) {
            tl.stats.lost += 1;
            continue;
        }
        let copies = if link.duplicate > 0.0 && rng.random::<f64>() < link.duplicate {
            2
        } else {
            1
        };
        for _ in 0..copies {
            let jitter = if link.jitter_ms > 0.0 {
                rng.random_range(0.0..link.jitter_ms)
            } else {
                0.0
            };
            let delay = std::time::Duration::from_secs_f64(wait_s + (link.delay_ms + jitter) / 1e3);
            // Sent from the socket the receiver knows as its peer, so replies come back here.
            if delay.is_zero() {
                let _ = out.send_to(&bytes, to).await;
            } else {
                let (out, bytes) = (out.clone(), bytes.clone());
                tokio::spawn(async move {
                    tokio::time::sleep(delay).await;
                    let _ = out.send_to(&bytes, to).await;
                });
            }
        }
    }
    let [d2b, b2d] = tally;
    LinkTraffic {
        drone_to_boat: d2b.finish(),
        boat_to_drone: b2d.finish(),
        radio_kbps: link.bandwidth_kbps,
        half_duplex: link.half_duplex,
    }
}
