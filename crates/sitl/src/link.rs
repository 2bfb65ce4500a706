//! The drone–boat link of a SITL flight: both daemons' sockets, a fresh random key, and a
//! relay between them that applies the scenario's impairment (delay, jitter, loss,
//! duplication, outages); and the junk flood `bench flood` aims at the drone's port.

use std::net::SocketAddr;

use tokio::net::UdpSocket;
use tokio_util::sync::CancellationToken;

use rendezvous_core::link::wire::Key;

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
    pub relay: tokio::task::JoinHandle<()>,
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

/// Forwards boat → drone (arriving on `from_boat`) and drone → boat (on `from_drone`), each
/// datagram delayed and possibly dropped.
async fn relay(
    from_boat: UdpSocket,
    from_drone: UdpSocket,
    drone: SocketAddr,
    boat: SocketAddr,
    link: LinkImpairment,
    seed: u64,
    shutdown: CancellationToken,
) {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let start = tokio::time::Instant::now();
    let (mut a, mut b) = (vec![0u8; 65_536], vec![0u8; 65_536]);
    let from_drone = std::sync::Arc::new(from_drone);
    let from_boat = std::sync::Arc::new(from_boat);
    loop {
        // Biased: on the simulated clock both sides can be ready at one instant, and the
        // order (hence each datagram's random draws) must not change from run to run.
        let (bytes, out, to) = tokio::select! {
            biased;
            _ = shutdown.cancelled() => return,
            r = from_boat.recv_from(&mut a) => match r {
                Ok((n, _)) => (a[..n].to_vec(), from_drone.clone(), drone),
                Err(_) => continue,
            },
            r = from_drone.recv_from(&mut b) => match r {
                Ok((n, _)) => (b[..n].to_vec(), from_boat.clone(), boat),
                Err(_) => continue,
            },
        };
        let t = start.elapsed().as_secs_f64();
        if link.outages_s.iter().any(|&[a, b]| t >= a && t < b) {
            continue;
        }
        if link.loss > 0.0 && rng.random::<f64>() < link.loss {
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
            let delay = std::time::Duration::from_secs_f64((link.delay_ms + jitter) / 1e3);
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
}
