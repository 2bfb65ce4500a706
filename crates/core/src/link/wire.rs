//! The drone–boat wire format: versioned, authenticated, sequence-numbered UDP datagrams.
//!
//! Layout (all integers little-endian; docs/wire.md has the rationale):
//!
//! ```text
//! offset  size  field
//! 0       2     magic "RZ"
//! 2       1     version (6)
//! 3       1     sender role (1 = drone, 2 = boat)
//! 4       8     session id (0: a handshake datagram, under the handshake key)
//! 12      8     sequence number: 0 for the session's first datagram, +1 per datagram
//! 20      2     body length B
//! 22      B     body: postcard encoding of [`Body`]
//! 22+B    16    HMAC-SHA256 over bytes 0..22+B, first 16 bytes: under the handshake key
//!               for session 0, else under that session's key
//! ```
//!
//! The keys ([`Key::handshake`], [`Key::session`]) are derived from the pre-shared key with
//! HKDF-SHA256; a session's from both sides' fresh nonces (`link::session` runs the
//! handshake). Pure: encoding, decoding and the replay window take bytes and numbers, never
//! a socket or a clock. Every rejection is a typed [`WireError`] so the runtime can count it.

use hkdf::Hkdf;
use hmac::{Hmac, KeyInit, Mac};
use serde::{Deserialize, Serialize};
use sha2::Sha256;
use thiserror::Error;

use crate::config::Algorithm;
use crate::link::track::{Track, TrackError, TrackId};
use crate::plan::PlanarState;

/// The two ends of the link.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Role {
    Drone = 1,
    Boat = 2,
}

/// Current wire version.
pub const VERSION: u8 = 6;
const MAGIC: [u8; 2] = *b"RZ";
const HEADER_LEN: usize = 22;
/// The session id of handshake datagrams (a real session's id is never 0).
pub const HANDSHAKE_SESSION: u64 = 0;
/// Bytes of a handshake nonce.
pub const NONCE_LEN: usize = 16;
/// A handshake nonce: fresh randomness, one per handshake attempt of each side.
pub type Nonce = [u8; NONCE_LEN];
/// Bytes of the truncated HMAC tag.
pub const TAG_LEN: usize = 16;
/// Largest datagram accepted; larger ones are dropped unread.
pub const MAX_DATAGRAM: usize = 16 * 1024;
/// Largest datagram sent: within IPv6's minimum MTU (1 280) less its and UDP's headers, so no
/// IP path fragments it. A plan that would not fit is decimated, then cut (the receiver
/// extrapolates past its end).
pub const MAX_SENT_DATAGRAM: usize = 1200;
/// Shortest acceptable pre-shared key.
pub const MIN_KEY_LEN: usize = 16;

