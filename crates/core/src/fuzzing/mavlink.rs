//! The `mavlink_input` fuzz target's entry (`fuzz/fuzz_targets/mavlink_input.rs`; the
//! committed corpus is replayed by `tests/it/fuzz_corpus.rs`): frames parsed from the bytes
//! as the daemon's reader task does (MAVLink 1 and 2, CRC-checked), checked by the signer,
//! filtered by the vehicle lock, folded into the daemon's telemetry, and the telemetry turned
//! into a measurement and passed through the gate, as a control step would.

use mavlink::Message;
use mavlink::dialects::ardupilotmega::MavMessage;

use crate::mavlink::signing::{Signer, SigningKey};
use crate::mavlink::{ARDUCOPTER, Frames, measurement};
use crate::mission::lock::{VehicleLock, Verdict};
use crate::mission::telemetry::{Telemetry, TelemetryGate, dead_reckoned};

/// Must never panic, whatever the bytes.
pub fn run(bytes: &[u8]) {
    let mut tel = Telemetry::default();
    let mut gate = TelemetryGate::default();
    let mut lock = VehicleLock::new(&ARDUCOPTER);
    let frames = Frames {
        origin_enu_m: [0.0; 3],
        deck_height_m: 0.0,
    };
    let mut reader = mavlink::MavlinkReader::new(bytes);
    // Signed frames go through the signature and replay checks (unsigned ones are let
    // through, as with --mavlink-accept-unsigned, so that parsing is reached too).
    let mut signer = Signer::new(SigningKey::from_bytes([0x5a; 32]), 0, false);
    // A Unix time in 2027 [µs], moved on with the frames.
    let mut now_us: u64 = 1_800_000_000_000_000;
    let mut t = 0.0;
    for _ in 0..1000 {
        let raw = match reader.read_any_raw_message::<MavMessage>() {
            Ok(raw) => raw,
            Err(mavlink::error::MessageReadError::Io(_)) => break,
            Err(_) => continue,
        };
        if signer.check(now_us, &raw).is_err() {
            continue;
        }
        if let Ok(msg) = MavMessage::parse(raw.version(), raw.message_id(), raw.payload()) {
            let verdict = lock.check(raw.system_id(), raw.component_id(), &msg);
            if matches!(verdict, Verdict::Take | Verdict::Locked(_)) {
                tel.take(raw.system_id(), &msg, t, &ARDUCOPTER);
            }
        }
        t += 0.05;
        now_us += 50_000;
        if let Some((_, pos)) = &tel.position
            && let Some((_, att)) = &tel.attitude
            && let Some(m) = measurement(pos, att, &frames)
        {
            let _ = gate.check(t, dead_reckoned(m, 0.01));
        }
    }
}
