//! The fuzz corpora (`fuzz/corpus/`, grown by `cargo +nightly fuzz run`) replayed through the
//! same entry points as the fuzz targets on the stable toolchain: every input the fuzzers kept
//! — any crash they found would be kept too — stays a regression test. Nothing may panic.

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

/// Every corpus input runs in a fresh world (`rendezvous_core::fuzzing::peer`), and enough of them get
/// through each layer: a change that stopped inputs reaching the body decoder, the session
/// or the controllers (a wrong key in the target, a format change without a new corpus)
/// fails here rather than leaving the fuzzer knocking at the MAC.
#[test]
fn the_peer_datagram_corpus_is_handled_and_reaches_every_layer() {
    use rendezvous_core::fuzzing::peer::{self as peer_fuzz, Coverage};
    let inputs = corpus("peer_datagram");
    let mut total = Coverage::default();
    let (mut authenticated, mut session, mut controllers) = (0, 0, 0);
    for data in &inputs {
        let c = peer_fuzz::run(data);
        authenticated += usize::from(c.authenticated > 0);
        session += usize::from(c.session > 0);
        controllers += usize::from(c.controllers > 0);
        total += c;
    }
    let n = inputs.len();
    eprintln!(
        "{n} inputs: {authenticated} reach the body decoder, {session} the session, \
         {controllers} a controller; {total:?}"
    );
    // About half of what the committed corpus reaches (docs/reliability.md, "Fuzzing").
    assert!(n >= 100, "a corpus of {n} inputs");
    assert!(
        authenticated * 2 >= n,
        "{authenticated} of {n} reach the body decoder"
    );
    assert!(session * 4 >= n, "{session} of {n} reach the session");
    // The committed corpus was grown on wire version 4: its plan, input-plan and boat-state
    // bodies do not decode since version 5 (tracks, `have`), so few of its inputs reach a
    // controller now (23 of 1439 with the version 5 seeds rewritten, 19 before). Until it is
    // grown again with `cargo +nightly fuzz run peer_datagram` (1 in 20 did before), at
    // least 20 must.
    assert!(controllers >= 20, "{controllers} of {n} reach a controller");
    assert!(total.restarts > 0, "no input reaches a restart");
    assert!(
        total.datagrams > total.authenticated,
        "no input is refused at the MAC"
    );
}

/// The seed inputs (one genuine body of each kind) each get as far as they should: a
/// signed plan, state, inputs, deck or vessel estimate to a controller, the handshake bodies
/// into the session.
#[test]
fn the_peer_datagram_seeds_reach_their_layer() {
    use rendezvous_core::fuzzing::peer as peer_fuzz;
    let seeds = peer_fuzz::seeds();
    let reached: Vec<_> = seeds.iter().map(|s| peer_fuzz::run(s)).collect();
    for (i, c) in reached.iter().enumerate() {
        assert_eq!(c.datagrams, 1);
        assert_eq!((c.authenticated, c.session), (1, 1), "seed {i}: {c:?}");
    }
    let to_controllers = reached.iter().filter(|c| c.controllers == 1).count();
    assert_eq!(to_controllers, 6, "{reached:?}");
    let restarts: u64 = reached.iter().map(|c| c.restarts).sum();
    assert_eq!(restarts, 1, "the restart seed: {reached:?}");
}

/// Writes the seeds into `fuzz/corpus/peer_datagram` (run once when the input format
/// changes: `cargo test --release --test fuzz_corpus -- --ignored`).
#[test]
#[ignore]
fn write_the_peer_datagram_seeds() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus/peer_datagram");
    std::fs::create_dir_all(&dir).unwrap();
    for (i, s) in rendezvous_core::fuzzing::peer::seeds().iter().enumerate() {
        std::fs::write(dir.join(format!("seed-{i:02}")), s).unwrap();
    }
}

#[test]
fn the_mavlink_input_corpus_is_handled_without_panics() {
    for data in corpus("mavlink_input") {
        rendezvous_core::fuzzing::mavlink::run(&data);
    }
}

#[test]
fn the_tlog_corpus_is_read_without_panics() {
    for data in corpus("tlog_reader") {
        let r = rendezvous_review::tlog::read_tlog(&data);
        assert!(r.records.len() * 8 <= data.len());
        assert!(r.skipped_bytes <= data.len());
    }
}
