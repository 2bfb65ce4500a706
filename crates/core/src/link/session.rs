//! The drone–boat link over UDP: the session handshake, clock offset, authentication, and
//! the mapping between the core's [`PeerMessage`] (local seconds) and the wire's [`Body`]
//! (sender µs).
//!
//! [`PeerSession`] is pure (bytes in, bytes and messages out, times given): the daemons own
//! the socket, pass what it reads to [`PeerSession::handle_datagram`] and send what
//! [`PeerSession::drain`] gives out.
//!
//! # Sessions (docs/wire.md, "Sessions")
//!
//! Each side offers a fresh random nonce in its `Hello` and echoes the newest nonce it has
//! heard from the other. A side holds a session once it has both nonces and proof that the
//! other has seen its own: a handshake datagram echoing its current nonce, or a datagram
//! that checks under the session key the two nonces give (HKDF-SHA256 from the pre-shared
//! key). Sequence numbers, the replay window and the clock offset belong to the session and
//! start afresh with it. A nonce that has opened a session is never offered again, so
//! nothing recorded in an earlier session or flight checks under a later one. A session is
//! only replaced when a new one is proven, so a replayed `Hello` changes nothing; the
//! replacement is reported (`take_peer_restart`) and the controllers treat it as a lost link.

use std::collections::VecDeque;

use rand::RngCore;
use rand::rngs::StdRng;
use serde::Serialize;
use tracing::{info, warn};

use crate::config::Config;
use crate::control::PeerMessage;
use crate::link::track::{Frames, MAX_TRACK_FRAMES, Track, TrackBook, TrackId};
use crate::link::wire::{
    self, Body, ClockOffset, HANDSHAKE_SESSION, Hello, Key, MAX_SENT_DATAGRAM, Nonce, ReplayWindow,
    Role, WireError,
};
use crate::plan::{PlanarState, TimedPlan};

/// Counters of what the link carried and dropped, by reason, and of its sessions.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct LinkStats {
    /// Datagrams accepted.
    pub received: u64,
    /// Datagrams queued for the socket.
    pub sent: u64,
    /// Bytes of every datagram queued for the socket (UDP payload: what a radio carries,
    /// less its own framing).
    pub bytes_sent: u64,
    /// Bytes of every datagram that arrived, accepted or refused.
    pub bytes_received: u64,
    /// The largest datagram queued and the largest that arrived [bytes]: over a path's MTU
    /// (1 500 on Ethernet and Wi-Fi, 1 280 at least on IPv6) IP fragments it.
    pub largest_sent_bytes: u64,
    pub largest_received_bytes: u64,
    pub rejected_oversized: u64,
    pub rejected_malformed: u64,
    pub rejected_version: u64,
    pub rejected_mac: u64,
    pub rejected_replay: u64,
    pub rejected_role: u64,
    pub rejected_handshake: u64,
    /// Peer times too far in our future or past (`failsafe.peer_time_margin_s`).
    pub rejected_time: u64,
    /// Datagrams of a session that is not this link's (an earlier flight, a peer before its
    /// restart, a stale handshake answer).
    pub rejected_session: u64,
    /// Tracks coded against one of the peer's this side does not hold: a copy sent again
    /// after its whole copy was lost (expected on a lossy link, the next whole copy follows);
    /// not in [`LinkStats::rejected`].
    pub rejected_reference: u64,
    /// Tracks sent decimated or cut to fit [`MAX_SENT_DATAGRAM`] beyond the interpolation
    /// tolerance (a plan's tail then less exact than its quanta).
    pub tracks_shrunk: u64,
    /// Sessions established, the first included.
    pub sessions: u64,
    /// Sessions that replaced an earlier one: the peer restarted (or lost its session).
    pub peer_restarts: u64,
}

impl LinkStats {
    /// All datagrams dropped as wrong: forged, malformed, replayed, out of place or time
    /// (a repeat unreadable for a lost whole copy, `rejected_reference`, is not wrong).
    pub fn rejected(&self) -> u64 {
        self.rejected_oversized
            + self.rejected_malformed
            + self.rejected_version
            + self.rejected_mac
            + self.rejected_replay
            + self.rejected_role
            + self.rejected_handshake
            + self.rejected_time
            + self.rejected_session
    }
}

