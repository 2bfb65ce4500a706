//! The simulated autopilot's frames on the socket: reading MAVLink 1 and 2 with the signing
//! checks, sending (signed where the link is), and the COMMAND_ACK for a command id the
//! dialect has no name for.

use std::net::SocketAddr;

use mavlink::dialects::ardupilotmega::{COMMAND_ACK_DATA, MavCmd, MavMessage, MavResult};
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};
use tokio::net::UdpSocket;
use tracing::debug;

use super::protocol::ack;
use crate::vehicle::signing::ClockedSigner;

/// Reads the next MAVLink 2 frame of a datagram and parses it, unless `signer` refuses it
/// (`Ok(None)`, logged): how the simulated boat autopilot takes its input.
pub(crate) fn read_checked(
    reader: &mut mavlink::MavlinkReader<&[u8]>,
    signer: Option<&mut ClockedSigner>,
) -> Result<Option<MavMessage>, mavlink::error::MessageReadError> {
    let raw = reader.read_raw_message::<MavMessage>(MavlinkVersion::V2)?;
    if let Some(Err(reason)) = signer.map(|s| s.check(&raw)) {
        debug!(%reason, "SITL: MAVLink frame refused by signing");
        return Ok(None);
    }
    MavMessage::parse(raw.version(), raw.message_id(), raw.payload())
        .map(Some)
        .map_err(Into::into)
}

/// A frame the autopilot took.
#[allow(clippy::large_enum_variant)] // one a frame, read and dropped at once
pub(super) enum Frame {
    Message(MavHeader, MavMessage, MavlinkVersion),
    /// COMMAND_LONG or COMMAND_INT with a command this dialect does not know: the real
    /// autopilots answer MAV_RESULT_UNSUPPORTED.
    UnknownCommand {
        header: MavHeader,
        command: u16,
        target_system: u8,
        target_component: u8,
    },
}

/// Reads the next MAVLink 1 or 2 frame of a datagram (both autopilots take either) with its
/// sender, unless `signer` refuses it (`Ok(None)`, logged; a MAVLink 1 frame cannot be
/// signed, so it is refused where signing is required).
pub(super) fn read_frame(
    reader: &mut mavlink::MavlinkReader<&[u8]>,
    signer: Option<&mut ClockedSigner>,
) -> Result<Option<Frame>, mavlink::error::MessageReadError> {
    let raw = reader.read_any_raw_message::<MavMessage>()?;
    if let Some(Err(reason)) = signer.map(|s| s.check(&raw)) {
        debug!(%reason, "SITL: MAVLink frame refused by signing");
        return Ok(None);
    }
    let header = MavHeader {
        system_id: raw.system_id(),
        component_id: raw.component_id(),
        sequence: raw.sequence(),
    };
    match MavMessage::parse(raw.version(), raw.message_id(), raw.payload()) {
        Ok(m) => Ok(Some(Frame::Message(header, m, raw.version()))),
        Err(e) => {
            // COMMAND_INT (75) and COMMAND_LONG (76) both carry the command at byte 28 and
            // the target at 30..32 (MAVLink 2 trims trailing zeros: pad them back).
            if matches!(raw.message_id(), 75 | 76) {
                let mut p = [0u8; 32];
                let n = raw.payload().len().min(32);
                p[..n].copy_from_slice(&raw.payload()[..n]);
                return Ok(Some(Frame::UnknownCommand {
                    header,
                    command: u16::from_le_bytes([p[28], p[29]]),
                    target_system: p[30],
                    target_component: p[31],
                }));
            }
            Err(e.into())
        }
    }
}

/// COMMAND_ACK MAV_RESULT_UNSUPPORTED for a command id the dialect has no name for (so
/// that `COMMAND_ACK_DATA` cannot carry it): a COMMAND_ACK frame with the id written in and
/// its checksum made again. Unsigned: not sent where the link is signed.
pub(super) fn unknown_command_ack(
    command: u16,
    to: MavHeader,
    from: MavHeader,
) -> MAVLinkV2MessageRaw {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(
        from,
        &ack(
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            MavResult::MAV_RESULT_UNSUPPORTED,
            to,
        ),
    );
    let len = usize::from(raw.payload_length());
    let bytes = raw.as_mut_slice();
    bytes[10..12].copy_from_slice(&command.to_le_bytes());
    let crc = mavlink::calculate_crc(
        &bytes[1..10 + len],
        <COMMAND_ACK_DATA as mavlink::MessageData>::EXTRA_CRC,
    );
    bytes[10 + len..12 + len].copy_from_slice(&crc.to_le_bytes());
    raw
}

/// Sends `msg` from the autopilot component of `system_id` to `to`, signed by `signer`
/// if given.
pub(crate) async fn send(
    socket: &UdpSocket,
    to: SocketAddr,
    system_id: u8,
    seq: &mut u8,
    msg: &MavMessage,
    signer: Option<&mut ClockedSigner>,
) {
    let header = MavHeader {
        system_id: system_id.into(),
        component_id: 1,
        sequence: *seq,
    };
    *seq = seq.wrapping_add(1);
    let raw = match signer {
        Some(s) => s.sign(header, msg),
        None => {
            let mut raw = MAVLinkV2MessageRaw::new();
            raw.serialize_message(header, msg);
            raw
        }
    };
    if let Err(e) = socket.send_to(raw.raw_bytes(), to).await {
        debug!(error = %e, "SITL: send failed");
    }
}
