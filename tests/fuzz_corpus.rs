//! The fuzz corpora (`fuzz/corpus/`, grown by `cargo +nightly fuzz run`) replayed through the
//! same entry points as the fuzz targets on the stable toolchain: every input the fuzzers kept
//! — any crash they found would be kept too — stays a regression test. Nothing may panic.

use rendezvous::config::{Algorithm, Config};
use rendezvous::control::uav::UavController;
use rendezvous::control::usv::UsvController;
use rendezvous::control::{ControlParams, DriverOptions};
use rendezvous::runtime::peer::{Incoming, PeerSession};
use rendezvous::wire::{self, Key, Role};

fn corpus(target: &str) -> Vec<Vec<u8>> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/corpus")
        .join(target);
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert!(!files.is_empty(), "empty corpus {}", dir.display());
    files.iter().map(|p| std::fs::read(p).unwrap()).collect()
}

#[test]
fn the_peer_datagram_corpus_is_handled_without_panics() {
    let mut config = Config::default();
    config.mpc.algorithm = Algorithm::Distributed;
    let params = || {
        ControlParams::new(
            &config,
            DriverOptions {
                solver_time_limit: false,
            },
        )
        .unwrap()
    };
    let key = Key::new(&[7u8; 32]).unwrap();
    let mut drone_link = PeerSession::new(key.clone(), Role::Drone, &config, 1);
    let mut boat_link = PeerSession::new(key.clone(), Role::Boat, &config, 1);
    let mut uav = UavController::new(params()).unwrap();
    let mut usv = UsvController::new(params()).unwrap();
    let inputs = corpus("peer_datagram");
    let mut accepted = 0;
    for data in &inputs {
        let Some((&mode, rest)) = data.split_first() else {
            continue;
        };
        let bytes = if mode & 1 == 0 || rest.len() < 9 {
            rest.to_vec()
        } else {
            let mut seq = [0u8; 8];
            seq.copy_from_slice(&rest[1..9]);
            wire::seal_raw(&key, rest[0], u64::from_le_bytes(seq), &rest[9..])
        };
        if let Ok(Incoming::Control(m)) = drone_link.handle_datagram(1_000_000, &bytes) {
            uav.handle_peer(m);
            accepted += 1;
        }
        if let Ok(Incoming::Control(m)) = boat_link.handle_datagram(1_000_000, &bytes) {
            usv.handle_peer(m);
            accepted += 1;
        }
    }
    eprintln!("{} inputs, {accepted} reached a controller", inputs.len());
}

#[test]
fn the_mavlink_input_corpus_is_handled_without_panics() {
    for data in corpus("mavlink_input") {
        rendezvous::runtime::drone::fuzz_mavlink_input(&data);
    }
}

#[test]
fn the_tlog_corpus_is_read_without_panics() {
    for data in corpus("tlog_reader") {
        let r = rendezvous::tlog::read_tlog(&data);
        assert!(r.records.len() * 8 <= data.len());
        assert!(r.skipped_bytes <= data.len());
    }
}
