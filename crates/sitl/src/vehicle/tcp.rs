//! A TCP server endpoint in front of the simulated autopilot's UDP socket, as ArduPilot's
//! SITL (`tcp:5760`) and MAVLink routers offer one: the daemon connects with `tcpout:`, and
//! whole MAVLink frames cross between the stream and the autopilot's datagrams.
//!
//! With `close_at_s` the endpoint hangs up on the daemon at that time (a router restarting,
//! a serial adapter unplugged) and takes the next connection as the first: what the daemon
//! does with a link that closed mid-flight is what is under test.

use std::net::SocketAddr;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio_util::sync::CancellationToken;
use tracing::info;

/// What the endpoint saw.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct TcpStats {
    /// Connections the daemon opened.
    pub connections: u32,
    /// Connections the endpoint closed (the fault).
    pub closed: u32,
}

/// The endpoint: a listener on loopback (port 0) and the UDP socket that speaks for it.
pub struct TcpEndpoint {
    listener: TcpListener,
    udp: UdpSocket,
    autopilot: SocketAddr,
}

impl TcpEndpoint {
    pub async fn bind(autopilot: SocketAddr) -> std::io::Result<Self> {
        Ok(Self {
            listener: TcpListener::bind("127.0.0.1:0").await?,
            udp: UdpSocket::bind("127.0.0.1:0").await?,
            autopilot,
        })
    }

    /// Where the daemon connects (`tcpout:` this).
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.listener.local_addr()
    }

    /// Serves connections one at a time until `shutdown`; the first one still open at
    /// `close_at_s` (since the call) is closed.
    pub async fn run(self, close_at_s: Option<f64>, shutdown: CancellationToken) -> TcpStats {
        let start = tokio::time::Instant::now();
        let mut stats = TcpStats::default();
        let mut close_at =
            close_at_s.map(|s| start + std::time::Duration::from_secs_f64(s.max(0.0)));
        loop {
            let stream = tokio::select! {
                _ = shutdown.cancelled() => return stats,
                r = self.listener.accept() => match r {
                    Ok((s, _)) => s,
                    Err(_) => continue,
                },
            };
            stats.connections += 1;
            let hung_up = self.serve(stream, close_at, &shutdown).await;
            if hung_up {
                stats.closed += 1;
                close_at = None;
                info!("SITL TCP endpoint: closed the daemon's connection (fault)");
            }
        }
    }

    /// One connection until it ends; whether the endpoint closed it at `close_at`.
    async fn serve(
        &self,
        mut stream: TcpStream,
        close_at: Option<tokio::time::Instant>,
        shutdown: &CancellationToken,
    ) -> bool {
        let mut from_daemon = vec![0u8; 4096];
        let mut pending: Vec<u8> = Vec::new();
        let mut datagram = vec![0u8; 65_536];
        let closing = async {
            match close_at {
                Some(at) => tokio::time::sleep_until(at).await,
                None => std::future::pending().await,
            }
        };
        tokio::pin!(closing);
        loop {
            tokio::select! {
                _ = shutdown.cancelled() => return false,
                _ = &mut closing => {
                    let _ = stream.shutdown().await;
                    return true;
                }
                r = stream.read(&mut from_daemon) => match r {
                    Ok(0) | Err(_) => return false,
                    Ok(n) => {
                        pending.extend_from_slice(&from_daemon[..n]);
                        for frame in take_frames(&mut pending) {
                            let _ = self.udp.send_to(&frame, self.autopilot).await;
                        }
                    }
                },
                r = self.udp.recv_from(&mut datagram) => {
                    if let Ok((n, _)) = r
                        && stream.write_all(&datagram[..n]).await.is_err()
                    {
                        return false;
                    }
                }
            }
        }
    }
}

/// The whole MAVLink frames at the front of `bytes` (v1 `0xFE` and v2 `0xFD`, signed or not),
/// removed from it; bytes before a start marker are dropped, a partial frame stays.
pub fn take_frames(bytes: &mut Vec<u8>) -> Vec<Vec<u8>> {
    let mut frames = Vec::new();
    let mut at = 0;
    loop {
        let Some(start) = bytes[at..].iter().position(|b| *b == 0xFD || *b == 0xFE) else {
            at = bytes.len();
            break;
        };
        let s = at + start;
        let Some(&len) = bytes.get(s + 1) else {
            at = s;
            break;
        };
        let len = usize::from(len);
        let total = if bytes[s] == 0xFE {
            6 + len + 2
        } else {
            let Some(&incompat) = bytes.get(s + 2) else {
                at = s;
                break;
            };
            10 + len + 2 + if incompat & 0x01 != 0 { 13 } else { 0 }
        };
        if bytes.len() < s + total {
            at = s;
            break;
        }
        frames.push(bytes[s..s + total].to_vec());
        at = s + total;
    }
    bytes.drain(..at);
    frames
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(seq: u8) -> Vec<u8> {
        let mut bytes = Vec::new();
        let header = mavlink::MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: seq,
        };
        mavlink::write_v2_msg(
            &mut bytes,
            header,
            &rendezvous_core::mavlink::onboard_heartbeat(),
        )
        .unwrap();
        bytes
    }

    #[test]
    fn frames_are_cut_from_a_stream_whatever_the_reads() {
        let stream: Vec<u8> = [vec![0x00, 0x13], frame(1), frame(2), frame(3)].concat();
        // Fed a byte at a time, then in one piece: the same three frames.
        let mut pending = Vec::new();
        let mut got = Vec::new();
        for b in &stream {
            pending.push(*b);
            got.extend(take_frames(&mut pending));
        }
        assert_eq!(got, vec![frame(1), frame(2), frame(3)]);
        assert!(pending.is_empty());
        let mut whole = stream.clone();
        assert_eq!(take_frames(&mut whole).len(), 3);
        // Half a frame stays for the next read.
        let mut half = frame(4)[..7].to_vec();
        assert!(take_frames(&mut half).is_empty());
        assert_eq!(half.len(), 7);
    }
}
