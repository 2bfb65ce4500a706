//! The drone daemon's MAVLink input: frames parsed as the reader task does, folded into the
//! telemetry, turned into a measurement and passed through the plausibility gate.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    rendezvous_core::fuzzing::mavlink::run(data);
});