/// What a datagram carries. Times are the sender's clock in µs; the receiver maps them to
/// its own with the estimated offset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Body {
    /// Handshake: what the sender runs, its nonce for this attempt, the newest nonce it has
    /// heard from the receiver (`None`: none yet), and its transmit time (a clock probe, as
    /// `Ping`). Repeated until a session stands.
    Hello {
        hello: Hello,
        nonce: Nonce,
        echo: Option<Nonce>,
        t1_us: i64,
    },
    /// Handshake answer: the same, whether the receiver agrees and if not why, and the
    /// answer to the hello's clock probe (`[t1, t2, t3]` as in `Pong`; `None` when the
    /// answer is not to a hello).
    HelloAck {
        hello: Hello,
        nonce: Nonce,
        echo: Option<Nonce>,
        accepted: bool,
        reason: String,
        pong_us: Option<[i64; 3]>,
    },
    /// Clock probe: the sender's transmit time t1.
    Ping { t1_us: i64 },
    /// Clock probe answer: t1 echoed, receive time t2 and transmit time t3 at the responder.
    Pong { t1_us: i64, t2_us: i64, t3_us: i64 },
    /// Boat → drone, centralised: state at `t_us` and the input it applied.
    BoatState {
        t_us: i64,
        state: WireState,
        applied: [f32; 2],
        /// The `t0_us` of the drone's input plan the applied input came from, if any.
        following_t0_us: Option<i64>,
        /// The newest of the drone's input plans the boat holds: the drone codes its next
        /// against it.
        have: Option<TrackId>,
    },
    /// Drone → boat, centralised: the boat's planned inputs from `t0_us`, one per step
    /// (a track of 2 channels, east and north [m/s²]).
    BoatInputs { t0_us: i64, inputs: Track },
    /// Either way: the sender's predicted trajectory, first state at `t0_us`, this copy sent
    /// at `sent_us`; `revision` numbers the sender's plans (0: a one-point announcement) and
    /// `answers` is the revision of the receiver's plan it was made against (0: none).
    Plan {
        t0_us: i64,
        sent_us: i64,
        /// Until when the sender flies this plan whatever it decides next (its frozen prefix).
        committed_until_us: i64,
        revision: u32,
        answers: u32,
        /// The newest of the receiver's plans the sender holds: the receiver codes its next
        /// against it.
        have: Option<TrackId>,
        /// The states, a track of 4 channels: east, north [m], their rates [m/s].
        states: Track,
    },
    /// The drone has landed (or aborted): the boat may stop.
    Finished { landed: bool },
    /// Drone → boat: the geodetic origin of the drone's local frame, which is the shared
    /// frame (GPS_GLOBAL_ORIGIN units: degE7, degE7, mm). Repeated every 0.5 s once known.
    Origin {
        lat_e7: i32,
        lon_e7: i32,
        alt_mm: i32,
    },
    /// Boat → drone: the boat's estimate of its deck's heave at `t_us` (heights above the
    /// nominal deck, up positive; see `heave::DeckMotion`). Sent every step once the
    /// estimator has converged.
    Deck {
        t_us: i64,
        mean_m: f32,
        z_m: f32,
        vz_mps: f32,
        omega_rps: f32,
        sigma_m: f32,
    },
    /// Boat → drone, with a vessel that does not cooperate (version 6): its estimated motion
    /// at `t_us` (see `vessel::VesselEstimate`): position and velocity, turn rate [rad/s,
    /// counter-clockwise], the position's standard error [m] and its growth [m/s ahead].
    /// Sent every step once the boat's tracker has an estimate.
    Vessel {
        t_us: i64,
        state: WireState,
        turn_rps: f32,
        sigma_m: f32,
        sigma_rate_mps: f32,
    },
}

/// What the two daemons must agree on before exchanging plans.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Hello {
    pub algorithm: Algorithm,
    pub horizon: u32,
    /// Sampling time [µs].
    pub ts_us: u32,
    /// Hash of the model and constraint parameters both sides must share.
    pub model_hash: u64,
}

/// A planar state on the wire, as f32: millimetre resolution within kilometres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct WireState(pub [f32; 4]);

impl From<PlanarState> for WireState {
    fn from(s: PlanarState) -> Self {
        Self([s.px as f32, s.py as f32, s.vx as f32, s.vy as f32])
    }
}

impl From<WireState> for PlanarState {
    fn from(w: WireState) -> Self {
        let [a, b, c, d] = w.0;
        PlanarState::new(a.into(), b.into(), c.into(), d.into())
    }
}

/// A decoded, authenticated datagram.
#[derive(Clone, Debug, PartialEq)]
pub struct Datagram {
    pub role: Role,
    /// The session it belongs to ([`HANDSHAKE_SESSION`]: a handshake datagram).
    pub session: u64,
    pub seq: u64,
    pub body: Body,
}

/// The unauthenticated header of a datagram: which key to check it with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Header {
    pub role: Role,
    pub session: u64,
    pub seq: u64,
}

