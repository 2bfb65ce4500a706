//! What the operator sees: STATUSTEXT to the autopilot, which shows it and routes it on to the
//! ground station (QGroundControl, Mission Planner, MAVProxy), for phase changes, failsafes,
//! refusals, the landing and the exit.
//!
//! Rate-limited (at most [`MAX_PER_WINDOW`] in any [`WINDOW_S`]) so that a failsafe that
//! flaps cannot flood a radio link; what waits is sent in order, and beyond [`MAX_QUEUED`]
//! waiting the least severe is dropped (counted). Texts are cut to STATUSTEXT's 50 bytes at a
//! character boundary, after the prefix [`PREFIX`] that names the sender.

use std::collections::VecDeque;

use mavlink::dialects::ardupilotmega::MavSeverity;
use serde::Serialize;

/// At most this many STATUSTEXT in any window of [`WINDOW_S`].
pub const MAX_PER_WINDOW: usize = 5;
/// The rate limit's window [s].
pub const WINDOW_S: f64 = 1.0;

/// A due time counts as reached this close before it [s] (as in `mission::exit`).
const DUE_SLACK_S: f64 = 1e-3;
/// At most this many waiting; beyond, the least severe is dropped.
pub const MAX_QUEUED: usize = 20;
/// What every text starts with, so that the operator knows it is the landing daemon's.
pub const PREFIX: &str = "RDV ";
/// STATUSTEXT's text field [bytes].
pub const TEXT_BYTES: usize = 50;

/// Counts for the report (`--json`: `drone.statustext`).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct StatusStats {
    pub sent: u64,
    pub dropped: u64,
}

/// The outgoing queue.
#[derive(Clone, Debug, Default)]
pub struct StatusTexts {
    waiting: VecDeque<(MavSeverity, String)>,
    sent_at: VecDeque<f64>,
    stats: StatusStats,
}

/// `text` with the prefix, cut to [`TEXT_BYTES`] at a character boundary.
pub fn framed(text: &str) -> String {
    let mut s = format!("{PREFIX}{text}");
    if s.len() > TEXT_BYTES {
        let mut end = TEXT_BYTES;
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        s.truncate(end);
    }
    s
}

impl StatusTexts {
    /// Queues `text` at `severity`.
    pub fn say(&mut self, severity: MavSeverity, text: &str) {
        self.waiting.push_back((severity, framed(text)));
        if self.waiting.len() > MAX_QUEUED {
            // MavSeverity counts up from EMERGENCY (0): the largest is the least severe;
            // of those, the newest goes.
            let worst = self
                .waiting
                .iter()
                .enumerate()
                .max_by_key(|(i, (s, _))| (*s as u8, *i))
                .map(|(i, _)| i);
            if let Some(i) = worst {
                self.waiting.remove(i);
                self.stats.dropped += 1;
            }
        }
    }

    /// The next text to send at `now_s`, if the rate limit allows one.
    pub fn poll(&mut self, now_s: f64) -> Option<(MavSeverity, String)> {
        // The same sum as `poll_timeout`'s, with the driver's timer slack: woken at the time
        // it named, the text must go (a difference `now − t` can fall a rounding short of
        // the window, and a driver would spin on a time that never comes).
        while self
            .sent_at
            .front()
            .is_some_and(|t| now_s + DUE_SLACK_S >= t + WINDOW_S)
        {
            self.sent_at.pop_front();
        }
        if self.sent_at.len() >= MAX_PER_WINDOW {
            return None;
        }
        let next = self.waiting.pop_front()?;
        self.sent_at.push_back(now_s);
        self.stats.sent += 1;
        Some(next)
    }

    /// When the next waiting text may go, if one waits.
    pub fn poll_timeout(&self) -> Option<f64> {
        if self.waiting.is_empty() {
            return None;
        }
        Some(if self.sent_at.len() >= MAX_PER_WINDOW {
            self.sent_at.front().map_or(0.0, |t| t + WINDOW_S)
        } else {
            0.0
        })
    }

    pub fn stats(&self) -> &StatusStats {
        &self.stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_text_waiting_for_the_window_goes_at_the_time_poll_timeout_names() {
        // 15.4 + 1.0 − 15.4 is a rounding short of 1.0: woken at 16.4, the text must go.
        let mut s = StatusTexts::default();
        for _ in 0..=MAX_PER_WINDOW {
            s.say(MavSeverity::MAV_SEVERITY_INFO, "x");
        }
        for _ in 0..MAX_PER_WINDOW {
            assert!(s.poll(15.4).is_some());
        }
        assert!(s.poll(15.4).is_none());
        let at = s.poll_timeout().unwrap();
        assert!(s.poll(at).is_some(), "not sent at {at}, the time it named");
        assert_eq!(s.poll_timeout(), None);
    }

    #[test]
    fn texts_are_prefixed_and_cut_at_fifty_bytes_on_a_character_boundary() {
        assert_eq!(framed("landed"), "RDV landed");
        let long = framed(&"é".repeat(40));
        assert!(
            long.len() <= TEXT_BYTES && long.starts_with(PREFIX),
            "{long}"
        );
        assert_eq!(long.len(), 50, "4 + 23 × 2 bytes: {}", long.len());
    }

    #[test]
    fn at_most_five_a_second_in_order() {
        let mut q = StatusTexts::default();
        for i in 0..8 {
            q.say(MavSeverity::MAV_SEVERITY_INFO, &format!("m{i}"));
        }
        let mut got = Vec::new();
        while let Some((_, t)) = q.poll(0.0) {
            got.push(t);
        }
        assert_eq!(got, ["RDV m0", "RDV m1", "RDV m2", "RDV m3", "RDV m4"]);
        assert_eq!(q.poll(0.99), None);
        assert_eq!(q.poll_timeout(), Some(1.0));
        assert_eq!(q.poll(1.0).unwrap().1, "RDV m5");
        assert_eq!(q.stats().sent, 6);
    }

    #[test]
    fn a_flood_drops_the_least_severe_and_keeps_the_critical() {
        let mut q = StatusTexts::default();
        q.say(MavSeverity::MAV_SEVERITY_CRITICAL, "refused");
        for i in 0..30 {
            q.say(MavSeverity::MAV_SEVERITY_INFO, &format!("flap {i}"));
        }
        assert_eq!(q.stats().dropped, 11);
        assert_eq!(
            q.poll(0.0).unwrap(),
            (MavSeverity::MAV_SEVERITY_CRITICAL, "RDV refused".into())
        );
        // The oldest INFO ones were kept (the newest dropped), so the story stays in order.
        assert_eq!(q.poll(0.0).unwrap().1, "RDV flap 0");
    }
}
