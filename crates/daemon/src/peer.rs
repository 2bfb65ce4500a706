//! The drone–boat link's socket side: a [`PeerSession`] (pure, in the core) driven over a
//! UDP socket. Datagrams go out as the session queues them; a failed send is a lost datagram.

use std::net::SocketAddr;

use rand::SeedableRng;
use rand::rngs::StdRng;
use rendezvous_core::link::wire::WireError;
use rendezvous_core::link::{Incoming, PeerSession};
use tokio::net::UdpSocket;

/// The daemons' nonce generator, seeded from the operating system's randomness.
pub fn os_rng() -> std::io::Result<StdRng> {
    StdRng::try_from_os_rng().map_err(|e| {
        std::io::Error::other(format!(
            "no randomness from the operating system for the link's handshake nonces: {e}"
        ))
    })
}

/// Sends every datagram `link` has queued to `peer`. A failed send (no route, buffer full) is
/// logged and dropped like a lost datagram: the link tolerates loss, the loop must not stop.
pub async fn flush(link: &mut PeerSession, socket: &UdpSocket, peer: SocketAddr) {
    for d in link.drain() {
        if let Err(e) = socket.send_to(&d, peer).await {
            tracing::debug!(error = %e, %peer, "peer datagram not sent");
        }
    }
}

/// Takes one peer datagram at local time `now_us`: when it opened a new session in place of
/// the old (the peer restarted), `on_restart` runs first, before the new session's first
/// data reach the mission.
pub fn take_datagram(
    link: &mut PeerSession,
    now_us: i64,
    bytes: &[u8],
    on_restart: impl FnOnce(),
) -> Result<Incoming, WireError> {
    let incoming = link.handle_datagram(now_us, bytes);
    if link.take_peer_restart() {
        on_restart();
    }
    incoming
}

/// A failed read of the peer socket (an ICMP unreachable from a peer not up yet, a full
/// buffer): counted in `count`, logged at the first and every 100th, never fatal — the peer's
/// staleness is the failsafe.
pub fn note_socket_error(count: &mut u64, error: &std::io::Error) {
    *count += 1;
    if *count == 1 || count.is_multiple_of(100) {
        tracing::warn!(%error, count = *count, "peer socket error");
    }
}