/// Why a datagram was rejected.
#[derive(Clone, Debug, Error, PartialEq, Eq)]
pub enum WireError {
    #[error("datagram of {0} bytes exceeds the {MAX_DATAGRAM}-byte limit")]
    Oversized(usize),
    #[error("datagram of {0} bytes is shorter than header and tag")]
    Truncated(usize),
    #[error("bad magic {0:02x?}")]
    BadMagic([u8; 2]),
    #[error("unsupported wire version {0} (this build speaks {VERSION})")]
    Version(u8),
    #[error("unknown sender role {0}")]
    Role(u8),
    #[error("body length {declared} does not match the {actual} bytes present")]
    Length { declared: usize, actual: usize },
    #[error("authentication failed (wrong key or tampered datagram)")]
    BadMac,
    #[error("replayed or too old sequence number {0}")]
    Replay(u64),
    /// The handshake refused (configurations differ), or a handshake datagram out of place.
    #[error("handshake: {0}")]
    Handshake(String),
    /// A datagram of a session that is not (or no longer) this link's: an earlier flight, a
    /// peer before its restart, or a forgery.
    #[error("datagram of unknown session {0:016x}")]
    Session(u64),
    #[error("malformed body: {0}")]
    Body(String),
    #[error("pre-shared key is {0} bytes; at least {MIN_KEY_LEN} are required")]
    ShortKey(usize),
    #[error("non-finite number in {0}")]
    NonFinite(&'static str),
    #[error("track: {0}")]
    Track(#[from] TrackError),
    /// A track coded against one of the sender's earlier tracks that this side does not
    /// hold (it was lost, or is older than the ones kept).
    #[error("track against plan {0:?}, which this side does not hold")]
    Reference(TrackId),
    /// A peer time, mapped to our clock, lies too far in the future or the past.
    #[error("peer time {field} is {offset_ms:+} ms from now, outside the accepted window")]
    Time { field: &'static str, offset_ms: i64 },
}

/// A pre-shared key, never printed.
#[derive(Clone)]
pub struct Key(Vec<u8>);

impl std::fmt::Debug for Key {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Key(<{} bytes>)", self.0.len())
    }
}

impl Key {
    pub fn new(bytes: &[u8]) -> Result<Self, WireError> {
        if bytes.len() < MIN_KEY_LEN {
            return Err(WireError::ShortKey(bytes.len()));
        }
        Ok(Self(bytes.to_vec()))
    }

    fn mac(&self) -> Hmac<Sha256> {
        // Invariant: HMAC accepts keys of any length.
        <Hmac<Sha256> as KeyInit>::new_from_slice(&self.0).expect("HMAC takes any key length")
    }

    /// HKDF-SHA256 from this (pre-shared) key: extract with `salt`, expand into `out` for
    /// each `(info, out)`.
    fn expand(&self, salt: &[u8], outputs: &mut [(&[u8], &mut [u8])]) {
        let hk = Hkdf::<Sha256>::new(Some(salt), &self.0);
        for (info, out) in outputs.iter_mut() {
            // Invariant: HKDF-SHA256 expands to up to 8160 bytes; these are 8 and 32.
            hk.expand(info, out).expect("HKDF output within 255 blocks");
        }
    }

    /// The key handshake datagrams are signed with (session 0).
    pub fn handshake(&self) -> Key {
        let mut k = vec![0u8; 32];
        self.expand(KDF_SALT, &mut [(b"handshake mac", &mut k)]);
        Key(k)
    }

    /// The key and id of the session the drone's nonce `drone` and the boat's `boat` open.
    /// The id is never [`HANDSHAKE_SESSION`].
    pub fn session(&self, drone: &Nonce, boat: &Nonce) -> (Key, u64) {
        let salt = [KDF_SALT, drone, boat].concat();
        let (mut k, mut id) = (vec![0u8; 32], [0u8; 8]);
        self.expand(
            &salt,
            &mut [(b"session mac", &mut k), (b"session id", &mut id)],
        );
        (Key(k), u64::from_le_bytes(id).max(1))
    }
}

/// HKDF's salt prefix: binds every derived key to this protocol and version.
const KDF_SALT: &[u8] = b"rendezvous wire v6";

/// Encodes and signs a datagram of `session` with `key` (the handshake key for session 0).
pub fn encode(
    key: &Key,
    role: Role,
    session: u64,
    seq: u64,
    body: &Body,
) -> Result<Vec<u8>, WireError> {
    let payload = postcard::to_stdvec(body).map_err(|e| WireError::Body(e.to_string()))?;
    let total = HEADER_LEN + payload.len() + TAG_LEN;
    if total > MAX_DATAGRAM {
        return Err(WireError::Oversized(total));
    }
    Ok(seal_raw(key, role as u8, session, seq, &payload))
}

/// The size of `body`'s datagram [bytes] (header, body and tag).
pub fn encoded_len(body: &Body) -> Result<usize, WireError> {
    let payload = postcard::to_stdvec(body).map_err(|e| WireError::Body(e.to_string()))?;
    Ok(HEADER_LEN + payload.len() + TAG_LEN)
}

/// Signs arbitrary payload bytes as a datagram of `role_byte`: what [`encode`] does after
/// serialising. The fuzzers and the SITL's flood use it to reach past the MAC (the body
/// decoder and everything after it); real senders use [`encode`].
pub fn seal_raw(key: &Key, role_byte: u8, session: u64, seq: u64, payload: &[u8]) -> Vec<u8> {
    let payload = &payload[..payload.len().min(u16::MAX as usize)];
    let mut out = Vec::with_capacity(HEADER_LEN + payload.len() + TAG_LEN);
    out.extend_from_slice(&MAGIC);
    out.push(VERSION);
    out.push(role_byte);
    out.extend_from_slice(&session.to_le_bytes());
    out.extend_from_slice(&seq.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u16).to_le_bytes());
    out.extend_from_slice(payload);
    let mut mac = key.mac();
    mac.update(&out);
    let tag = mac.finalize().into_bytes();
    out.extend_from_slice(&tag[..TAG_LEN]);
    out
}

/// Reads a datagram's header without authenticating it: size, magic, version, role and
/// length are checked; the session id says which key [`decode`] must be given.
pub fn header(bytes: &[u8]) -> Result<Header, WireError> {
    if bytes.len() > MAX_DATAGRAM {
        return Err(WireError::Oversized(bytes.len()));
    }
    if bytes.len() < HEADER_LEN + TAG_LEN {
        return Err(WireError::Truncated(bytes.len()));
    }
    let magic = [bytes[0], bytes[1]];
    if magic != MAGIC {
        return Err(WireError::BadMagic(magic));
    }
    if bytes[2] != VERSION {
        return Err(WireError::Version(bytes[2]));
    }
    let role = match bytes[3] {
        1 => Role::Drone,
        2 => Role::Boat,
        r => return Err(WireError::Role(r)),
    };
    let word = |at: usize| {
        let mut w = [0u8; 8];
        w.copy_from_slice(&bytes[at..at + 8]);
        u64::from_le_bytes(w)
    };
    let declared = u16::from_le_bytes([bytes[20], bytes[21]]) as usize;
    let actual = bytes.len() - HEADER_LEN - TAG_LEN;
    if declared != actual {
        return Err(WireError::Length { declared, actual });
    }
    Ok(Header {
        role,
        session: word(4),
        seq: word(12),
    })
}

/// Checks and decodes a datagram with the key of its session (see [`header`]). Does not
/// check replay: see [`ReplayWindow`].
pub fn decode(key: &Key, bytes: &[u8]) -> Result<Datagram, WireError> {
    let Header { role, session, seq } = header(bytes)?;
    let declared = bytes.len() - HEADER_LEN - TAG_LEN;
    let signed = &bytes[..HEADER_LEN + declared];
    let mut mac = key.mac();
    mac.update(signed);
    mac.verify_truncated_left(&bytes[HEADER_LEN + declared..])
        .map_err(|_| WireError::BadMac)?;
    let (body, rest): (Body, &[u8]) =
        postcard::take_from_bytes(&bytes[HEADER_LEN..HEADER_LEN + declared])
            .map_err(|e| WireError::Body(e.to_string()))?;
    if !rest.is_empty() {
        return Err(WireError::Body(format!("{} trailing bytes", rest.len())));
    }
    check_finite(&body)?;
    Ok(Datagram {
        role,
        session,
        seq,
        body,
    })
}

fn check_finite(body: &Body) -> Result<(), WireError> {
    let ok = |v: &[f32]| v.iter().all(|x| x.is_finite());
    match body {
        Body::BoatState { state, applied, .. } if (!ok(&state.0) || !ok(applied)) => {
            return Err(WireError::NonFinite("boat state"));
        }
        Body::Deck {
            mean_m,
            z_m,
            vz_mps,
            omega_rps,
            sigma_m,
            ..
        } => {
            if !ok(&[*mean_m, *z_m, *vz_mps, *omega_rps, *sigma_m]) {
                return Err(WireError::NonFinite("deck"));
            }
            if *omega_rps < 0.0 || *sigma_m < 0.0 {
                return Err(WireError::Body(format!(
                    "deck: omega {omega_rps} and sigma {sigma_m} must not be negative"
                )));
            }
        }
        Body::Vessel {
            state,
            turn_rps,
            sigma_m,
            sigma_rate_mps,
            ..
        } => {
            if !ok(&state.0) || !ok(&[*turn_rps, *sigma_m, *sigma_rate_mps]) {
                return Err(WireError::NonFinite("vessel"));
            }
            // Compared as sent: a turn at the tracker's limit rounds above it in f64.
            if turn_rps.abs() > crate::vessel::MAX_TURN_RPS as f32
                || *sigma_m < 0.0
                || *sigma_rate_mps < 0.0
            {
                return Err(WireError::Body(format!(
                    "vessel: turn {turn_rps} rad/s beyond ±{} or a negative sigma ({sigma_m}, {sigma_rate_mps})",
                    crate::vessel::MAX_TURN_RPS
                )));
            }
        }
        _ => {}
    }
    Ok(())
}

/// Anti-replay: accepts each sequence number once, and none more than 64 behind the newest.
#[derive(Clone, Debug, Default)]
pub struct ReplayWindow {
    highest: Option<u64>,
    /// Bit i set: `highest - i` was seen.
    seen: u64,
}

impl ReplayWindow {
    /// Width of the window [datagrams].
    pub const WIDTH: u64 = 64;

