//! rendezvous-review — what a flight's logs say afterwards: the `.tlog` reader ([`tlog`]), the
//! review of a `.tlog` or a flight folder with its verdict ([`review`]) and plots ([`plots`]),
//! and the autopilot's responses fitted from a `.tlog` ([`identify`]).

pub mod identify;
pub mod plots;
pub mod review;
pub mod tlog;

pub use review::*;