/// What one accepted datagram meant to the daemon.
#[derive(Clone, Debug, PartialEq)]
pub enum Incoming {
    /// Control data for the controller, already in local time.
    Control(PeerMessage),
    /// The drone says it is done.
    Finished { landed: bool },
    /// The drone's frame origin (the shared frame), checked for plausibility.
    Origin(crate::mavlink::GeoOrigin),
    /// Handshake or clock traffic, handled inside the session.
    Internal,
}

/// An established session: its keys, numbering, replay window and clock.
#[derive(Clone, Debug)]
struct Session {
    own: Nonce,
    peer: Nonce,
    key: Key,
    id: u64,
    /// The next sequence number to send.
    seq: u64,
    replay: ReplayWindow,
    clock: ClockOffset,
    /// Plans each way (distributed, cascading).
    plans: TrackBook,
    /// The boat's input plans (centralised: the drone's, to the boat).
    inputs: TrackBook,
}

/// A session candidate: a peer nonce heard with our current offer, not yet proven.
#[derive(Clone, Debug)]
struct Candidate {
    peer: Nonce,
    key: Key,
    id: u64,
}

/// How many peer nonces the current offer keeps candidates for: a replayed `Hello` of an
/// earlier flight does not push out the peer's genuine one.
const CANDIDATES: usize = 4;

/// One end of the link.
#[derive(Clone, Debug)]
pub struct PeerSession {
    psk: Key,
    handshake_key: Key,
    role: Role,
    hello: Hello,
    rng: StdRng,
    /// Both ends run on one clock (the local simulation): no offset to estimate.
    shared_clock: bool,
    /// The nonce this side offers now: fresh, never part of an established session.
    offer: Nonce,
    /// Peer nonces heard with `offer`, newest last.
    candidates: VecDeque<Candidate>,
    session: Option<Session>,
    restarted: bool,
    pub stats: LinkStats,
    outbox: VecDeque<Vec<u8>>,
    /// Peer times more than this [µs] ahead of ours are refused (`failsafe.peer_time_margin_s`).
    future_margin_us: i64,
    /// Peer times older than this [µs] are refused: the longest plan plus the lost-link limits.
    max_age_us: i64,
}

/// Local time [s] as the link's microseconds (the driver's clock passes in seconds; on a
/// simulated clock both are whole milliseconds, and rounding keeps them so).
pub fn link_time_us(now_s: f64) -> i64 {
    (now_s * 1e6).round() as i64
}

impl PeerSession {
    /// `rng` draws the handshake nonces: the daemons seed it from the operating system
    /// (`rendezvous_daemon::peer::os_rng`), tests from a number.
    pub fn new(key: Key, role: Role, config: &Config, mut rng: StdRng) -> Self {
        let offer = nonce(&mut rng);
        Self {
            handshake_key: key.handshake(),
            psk: key,
            role,
            hello: Hello {
                algorithm: config.mpc.algorithm,
                horizon: config.horizon() as u32,
                ts_us: (config.ts() * 1e6).round() as u32,
                model_hash: super::model_hash(config),
            },
            rng,
            shared_clock: false,
            offer,
            candidates: VecDeque::new(),
            session: None,
            restarted: false,
            stats: LinkStats::default(),
            outbox: VecDeque::new(),
            future_margin_us: (config.failsafe.peer_time_margin_s * 1e6).round() as i64,
            max_age_us: ((config.horizon() as f64 * config.ts()
                + config.failsafe.max_link_delay_s
                + config.failsafe.peer_lost_after_s
                + config.failsafe.peer_time_margin_s)
                * 1e6)
                .round() as i64,
        }
    }

    /// Both ends share one clock (two sessions in one process: the local simulation): the
    /// peer's times are taken as ours, with no offset estimated from the probes (which still
    /// measure the round trip). For sessions established from now on.
    pub fn share_clock(&mut self) {
        self.shared_clock = true;
    }

    /// Whether a session stands and its clock offset is known.
    pub fn ready(&self) -> bool {
        self.session
            .as_ref()
            .is_some_and(|s| s.clock.offset_us().is_some())
    }

    /// Whether a session stands (the handshake has succeeded).
    pub fn agreed(&self) -> bool {
        self.session.is_some()
    }

    /// The current session's id, if one stands.
    pub fn session_id(&self) -> Option<u64> {
        self.session.as_ref().map(|s| s.id)
    }

    /// Peer clock minus ours [µs].
    pub fn offset_us(&self) -> Option<i64> {
        self.session.as_ref().and_then(|s| s.clock.offset_us())
    }

    /// One-way delay estimate [µs].
    pub fn one_way_delay_us(&self) -> Option<i64> {
        self.session
            .as_ref()
            .and_then(|s| s.clock.one_way_delay_us())
    }

