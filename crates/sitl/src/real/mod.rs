//! `rendezvous sitl --ardupilot DIR` / `--px4 DIR`: the same landing flown against the real
//! ArduCopter SITL (and with `--boat ardurover` the real ArduRover as the boat) or the real
//! PX4 with its SIH quadrotor, started as child processes, each its own instance.
//!
//! The drone starts on the ground at the scenario's drone position; the drone daemon takes
//! off itself (`--allow-arm`: GUIDED_NOGPS or OFFBOARD, arm, level climb to the scenario's
//! height) and then lands on the boat. Neither simulator has a deck: the deck is the ground
//! at the boat's position, so the scenario's deck height is not used. Scoring is from the
//! simulator's truth (ArduPilot's SIM_STATE, PX4 SIH's HIL_STATE_QUATERNION, in the shared
//! frame from the drone's GPS origin); the setpoint stream is measured by a relay between
//! the autopilot's companion link and the daemon.

pub mod ardupilot;
pub(crate) mod flight;
mod inject;
mod kill;
pub mod px4;
mod score;
pub mod serial;
pub mod ship;

pub use crate::summary::{BoatVehicle, VehicleText};
pub use flight::{RealDrone, run};
