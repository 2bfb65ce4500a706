//! The drone–boat link over UDP: handshake, clock offset, authentication, and the mapping
//! between the core's [`PeerMessage`] (local seconds) and the wire's [`Body`] (sender µs).
//!
//! [`PeerSession`] is the pure part (bytes in, bytes and messages out); the daemons own the
//! socket and pass what it reads to [`PeerSession::handle_datagram`].

use serde::Serialize;
use tracing::{info, warn};

use crate::config::Config;
use crate::control::PeerMessage;
use crate::plan::{PlanarState, TimedPlan};
use crate::wire::{
    self, Body, ClockOffset, Hello, Key, MAX_PLAN_STATES, ReplayWindow, Role, WireError,
};

/// Counters of what the link dropped, by reason.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct LinkStats {
    pub received: u64,
    pub sent: u64,
    pub rejected_oversized: u64,
    pub rejected_malformed: u64,
    pub rejected_version: u64,
    pub rejected_mac: u64,
    pub rejected_replay: u64,
    pub rejected_role: u64,
    pub rejected_handshake: u64,
    /// Peer times too far in our future or past (`failsafe.peer_time_margin_s`).
    pub rejected_time: u64,
}

impl LinkStats {
    /// All datagrams dropped for any reason.
    pub fn rejected(&self) -> u64 {
        self.rejected_oversized
            + self.rejected_malformed
            + self.rejected_version
            + self.rejected_mac
            + self.rejected_replay
            + self.rejected_role
            + self.rejected_handshake
            + self.rejected_time
    }
}

/// What one accepted datagram meant to the daemon.
#[derive(Debug, PartialEq)]
pub enum Incoming {
    /// Control data for the controller, already in local time.
    Control(PeerMessage),
    /// The drone says it is done.
    Finished { landed: bool },
    /// The drone's frame origin (the shared frame), checked for plausibility.
    Origin(crate::mav::GeoOrigin),
    /// Handshake or clock traffic, handled inside the session.
    Internal,
}

/// One end of the link.
#[derive(Debug)]
pub struct PeerSession {
    key: Key,
    role: Role,
    seq: u64,
    hello: Hello,
    agreed: bool,
    replay: ReplayWindow,
    clock: ClockOffset,
    pub stats: LinkStats,
    outbox: Vec<Vec<u8>>,
    /// Peer times more than this [µs] ahead of ours are refused (`failsafe.peer_time_margin_s`).
    future_margin_us: i64,
    /// Peer times older than this [µs] are refused: the longest plan plus the lost-link limits.
    max_age_us: i64,
}