    /// Records `seq` if it is new; an error if it was seen or is too old.
    pub fn accept(&mut self, seq: u64) -> Result<(), WireError> {
        let Some(high) = self.highest else {
            self.highest = Some(seq);
            self.seen = 1;
            return Ok(());
        };
        if seq > high {
            let shift = seq - high;
            self.seen = if shift >= Self::WIDTH {
                0
            } else {
                self.seen << shift
            };
            self.seen |= 1;
            self.highest = Some(seq);
            return Ok(());
        }
        let back = high - seq;
        if back >= Self::WIDTH || self.seen & (1 << back) != 0 {
            return Err(WireError::Replay(seq));
        }
        self.seen |= 1 << back;
        Ok(())
    }
}

/// NTP-style estimate of the peer's clock offset from ping exchanges: keeps the sample with
/// the smallest round-trip delay among the last few, whose offset error is at most half its delay.
/// Like every two-way estimate it cannot see an asymmetric delay: a link slower one way by A
/// puts the offset A/2 off. Two ends known to share one clock ([`ClockOffset::shared`]: the
/// local simulation's) take the offset as 0 and keep the samples for the round trip only.
#[derive(Clone, Debug, Default)]
pub struct ClockOffset {
    samples: std::collections::VecDeque<(i64, i64)>,
    shared: bool,
}

impl ClockOffset {
    const KEEP: usize = 8;