    /// The nonce this side offers now (for tests and fuzz seeds that prove a candidate).
    #[cfg(feature = "fuzzing")]
    pub fn offer(&self) -> Nonce {
        self.offer
    }

    /// Whether a new session has replaced an earlier one since the last call: the peer
    /// restarted (or lost its session), and what it sent before is of another process.
    pub fn take_peer_restart(&mut self) -> bool {
        std::mem::take(&mut self.restarted)
    }

    /// Queues `body` in the current session (nothing without one): the controllers' and
    /// the mission's messages, and the clock probes.
    fn push(&mut self, body: &Body) {
        let Some(s) = self.session.as_mut() else {
            return;
        };
        let seq = s.seq;
        // Saturating: a session never sends 2⁶⁴ datagrams, but if one did, the repeated last
        // number would be refused as a replay — a lost link, not an overflow.
        s.seq = s.seq.saturating_add(1);
        let encoded = wire::encode(&s.key, self.role, s.id, seq, body);
        self.queue(encoded);
    }

    /// Queues a handshake datagram (under the handshake key, session 0).
    fn push_handshake(&mut self, body: &Body) {
        let encoded = wire::encode(&self.handshake_key, self.role, HANDSHAKE_SESSION, 0, body);
        self.queue(encoded);
    }

    /// Puts an encoded datagram in the outbox (a body that cannot be encoded is logged and
    /// not sent).
    fn queue(&mut self, encoded: Result<Vec<u8>, WireError>) {
        match encoded {
            Ok(bytes) => {
                let n = bytes.len() as u64;
                self.stats.sent += 1;
                self.stats.bytes_sent += n;
                self.stats.largest_sent_bytes = self.stats.largest_sent_bytes.max(n);
                self.outbox.push_back(bytes);
            }
            Err(e) => warn!(error = %e, "cannot encode a datagram; not sent"),
        }
    }

    /// Queues an arbitrary body in the current session, as a buggy or hostile key holder
    /// might send it (tests of what the receiver refuses).
    #[cfg(feature = "fuzzing")]
    pub fn push_body(&mut self, body: &Body) {
        self.push(body);
    }

    /// Signs raw payload bytes in the current session (handshake key without one) with the
    /// next sequence number unless `seq` is given: for fuzzing what lies behind the MAC.
    #[cfg(feature = "fuzzing")]
    pub fn seal_raw(&mut self, role_byte: u8, seq: Option<u64>, payload: &[u8]) -> Vec<u8> {
        match self.session.as_mut() {
            Some(s) => {
                let n = seq.unwrap_or(s.seq);
                s.seq = s.seq.max(n.saturating_add(1));
                wire::seal_raw(&s.key, role_byte, s.id, n, payload)
            }
            None => wire::seal_raw(
                &self.handshake_key,
                role_byte,
                HANDSHAKE_SESSION,
                seq.unwrap_or(0),
                payload,
            ),
        }
    }

    /// Periodic housekeeping at local time `now_us`: hello until a session stands, then a
    /// clock ping.
    pub fn handle_timer(&mut self, now_us: i64) {
        if self.session.is_none() {
            let hello = self.hello_body(Answer::None(now_us), None);
            self.push_handshake(&hello);
        }
        self.push(&Body::Ping { t1_us: now_us });
    }

    /// Our handshake datagram: a `Hello` probing the clock at `Answer::None`'s time, or an
    /// answer to the peer nonce `to`.
    fn hello_body(&self, answer: Answer, to: Option<Nonce>) -> Body {
        let (nonce, echo) = match (&self.session, to) {
            // The peer's nonce is the session's: it has not heard our answer yet.
            (Some(s), Some(to)) if to == s.peer => (s.own, Some(to)),
            (_, Some(to)) => (self.offer, Some(to)),
            (_, None) => (self.offer, self.candidates.back().map(|c| c.peer)),
        };
        let hello = self.hello.clone();
        match answer {
            Answer::None(t1_us) => Body::Hello {
                hello,
                nonce,
                echo,
                t1_us,
            },
            Answer::To { reason, pong_us } => Body::HelloAck {
                hello,
                nonce,
                echo,
                accepted: reason.is_empty(),
                reason,
                pong_us: Some(pong_us),
            },
        }
    }

