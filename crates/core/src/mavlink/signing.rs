//! MAVLink 2 message signing on the autopilot link.
//!
//! A signed MAVLink 2 frame carries 13 more bytes: a link id, a 48-bit timestamp (10 µs
//! units since 2015-01-01 UTC) and the first 6 bytes of SHA-256(key ‖ frame ‖ link id ‖
//! timestamp). The receiver keeps the last timestamp of every stream — (link id, system,
//! component) — and refuses a frame whose timestamp is not after it (a replay), a new
//! stream more than a minute behind its own clock, a signature that does not match, and,
//! when signing is required, any unsigned frame (MAVLink 1 included). See
//! <https://mavlink.io/en/guide/message_signing.html>.
//!
//! The `mavlink` crate verifies signatures inside its reader and drops failures without a
//! word; [`Signer`] does the same checks outside it so that every rejected frame is counted
//! by reason and the daemon can report what an attacker (or a misconfigured autopilot)
//! sent. Outgoing frames are signed here too and sent raw.
//!
//! The key is 32 bytes, written in a key file (read by the daemons, `rendezvous_daemon::keys`)
//! as 64 hexadecimal digits (a trailing newline is fine) or 32 raw bytes. MAVProxy's
//! `signing setup PASSPHRASE` uses SHA-256 of the passphrase: `printf %s PASSPHRASE |
//! sha256sum | cut -c1-64 > key` gives the same key. The key is never logged and never sent
//! (this program sends no SETUP_SIGNING); its `Debug` form is redacted.
//!
//! Pure: the time a frame is signed or checked at comes in as an argument (Unix µs on the
//! caller's clock, so a flight on the simulated clock signs in simulated time).

use std::collections::HashMap;
use std::fmt;

use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader, Message};
use serde::Serialize;
use sha2::{Digest, Sha256};

/// Length of a MAVLink signing key.
pub const KEY_LEN: usize = 32;

/// A new stream may start at most this far behind our clock [10 µs] (one minute).
const NEW_STREAM_WINDOW: u64 = 60 * 100_000;

/// A MAVLink 2 signing key (its `Debug` form does not show it).
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey([u8; KEY_LEN]);

impl fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("SigningKey(<redacted>)")
    }
}

impl SigningKey {
    pub fn from_bytes(bytes: [u8; KEY_LEN]) -> Self {
        Self(bytes)
    }

    /// The key MAVProxy's `signing setup PASSPHRASE` installs: SHA-256 of the passphrase.
    pub fn from_passphrase(passphrase: &str) -> Self {
        Self(Sha256::digest(passphrase.as_bytes()).into())
    }

    /// A key file's contents: 64 hexadecimal digits (surrounding whitespace ignored) or
    /// exactly 32 raw bytes.
    pub fn parse(contents: &[u8]) -> Result<Self, String> {
        let text = std::str::from_utf8(contents).map(str::trim);
        if let Ok(text) = text
            && text.len() == 2 * KEY_LEN
            && text.bytes().all(|b| b.is_ascii_hexdigit())
        {
            let mut k = [0u8; KEY_LEN];
            for (i, byte) in k.iter_mut().enumerate() {
                *byte = u8::from_str_radix(&text[2 * i..2 * i + 2], 16)
                    .map_err(|e| format!("bad hexadecimal digit: {e}"))?;
            }
            return Ok(Self(k));
        }
        if let Ok(raw) = <[u8; KEY_LEN]>::try_from(contents) {
            return Ok(Self(raw));
        }
        Err(format!(
            "expected 64 hexadecimal digits or 32 raw bytes, found {} bytes",
            contents.len()
        ))
    }

    /// The key as 64 hexadecimal digits, for writing a key file.
    pub fn to_hex(&self) -> String {
        self.0.iter().map(|b| format!("{b:02x}")).collect()
    }
}

/// How one MAVLink link is signed: the key, our link id, and whether unsigned frames are
/// refused.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LinkSigning {
    pub key: SigningKey,
    pub link_id: u8,
    /// Refuse unsigned frames (MAVLink 1 included); else accept and count them.
    pub require: bool,
}

impl LinkSigning {
    pub fn signer(&self) -> Signer {
        Signer::new(self.key.clone(), self.link_id, self.require)
    }
}

/// Why a received frame was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum Rejection {
    #[error("unsigned frame, and signing is required")]
    Unsigned,
    #[error("signature does not match the key")]
    BadSignature,
    #[error("signature timestamp {timestamp} is not after the stream's last, {last} (a replay)")]
    Replayed { timestamp: u64, last: u64 },
    #[error("a new stream whose timestamp {timestamp} is more than a minute behind ours, {ours}")]
    StaleStream { timestamp: u64, ours: u64 },
    #[error("the signer is unusable (a thread panicked holding it): refused, fail closed")]
    SignerUnavailable,
}

