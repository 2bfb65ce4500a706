//! The drone–boat datagram path: decoding (magic, version, role, session, length, HMAC,
//! postcard body, finiteness), the session (handshake, candidates, replay window, clock
//! offset, time window, restart) and the controllers' `handle_peer`. Each input is a
//! sequence of datagrams into a fresh world (`rendezvous_core::fuzzing::peer`): raw bytes,
//! or payloads signed in the session or under the handshake key, so the fuzzer reaches
//! what lies behind the MAC — the part a key holder, or a bug in our own sender, could feed.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    rendezvous_core::fuzzing::peer::run(data);
});