    /// The drone's and the boat's nonce, in that order, from ours and the peer's.
    fn ordered<'a>(&self, own: &'a Nonce, peer: &'a Nonce) -> (&'a Nonce, &'a Nonce) {
        match self.role {
            Role::Drone => (own, peer),
            Role::Boat => (peer, own),
        }
    }

    /// Remembers `peer` as a candidate for our current offer; its index.
    fn add_candidate(&mut self, peer: Nonce) -> usize {
        if let Some(i) = self.candidates.iter().position(|c| c.peer == peer) {
            return i;
        }
        let (drone, boat) = self.ordered(&self.offer, &peer);
        let (key, id) = self.psk.session(drone, boat);
        if self.candidates.len() == CANDIDATES {
            self.candidates.pop_front();
        }
        self.candidates.push_back(Candidate { peer, key, id });
        self.candidates.len() - 1
    }

    /// Makes the candidate at `index` the session at local time `now_us`: the peer has shown
    /// it knows our offer. A fresh nonce is drawn for any later handshake; the first ping
    /// goes out at once (the peer's proof, and the clock offset one round trip on).
    fn establish(&mut self, index: usize, now_us: i64) {
        let Some(c) = self.candidates.remove(index) else {
            return;
        };
        if self.session.is_some() {
            warn!(session = %format!("{:016x}", c.id), "the peer opened a new session: it restarted");
            self.restarted = true;
            self.stats.peer_restarts += 1;
        } else {
            info!(session = %format!("{:016x}", c.id), "peer session established");
        }
        self.stats.sessions += 1;
        self.session = Some(Session {
            own: self.offer,
            peer: c.peer,
            key: c.key,
            id: c.id,
            seq: 0,
            replay: ReplayWindow::default(),
            clock: match self.shared_clock {
                true => ClockOffset::shared(),
                false => ClockOffset::default(),
            },
            plans: TrackBook::default(),
            inputs: TrackBook::default(),
        });
        self.offer = nonce(&mut self.rng);
        self.candidates.clear();
        self.push(&Body::Ping { t1_us: now_us });
    }

    /// Queues a control message from the controller (local time → our wire time). Plans
    /// and input plans go as tracks (docs/wire.md, "Tracks"), coded against the newest the
    /// peer has acknowledged.
    pub fn send(&mut self, msg: &PeerMessage) {
        let ts_us = i64::from(self.hello.ts_us);
        let Some(s) = self.session.as_mut() else {
            return;
        };
        let us = link_time_us;
        // A copy sent again refers to the last whole one for the slowest recent round trip
        // and two steps: by then the peer has acknowledged it, or it was lost and goes whole
        // again. (The best round trip would resend whole plans into a radio's queue that
        // delays every answer, and the queue would grow.)
        let patience_us = s.clock.slowest_round_trip_us().unwrap_or(0) + 2 * ts_us;
        let body = match msg {
            PeerMessage::UsvState {
                t_s,
                state,
                applied,
                following_t0_s,
            } => Body::BoatState {
                t_us: us(*t_s),
                state: (*state).into(),
                applied: [applied[0] as f32, applied[1] as f32],
                following_t0_us: following_t0_s.map(us),
                have: s.inputs.have(),
            },
            PeerMessage::UsvInputs { t0_s, inputs } => {
                let id = TrackId {
                    revision: 0,
                    t0_us: us(*t0_s),
                };
                let rows = inputs.iter().take(MAX_TRACK_FRAMES).map(|u| u.as_slice());
                let timing = (ts_us, id.t0_us, patience_us);
                let Some(track) = fitted(
                    &mut s.inputs,
                    &mut self.stats,
                    id,
                    rows,
                    &INPUT_QUANTA_UM,
                    timing,
                    |inputs| Body::BoatInputs {
                        t0_us: id.t0_us,
                        inputs,
                    },
                ) else {
                    return;
                };
                track
            }
            PeerMessage::Plan(p) => {
                let id = TrackId {
                    revision: p.revision,
                    t0_us: us(p.t0_s),
                };
                let rows: Vec<[f64; 4]> = p
                    .states
                    .iter()
                    .take(MAX_TRACK_FRAMES)
                    .map(|x| [x.px, x.py, x.vx, x.vy])
                    .collect();
                let have = s.plans.have();
                let (sent_us, committed_until_us) = (us(p.sent_s), us(p.committed_until_s));
                let (revision, answers) = (p.revision, p.answers);
                let Some(body) = fitted(
                    &mut s.plans,
                    &mut self.stats,
                    id,
                    rows.iter().map(|r| r.as_slice()),
                    &STATE_QUANTA_UM,
                    (ts_us, sent_us, patience_us),
                    |states| Body::Plan {
                        t0_us: id.t0_us,
                        sent_us,
                        committed_until_us,
                        revision,
                        answers,
                        have,
                        states,
                    },
                ) else {
                    return;
                };
                body
            }
            PeerMessage::Deck(d) => Body::Deck {
                t_us: us(d.t_s),
                mean_m: d.mean_m as f32,
                z_m: d.z_m as f32,
                vz_mps: d.vz_mps as f32,
                omega_rps: d.omega_rps as f32,
                sigma_m: d.sigma_m as f32,
            },
            PeerMessage::Vessel(v) => Body::Vessel {
                t_us: us(v.t_s),
                state: v.state.into(),
                turn_rps: v.turn_rps as f32,
                sigma_m: v.sigma_m as f32,
                sigma_rate_mps: v.sigma_rate_mps as f32,
            },
        };
        self.push(&body);
    }

    /// Queues the shared frame's origin (the drone's local-frame origin).
    pub fn send_origin(&mut self, o: crate::mavlink::GeoOrigin) {
        self.push(&Body::Origin {
            lat_e7: o.lat_e7,
            lon_e7: o.lon_e7,
            alt_mm: o.alt_mm,
        });
    }

    /// Queues the end-of-mission notice.
    pub fn send_finished(&mut self, landed: bool) {
        self.push(&Body::Finished { landed });
    }

    /// Datagrams to put on the socket, in order.
    pub fn drain(&mut self) -> std::collections::vec_deque::Drain<'_, Vec<u8>> {
        self.outbox.drain(..)
    }

    /// The next datagram to put on the socket, if one is queued.
    pub fn poll_transmit(&mut self) -> Option<Vec<u8>> {
        self.outbox.pop_front()
    }

    /// Takes one received datagram at local time `now_us`. Rejections are counted, logged at
    /// debug level by the caller if wanted, and never stop the session.
    pub fn handle_datagram(&mut self, now_us: i64, bytes: &[u8]) -> Result<Incoming, WireError> {
        let n = bytes.len() as u64;
        self.stats.bytes_received += n;
        self.stats.largest_received_bytes = self.stats.largest_received_bytes.max(n);
        let result = self.open(now_us, bytes);
        if let Err(e) = &result {
            self.count(e);
        }
        result
    }

    /// Authenticates `bytes` under the key its header names, then acts on it.
    fn open(&mut self, now_us: i64, bytes: &[u8]) -> Result<Incoming, WireError> {
        let header = wire::header(bytes)?;
        if header.role == self.role {
            return Err(WireError::Role(header.role as u8));
        }
        if header.session == HANDSHAKE_SESSION {
            let d = wire::decode(&self.handshake_key, bytes)?;
            self.stats.received += 1;
            return self.handshake(now_us, d.body);
        }
        // The current session's, or a candidate's: that proves the peer holds our offer.
        let d = match self.session.as_ref().filter(|s| s.id == header.session) {
            Some(s) => wire::decode(&s.key, bytes)?,
            None => {
                let Some(i) = self.candidates.iter().position(|c| c.id == header.session) else {
                    return Err(WireError::Session(header.session));
                };
                let d = wire::decode(&self.candidates[i].key, bytes)?;
                self.establish(i, now_us);
                d
            }
        };
        let Some(s) = self.session.as_mut() else {
            return Err(WireError::Session(header.session));
        };
        s.replay.accept(d.seq)?;
        self.stats.received += 1;
        self.act(now_us, d.body)
    }

    /// A handshake datagram (authenticated under the handshake key).
    fn handshake(&mut self, now_us: i64, body: Body) -> Result<Incoming, WireError> {
        let (hello, nonce, echo, answer, probe) = match body {
            Body::Hello {
                hello,
                nonce,
                echo,
                t1_us,
            } => (hello, nonce, echo, None, Some(t1_us)),
            Body::HelloAck {
                hello,
                nonce,
                echo,
                accepted,
                reason,
                pong_us,
            } => (hello, nonce, echo, Some((accepted, reason, pong_us)), None),
            _ => {
                return Err(WireError::Handshake(
                    "mission or control data outside a session".into(),
                ));
            }
        };
        let (ours, why) = self.compare(&hello);
        let refused = match &answer {
            _ if !ours => Some(why.clone()),
            Some((false, reason, _)) => Some(reason.clone()),
            _ => None,
        };
        if let Some(t1_us) = probe {
            // Every hello is answered, a refusal with its reason, and its clock probe too.
            let reason = if ours { String::new() } else { why };
            let pong_us = [t1_us, now_us, now_us];
            let ack = self.hello_body(Answer::To { reason, pong_us }, Some(nonce));
            self.push_handshake(&ack);
        }
        if let Some(reason) = refused {
            warn!(%reason, "peer handshake refused: configurations differ");
            return Err(WireError::Handshake(reason));
        }
        if self.session.as_ref().is_some_and(|s| s.peer == nonce) {
            // The peer's nonce is the session's: a repeat, answered above if need be.
            return Ok(Incoming::Internal);
        }
        let i = self.add_candidate(nonce);
        if echo == Some(self.offer) {
            self.establish(i, now_us);
            // An answer echoing our offer answers one of its hellos: its clock probe is
            // fresh, so the session is ready at once. Our first datagram in it answers the
            // answer as a pong (the answer's transmit time as t1), which gives the peer its
            // clock sample with its proof: both ready without a further round trip.
            if let Some((_, _, Some([t1, t2, t3]))) = answer
                && let Some(s) = self.session.as_mut()
            {
                s.clock.add(t1, t2, t3, now_us);
                self.push(&Body::Pong {
                    t1_us: t3,
                    t2_us: now_us,
                    t3_us: now_us,
                });
            }
        } else if answer.is_some() && self.session.is_none() {
            // An answer to an offer we no longer make (or never made): a stale or replayed one.
            return Err(WireError::Session(HANDSHAKE_SESSION));
        }
        Ok(Incoming::Internal)
    }

    /// A datagram of the current session.
    fn act(&mut self, now_us: i64, body: Body) -> Result<Incoming, WireError> {
        let Some(s) = self.session.as_mut() else {
            return Err(WireError::Handshake("no session".into()));
        };
        let offset = s.clock.offset_us();
        // Peer µs → our seconds.
        let local = |t_us: i64| offset.map(|o| t_us.saturating_sub(o) as f64 * 1e-6);
        match body {
            Body::Hello { .. } | Body::HelloAck { .. } => Err(WireError::Handshake(
                "a handshake datagram inside a session".into(),
            )),
            Body::Ping { t1_us } => {
                self.push(&Body::Pong {
                    t1_us,
                    t2_us: now_us,
                    t3_us: now_us,
                });
                Ok(Incoming::Internal)
            }
            Body::Pong {
                t1_us,
                t2_us,
                t3_us,
            } => {
                s.clock.add(t1_us, t2_us, t3_us, now_us);
                Ok(Incoming::Internal)
            }
            Body::Finished { landed } => Ok(Incoming::Finished { landed }),
            Body::Origin {
                lat_e7,
                lon_e7,
                alt_mm,
            } => {
                let o = crate::mavlink::GeoOrigin {
                    lat_e7,
                    lon_e7,
                    alt_mm,
                };
                if o.is_valid() {
                    Ok(Incoming::Origin(o))
                } else {
                    Err(WireError::Body(format!("implausible origin {o:?}")))
                }
            }
            body => {
                if let Some(o) = offset {
                    self.check_times(&body, now_us.saturating_add(o))?;
                }
                let Some(s) = self.session.as_mut() else {
                    return Err(WireError::Handshake("no session".into()));
                };
                let Some(msg) = control_message(body, s, local)? else {
                    // No clock offset yet: the data's age is unknown, so it is not used.
                    return Ok(Incoming::Internal);
                };
                Ok(Incoming::Control(msg))
            }
        }
    }

    /// Every time in a control body against `now_peer_us` (our time now on the peer's
    /// clock): none more than the margin ahead, none older than the longest plan plus the
    /// lost-link limits (a commitment may lie ahead by that much). A time in the future froze
    /// the drone's "newer than" rule on it; a huge age made shift loops run for ever.
    fn check_times(&self, body: &Body, now_peer_us: i64) -> Result<(), WireError> {
        let (future, age) = (self.future_margin_us, self.max_age_us);
        let check = |field: &'static str, t_us: i64, ahead_us: i64| {
            let d = t_us.saturating_sub(now_peer_us);
            if d > ahead_us || d < -age {
                Err(WireError::Time {
                    field,
                    offset_ms: d / 1000,
                })
            } else {
                Ok(())
            }
        };
        match body {
            Body::BoatState {
                t_us,
                following_t0_us,
                ..
            } => {
                check("t", *t_us, future)?;
                following_t0_us.map_or(Ok(()), |t| check("following_t0", t, future))
            }
            Body::BoatInputs { t0_us, .. } => check("t0", *t0_us, future),
            Body::Plan {
                t0_us,
                sent_us,
                committed_until_us,
                ..
            } => {
                check("t0", *t0_us, future)?;
                check("sent", *sent_us, future)?;
                check("committed_until", *committed_until_us, age)
            }
            Body::Deck { t_us, .. } | Body::Vessel { t_us, .. } => check("t", *t_us, future),
            _ => Ok(()),
        }
    }

    fn compare(&self, h: &Hello) -> (bool, String) {
        let o = &self.hello;
        let reason = if h.algorithm != o.algorithm {
            format!("algorithm {} here, {} there", o.algorithm, h.algorithm)
        } else if h.horizon != o.horizon {
            format!("horizon {} here, {} there", o.horizon, h.horizon)
        } else if h.ts_us != o.ts_us {
            format!("sampling time {} µs here, {} µs there", o.ts_us, h.ts_us)
        } else if h.model_hash != o.model_hash {
            format!(
                "model parameters differ (hash {:016x} here, {:016x} there)",
                o.model_hash, h.model_hash
            )
        } else {
            return (true, String::new());
        };
        (false, reason)
    }

    fn count(&mut self, e: &WireError) {
        let s = &mut self.stats;
        match e {
            WireError::Oversized(_) => s.rejected_oversized += 1,
            WireError::Version(_) => s.rejected_version += 1,
            WireError::BadMac => s.rejected_mac += 1,
            WireError::Replay(_) => s.rejected_replay += 1,
            WireError::Role(_) => s.rejected_role += 1,
            WireError::Handshake(_) => s.rejected_handshake += 1,
            WireError::Time { .. } => s.rejected_time += 1,
            WireError::Session(_) => s.rejected_session += 1,
            WireError::Reference(_) => s.rejected_reference += 1,
            WireError::Truncated(_)
            | WireError::BadMagic(_)
            | WireError::Length { .. }
            | WireError::Body(_)
            | WireError::ShortKey(_)
            | WireError::Track(_)
            | WireError::NonFinite(_) => s.rejected_malformed += 1,
        }
    }
}

