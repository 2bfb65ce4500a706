//! The drone–boat datagram path: decoding (magic, version, role, length, HMAC, postcard body,
//! finiteness), the session (handshake, replay window, clock offset) and the controllers'
//! `handle_peer`. Half the inputs are raw bytes (almost all stop at the MAC); the other half
//! are arbitrary payloads signed with the session key, so the fuzzer reaches what lies behind
//! the MAC — the part a key holder, or a bug in our own sender, could feed.
#![no_main]

use std::cell::RefCell;

use libfuzzer_sys::fuzz_target;
use rendezvous::config::{Algorithm, Config};
use rendezvous::control::uav::UavController;
use rendezvous::control::usv::UsvController;
use rendezvous::control::{ControlParams, DriverOptions};
use rendezvous::runtime::peer::{Incoming, PeerSession};
use rendezvous::wire::{self, Key, Role};

struct World {
    key: Key,
    drone_link: PeerSession,
    boat_link: PeerSession,
    uav: UavController,
    usv: UsvController,
}

fn world() -> World {
    let mut config = Config::default();
    config.mpc.algorithm = Algorithm::Distributed;
    let key = Key::new(&[7u8; 32]).expect("32-byte key");
    let params = || {
        ControlParams::new(
            &config,
            DriverOptions {
                solver_time_limit: false,
            },
        )
        .expect("default configuration is valid")
    };
    World {
        drone_link: PeerSession::new(key.clone(), Role::Drone, &config, 1),
        boat_link: PeerSession::new(key.clone(), Role::Boat, &config, 1),
        uav: UavController::new(params()).expect("builds"),
        usv: UsvController::new(params()).expect("builds"),
        key,
    }
}

thread_local! {
    static WORLD: RefCell<World> = RefCell::new(world());
}

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    WORLD.with(|w| {
        let w = &mut *w.borrow_mut();
        let bytes = if mode & 1 == 0 || rest.len() < 9 {
            rest.to_vec()
        } else {
            let mut seq = [0u8; 8];
            seq.copy_from_slice(&rest[1..9]);
            wire::seal_raw(&w.key, rest[0], u64::from_le_bytes(seq), &rest[9..])
        };
        let now_us = 1_000_000;
        if let Ok(Incoming::Control(m)) = w.drone_link.handle_datagram(now_us, &bytes) {
            w.uav.handle_peer(m);
        }
        if let Ok(Incoming::Control(m)) = w.boat_link.handle_datagram(now_us, &bytes) {
            w.usv.handle_peer(m);
        }
    });
});
