//! Reading `.tlog` files, whatever wrote them (ours, pymavlink, MAVProxy, an autopilot):
//! records of an 8-byte big-endian timestamp (µs since the Unix epoch) and one raw MAVLink
//! frame (v1 or v2, as on the wire). There is no file header and no record length: a reader
//! finds the frame's length from its own header. [`read_tlog`] recovers from truncation and
//! garbage by resynchronising on the next record whose frame checksum is right.

use std::io;
use std::path::Path;

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MavlinkVersion, Message};
use rendezvous_core::mission::record::previous_part;

/// One decoded record of a `.tlog`.
#[derive(Clone, Debug, PartialEq)]
pub struct TlogRecord {
    /// Record timestamp [µs since the Unix epoch].
    pub unix_us: u64,
    pub system_id: u32,
    pub component_id: u8,
    pub message: MavMessage,
}

/// What [`read_tlog`] found.
#[derive(Clone, Debug, Default)]
pub struct TlogRead {
    pub records: Vec<TlogRecord>,
    /// Bytes that belonged to no valid record (garbage, corrupted frames).
    pub skipped_bytes: usize,
    /// Places where the reader lost and found the record stream again.
    pub resyncs: usize,
    /// Well-formed frames of messages this dialect does not know (skipped).
    pub unknown_messages: usize,
    /// Frames with a valid checksum whose payload did not decode.
    pub undecodable: usize,
    /// The file ends inside a record.
    pub truncated_tail: bool,
    pub total_bytes: usize,
}

const MAGIC_V1: u8 = 0xFE;
const MAGIC_V2: u8 = 0xFD;
const SIGNED_FLAG: u8 = 0x01;
const SIGNATURE_LEN: usize = 13;

enum Frame {
    /// A whole frame of this many bytes, with a valid checksum.
    Valid {
        len: usize,
        version: MavlinkVersion,
        system_id: u32,
        component_id: u8,
        message_id: u32,
        payload: std::ops::Range<usize>,
    },
    /// A frame of a message id the dialect does not know (its checksum cannot be checked).
    Unknown { len: usize },
    /// Not a frame here.
    Invalid,
    /// Could be a frame, but the data end first.
    Short,
}

/// Looks for a MAVLink frame at the start of `b`.
fn frame_at(b: &[u8]) -> Frame {
    let Some(&magic) = b.first() else {
        return Frame::Short;
    };
    let (header_len, version) = match magic {
        MAGIC_V2 => (10, MavlinkVersion::V2),
        MAGIC_V1 => (6, MavlinkVersion::V1),
        _ => return Frame::Invalid,
    };
    if b.len() < header_len {
        return Frame::Short;
    }
    let payload_len = usize::from(b[1]);
    let (len, system_id, component_id, message_id) = match version {
        MavlinkVersion::V2 => {
            let flags = b[2];
            if flags & !SIGNED_FLAG != 0 {
                return Frame::Invalid;
            }
            let signature = if flags & SIGNED_FLAG != 0 {
                SIGNATURE_LEN
            } else {
                0
            };
            let id = u32::from(b[7]) | u32::from(b[8]) << 8 | u32::from(b[9]) << 16;
            (
                header_len + payload_len + 2 + signature,
                u32::from(b[5]),
                b[6],
                id,
            )
        }
        MavlinkVersion::V1 => (
            header_len + payload_len + 2,
            u32::from(b[3]),
            b[4],
            u32::from(b[5]),
        ),
    };
    if b.len() < header_len + payload_len + 2 {
        return Frame::Short;
    }
    let Some(extra) = known_extra_crc(message_id) else {
        return if b.len() >= len {
            Frame::Unknown { len }
        } else {
            Frame::Short
        };
    };
    let crc_end = header_len + payload_len;
    let crc = mavlink::calculate_crc(&b[1..crc_end], extra);
    if crc != u16::from_le_bytes([b[crc_end], b[crc_end + 1]]) {
        return Frame::Invalid;
    }
    if b.len() < len {
        return Frame::Short;
    }
    Frame::Valid {
        len,
        version,
        system_id,
        component_id,
        message_id,
        payload: header_len..crc_end,
    }
}

/// The CRC seed of a message id, if the dialect knows it.
fn known_extra_crc(id: u32) -> Option<u8> {
    // HEARTBEAT (id 0) is known and has a nonzero extra CRC; the generated code answers 0
    // for ids it does not know.
    let extra = MavMessage::extra_crc(id);
    (extra != 0 || MavMessage::default_message_from_id(id).is_some()).then_some(extra)
}

/// Reads every record of a `.tlog` image. Never fails: what cannot be read is counted.
pub fn read_tlog(bytes: &[u8]) -> TlogRead {
    let mut out = TlogRead {
        total_bytes: bytes.len(),
        ..TlogRead::default()
    };
    let mut pos = 0;
    let mut lost = false;
    while pos < bytes.len() {
        let rest = &bytes[pos..];
        if rest.len() < 9 {
            out.truncated_tail = true;
            break;
        }
        let unix_us = u64::from_be_bytes(rest[..8].try_into().expect("8 bytes"));
        match frame_at(&rest[8..]) {
            Frame::Valid {
                len,
                version,
                system_id,
                component_id,
                message_id,
                payload,
            } => {
                let body = &rest[8..][payload];
                match MavMessage::parse(version, message_id, body) {
                    Ok(message) => out.records.push(TlogRecord {
                        unix_us,
                        system_id,
                        component_id,
                        message,
                    }),
                    Err(_) => out.undecodable += 1,
                }
                pos += 8 + len;
                lost = false;
            }
            Frame::Unknown { len } if !lost => {
                out.unknown_messages += 1;
                pos += 8 + len;
            }
            Frame::Short if !lost => {
                out.truncated_tail = true;
                break;
            }
            Frame::Unknown { .. } | Frame::Short | Frame::Invalid => {
                if !lost {
                    out.resyncs += 1;
                    lost = true;
                }
                out.skipped_bytes += 1;
                pos += 1;
            }
        }
    }
    out
}

/// Reads a `.tlog` file, with its previous rotated part first if there is one.
pub fn read_tlog_file(path: &Path) -> io::Result<TlogRead> {
    let previous = previous_part(path);
    let mut bytes = Vec::new();
    if previous.exists() {
        bytes = std::fs::read(&previous)?;
    }
    bytes.extend(std::fs::read(path)?);
    Ok(read_tlog(&bytes))
}