/// Quanta of a plan's states on the wire: 1 mm and 1 mm/s (f32 before version 5: finer
/// within 16 km, coarser beyond).
const STATE_QUANTA_UM: [u32; 4] = [1000; 4];
/// Quanta of an input plan: 1 mm/s².
const INPUT_QUANTA_UM: [u32; 2] = [1000; 2];
/// Frames at the start of a track that are always knots: its first second at 20 Hz.
const DENSE_FRAMES: usize = 20;
/// Largest interpolation error [quanta] a track is decimated with unasked.
const INTERPOLATION_TOLERANCE: i64 = 2;

/// The body `make` builds around our track `id` of `rows`: coded against the newest of ours
/// the peer acknowledged in `book`, decimated as far as the interpolation stays within
/// [`INTERPOLATION_TOLERANCE`], and further, then cut (the receiver extrapolates past a plan's
/// end), until its datagram fits [`MAX_SENT_DATAGRAM`]. Records what the peer will hold.
/// `None` (logged) if the rows cannot be quantised.
fn fitted<'a>(
    book: &mut TrackBook,
    stats: &mut LinkStats,
    id: TrackId,
    rows: impl IntoIterator<Item = &'a [f64]>,
    quanta_um: &[u32],
    (ts_us, now_us, patience_us): (i64, i64, i64),
    make: impl Fn(Track) -> Body,
) -> Option<Body> {
    let frames = match Frames::quantise(rows, quanta_um) {
        Ok(f) => f,
        Err(e) => {
            warn!(error = %e, "cannot quantise a track; not sent");
            return None;
        }
    };
    let len = frames.len();
    let easy = [8, 4, 2]
        .into_iter()
        .find(|&st| {
            Track::interpolation_error(&frames, DENSE_FRAMES, st) <= INTERPOLATION_TOLERANCE
        })
        .unwrap_or(1);
    let mut attempts = vec![(len, DENSE_FRAMES, easy)];
    attempts.extend(
        [2, 4, 8, 16, 32]
            .into_iter()
            .filter(|&st| st > easy)
            .map(|st| (len, DENSE_FRAMES, st)),
    );
    attempts.extend(
        std::iter::successors(Some(len / 2), |n| (*n > 1).then_some(n / 2))
            .map(|n| (n.max(1), 1, 32)),
    );
    for (i, (n, dense, stride)) in attempts.into_iter().enumerate() {
        let cut = frames.truncated(n);
        let reference = book.reference(id, ts_us, now_us, patience_us);
        let Ok((track, received)) = Track::encode(&cut, dense, stride, reference) else {
            continue;
        };
        let referred = track.reference.map(|r| r.id);
        let body = make(track);
        if wire::encoded_len(&body).is_ok_and(|l| l <= MAX_SENT_DATAGRAM) {
            if i > 0 {
                stats.tracks_shrunk += 1;
            }
            book.sent(id, received, referred, now_us);
            return Some(body);
        }
    }
    warn!(frames = len, "a track does not fit a datagram; not sent");
    None
}