/// Counts of what the signing layer did (in daemon reports).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct SigningStats {
    pub signed_sent: u64,
    pub accepted_signed: u64,
    /// Unsigned frames let through because signing is not required.
    pub accepted_unsigned: u64,
    pub rejected_unsigned: u64,
    pub rejected_bad_signature: u64,
    /// Replays and streams too far in the past.
    pub rejected_replay: u64,
    /// Frames not sent, or refused on arrival, because the signer was unusable (a poisoned
    /// lock): the link fails closed rather than sending unsigned or reading unchecked.
    pub fail_closed: u64,
}

impl SigningStats {
    pub fn rejected(&self) -> u64 {
        self.rejected_unsigned
            + self.rejected_bad_signature
            + self.rejected_replay
            + self.fail_closed
    }
}

/// A Unix time [µs] in signing-timestamp units: 10 µs since 2015-01-01 00:00 UTC.
pub fn timestamp_of_unix_us(unix_us: u64) -> u64 {
    const EPOCH_2015_S: u64 = 1_420_070_400;
    unix_us.saturating_sub(EPOCH_2015_S * 1_000_000) / 10
}

/// Signs what we send and checks what we receive on one MAVLink link.
pub struct Signer {
    key: SigningKey,
    link_id: u8,
    require: bool,
    /// The latest timestamp sent or accepted; what we sign with next is after it.
    timestamp: u64,
    streams: HashMap<(u8, u32, u8), u64>,
    stats: SigningStats,
}

impl fmt::Debug for Signer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Signer")
            .field("link_id", &self.link_id)
            .field("require", &self.require)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl Signer {
    /// `require`: refuse unsigned frames (else they are accepted and counted).
    pub fn new(key: SigningKey, link_id: u8, require: bool) -> Self {
        Self {
            key,
            link_id,
            require,
            timestamp: 0,
            streams: HashMap::new(),
            stats: SigningStats::default(),
        }
    }

    pub fn stats(&self) -> SigningStats {
        self.stats
    }

    pub fn requires_signing(&self) -> bool {
        self.require
    }

    /// `message` as a signed MAVLink 2 frame at Unix time `now_us`; timestamps rise by at
    /// least one per frame.
    pub fn sign<M: Message>(
        &mut self,
        now_us: u64,
        header: MavHeader,
        message: &M,
    ) -> MAVLinkV2MessageRaw {
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message_for_signing(header, message);
        self.seal(now_us, &mut raw);
        raw
    }

    /// Fills in the signature of a frame serialised for signing.
    fn seal(&mut self, now_us: u64, raw: &mut MAVLinkV2MessageRaw) {
        self.timestamp = (self.timestamp + 1).max(timestamp_of_unix_us(now_us));
        *raw.signature_link_id_mut() = self.link_id;
        raw.signature_timestamp_bytes_mut()
            .copy_from_slice(&self.timestamp.to_le_bytes()[..6]);
        let mut value = [0u8; 6];
        raw.calculate_signature(&self.key.0, &mut value);
        raw.signature_value_mut().copy_from_slice(&value);
        self.stats.signed_sent += 1;
    }

    /// Accepts or refuses a frame received at Unix time `now_us`, counting either way.
    pub fn check(&mut self, now_us: u64, raw: &MAVLinkMessageRaw) -> Result<(), Rejection> {
        let verdict = match raw {
            MAVLinkMessageRaw::V2(m) if m.incompatibility_flags() & SIGNED != 0 => {
                self.check_signed(now_us, m)
            }
            _ if self.require => Err(Rejection::Unsigned),
            _ => {
                self.stats.accepted_unsigned += 1;
                return Ok(());
            }
        };
        match verdict {
            Ok(()) => self.stats.accepted_signed += 1,
            Err(Rejection::Unsigned) => self.stats.rejected_unsigned += 1,
            Err(Rejection::BadSignature) => self.stats.rejected_bad_signature += 1,
            Err(Rejection::Replayed { .. } | Rejection::StaleStream { .. }) => {
                self.stats.rejected_replay += 1
            }
            Err(Rejection::SignerUnavailable) => self.stats.fail_closed += 1,
        }
        verdict
    }

    fn check_signed(&mut self, now_us: u64, m: &MAVLinkV2MessageRaw) -> Result<(), Rejection> {
        let mut value = [0u8; 6];
        m.calculate_signature(&self.key.0, &mut value);
        if value != m.signature_value() {
            return Err(Rejection::BadSignature);
        }
        let timestamp = m.signature_timestamp();
        let stream = (m.signature_link_id(), m.system_id(), m.component_id());
        let ours = self.timestamp.max(timestamp_of_unix_us(now_us));
        match self.streams.get(&stream) {
            Some(&last) if timestamp <= last => {
                return Err(Rejection::Replayed { timestamp, last });
            }
            None if timestamp + NEW_STREAM_WINDOW < ours => {
                return Err(Rejection::StaleStream { timestamp, ours });
            }
            _ => {}
        }
        self.streams.insert(stream, timestamp);
        self.timestamp = self.timestamp.max(timestamp);
        Ok(())
    }
}

