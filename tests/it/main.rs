//! The integration tests, one binary (the crates are linked once): a module per subject.

mod ardupilot;
mod cli;
mod config;
mod control;
mod daemons;
mod faults;
mod fuzz_corpus;
mod interop;
mod layering;
mod link;
mod model;
mod properties;
mod px4;
mod qp;
mod radio;
mod real_sitl;
mod review;
mod riccati;
mod serial;
mod service;
mod signing;
mod simulate;
mod sitl;
mod sitl_flood;
mod sitl_realtime;
mod wire;