/// A hash of everything both vehicles' controllers must agree on (models, limits, geometry,
/// weights): FNV-1a over their canonical JSON.
pub fn model_hash(config: &Config) -> u64 {
    let text = serde_json::to_string(&(
        &config.timing,
        &config.uav,
        &config.usv,
        &config.safety,
        &config.weights,
        &config.mpc,
        &config.cascading,
        &config.distributed,
    ))
    .unwrap_or_default();
    text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

impl PeerSession {
    /// `first_seq` should grow across restarts (the daemon passes its Unix time in µs).
    pub fn new(key: Key, role: Role, config: &Config, first_seq: u64) -> Self {
        Self {
            key,
            role,
            seq: first_seq,
            hello: Hello {
                algorithm: config.mpc.algorithm,
                horizon: config.horizon() as u32,
                ts_us: (config.ts() * 1e6).round() as u32,
                model_hash: model_hash(config),
            },
            agreed: false,
            replay: ReplayWindow::default(),
            clock: ClockOffset::default(),
            stats: LinkStats::default(),
            outbox: Vec::new(),
            future_margin_us: (config.failsafe.peer_time_margin_s * 1e6).round() as i64,
            max_age_us: ((config.horizon() as f64 * config.ts()
                + config.failsafe.max_link_delay_s
                + config.failsafe.peer_lost_after_s
                + config.failsafe.peer_time_margin_s)
                * 1e6)
                .round() as i64,
        }
    }

    /// Whether the handshake has succeeded and a clock offset is known.
    pub fn ready(&self) -> bool {
        self.agreed && self.clock.offset_us().is_some()
    }

    pub fn agreed(&self) -> bool {
        self.agreed
    }

    /// Peer clock minus ours [µs].
    pub fn offset_us(&self) -> Option<i64> {
        self.clock.offset_us()
    }

    /// One-way delay estimate [µs].
    pub fn one_way_delay_us(&self) -> Option<i64> {
        self.clock.one_way_delay_us()
    }

    fn push(&mut self, body: &Body) {
        self.seq += 1;
        match wire::encode(&self.key, self.role, self.seq, body) {
            Ok(bytes) => {
                self.stats.sent += 1;
                self.outbox.push(bytes);
            }
            Err(e) => warn!(error = %e, "cannot encode a datagram; not sent"),
        }
    }

    /// Periodic housekeeping at local time `now_us`: hello until agreed, then a clock ping.
    pub fn handle_timer(&mut self, now_us: i64) {
        if !self.agreed {
            let hello = self.hello.clone();
            self.push(&Body::Hello(hello));
        }
        self.push(&Body::Ping { t1_us: now_us });
    }

    /// Queues a control message from the controller (local time → our wire time).
    pub fn send(&mut self, msg: &PeerMessage) {
        if !self.agreed {
            return;
        }
        let us = |t: f64| (t * 1e6).round() as i64;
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
            },
            PeerMessage::UsvInputs { t0_s, inputs } => Body::BoatInputs {
                t0_us: us(*t0_s),
                inputs: inputs
                    .iter()
                    .take(MAX_PLAN_STATES)
                    .map(|u| [u[0] as f32, u[1] as f32])
                    .collect(),
            },
            PeerMessage::Plan(p) => Body::Plan {
                t0_us: us(p.t0_s),
                sent_us: us(p.sent_s),
                committed_until_us: us(p.committed_until_s),
                revision: p.revision,
                answers: p.answers,
                states: p
                    .states
                    .iter()
                    .take(MAX_PLAN_STATES)
                    .map(|s| (*s).into())
                    .collect(),
            },
            PeerMessage::Deck(d) => Body::Deck {
                t_us: us(d.t_s),
                mean_m: d.mean_m as f32,
                z_m: d.z_m as f32,
                vz_mps: d.vz_mps as f32,
                omega_rps: d.omega_rps as f32,
                sigma_m: d.sigma_m as f32,
            },
        };
        self.push(&body);
    }

    /// Queues the shared frame's origin (the drone's local-frame origin).
    pub fn send_origin(&mut self, o: crate::mav::GeoOrigin) {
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

    /// Datagrams to put on the socket.
    pub fn drain(&mut self) -> std::vec::Drain<'_, Vec<u8>> {
        self.outbox.drain(..)
    }

    /// Sends every queued datagram to `peer`. A failed send (no route, buffer full) is
    /// logged and dropped like a lost datagram: the link tolerates loss, the loop must not stop.
    pub async fn flush(&mut self, socket: &tokio::net::UdpSocket, peer: std::net::SocketAddr) {
        for d in self.outbox.drain(..) {
            if let Err(e) = socket.send_to(&d, peer).await {
                tracing::debug!(error = %e, %peer, "peer datagram not sent");
            }
        }
    }

    /// Takes one received datagram at local time `now_us`. Rejections are counted, logged at
    /// debug level by the caller if wanted, and never stop the session.
    pub fn handle_datagram(&mut self, now_us: i64, bytes: &[u8]) -> Result<Incoming, WireError> {
        let d = match wire::decode(&self.key, bytes) {
            Ok(d) => d,
            Err(e) => {
                self.count(&e);
                return Err(e);
            }
        };
        if d.role == self.role {
            self.stats.rejected_role += 1;
            return Err(WireError::Role(d.role as u8));
        }
        if let Err(e) = self.replay.accept(d.seq) {
            self.stats.rejected_replay += 1;
            return Err(e);
        }
        self.stats.received += 1;
        let offset = self.clock.offset_us();
        // Peer µs → our seconds.
        let local = |t_us: i64| offset.map(|o| (t_us - o) as f64 * 1e-6);
        match d.body {
            Body::Hello(h) => {
                let (accepted, reason) = self.compare(&h);
                if accepted && !self.agreed {
                    info!(?h, "peer handshake agreed");
                    self.agreed = true;
                }
                let hello = self.hello.clone();
                self.push(&Body::HelloAck {
                    hello,
                    accepted,
                    reason,
                });
                Ok(Incoming::Internal)
            }
            Body::HelloAck {
                hello,
                accepted,
                reason,
            } => {
                let (ours, why) = self.compare(&hello);
                if accepted && ours {
                    if !self.agreed {
                        info!("peer handshake agreed");
                    }
                    self.agreed = true;
                    Ok(Incoming::Internal)
                } else {
                    self.stats.rejected_handshake += 1;
                    let reason = if accepted { why } else { reason };
                    warn!(%reason, "peer refused the handshake: configurations differ");
                    Err(WireError::Body(format!("handshake refused: {reason}")))
                }
            }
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
                self.clock.add(t1_us, t2_us, t3_us, now_us);
                Ok(Incoming::Internal)
            }
            // Nothing but the handshake and the clock probes is acted on before the
            // handshake: neither control data nor a mission message (a recorded `Finished`
            // replayed into a new flight stopped the boat).
            _ if !self.agreed => {
                self.stats.rejected_handshake += 1;
                Err(WireError::Body(
                    "mission or control data before the handshake".into(),
                ))
            }
            Body::Finished { landed } => Ok(Incoming::Finished { landed }),
            Body::Origin {
                lat_e7,
                lon_e7,
                alt_mm,
            } => {
                let o = crate::mav::GeoOrigin {
                    lat_e7,
                    lon_e7,
                    alt_mm,
                };
                if o.is_valid() {
                    Ok(Incoming::Origin(o))
                } else {
                    self.stats.rejected_malformed += 1;
                    Err(WireError::Body(format!("implausible origin {o:?}")))
                }
            }
            body => {
                if let Some(o) = offset
                    && let Err(e) = self.check_times(&body, now_us + o)
                {
                    self.stats.rejected_time += 1;
                    return Err(e);
                }
                let Some(msg) = control_message(body, local) else {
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
            Body::Deck { t_us, .. } => check("t", *t_us, future),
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
            _ => s.rejected_malformed += 1,
        }
    }
}

fn control_message(body: Body, local: impl Fn(i64) -> Option<f64>) -> Option<PeerMessage> {
    Some(match body {
        Body::BoatState {
            t_us,
            state,
            applied,
            following_t0_us,
        } => PeerMessage::UsvState {
            t_s: local(t_us)?,
            state: state.into(),
            applied: [applied[0].into(), applied[1].into()],
            following_t0_s: match following_t0_us {
                Some(t) => Some(local(t)?),
                None => None,
            },
        },
        Body::BoatInputs { t0_us, inputs } => PeerMessage::UsvInputs {
            t0_s: local(t0_us)?,
            inputs: inputs.iter().map(|u| [u[0].into(), u[1].into()]).collect(),
        },
        Body::Plan {
            t0_us,
            sent_us,
            committed_until_us,
            revision,
            answers,
            states,
        } => PeerMessage::Plan(TimedPlan {
            t0_s: local(t0_us)?,
            sent_s: local(sent_us)?,
            committed_until_s: local(committed_until_us)?,
            revision,
            answers,
            states: states
                .into_iter()
                .map(PlanarState::from)
                .collect::<Vec<_>>(),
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
        _ => return None,
    })
}
