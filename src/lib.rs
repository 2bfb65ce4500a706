//! rendezvous — landing an autonomous drone on a moving autonomous boat by model predictive
//! control (R. Bereza, "Distributed Model Predictive Control for Rendezvous Problem", KTH 2019).
//!
//! The crate is split like quinn: a deterministic core that decides — [`model`], [`safety`],
//! [`qp`], [`feedback`], [`attitude`], [`plan`] and the algorithms in [`control`] — which never
//! reads a clock, spawns a task or touches a socket; and drivers around it. [`sim`] is the
//! local simulation (both vehicles in one process, simulated link), run by
//! `rendezvous simulate`. See `docs/design.md` for frames, signs and the QP layouts.

// Index loops over 2×2 blocks read like the math they implement.
#![allow(clippy::needless_range_loop)]

pub mod attitude;
pub mod bench;
pub mod config;
pub mod control;
pub mod feedback;
pub mod heave;
pub mod identify;
pub mod logsink;
pub mod mav;
pub mod mission;
pub mod model;
pub mod plan;
pub mod qp;
pub mod rangefinder;
pub mod review;
pub mod runtime;
pub mod safety;
pub mod signing;
pub mod sim;
pub mod sitl;
pub mod tlog;
pub mod wire;
