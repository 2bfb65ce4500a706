//! rendezvous-sitl — landings flown in simulation, each scored from the simulator's truth
//! (`rendezvous_core::score`):
//!
//! - [`local`]: the thesis's local setup (both vehicles on their linear models in one
//!   process, a simulated link and clock): `rendezvous simulate`;
//! - [`vehicle`]: the built-in SITL's simulated vehicles, which speak MAVLink as ArduCopter,
//!   PX4 and ArduRover do: a nonlinear drone with wind, a hull, their modes and failsafes,
//!   written apart from the daemons' own tables and models;
//! - [`builtin`]: a landing with both daemons over real loopback sockets against those
//!   vehicles, on the wall clock or one simulated clock: `rendezvous sitl`;
//! - [`real`]: the same against the real ArduCopter/ArduRover and PX4 SITLs, as child
//!   processes: `rendezvous sitl --ardupilot DIR`, `--px4 DIR`;
//!
//! and what they share: the [`scenario`] file, the daemons' [`link`] through an impairment
//! relay, the [`tasks`] and clocks a flight runs on, and its [`summary`].

pub mod builtin;
pub mod faults;
pub mod link;
pub mod local;
pub mod real;
pub mod scenario;
pub mod summary;
pub mod tasks;
pub mod vehicle;

pub use builtin::{fly, run};
pub use scenario::{SITL_ORIGIN, Scenario, THESIS_SCENARIO};
pub use summary::{RealAutopilot, SitlSummary};
pub use tasks::{Clock, SitlOptions, runtime};