/// What a handshake datagram is: a hello (its clock probe's transmit time), or an answer
/// (the refusal's reason, empty if accepted; the answered probe).
enum Answer {
    None(i64),
    To { reason: String, pong_us: [i64; 3] },
}

/// A fresh handshake nonce.
fn nonce(rng: &mut StdRng) -> Nonce {
    let mut n = Nonce::default();
    rng.fill_bytes(&mut n);
    n
}

/// The controller's message in a control body: first the acknowledgements are taken and
/// the tracks decoded against what the session holds (and kept, whether or not the clock is
/// known yet); `None` while the clock offset is unknown.
fn control_message(
    body: Body,
    s: &mut Session,
    local: impl Fn(i64) -> Option<f64>,
) -> Result<Option<PeerMessage>, WireError> {
    let frames = match &body {
        Body::BoatState { have, .. } => {
            s.inputs.acknowledged(*have);
            None
        }
        Body::BoatInputs { t0_us, inputs } => {
            let id = TrackId {
                revision: 0,
                t0_us: *t0_us,
            };
            Some(s.inputs.receive(id, inputs, INPUT_QUANTA_UM.len())?)
        }
        Body::Plan {
            t0_us,
            revision,
            have,
            states,
            ..
        } => {
            s.plans.acknowledged(*have);
            let id = TrackId {
                revision: *revision,
                t0_us: *t0_us,
            };
            Some(s.plans.receive(id, states, STATE_QUANTA_UM.len())?)
        }
        _ => None,
    };
    Ok(message(body, frames, local))
}

