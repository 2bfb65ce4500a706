//! The companion link's round trip to the autopilot, measured with TIMESYNC
//! ([`LinkLatency`]), and the dead time it adds to the loop.
//!
//! The controller predicts over the autopilot's own lags (`uav.attitude_delay_s`,
//! `uav.climb_delay_s`, identified on flights over a link without delay). A companion link
//! with latency adds its round trip to that dead time: a LOCAL_POSITION_NED is older than
//! its arrival says by the way up, and a setpoint acts later by the way down. Flown on the
//! real ArduCopter with 150 ms each way (`bench faults --ardupilot`, row
//! `companion-delay-150ms`), about half the touchdowns were faster than −0.3 m/s and the
//! cascading inner loop went into a limit cycle over the deck.
//!
//! Every second the daemon sends a TIMESYNC request (`tc1` = 0, `ts1` = its own clock in
//! ns); ArduPilot and PX4 answer with `tc1` their clock and `ts1` mirrored, so the round trip
//! is the time since that `ts1`. The smallest of the last [`WINDOW`] round trips is the
//! estimate (queueing only adds delay, so the minimum is the link's own), and the controller
//! adds it, in whole control steps, to the delays its Smith predictors cover
//! (`UavController::set_link_delay_steps`): on a link of a few milliseconds that is 0 steps,
//! and nothing changes.

use std::collections::VecDeque;

use mavlink::dialects::ardupilotmega::{MavMessage, TIMESYNC_DATA};
use tracing::{info, warn};

/// Round trips kept; the estimate is their minimum.
pub const WINDOW: usize = 3;
/// A TIMESYNC answer later than this [s] is not ours (or the link is no use anyway).
const LONGEST_S: f64 = 5.0;
/// The longest round trip the controller compensates [s]: beyond, it flies with this much
/// and says so (a loop with more dead time than this is outside what was tried).
pub const COMPENSATED_UP_TO_S: f64 = 0.5;

/// The companion link's round trip, from TIMESYNC.
#[derive(Clone, Debug, Default)]
pub struct LinkLatency {
    /// The requests in flight: their `ts1` [ns].
    sent: VecDeque<i64>,
    /// The last round trips [s], oldest first.
    round_trips: VecDeque<f64>,
    /// The largest estimate over the run [s].
    pub worst_s: Option<f64>,
    told_beyond: bool,
}

impl LinkLatency {
    /// The request to send at `t` [s, the mission's clock].
    pub fn request(&mut self, t: f64) -> MavMessage {
        // ts1 must be non-zero to be told from an unset field; t is at least the first tick.
        let ts1 = ((t * 1e9) as i64).max(1);
        self.sent.push_back(ts1);
        while self.sent.len() > 2 * WINDOW {
            self.sent.pop_front();
        }
        MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: 0,
            ts1,
            target_system: 0,
            target_component: 0,
        })
    }

    /// A TIMESYNC from the autopilot at `t`: an answer to one of ours is a round trip; a
    /// request of its own (`tc1` = 0) or an answer to somebody else is ignored.
    pub fn on_timesync(&mut self, t: f64, s: &TIMESYNC_DATA) {
        if s.tc1 == 0 {
            return;
        }
        let Some(i) = self.sent.iter().position(|&ts1| ts1 == s.ts1) else {
            return;
        };
        self.sent.drain(..=i);
        let rtt = t - s.ts1 as f64 * 1e-9;
        if !(0.0..=LONGEST_S).contains(&rtt) {
            return;
        }
        let before = self.round_trip_s();
        self.round_trips.push_back(rtt);
        while self.round_trips.len() > WINDOW {
            self.round_trips.pop_front();
        }
        let now = self.round_trip_s();
        if let Some(r) = now {
            self.worst_s = Some(self.worst_s.map_or(r, |w| w.max(r)));
            if before.is_none() {
                info!(
                    round_trip_ms = r * 1e3,
                    "companion link round trip (TIMESYNC)"
                );
            }
            if r > COMPENSATED_UP_TO_S && !self.told_beyond {
                self.told_beyond = true;
                warn!(
                    round_trip_ms = r * 1e3,
                    compensated_ms = COMPENSATED_UP_TO_S * 1e3,
                    "the companion link's round trip is longer than the controller compensates"
                );
            }
        }
    }

    /// The round trip [s]: the smallest of the last [`WINDOW`]; `None` before an answer.
    pub fn round_trip_s(&self) -> Option<f64> {
        self.round_trips.iter().copied().reduce(f64::min)
    }

    /// The round trip as whole control steps of `ts_s` to add to the predicted dead time,
    /// at most [`COMPENSATED_UP_TO_S`]; 0 before an answer.
    pub fn delay_steps(&self, ts_s: f64) -> usize {
        self.round_trip_s()
            .map_or(0, |r| (r.min(COMPENSATED_UP_TO_S) / ts_s).round() as usize)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn answer(ts1: i64) -> TIMESYNC_DATA {
        TIMESYNC_DATA {
            tc1: 123_456_789,
            ts1,
            target_system: 255,
            target_component: 190,
        }
    }

    fn ts1_of(m: &MavMessage) -> i64 {
        match m {
            MavMessage::TIMESYNC(s) => {
                assert_eq!(s.tc1, 0, "a request");
                s.ts1
            }
            other => panic!("not a TIMESYNC: {other:?}"),
        }
    }

    #[test]
    fn the_round_trip_is_the_smallest_of_the_last_answers_in_steps() {
        let mut l = LinkLatency::default();
        assert_eq!(l.delay_steps(0.05), 0);
        // 300 ms round trips, one of them queued 120 ms more.
        for (k, extra) in [0.0, 0.12, 0.0, 0.01].iter().enumerate() {
            let t = 1.0 + k as f64;
            let ts1 = ts1_of(&l.request(t));
            l.on_timesync(t + 0.3 + extra, &answer(ts1));
        }
        assert!((l.round_trip_s().unwrap() - 0.3).abs() < 1e-6);
        assert_eq!(l.delay_steps(0.05), 6);
        // A loopback link: nothing added.
        let mut fast = LinkLatency::default();
        let ts1 = ts1_of(&fast.request(2.0));
        fast.on_timesync(2.004, &answer(ts1));
        assert_eq!(fast.delay_steps(0.05), 0);
        // Beyond what is compensated: capped.
        let mut slow = LinkLatency::default();
        let ts1 = ts1_of(&slow.request(2.0));
        slow.on_timesync(3.5, &answer(ts1));
        assert_eq!(slow.delay_steps(0.05), 10);
        assert_eq!(slow.worst_s, Some(1.5));
    }

    #[test]
    fn requests_and_answers_not_ours_are_ignored() {
        let mut l = LinkLatency::default();
        let ts1 = ts1_of(&l.request(1.0));
        // The autopilot's own request (tc1 = 0), and an answer to somebody else's.
        l.on_timesync(
            1.1,
            &TIMESYNC_DATA {
                tc1: 0,
                ts1: 42,
                target_system: 0,
                target_component: 0,
            },
        );
        l.on_timesync(1.1, &answer(ts1 + 7));
        assert_eq!(l.round_trip_s(), None);
        // Ours, answered twice (a duplicated frame): one round trip.
        l.on_timesync(1.2, &answer(ts1));
        l.on_timesync(1.9, &answer(ts1));
        assert!((l.round_trip_s().unwrap() - 0.2).abs() < 1e-6);
        assert_eq!(l.round_trips.len(), 1);
    }
}
