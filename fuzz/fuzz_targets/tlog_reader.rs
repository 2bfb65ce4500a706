//! The lenient .tlog reader behind `rendezvous review`: any bytes give partial results, never
//! a panic, and what it reports adds up.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let r = rendezvous_review::tlog::read_tlog(data);
    assert!(r.records.len() * 8 <= data.len());
    assert!(r.skipped_bytes <= data.len());
});