    /// Ends that share one clock: the offset is 0.
    pub fn shared() -> Self {
        Self {
            shared: true,
            ..Self::default()
        }
    }

    /// Adds one exchange: t1 local send, t2 peer receive, t3 peer send, t4 local receive [µs].
    /// Returns the sample's (offset, delay). Samples with a negative delay are discarded.
    /// Times that overflow the arithmetic (only a forged probe has them) are discarded too.
    pub fn add(&mut self, t1: i64, t2: i64, t3: i64, t4: i64) -> Option<(i64, i64)> {
        let delay = t4.checked_sub(t1)?.checked_sub(t3.checked_sub(t2)?)?;
        if delay < 0 {
            return None;
        }
        let offset = t2.checked_sub(t1)?.checked_add(t3.checked_sub(t4)?)? / 2;
        if self.samples.len() == Self::KEEP {
            self.samples.pop_front();
        }
        self.samples.push_back((offset, delay));
        Some((offset, delay))
    }

    /// Peer clock minus local clock [µs], from the best sample, if any.
    pub fn offset_us(&self) -> Option<i64> {
        if self.shared {
            return Some(0);
        }
        self.samples.iter().min_by_key(|s| s.1).map(|s| s.0)
    }

    /// The one-way delay estimate [µs]: half the best round trip.
    pub fn one_way_delay_us(&self) -> Option<i64> {
        self.samples.iter().map(|s| s.1).min().map(|d| d / 2)
    }

