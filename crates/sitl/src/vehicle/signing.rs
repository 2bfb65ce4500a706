//! A simulated vehicle's MAVLink 2 signing, on the vehicle's own clock: Unix time at its
//! start plus the runtime's elapsed time (simulated time on the simulated clock), as a real
//! autopilot signs by its own clock.

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader};
use rendezvous_core::mavlink::signing::{LinkSigning, Rejection, Signer, SigningStats};
use rendezvous_daemon::mavio::UnixClock;

/// A [`Signer`] with the clock it signs and checks by.
pub struct ClockedSigner {
    signer: Signer,
    clock: UnixClock,
}

impl ClockedSigner {
    pub fn new(signing: &LinkSigning) -> Self {
        Self {
            signer: signing.signer(),
            clock: UnixClock::new(),
        }
    }

    /// Accepts or refuses a received frame (counted).
    pub fn check(&mut self, raw: &MAVLinkMessageRaw) -> Result<(), Rejection> {
        self.signer.check(self.clock.now_us(), raw)
    }

    /// `message` as a signed MAVLink 2 frame.
    pub fn sign(&mut self, header: MavHeader, message: &MavMessage) -> MAVLinkV2MessageRaw {
        self.signer.sign(self.clock.now_us(), header, message)
    }

    pub fn stats(&self) -> SigningStats {
        self.signer.stats()
    }

    pub fn requires_signing(&self) -> bool {
        self.signer.requires_signing()
    }
}
