//! The drone–boat link without sockets: the wire format ([`wire`]) and the session that runs
//! over it ([`session`]: handshake, keys, replay window, clock offset, the mapping between the
//! controllers' messages and the wire's bodies). The daemons move the bytes.

pub mod session;
pub mod track;
pub mod wire;

pub use session::{Incoming, LinkStats, PeerSession, link_time_us};
pub use wire::{Key, Role, WireError};

use crate::config::Config;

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