    /// The slowest round trip of the last few [µs]: what a reply may take when a queue
    /// (a radio's) holds the datagrams.
    pub fn slowest_round_trip_us(&self) -> Option<i64> {
        self.samples.iter().map(|s| s.1).max()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key() -> Key {
        Key::new(b"0123456789abcdef0123").unwrap()
    }

    #[test]
    fn round_trip() {
        let body = Body::Plan {
            t0_us: 123,
            sent_us: 150,
            committed_until_us: 400,
            revision: 4,
            answers: 3,
            have: Some(TrackId {
                revision: 2,
                t0_us: 100,
            }),
            states: Track {
                len: 1,
                quanta_um: vec![1000; 4],
                dense: 1,
                stride: 1,
                reference: None,
                code: vec![1, 2, 4, 6, 8],
            },
        };
        let bytes = encode(&key(), Role::Boat, 9, 77, &body).unwrap();
        let d = decode(&key(), &bytes).unwrap();
        assert_eq!(
            d,
            Datagram {
                role: Role::Boat,
                session: 9,
                seq: 77,
                body
            }
        );
    }

    #[test]
    fn derived_keys_differ_by_purpose_and_by_nonce() {
        let psk = key();
        let (a, id_a) = psk.session(&[1; NONCE_LEN], &[2; NONCE_LEN]);
        let (b, id_b) = psk.session(&[1; NONCE_LEN], &[3; NONCE_LEN]);
        let (a2, id_a2) = psk.session(&[1; NONCE_LEN], &[2; NONCE_LEN]);
        assert_eq!(
            (a.0.clone(), id_a),
            (a2.0, id_a2),
            "both sides derive the same"
        );
        assert_ne!(a.0, b.0);
        assert_ne!(id_a, id_b);
        assert_ne!(a.0, psk.handshake().0);
        assert_ne!(psk.handshake().0, psk.0);
        assert_ne!(id_a, HANDSHAKE_SESSION);
    }

    #[test]
    fn replay_window_accepts_each_number_once() {
        let mut w = ReplayWindow::default();
        assert!(w.accept(100).is_ok());
        assert!(w.accept(100).is_err());
        assert!(w.accept(99).is_ok());
        assert!(w.accept(99).is_err());
        assert!(w.accept(200).is_ok());
        assert!(w.accept(137).is_ok(), "inside the window, unseen");
        assert!(w.accept(136).is_err(), "64 behind the newest is outside");
    }

    #[test]
    fn offset_from_a_symmetric_exchange() {
        let mut c = ClockOffset::default();
        // Peer clock is 1000 µs ahead, 50 µs each way, 10 µs turnaround.
        let (o, d) = c.add(0, 1050, 1060, 110).unwrap();
        assert_eq!((o, d), (1000, 100));
        // A slower, asymmetric sample does not displace the better one.
        c.add(200, 1300, 1310, 500).unwrap();
        assert_eq!(c.offset_us(), Some(1000));
        assert_eq!(c.one_way_delay_us(), Some(50));
    }
}