/// The controller's message in a control body whose track (if any) is `frames`, its times
/// mapped by `local` (`None` if any cannot be).
fn message(
    body: Body,
    frames: Option<Frames>,
    local: impl Fn(i64) -> Option<f64>,
) -> Option<PeerMessage> {
    Some(match body {
        Body::BoatState {
            t_us,
            state,
            applied,
            following_t0_us,
            have: _,
        } => PeerMessage::UsvState {
            t_s: local(t_us)?,
            state: state.into(),
            applied: [applied[0].into(), applied[1].into()],
            following_t0_s: match following_t0_us {
                Some(t) => Some(local(t)?),
                None => None,
            },
        },
        Body::BoatInputs { t0_us, .. } => PeerMessage::UsvInputs {
            t0_s: local(t0_us)?,
            inputs: frames?.rows::<2>().collect(),
        },
        Body::Plan {
            t0_us,
            sent_us,
            committed_until_us,
            revision,
            answers,
            ..
        } => PeerMessage::Plan(TimedPlan {
            t0_s: local(t0_us)?,
            sent_s: local(sent_us)?,
            committed_until_s: local(committed_until_us)?,
            revision,
            answers,
            states: frames?
                .rows::<4>()
                .map(|[px, py, vx, vy]| PlanarState::new(px, py, vx, vy))
                .collect(),
        }),
        Body::Deck {
            t_us,
            mean_m,
            z_m,
            vz_mps,
            omega_rps,
            sigma_m,
        } => PeerMessage::Deck(crate::heave::DeckMotion {
            t_s: local(t_us)?,
            mean_m: mean_m.into(),
            z_m: z_m.into(),
            vz_mps: vz_mps.into(),
            omega_rps: omega_rps.into(),
            sigma_m: sigma_m.into(),
        }),
        Body::Vessel {
            t_us,
            state,
            turn_rps,
            sigma_m,
            sigma_rate_mps,
        } => PeerMessage::Vessel(crate::vessel::VesselEstimate {
            t_s: local(t_us)?,
            state: state.into(),
            turn_rps: turn_rps.into(),
            sigma_m: sigma_m.into(),
            sigma_rate_mps: sigma_rate_mps.into(),
        }),
        _ => return None,
    })
}
