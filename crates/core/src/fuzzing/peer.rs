//! The `peer_datagram` fuzz target's world (`fuzz/fuzz_targets/peer_datagram.rs`; the
//! committed corpus is replayed by `tests/it/fuzz_corpus.rs`).
//!
//! Each input is a sequence of datagrams into a **fresh** world — a drone and a boat link
//! that have just completed their handshake (fixed nonces), and the two controllers behind
//! them — so a crash reproduces from its saved input alone. The links answer each other
//! (acks, pongs) between the fuzzer's datagrams, so a forged hello can open a candidate the
//! other side then proves, and the restart path is reached.
//!
//! Input: records `[op] [n] [n bytes]` until the input ends.
//! - `op & 1`: the destination (0 the drone, 1 the boat).
//! - `(op >> 1) & 3`: how the bytes are sent — 0 as they are; 1 signed in the current session
//!   by the destination's peer, with its next sequence number; 2 signed under the handshake
//!   key; 3 signed in the session with the sequence number in the first 8 bytes.
//! - `op >> 3`: time that passes first, in 20 ms units (the links' 0.5 s timer runs).

use std::sync::OnceLock;

use rand::SeedableRng;
use rand::rngs::StdRng;

use crate::config::{Algorithm, Config};
use crate::control::boat::UsvController;
use crate::control::drone::UavController;
use crate::control::{ControlParams, DriverOptions, PeerMessage};
use crate::link::wire::{Key, Role, WireError};
use crate::link::{Incoming, PeerSession};

/// How far one input's datagrams got, summed over its records.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Coverage {
    /// Datagrams the fuzzer sent.
    pub datagrams: u64,
    /// Passed the MAC and reached the body decoder.
    pub authenticated: u64,
    /// Decoded and taken by the session (accepted, or refused by the session's own rules:
    /// replay, time, handshake).
    pub session: u64,
    /// Reached a controller.
    pub controllers: u64,
    /// Sessions that replaced another (a restart).
    pub restarts: u64,
}

impl std::ops::AddAssign for Coverage {
    fn add_assign(&mut self, o: Self) {
        self.datagrams += o.datagrams;
        self.authenticated += o.authenticated;
        self.session += o.session;
        self.controllers += o.controllers;
        self.restarts += o.restarts;
    }
}

struct World {
    config: &'static Config,
    links: [PeerSession; 2],
    uav: Option<UavController>,
    usv: Option<UsvController>,
    now_us: i64,
    next_timer_us: i64,
    coverage: Coverage,
}

const DRONE: usize = 0;
const BOAT: usize = 1;
const TIMER_US: i64 = 500_000;

impl World {
    /// A copy of the world just after the handshake (made once: the same every input).
    fn new() -> Self {
        static LINKS: OnceLock<[PeerSession; 2]> = OnceLock::new();
        let links = LINKS.get_or_init(|| {
            let config = config();
            let link =
                |role, seed| PeerSession::new(key(), role, config, StdRng::seed_from_u64(seed));
            let mut w = Self::with_links([link(Role::Drone, 1), link(Role::Boat, 2)]);
            w.links[DRONE].handle_timer(0);
            w.links[BOAT].handle_timer(0);
            for _ in 0..4 {
                w.exchange();
            }
            debug_assert!(w.links[DRONE].ready() && w.links[BOAT].ready());
            w.links
        });
        Self::with_links(links.clone())
    }

    fn with_links(links: [PeerSession; 2]) -> Self {
        Self {
            config: config(),
            links,
            uav: None,
            usv: None,
            now_us: 0,
            next_timer_us: TIMER_US,
            coverage: Coverage::default(),
        }
    }

    fn params(&self) -> Option<ControlParams> {
        static PARAMS: OnceLock<Option<ControlParams>> = OnceLock::new();
        PARAMS
            .get_or_init(|| {
                let driver = DriverOptions {
                    solver_time_limit: false,
                    stopwatch: None,
                };
                ControlParams::new(self.config, driver).ok()
            })
            .clone()
    }

