//! rendezvous-core — everything that decides, for landing an autonomous drone on a moving
//! autonomous boat by model predictive control (R. Bereza, "Distributed Model Predictive
//! Control for Rendezvous Problem", KTH 2019).
//!
//! No I/O: no tokio, no sockets, no files, no clocks. Time comes in as an argument (`now_s`,
//! `now_us`, `k`), and what should go out comes back as values (a setpoint, a datagram, a
//! decision record). The crates above it (`rendezvous-daemon`, `rendezvous-sitl`, …) own the
//! sockets, files and clocks; `tests/it/layering.rs` holds this crate to the rule.
//!
//! From the bottom up: [`config`] (typed, validated parameters); [`model`], [`plan`],
//! [`safety`], [`heave`] (the models, states, safe region and deck motion of SPEC §2–3);
//! [`qp`] (the problems and both solver backends); [`feedback`], [`attitude`] (pole placement,
//! virtual inputs → attitude); [`control`] (the three algorithms); [`mavlink`] (the MAVLink
//! mapping, the autopilot profiles, signing); [`link`] (the drone–boat wire and session);
//! [`mission`] (the daemons' supervisors); [`score`] (landed? safe?). See `docs/design.md`.

// Index loops over 2×2 blocks read like the math they implement.
#![allow(clippy::needless_range_loop)]

pub mod attitude;
pub mod config;
pub mod control;
pub mod feedback;
pub mod heave;
pub mod link;
pub mod mavlink;
pub mod mission;
pub mod model;
pub mod observer;
pub mod plan;
pub mod qp;
pub mod rangefinder;
pub mod safety;
pub mod score;
pub mod stats;
pub mod vessel;

#[cfg(feature = "fuzzing")]
pub mod fuzzing;