const SIGNED: u8 = mavlink::consts::v2::IFLAG_SIGNED;

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::{HEARTBEAT_DATA, MavMessage};

    fn header(seq: u8) -> MavHeader {
        MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: seq,
        }
    }

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())
    }

    /// A Unix time in 2027 [µs]: the tests' "now".
    const NOW_US: u64 = 1_800_000_000_000_000;

    #[test]
    fn a_signed_frame_is_accepted_once_and_its_replay_refused() {
        let key = SigningKey::from_passphrase("correct horse");
        let mut tx = Signer::new(key.clone(), 3, true);
        let mut rx = Signer::new(key, 0, true);
        let frame = tx.sign(NOW_US, header(0), &heartbeat());
        assert_eq!(rx.check(NOW_US, &MAVLinkMessageRaw::V2(frame)), Ok(()));
        assert!(matches!(
            rx.check(NOW_US, &MAVLinkMessageRaw::V2(frame)),
            Err(Rejection::Replayed { .. })
        ));
        let next = tx.sign(NOW_US, header(1), &heartbeat());
        assert!(next.signature_timestamp() > frame.signature_timestamp());
        assert_eq!(rx.check(NOW_US, &MAVLinkMessageRaw::V2(next)), Ok(()));
        let s = rx.stats();
        assert_eq!((s.accepted_signed, s.rejected_replay), (2, 1));
    }

    #[test]
    fn tampering_a_wrong_key_and_unsigned_frames_are_refused() {
        let mut tx = Signer::new(SigningKey::from_bytes([7; 32]), 0, true);
        let mut rx = Signer::new(SigningKey::from_bytes([7; 32]), 0, true);
        let mut other = Signer::new(SigningKey::from_bytes([8; 32]), 0, true);
        let frame = tx.sign(NOW_US, header(0), &heartbeat());
        // Any flipped byte of the signed part (header, payload, crc, link id, timestamp).
        let len = frame.raw_bytes().len();
        for i in 1..len - 6 {
            let mut bytes = frame.into_inner();
            bytes[i] ^= 0x20;
            let tampered = MAVLinkV2MessageRaw::from_bytes_unparsed(bytes);
            if tampered.incompatibility_flags() & SIGNED == 0 {
                continue; // the flag itself: now an unsigned frame, refused below
            }
            assert_eq!(
                rx.check(NOW_US, &MAVLinkMessageRaw::V2(tampered)),
                Err(Rejection::BadSignature),
                "byte {i} flipped"
            );
        }
        assert_eq!(
            other.check(NOW_US, &MAVLinkMessageRaw::V2(frame)),
            Err(Rejection::BadSignature)
        );
        let mut unsigned = MAVLinkV2MessageRaw::new();
        unsigned.serialize_message(header(0), &heartbeat());
        assert_eq!(
            rx.check(NOW_US, &MAVLinkMessageRaw::V2(unsigned)),
            Err(Rejection::Unsigned)
        );
        let mut lenient = Signer::new(SigningKey::from_bytes([7; 32]), 0, false);
        assert_eq!(
            lenient.check(NOW_US, &MAVLinkMessageRaw::V2(unsigned)),
            Ok(())
        );
        assert_eq!(lenient.stats().accepted_unsigned, 1);
        // Not requiring signatures does not mean accepting bad ones.
        assert_eq!(
            lenient.check(
                NOW_US,
                &MAVLinkMessageRaw::V2(other.sign(NOW_US, header(1), &heartbeat()))
            ),
            Err(Rejection::BadSignature)
        );
    }

    #[test]
    fn a_new_stream_from_long_ago_is_refused() {
        let key = SigningKey::from_bytes([1; 32]);
        let mut rx = Signer::new(key.clone(), 0, true);
        let mut old = MAVLinkV2MessageRaw::new();
        old.serialize_message_for_signing(header(0), &heartbeat());
        let ts = timestamp_of_unix_us(NOW_US) - 2 * NEW_STREAM_WINDOW;
        old.signature_timestamp_bytes_mut()
            .copy_from_slice(&ts.to_le_bytes()[..6]);
        let mut value = [0u8; 6];
        old.calculate_signature(&key.0, &mut value);
        old.signature_value_mut().copy_from_slice(&value);
        assert!(matches!(
            rx.check(NOW_US, &MAVLinkMessageRaw::V2(old)),
            Err(Rejection::StaleStream { .. })
        ));
    }

    #[test]
    fn key_file_contents_hex_raw_and_their_errors() {
        let hex = "00112233445566778899aabbccddeeff00112233445566778899AABBCCDDEEFF\n";
        let k = SigningKey::parse(hex.as_bytes()).unwrap();
        assert_eq!(k.to_hex(), hex.trim().to_lowercase());
        assert_eq!(SigningKey::parse(&[9u8; 32]).unwrap(), SigningKey([9; 32]));
        assert!(SigningKey::parse(b"short").unwrap_err().contains("5 bytes"));
        assert!(format!("{k:?}").contains("redacted"));
        assert!(!format!("{k:?}").contains("0011"));
    }

    #[test]
    fn the_passphrase_key_is_sha256_of_the_passphrase() {
        // sha256("abc"), FIPS 180-2 appendix B.1.
        assert_eq!(
            SigningKey::from_passphrase("abc").to_hex(),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