    /// Delivers what the links have queued to each other, once.
    fn exchange(&mut self) {
        for from in [DRONE, BOAT] {
            let out: Vec<_> = self.links[from].drain().collect();
            for d in out {
                self.deliver(1 - from, &d, false);
            }
        }
    }

    /// Hands `bytes` to link `to`; what it yields goes to its controller.
    fn deliver(&mut self, to: usize, bytes: &[u8], fuzzed: bool) {
        let r = self.links[to].handle_datagram(self.now_us, bytes);
        let restarted = self.links[to].take_peer_restart();
        if !fuzzed {
            if let Ok(Incoming::Control(m)) = r {
                self.control(to, m);
            }
            return;
        }
        let c = &mut self.coverage;
        c.datagrams += 1;
        c.restarts += u64::from(restarted);
        let (authenticated, session) = match &r {
            Ok(_) => (true, true),
            Err(WireError::Replay(_) | WireError::Time { .. } | WireError::Handshake(_)) => {
                (true, true)
            }
            Err(WireError::Session(0)) => (true, true),
            Err(WireError::Body(_) | WireError::NonFinite(_)) => (true, false),
            Err(_) => (false, false),
        };
        c.authenticated += u64::from(authenticated);
        c.session += u64::from(session);
        if restarted {
            match to {
                DRONE => self.uav.as_mut().map(UavController::handle_peer_restart),
                _ => self.usv.as_mut().map(UsvController::handle_peer_restart),
            };
        }
        if let Ok(Incoming::Control(m)) = r {
            self.coverage.controllers += 1;
            self.control(to, m);
        }
    }

    /// A control message for the controller behind link `to` (built on first use).
    fn control(&mut self, to: usize, m: PeerMessage) {
        if to == DRONE {
            if self.uav.is_none() {
                self.uav = self.params().and_then(|p| UavController::new(p).ok());
            }
            if let Some(uav) = self.uav.as_mut() {
                uav.handle_peer(m);
            }
        } else {
            if self.usv.is_none() {
                self.usv = self.params().and_then(|p| UsvController::new(p).ok());
            }
            if let Some(usv) = self.usv.as_mut() {
                usv.handle_peer(m);
            }
        }
    }

    fn advance(&mut self, us: i64) {
        self.now_us += us;
        while self.now_us >= self.next_timer_us {
            self.next_timer_us += TIMER_US;
            for l in &mut self.links {
                l.handle_timer(self.now_us);
            }
        }
    }
}

/// The world's configuration (read once: it is input, not state): the default, distributed.
fn config() -> &'static Config {
    static CONFIG: OnceLock<Config> = OnceLock::new();
    CONFIG.get_or_init(|| {
        let mut c = Config::default();
        c.mpc.algorithm = Algorithm::Distributed;
        c
    })
}

fn key() -> Key {
    // Invariant: a 32-byte key is long enough.
    Key::new(&[7u8; 32]).expect("32-byte key")
}

/// The handshake key derived from [`key`] (once: HKDF is not free per record).
fn handshake_key() -> &'static Key {
    static KEY: OnceLock<Key> = OnceLock::new();
    KEY.get_or_init(|| key().handshake())
}

/// Runs one fuzz input in a fresh world: never panics, whatever the bytes.
pub fn run(data: &[u8]) -> Coverage {
    let mut w = World::new();
    let mut rest = data;
    while let [op, n, tail @ ..] = rest {
        let n = (*n as usize).min(tail.len());
        let (payload, tail) = tail.split_at(n);
        rest = tail;
        w.advance(i64::from(op >> 3) * 20_000);
        let to = usize::from(op & 1);
        let from = 1 - to;
        let role = if from == DRONE {
            Role::Drone
        } else {
            Role::Boat
        } as u8;
        let bytes = match (op >> 1) & 3 {
            0 => payload.to_vec(),
            1 => w.links[from].seal_raw(role, None, payload),
            2 => crate::link::wire::seal_raw(
                handshake_key(),
                role,
                crate::link::wire::HANDSHAKE_SESSION,
                0,
                payload,
            ),
            _ => {
                let (seq, body) = payload.split_at(payload.len().min(8));
                let mut s = [0u8; 8];
                s[..seq.len()].copy_from_slice(seq);
                w.links[from].seal_raw(role, Some(u64::from_le_bytes(s)), body)
            }
        };
        w.deliver(to, &bytes, true);
        w.exchange();
    }
    w.coverage
}

