//! The drone–boat link without sockets: the wire format ([`wire`]) and the session that runs
//! over it ([`session`]: handshake, keys, replay window, clock offset, the mapping between the
//! controllers' messages and the wire's bodies). The daemons move the bytes.

pub mod session;
pub mod track;
pub mod wire;

pub use session::{Incoming, LinkStats, PeerSession, link_time_us, model_hash};
pub use wire::{Key, Role, WireError};
