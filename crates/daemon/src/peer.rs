//! The drone–boat link's one impure need: randomness for the handshake nonces. The session
//! (`rendezvous_core::link::PeerSession`) lives in the missions; the driver
//! ([`crate::driver`]) moves its datagrams over the UDP socket.

use rand::SeedableRng;
use rand::rngs::StdRng;

/// The daemons' nonce generator, seeded from the operating system's randomness.
pub fn os_rng() -> std::io::Result<StdRng> {
    StdRng::try_from_os_rng().map_err(|e| {
        std::io::Error::other(format!(
            "no randomness from the operating system for the link's handshake nonces: {e}"
        ))
    })
}