/// Seed inputs: one genuine body of each kind, signed each way, and a hello that proves a
/// new candidate to the boat (a drone restart). The corpus starts from these;
/// `tests/it/fuzz_corpus.rs` writes them with `--ignored`.
pub fn seeds() -> Vec<Vec<u8>> {
    use crate::link::track::{Frames, Track, TrackId};
    use crate::link::wire::{Body, Hello, WireState};
    let config = config();
    let hello = Hello {
        algorithm: config.mpc.algorithm,
        horizon: config.horizon() as u32,
        ts_us: (config.ts() * 1e6).round() as u32,
        model_hash: crate::link::model_hash(config),
    };
    let state = WireState([1.0, 2.0, 0.5, -0.5]);
    // Invariant: these rows are finite, short and of 4 and 2 channels of valid quanta.
    let track = |rows: &[&[f64]], quanta: &[u32]| {
        let f = Frames::quantise(rows.iter().copied(), quanta).expect("valid rows");
        Track::encode(&f, 2, 2, None).expect("valid track").0
    };
    let states = track(&[[1.0, 2.0, 0.5, -0.5].as_slice(); 8], &[1000; 4]);
    let inputs = track(&[[0.1, 0.2].as_slice(); 8], &[1000; 2]);
    let plan = Body::Plan {
        t0_us: 500_000,
        sent_us: 500_000,
        committed_until_us: 600_000,
        revision: 1,
        answers: 0,
        have: Some(TrackId {
            revision: 2,
            t0_us: 450_000,
        }),
        states,
    };
    let bodies = [
        (0u8, plan.clone()),
        (1, plan.clone()),
        (
            0,
            Body::BoatState {
                t_us: 500_000,
                state,
                applied: [0.1, 0.2],
                following_t0_us: None,
                have: None,
            },
        ),
        (
            1,
            Body::BoatInputs {
                t0_us: 500_000,
                inputs,
            },
        ),
        (
            0,
            Body::Deck {
                t_us: 500_000,
                mean_m: 0.0,
                z_m: 0.2,
                vz_mps: 0.1,
                omega_rps: 0.8,
                sigma_m: 0.01,
            },
        ),
        (
            0,
            Body::Vessel {
                t_us: 500_000,
                state: WireState([30.0, 15.0, 3.0, 0.0]),
                turn_rps: 0.03,
                sigma_m: 0.02,
                sigma_rate_mps: 0.07,
            },
        ),
        (1, Body::Finished { landed: true }),
        (
            1,
            Body::Origin {
                lat_e7: 593_497_000,
                lon_e7: 180_788_000,
                alt_mm: 1_500,
            },
        ),
        (0, Body::Ping { t1_us: 5 }),
        (
            1,
            Body::Hello {
                hello: hello.clone(),
                nonce: [9; 16],
                echo: None,
                t1_us: 400_000,
            },
        ),
        (
            0,
            Body::HelloAck {
                hello: hello.clone(),
                nonce: [8; 16],
                echo: Some([9; 16]),
                accepted: true,
                reason: String::new(),
                pong_us: Some([0, 400_000, 400_000]),
            },
        ),
        // A restarted drone's hello that echoes the boat's current offer: a new session.
        (
            1,
            Body::Hello {
                hello,
                nonce: [5; 16],
                echo: Some(World::new().links[BOAT].offer()),
                t1_us: 400_000,
            },
        ),
    ];
    bodies
        .iter()
        .map(|(to, body)| {
            // Invariant: these bodies are far below the datagram limit.
            let payload = postcard::to_stdvec(body).expect("encodes");
            let how = if matches!(body, Body::Hello { .. } | Body::HelloAck { .. }) {
                2
            } else {
                1
            };
            let mut input = vec![(25 << 3) | (how << 1) | to, payload.len() as u8];
            input.extend_from_slice(&payload);
            input
        })
        .collect()
}
