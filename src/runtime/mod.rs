//! The async shell: one driver loop per daemon owning its sockets and timers, driving the
//! pure core. Graceful shutdown through a `CancellationToken`.

pub mod ardupilot;
pub mod boat;
pub mod drone;
pub mod flightlog;
pub mod mavio;
pub mod peer;
#[doc(hidden)]
pub mod peer_fuzz;
pub mod sitl;

/// Takes one peer datagram at local time `now_us`: when it opened a new session in place of
/// the old (the peer restarted), `on_restart` runs first, before the new session's first
/// data reach the mission.
pub(crate) fn take_peer_datagram(
    link: &mut peer::PeerSession,
    now_us: i64,
    bytes: &[u8],
    on_restart: impl FnOnce(),
) -> Result<peer::Incoming, crate::wire::WireError> {
    let incoming = link.handle_datagram(now_us, bytes);
    if link.take_peer_restart() {
        on_restart();
    }
    incoming
}

/// A failed read of the peer socket (an ICMP unreachable from a peer not up yet, a full
/// buffer): counted in `count`, logged at the first and every 100th, never fatal — the peer's
/// staleness is the failsafe.
pub(crate) fn note_peer_socket_error(count: &mut u64, error: &std::io::Error) {
    *count += 1;
    if *count == 1 || count.is_multiple_of(100) {
        tracing::warn!(%error, count = *count, "peer socket error");
    }
}
