//! The mission layer: what the daemons decide about the vehicle beyond the control law —
//! modes, hand-overs, exits — as sans-IO state machines. Time is passed in, actions come
//! out (`poll_action`), and the next instant that matters is `poll_timeout`; no sockets, no
//! tokio, no files, so every path is a table test (the quinn-proto shape, `../shared/STYLE.md`).
//!
//! - [`boat`]: the boat daemon's supervisor (its autopilot's modes, the exit to HOLD).
//! - [`drone`]: the drone daemon's supervisor, which the pieces below make up.
//! - [`phase`]: the mission phases and the rules that move between them.
//! - [`exit`]: on every way out while the daemon commands the vehicle, the mode the autopilot
//!   is left in and the requests that get it there.
//! - [`lock`]: which MAVLink frames are the vehicle's (one autopilot, locked).
//! - [`telemetry`]: whether the autopilot's telemetry can be flown on (fresh, plausible), and
//!   what a step does when it cannot.
//! - [`latency`]: the companion link's round trip (TIMESYNC), added to the dead time the
//!   controller predicts over.
//! - [`velocity`]: the reported velocity checked against the reported position, and its bias
//!   taken out.
//! - [`record`]: the decision records the daemons log.
//! - [`status`]: what the operator is told (STATUSTEXT), rate-limited.
//! - [`request`]: asking for the external mode, and when the pilot's "no" stops it.
//! - [`timers`]: the missions' timers, an enum and a table of deadlines.
//!
//! Both missions are a [`Mission`]: one driver loop (`rendezvous_daemon::driver`) runs
//! either, moving MAVLink frames, peer datagrams and outer solves between the mission and the
//! world and sleeping until [`Mission::poll_timeout`].

use mavlink::dialects::ardupilotmega::MavMessage;

use std::collections::VecDeque;

use crate::control::PeerMessage;
use crate::control::planner::OuterSolve;
use crate::link::PeerSession;
use crate::link::wire::WireError;
use crate::mission::exit::ExitCause;

pub mod boat;
pub mod drone;
pub mod exit;
pub mod latency;
pub mod lock;
pub mod lull;
pub mod phase;
pub mod record;
pub mod request;
pub mod status;
pub mod telemetry;
pub mod timers;
pub mod velocity;

/// What a mission asks of its driver, in the order it is to be done.
#[derive(Debug)]
pub enum Action<J, R> {
    /// This control step's setpoint for the autopilot (its latency from the step's
    /// scheduled instant is measured).
    Setpoint(MavMessage),
    /// Any other frame for the autopilot (mode, arm, requests, heartbeat, STATUSTEXT).
    Mavlink(MavMessage),
    /// The autopilot locked onto: address the link's commands to this system.
    Target(u8),
    /// A datagram for the peer daemon, sealed by the mission's link session.
    Datagram(Vec<u8>),
    /// An outer solve to run off the control path; its result comes back through
    /// [`Mission::handle_job_result`].
    Solve(J),
    /// A decision record for the flight log.
    Log(Box<R>),
    /// Write what the decision log holds (each housekeeping period: a crash loses at most
    /// that much).
    FlushLogs,
}

/// A daemon's supervisor as its driver sees it: sans-IO, time passed in as seconds since the
/// daemon started, actions polled out.
///
/// The driver's loop: until [`Mission::poll_timeout`] is `None`, wait for the first of that
/// instant (→ [`Mission::handle_timeout`]), a MAVLink frame, a peer datagram, a finished
/// outer solve or a shutdown; after each, carry out every [`Mission::poll_action`]. Once
/// [`Mission::exiting`], the driver reads only the autopilot link (the hand-over's answers)
/// and the timers.
pub trait Mission {
    /// The outer solve it hands out.
    type Job: OuterSolve;
    /// Its decision record.
    type Record: serde::Serialize;
    /// What it reports at the end.
    type Report;

    /// The next action, in order (call until `None` after every `handle_*`).
    fn poll_action(&mut self) -> Option<Action<Self::Job, Self::Record>>;
    /// The next instant [s] at which [`Self::handle_timeout`] has something to do; `None`
    /// once finished.
    fn poll_timeout(&self) -> Option<f64>;
    /// `now_s` has reached the instant [`Self::poll_timeout`] named: the timer due first
    /// runs (one per call; the driver calls again while one is due).
    fn handle_timeout(&mut self, now_s: f64);
    /// One frame from the autopilot link (`system_id`, `component_id` as on the wire).
    fn handle_mavlink(
        &mut self,
        now_s: f64,
        system_id: u32,
        component_id: u8,
        message: &MavMessage,
    );
    /// A frame from the autopilot link that did not parse (counted).
    fn handle_mavlink_error(&mut self);
    /// The MAVLink connection closed; `reopened`: the driver has opened it again (then the
    /// hand-over asks the autopilot as on any exit; else nothing can be asked).
    fn handle_link_closed(&mut self, now_s: f64, reopened: bool);
    /// One datagram from the peer daemon; a refused one is counted and named.
    fn handle_datagram(&mut self, now_s: f64, bytes: &[u8]) -> Result<(), WireError>;
    /// An outer solve handed out by [`Action::Solve`] has finished.
    fn handle_job_result(&mut self, done: <Self::Job as OuterSolve>::Done);
    /// A way out the driver saw (shutdown, a failed task); the first exit wins.
    fn handle_exit(&mut self, now_s: f64, cause: ExitCause);
    /// Whether an exit has begun.
    fn exiting(&self) -> bool;
    /// The report, once finished (the driver adds what only it measures).
    fn into_report(self) -> Self::Report;
}

/// What a mission's handlers queue: an action for the driver, or a message for the peer that
/// the link seals when its turn comes (so that datagrams and frames leave in the order
/// decided).
// Actions (a MAVLink frame inline) are the common case: boxing them would cost an
// allocation per frame.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
pub(crate) enum Queued<J, R> {
    Do(Action<J, R>),
    Peer(PeerMessage),
    /// The drone's end-of-mission notice to the boat.
    Finished {
        landed: bool,
    },
}

/// The next action of a mission: the link's datagrams first (they were queued by what came
/// before), then the queue in order, sealing its peer messages as they come up.
pub(crate) fn next_action<J, R>(
    queue: &mut VecDeque<Queued<J, R>>,
    link: &mut PeerSession,
) -> Option<Action<J, R>> {
    loop {
        if let Some(datagram) = link.poll_transmit() {
            return Some(Action::Datagram(datagram));
        }
        match queue.pop_front()? {
            Queued::Do(action) => return Some(action),
            Queued::Peer(message) => link.send(&message),
            Queued::Finished { landed } => link.send_finished(landed),
        }
    }
}

/// A link session for the table tests (no peer answers it: it never agrees).
#[cfg(test)]
fn test_link(
    config: &crate::config::Config,
    role: crate::link::wire::Role,
) -> crate::link::PeerSession {
    use rand::SeedableRng;
    let key = crate::link::wire::Key::new(&[7u8; 32]).expect("a 32-byte key");
    crate::link::PeerSession::new(key, role, config, rand::rngs::StdRng::seed_from_u64(1))
}
