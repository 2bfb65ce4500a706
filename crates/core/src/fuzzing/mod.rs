//! Fuzz targets' entry points (`fuzz/`), built only with the `fuzzing` feature: the fuzzers
//! and the corpus replay (`tests/it/fuzz_corpus.rs`) enable it; no daemon links it.

pub mod mavlink;
pub mod peer;
